# A team to try live policy swaps on (README: "Swapping a robot's policy while it runs"):
# realtime stepping at 5 Hz, six episodes of 40 targets back to back (the same robots), so
# the run lasts about a minute (about 320 ticks with the affordance heuristic; one episode
# of 20 targets was over in 7 s, before a person or a slow machine had swapped anything),
# and the robots act on whatever policy they run at each tick.
scenario: {world: continuous, robots: 5, targets: 40, seed: 11, max_steps: 300}
stepping: {mode: realtime, rate_hz: 5}
episodes: 6
default: {policy: affordance}
