"""Command-line flags of policy options, derived from the one schema (policies.options):
a flag per built-in option (`--rho`, `--bundle-limit`, `--warp`, ...) and `--option
NAME=VALUE` for any option, a user's policy's own too. A built-in option's flag that the
chosen policy does not take is ignored with a note on stderr (a loop over planners can
pass the same flags to each); an --option the policy does not have is an error."""

from __future__ import annotations

import sys
from pathlib import Path

from sim_node.errors import ConfigError


def add_policy_flags(parser, what: str = "the policy") -> None:
    from policies.registry import builtin_options

    g = parser.add_argument_group(
        "policy options", f"settings of {what} (each built-in option has a flag; --option NAME=VALUE sets any)"
    )
    for opt in builtin_options().values():
        if opt.type is bool:
            g.add_argument(opt.flag, dest=f"opt_{opt.name}", action="store_true", default=None, help=opt.help)
        else:
            metavar = opt.name.upper() if not opt.choices else "{" + ",".join(opt.choices) + "}"
            shown = format(opt.default, "g") if isinstance(opt.default, float) else opt.default
            g.add_argument(
                opt.flag, dest=f"opt_{opt.name}", metavar=metavar, default=None,
                help=f"{opt.help} (default {'none' if shown in (None, '') else shown})",
            )  # fmt: skip
    g.add_argument("--option", action="append", default=[], metavar="NAME=VALUE", help="set any option of the policy")


def given_flags(args) -> dict[str, tuple[str, object]]:
    """Option name -> (the flag as typed, raw value) for every option flag given."""
    from policies.registry import builtin_options

    out = {}
    for opt in builtin_options().values():
        value = getattr(args, f"opt_{opt.name}", None)
        if value is not None:
            out[opt.name] = (opt.flag, value)
    for item in getattr(args, "option", None) or []:
        name, eq, text = item.partition("=")
        if not eq or not name:
            raise ConfigError(f"--option {item!r}: expected NAME=VALUE")
        out[name.strip().replace("-", "_")] = (f"--option {name}", text)
    return out


def policy_values(args, policy: str, extra: tuple[str, ...] = ()) -> dict:
    """The option values the command line gives for `policy`, checked against its options.
    Names in `extra` are accepted even when the policy does not take them (and dropped)."""
    from policies.registry import options_of

    known = {o.name: o for o in options_of(policy)}
    values = {}
    for name, (flag, raw) in given_flags(args).items():
        if name not in known:
            if name in extra:
                continue
            taken = ", ".join(known) or "none"
            if flag.startswith("--option"):
                raise ConfigError(f"{flag}: policy {policy} has no option {name} (its options: {taken})")
            print(f"note: {flag} does not apply to policy {policy} (its options: {taken}); ignored", file=sys.stderr)
            continue
        opt = known[name]
        if opt.path and raw:
            raw = str(Path(raw).resolve())
        values[name] = opt.validate(raw, flag) if isinstance(raw, bool) else opt.parse(str(raw), flag)
    return values


def refuse_flags(args, reason: str) -> None:
    """No option flag may be given (e.g. with --team, which sets each robot's options)."""
    given = given_flags(args)
    if given:
        raise ConfigError(f"{next(iter(given.values()))[0]}: {reason}")


def flag_value(args, name: str):
    """The raw value of one option flag, or None."""
    item = given_flags(args).get(name)
    return None if item is None else item[1]
