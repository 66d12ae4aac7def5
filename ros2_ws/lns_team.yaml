# lns robots on the grid room map: each plans the whole team from what it sees and takes
# its own part (no messages); they tell the greedy and the affordance robot apart by their
# moves and plan around them.
#   afford team ros2_ws/lns_team.yaml
#   afford solve ros2_ws/grid_scenario.json --team ros2_ws/lns_team.yaml   # same visits, no ROS
scenario: grid_scenario.json
stepping: {mode: lockstep, deadline_s: 2.0}
episodes: 1
default: {policy: lns}
robots:
  robot_1: {policy: affordance}
  robot_3: {policy: greedy}
