# The default team of `make demo`: 5 robots in the continuous world, each its own process,
# every robot running the affordance heuristic (Algorithm 1, argmax).
scenario: demo_scenario.json
stepping: {mode: lockstep, deadline_s: 1.0}
episodes: 1
default: {policy: affordance}
