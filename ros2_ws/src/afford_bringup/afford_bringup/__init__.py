"""Bringup: the afford command line, team launcher, configs, benchmarks."""
