"""The names users choose among on the command line and in files (world kinds, grid
target patterns), in a module without torch so that the CLI lists them without it.
world_kinds.KINDS and grid_patterns hold the things these names stand for."""

WORLD_NAMES = ("continuous", "mpe", "grid")
GRID_PATTERNS = ("uniform", "clustered", "quadrant", "perimeter", "corridor")  # Figure 6
