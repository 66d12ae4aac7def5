# A grid team (the paper's Appendix E world): 5 robots on the MovingAI room map, clustered
# targets, a mix of planners. CBBA robots bid on /cbba/bids; the others never see those.
#   afford team ros2_ws/grid_team.yaml
#   afford solve ros2_ws/grid_scenario.json --team ros2_ws/grid_team.yaml   # same visits, no ROS
scenario: grid_scenario.json
stepping: {mode: lockstep, deadline_s: 2.0}
episodes: 1
default: {policy: cbba}
robots:
  robot_1: {policy: affordance}
  robot_3: {policy: greedy}
