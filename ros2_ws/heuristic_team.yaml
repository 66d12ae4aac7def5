# A mixed heuristic team on the demo scenario: the affordance heuristic, two greedy robots.
scenario: demo_scenario.json
stepping: {mode: lockstep, deadline_s: 1.0}
default: {policy: affordance}
robots:
  robot_1: {policy: greedy}
  robot_3: {policy: greedy}
