# A team to try live policy swaps on (README: "Swapping a robot's policy while it runs"):
# realtime stepping at 5 Hz, so the run lasts up to a minute (300 ticks) and the robots
# act on whatever policy they run at each tick.
scenario: {world: continuous, robots: 5, targets: 20, seed: 11, max_steps: 300}
stepping: {mode: realtime, rate_hz: 5}
default: {policy: affordance}
