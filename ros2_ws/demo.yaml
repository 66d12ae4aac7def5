# The default team of `make demo`: 5 robots in the continuous world, each its own process,
# every robot running the shipped affordance-augmented MAPPO actor (see docs/mappo.md).
# For the affordance heuristic instead: default: {policy: affordance}
scenario: demo_scenario.json
stepping: {mode: lockstep, deadline_s: 1.0}
episodes: 1
default: {policy: mappo, checkpoint: ../policies/checkpoints/affordance_mappo.pt}
