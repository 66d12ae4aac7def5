# robot_0 runs a user's policy from examples/my_policies (this YAML's folder is on the
# Python path of the team); the others run the affordance heuristic.
scenario: ../ros2_ws/demo_scenario.json
stepping: {mode: lockstep, deadline_s: 1.0}
default: {policy: affordance}
robots:
  robot_0: {policy: my_policies.sticky:StickyAffordance, margin: 2.0}
