"""argparse types for numbers with a range, so that `--episodes 0` or `--rate x` is one
clear line (`afford: error: ...`), not a traceback from deep inside."""

from __future__ import annotations

import argparse


def at_least(low: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be at least {low}, got {value}")
        return value

    parse.__name__ = f"integer >= {low}"
    return parse


count = at_least(1)


def positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"expected a fraction in [0, 1), got {text}")
    return value


def port(text: str) -> int:
    value = at_least(1)(text)
    if value > 65535:
        raise argparse.ArgumentTypeError(f"expected a port number up to 65535, got {value}")
    return value


def partition(text: str) -> tuple[int, int, int]:
    """HOST:FROM:TO, three whole numbers >= 0 with FROM < TO."""
    parts = text.split(":")
    if len(parts) != 3 or not all(p.isdigit() for p in parts):
        raise argparse.ArgumentTypeError(f"expected HOST:FROM:TO (three whole numbers), got {text!r}")
    host, start, end = map(int, parts)
    if start >= end:
        raise argparse.ArgumentTypeError(f"the cut must end after it starts (FROM < TO), got {text!r}")
    return host, start, end
