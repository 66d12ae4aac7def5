"""Benchmarks behind `afford bench WHAT`: each module has add_options(parser) and
run(args) -> dict of figures. ros and record start ROS teams; env and planners need no ROS."""
