"""Mine path A -> B (sharp turn) -> C through the shipped tunnel map, or any waypoint CSV:
``python -m scenarios.mine [--waypoints FILE]``."""

from __future__ import annotations

import sys

from scenarios.cli import run_cli
from scenarios.mine_map import MineMap, clearance_scorer
from sim.references import WaypointPath


def main(argv=None) -> int:
    mine = MineMap.load()

    def reference(args):
        if args.waypoints is None:
            return mine.mine_reference(speed=args.speed)
        return WaypointPath.from_csv(args.waypoints, speed=args.speed)

    def extras(args):
        """Clearance and the map only for the shipped route: own waypoints may leave it."""
        if args.waypoints is not None:
            return None, None
        return clearance_scorer(mine), mine.draw

    return run_cli(
        "mine",
        "Track a path through the shipped underground mine map (A -> B -> C, sharp turn at "
        "B) or through your own waypoints, and score tunnel clearance too.",
        reference,
        argv,
        waypoints=True,
        extras=extras,
    )


if __name__ == "__main__":
    sys.exit(main())
