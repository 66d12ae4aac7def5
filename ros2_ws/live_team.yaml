# A team to try live policy swaps on (README: "Swapping a robot's policy while it runs"):
# realtime stepping at 5 Hz, ten episodes of 40 targets back to back (the same robots), so
# that the run outlasts a person's or a slow machine's swaps (about 100 s with the
# affordance heuristic; Ctrl-C ends it sooner); the robots act on whatever policy they
# run at each tick.
scenario: {world: continuous, robots: 5, targets: 40, seed: 11, max_steps: 300}
stepping: {mode: realtime, rate_hz: 5}
episodes: 10
default: {policy: affordance}
