"""Lemniscate of Gerono reference (A = 4 m, f = 0.075 rad/s, two laps in 168 s):
``python -m scenarios.lemniscate``."""

from __future__ import annotations

import sys

from scenarios.cli import run_cli
from sim.references import Lemniscate


def main(argv=None) -> int:
    return run_cli(
        "lemniscate",
        "Track the paper's lemniscate of Gerono (A = 4 m, f = 0.075 rad/s) with each "
        "controller and compare them.",
        lambda _args: Lemniscate(),
        argv,
    )


if __name__ == "__main__":
    sys.exit(main())
