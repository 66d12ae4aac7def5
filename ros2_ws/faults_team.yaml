# The team `make faults` plays under every fault (`afford faults ros2_ws/faults_team.yaml`):
# realtime stepping, so that a fault strikes a team that goes on without waiting, as a
# fleet does (5 Hz); 5 robots, 20 targets, the affordance heuristic.
scenario: {world: continuous, robots: 5, targets: 20, seed: 0, max_steps: 400}
stepping: {mode: realtime, rate_hz: 5}
default: {policy: affordance}
