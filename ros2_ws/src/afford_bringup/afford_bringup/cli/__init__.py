"""The `afford` command line: one entry point, a verb per task, `--help` on each.

Each module of VERB_MODULES adds its verbs (add_verbs(subparsers)) and keeps their code
beside them; this module only assembles the parser and turns errors into one line. A verb
that uses ROS says so (set_defaults(ros=True)): its DDS environment is checked first. Heavy
imports (torch, rclpy) happen inside the verbs, so `afford --help` stays fast and the
verbs without ROS run without rclpy.
"""

from __future__ import annotations

import argparse
import contextlib
import faulthandler
import importlib
import os
import signal
import sys

from sim_node.errors import AffordError
from sim_node.heap import keep_freed_memory

VERB_MODULES = (
    "afford_bringup.cli.team",
    "afford_bringup.cli.world",
    "afford_bringup.cli.learning",
    "afford_bringup.cli.bags",
    "afford_bringup.cli.bench",
    "afford_bringup.cli.faults",
)


class UsageError(AffordError):
    """A command line argparse cannot parse (a missing argument, a wrong type)."""


class HelpFormatter(argparse.HelpFormatter):
    """Every flag's help ends with its default, once: added where the help does not say
    it already and there is one to say (not None, not an off switch)."""

    def _get_help_string(self, action):
        text = action.help or ""
        default = action.default
        if "default" in text or not action.option_strings or default in (None, False, argparse.SUPPRESS, [], ()):
            return text
        if isinstance(default, (list, tuple)):
            default = " ".join(map(str, default))
        return f"{text} (default {str(default).replace('%', '%%')})"


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors: `afford: error: VERB: what is wrong` and exit 2, and
    the project's help layout (HelpFormatter) for every verb."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message):
        raise UsageError(f"{self.prog.removeprefix('afford').strip() or 'afford'}: {message} (see {self.prog} --help)")


def build_parser() -> argparse.ArgumentParser:
    ap = Parser(prog="afford", description="Affordance-based heterogeneous multi-robot task allocation.")
    ap.add_argument("--version", action="version", version=f"afford {_version()}", help="print the version and exit")
    verbs = ap.add_subparsers(dest="verb", required=True, metavar="VERB", parser_class=Parser)
    for name in VERB_MODULES:
        importlib.import_module(name).add_verbs(verbs)
    return ap


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("afford_bringup")
    except PackageNotFoundError:  # run from a checkout that was not installed
        return "unknown (not installed)"


def _interrupt(*_):
    raise KeyboardInterrupt()


def main(argv=None) -> int:
    previous = signal.signal(signal.SIGTERM, _interrupt)  # SIGTERM stops a run like Ctrl-C
    with contextlib.suppress(AttributeError, ValueError, OSError):  # no real stderr (embedded): no dump
        faulthandler.register(signal.SIGUSR1, file=sys.__stderr__, all_threads=True)  # `kill -USR1 PID`: where it is
    try:
        args = build_parser().parse_args(argv)
        keep_freed_memory()  # for this process's tensors and those of the processes it starts
        if getattr(args, "ros", False):
            from afford_bringup.launch.processes import prepare_ros_process

            prepare_ros_process()
        return args.func(args)
    except AffordError as exc:
        print(f"afford: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("afford: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `afford ... | head`: the reader left; say nothing more
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
    finally:
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
