"""Score a log of your own robot against a reference, with the toolkit's metrics:
``python -m analysis.score LOG.csv --reference lemniscate|square|waypoints.csv``.

The log is a CSV file with a header line (lines starting with ``#`` are skipped). Columns,
in any order (others are ignored):

========  ========  ============================================================
column    unit      meaning
========  ========  ============================================================
t         s         time since the start of the reference (t = 0 is its start)
x, y      m         true (or best measured) position, in the reference's frame
psi       rad       heading, wrapped or unwrapped
v         m/s       optional: linear speed; needed for v_iae, v_ise, v_itae, v_itse
omega     rad/s     optional: turn rate (kept in the trace; no metric uses it)
u_v       m/s       optional, with u_omega: the commands sent; needed for tv_v,
u_omega   rad/s     tv_omega, tvu
step_ms   ms        optional: the controller's compute time per step; needed for
                    step_ms_median, step_ms_p95
========  ========  ============================================================

The reference is sampled at the log's times, exactly as a scenario run samples it, and the
metrics are :func:`analysis.metrics.compute_metrics`' (errors reference minus actual,
integrals as left Riemann sums over the log's own sample intervals), so a scenario run's
trace scored this way gives its ``metrics.csv`` row. A metric whose column is missing is
reported as ``n/a`` (an empty cell in ``--output``), never as 0. For the paper's units
(``--paper-units``) log at the paper's 0.1-s period.

The references live in :mod:`sim.references`, a floor above this package; they are named by
lazy ``"module:attr"`` strings, as :mod:`controllers.registry` names its controllers.
"""

from __future__ import annotations

import argparse
import csv
import importlib
import math
import sys
from pathlib import Path

import numpy as np

from analysis import tables
from analysis.metrics import DEFAULT_SETTLE_TIME, METRIC_COLUMNS, compute_metrics
from analysis.trace import ESTIMATE_COLUMNS, REFERENCE_COLUMNS, Trace

REQUIRED_COLUMNS = ("t", "x", "y", "psi")
#: Each optional column group and the metrics that need it.
OPTIONAL_COLUMNS = {
    ("v",): ("v_iae", "v_ise", "v_itae", "v_itse"),
    ("omega",): (),
    ("u_v", "u_omega"): ("tv_v", "tv_omega", "tvu", "input_limit_frac"),
    ("step_ms",): ("step_ms_median", "step_ms_p95"),
}
#: The shipped references, as lazy entry points (see the module docstring).
REFERENCES = {"lemniscate": "sim.references:Lemniscate", "square": "sim.references:Square"}
WAYPOINTS = "sim.references:WaypointPath"
DEFAULT_SPEED = 0.3


class LogError(ValueError):
    """A log or reference that cannot be scored; the message names the file and the problem."""


def read_log(path: Path) -> dict[str, np.ndarray]:
    """The log's known columns as float arrays (see the module docstring); LogError for a
    missing file or required column, a cell that is not a number, or fewer than 2 rows."""
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise LogError(f"cannot read {path}: {err}") from None
    body = [line for line in lines if line.strip() and not line.startswith("#")]
    if not body:
        needed = ", ".join(REQUIRED_COLUMNS)
        raise LogError(f"{path} is empty (expected a header line with {needed})")
    header, *rows = list(csv.reader(body))
    header = [name.strip() for name in header]
    missing = [name for name in REQUIRED_COLUMNS if name not in header]
    if missing:
        raise LogError(
            f"{path} lacks the required column(s) {', '.join(missing)} (has: {', '.join(header)})"
        )
    known = [*REQUIRED_COLUMNS, *(c for group in OPTIONAL_COLUMNS for c in group)]
    columns = {name: [] for name in known if name in header}
    for line_no, row in enumerate(rows, start=2):
        if len(row) != len(header):
            raise LogError(f"{path} row {line_no}: {len(row)} cells, the header has {len(header)}")
        for name in columns:
            cell = row[header.index(name)].strip()
            try:
                columns[name].append(float(cell))
            except ValueError:
                raise LogError(f"{path} row {line_no}: {name} = {cell!r} is not a number") from None
    if len(rows) < 2:
        raise LogError(f"{path} has {len(rows)} data row(s); scoring needs at least 2")
    return {name: np.array(values) for name, values in columns.items()}


def make_reference(spec: str, speed: float = DEFAULT_SPEED):
    """The reference ``spec`` names: ``lemniscate``, ``square`` or a waypoint CSV (x, y
    columns in m) followed at ``speed`` m/s."""
    if spec in REFERENCES:
        return _entry(REFERENCES[spec])()
    path = Path(spec)
    if path.suffix != ".csv":
        raise LogError(
            f"--reference {spec!r}: use {', '.join(REFERENCES)} or a waypoint file FILE.csv"
        )
    if not path.is_file():
        raise LogError(f"--reference {spec}: no such file")
    if not (math.isfinite(speed) and speed > 0):
        raise LogError(f"--speed must be > 0 m/s, got {speed}")
    try:
        return _entry(WAYPOINTS).from_csv(path, speed=speed)
    except ValueError as err:
        raise LogError(str(err)) from None


def _entry(entry_point: str):
    module, attr = entry_point.split(":")
    return getattr(importlib.import_module(module), attr)


def log_trace(log: dict[str, np.ndarray], reference, name: str) -> Trace:
    """The log as a :class:`analysis.trace.Trace`: the reference sampled at each logged time
    (one ``state(t)`` call per sample, as :func:`sim.runner.run_episode` samples it), NaN
    for the estimate and for every optional column the log lacks."""
    t = log["t"]
    nan = np.full(t.shape, np.nan)
    ref = np.array([reference.state(float(tk)) for tk in t])
    columns = {c: log.get(c, nan) for c in ("t", "x", "y", "psi", "v", "omega")}
    columns |= {c: log.get(c, nan) for c in ("u_v", "u_omega", "step_ms")}
    columns |= dict.fromkeys(ESTIMATE_COLUMNS, nan)
    columns |= {c: ref[:, k] for k, c in enumerate(REFERENCE_COLUMNS)}
    try:
        return Trace(**columns, controller=name, scenario=reference.name, seed=None)
    except ValueError as err:
        raise LogError(f"the log's {err}") from None


def score_log(
    log: dict[str, np.ndarray],
    reference,
    name: str,
    settle_time: float = DEFAULT_SETTLE_TIME,
    paper_units: bool = False,
) -> dict:
    """The metric row (:data:`analysis.metrics.METRIC_COLUMNS`) of a logged run; metrics
    whose columns the log lacks, and ``solver_failures`` (unknown for a log), are None."""
    trace = log_trace(log, reference, name)
    try:
        row = compute_metrics(trace, settle_time, paper_units)
    except ValueError as err:
        raise LogError(str(err)) from None
    for group, metrics in OPTIONAL_COLUMNS.items():
        if not all(column in log for column in group):
            row.update(dict.fromkeys(metrics))
    row["solver_failures"] = None
    return row


def format_row(row: dict) -> str:
    """One ``metric  value`` line per metric, ``n/a`` where the log could not say."""
    width = max(len(k) for k in METRIC_COLUMNS)
    return "\n".join(f"{key:<{width}}  {_shown(row[key])}" for key in METRIC_COLUMNS)


def _shown(value) -> str:
    if value is None:
        return "n/a"
    return tables.format_number(value) if isinstance(value, float) else str(value)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m analysis.score",
        description="Score a logged run of your own robot against a reference with the "
        "toolkit's metrics, to set it beside the toolkit's controllers. LOG.csv columns: "
        "t (s since the reference's start), x, y (m, in the reference's frame), psi (rad) "
        "required; v (m/s), omega (rad/s), u_v (m/s) with u_omega (rad/s), step_ms (ms) "
        "optional: metrics that need a missing one are reported as n/a.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("log", type=Path, metavar="LOG.csv", help="the robot's log")
    parser.add_argument(
        "--reference",
        required=True,
        metavar="lemniscate|square|FILE.csv",
        help="the reference the robot followed: a shipped one or a waypoint CSV (x, y in m)",
    )
    parser.add_argument(
        "--speed",
        type=float,
        default=DEFAULT_SPEED,
        help="speed along a waypoint reference, m/s",
    )
    parser.add_argument(
        "--name", default=None, help="the controller column (default: the log's file name)"
    )
    parser.add_argument(
        "--settle-time",
        type=float,
        default=DEFAULT_SETTLE_TIME,
        help="pos_rmse and pos_max are taken over t >= this, s",
    )
    parser.add_argument(
        "--paper-units",
        action="store_true",
        help="integral criteria in the paper's units (sums over samples, t in samples)",
    )
    parser.add_argument(
        "--output",
        type=Path,
        default=None,
        metavar="FILE.csv",
        help="also write the row as a metrics.csv (the scenario scripts' columns)",
    )
    parser.add_argument("--force", action="store_true", help="replace an existing --output")
    return parser


def main(argv=None) -> int:
    """Score the log; prints the metrics. Exit 0, or 2 with a one-line error."""
    args = build_parser().parse_args(argv)
    try:
        if not (math.isfinite(args.settle_time) and args.settle_time >= 0):
            raise LogError(f"--settle-time must be a finite time >= 0 s, got {args.settle_time}")
        if args.output is not None and args.output.exists() and not args.force:
            raise LogError(f"--output {args.output} exists; pass --force to replace it")
        reference = make_reference(args.reference, args.speed)
        log = read_log(args.log)
        row = score_log(
            log, reference, args.name or args.log.stem, args.settle_time, args.paper_units
        )
    except LogError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(format_row(row))
    if args.output is not None:
        tables.write_metrics_csv([row], args.output)
        print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
