"""What heli-sitl's subcommands share besides the parser: the Table 3 variants and the option parsers.

Its own module so that the commands (``montecarlo``, ``compare``, the bench scripts) and the CLI that
registers them import it, rather than one another: the CLI imports the commands, never the reverse.
"""

from __future__ import annotations

import argparse

from autopilot.laws import registry

# Table 3 of the paper: the proposed controller and its ablations, by label, as gain overrides
ABLATIONS = {registry.LABELS[n]: registry.CONTROLLERS[n] for n in ("proposed", "no_fls", "no_hodo", "no_spa")}


def parse_seeds(text: str) -> list[int]:
    """'1-5,42' -> [1, 2, 3, 4, 5, 42]."""
    seeds = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        try:
            seeds.extend(range(int(lo), int(hi or lo) + 1))
        except ValueError:
            raise argparse.ArgumentTypeError(f"bad seed list {text!r} (expected e.g. 1-5,42)") from None
    return seeds


def parse_value(text: str):
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    if text.strip().startswith("["):
        return [float(v) for v in text.strip()[1:-1].split(",") if v.strip()]
    try:
        return int(text)
    except ValueError:
        return float(text)


def parse_overrides(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise argparse.ArgumentTypeError(f"--set expects KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = parse_value(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"--set {key}: not a number, boolean or list: {value!r}") from None
    return out
