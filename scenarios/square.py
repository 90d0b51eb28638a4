"""Square reference (5 m side at 0.6 m/s, ten laps in 333 s): ``python -m scenarios.square``."""

from __future__ import annotations

import sys

from scenarios.cli import run_cli
from sim.references import Square


def main(argv=None) -> int:
    return run_cli(
        "square",
        "Track the paper's square (side 5 m, 0.6 m/s, heading steps of pi/2 at the corners) "
        "with each controller and compare them.",
        lambda _args: Square(),
        argv,
    )


if __name__ == "__main__":
    sys.exit(main())
