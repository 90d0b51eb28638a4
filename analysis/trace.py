"""One closed-loop run as a table of per-step columns, with a CSV round trip.

A :class:`Trace` holds, for every control sample k, the time, the true state, the EKF
estimate, the reference, the applied control and the wall-clock cost of the controller's
``act()``. Metrics (:mod:`analysis.metrics`) use the true state; the estimate is kept so
that estimation error can be plotted next to tracking error.

Units: t in s, x and y in m, psi in rad, v in m/s, omega in rad/s, u_v in m/s,
u_omega in rad/s, step_ms in ms.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from plant.dynamics import INPUT_NAMES, STATE_NAMES

STATE_COLUMNS = STATE_NAMES
ESTIMATE_COLUMNS = tuple(f"{name}_hat" for name in STATE_NAMES)
REFERENCE_COLUMNS = tuple(f"{name}_ref" for name in STATE_NAMES)
TRACE_COLUMNS: tuple[str, ...] = (
    "t",
    *STATE_COLUMNS,
    *ESTIMATE_COLUMNS,
    *REFERENCE_COLUMNS,
    *INPUT_NAMES,
    "step_ms",
)
"""Standard per-step columns, in the order they are stored and written to CSV."""

METADATA_FIELDS: tuple[str, ...] = ("controller", "scenario", "seed", "solver_failures")
"""Per-run fields written as ``# name = <json>`` comment lines above the CSV header."""


def _as_column(name: str, values) -> np.ndarray:
    """Return ``values`` as a read-only 1-D float64 array, or raise naming the column."""
    array = np.array(values, dtype=float)
    if array.ndim != 1:
        raise ValueError(f"column {name!r} must be 1-D, got shape {array.shape}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class Trace:
    """Per-step record of one closed-loop run (one controller, scenario and seed).

    Every column is a 1-D float array of the same length N (one entry per control sample).
    The time column must be finite and strictly increasing; other columns may hold NaN
    (e.g. a step whose compute time was not measured).

    Attributes
    ----------
    t : sample times (s).
    x, y, psi, v, omega : true pose (m, m, rad) and body speeds (m/s, rad/s).
    x_hat, y_hat, psi_hat, v_hat, omega_hat : EKF estimate of the same quantities.
    x_ref, y_ref, psi_ref, v_ref, omega_ref : reference at the same instants.
    u_v, u_omega : applied (saturated) commands (m/s, rad/s).
    step_ms : wall-clock time of the controller's ``act()`` (ms).
    controller, scenario : names of the controller and the scenario.
    seed : random seed of the run, or None.
    solver_failures : number of steps where an optimiser failed (0 for non-optimising
        controllers).
    extra : further per-step columns (e.g. wall clearance in m, slip ratio), written to
        CSV after the standard columns, in insertion order.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    psi: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    x_hat: np.ndarray
    y_hat: np.ndarray
    psi_hat: np.ndarray
    v_hat: np.ndarray
    omega_hat: np.ndarray
    x_ref: np.ndarray
    y_ref: np.ndarray
    psi_ref: np.ndarray
    v_ref: np.ndarray
    omega_ref: np.ndarray
    u_v: np.ndarray
    u_omega: np.ndarray
    step_ms: np.ndarray
    controller: str = ""
    scenario: str = ""
    seed: int | None = None
    solver_failures: int = 0
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in TRACE_COLUMNS:
            object.__setattr__(self, name, _as_column(name, getattr(self, name)))
        clash = set(self.extra) & set(TRACE_COLUMNS)
        if clash:
            raise ValueError(f"extra columns clash with standard columns: {sorted(clash)}")
        extra = {name: _as_column(name, values) for name, values in self.extra.items()}
        object.__setattr__(self, "extra", extra)
        self._check_lengths()
        self._check_time()

    def _check_lengths(self) -> None:
        n = len(self.t)
        for name in self.column_names[1:]:
            if len(self.column(name)) != n:
                raise ValueError(
                    f"column {name!r} has {len(self.column(name))} samples, but 't' has {n}"
                )

    def _check_time(self) -> None:
        if not np.all(np.isfinite(self.t)):
            raise ValueError("column 't' must be finite")
        if np.any(np.diff(self.t) <= 0.0):
            k = int(np.argmax(np.diff(self.t) <= 0.0))
            raise ValueError(
                f"column 't' must be strictly increasing; t[{k}]={self.t[k]!r} "
                f">= t[{k + 1}]={self.t[k + 1]!r}"
            )

    def __len__(self) -> int:
        return len(self.t)

    @property
    def column_names(self) -> tuple[str, ...]:
        """Standard columns followed by the extra columns, in CSV order."""
        return TRACE_COLUMNS + tuple(self.extra)

    def column(self, name: str) -> np.ndarray:
        """Return the standard or extra column called ``name``."""
        if name in TRACE_COLUMNS:
            return getattr(self, name)
        if name in self.extra:
            return self.extra[name]
        raise KeyError(f"trace has no column {name!r}; columns: {', '.join(self.column_names)}")

    def metadata(self) -> dict:
        """Return the per-run fields ``controller, scenario, seed, solver_failures``."""
        return {name: getattr(self, name) for name in METADATA_FIELDS}

    def to_csv(self, path: str | Path) -> Path:
        """Write the trace to ``path`` and return the path.

        The file starts with one ``# name = <json value>`` line per metadata field, then a
        header line of column names, then one row per sample. Floats are written with
        ``repr`` (shortest round-trip form), so :meth:`from_csv` restores them bit-exactly.
        """
        path = Path(path)
        names = self.column_names
        table = np.column_stack([self.column(name) for name in names])
        with path.open("w", newline="") as f:
            for key, value in self.metadata().items():
                f.write(f"# {key} = {json.dumps(value)}\n")
            f.write(",".join(names) + "\n")
            for row in table.tolist():
                f.write(",".join(map(repr, row)) + "\n")
        return path

    @classmethod
    def from_csv(cls, path: str | Path) -> Trace:
        """Read a trace written by :meth:`to_csv`; columns beyond the standard ones become
        ``extra`` columns. A file without metadata lines gets the default metadata."""
        with Path(path).open(newline="") as f:
            lines = f.read().splitlines()
        comments = [line[1:] for line in lines if line.startswith("#")]
        body = [line for line in lines if line and not line.startswith("#")]
        metadata = {k.strip(): json.loads(v) for k, v in (c.split("=", 1) for c in comments)}
        header, *rows = list(csv.reader(body))
        missing = [name for name in TRACE_COLUMNS if name not in header]
        if missing:
            raise ValueError(f"{path}: missing trace columns {missing}")
        values = np.array([[float(cell) for cell in row] for row in rows], dtype=float)
        columns = dict(zip(header, values.reshape(len(rows), len(header)).T, strict=True))
        standard = {name: columns.pop(name) for name in TRACE_COLUMNS}
        return cls(**standard, **metadata, extra=columns)


class TraceRecorder:
    """Collect a run one step at a time and build a :class:`Trace` at the end.

    Each :meth:`append` takes one value per standard column as keyword arguments; any
    other keyword becomes an extra column. The first row fixes the set of extra columns.
    Values are kept in Python lists and converted to arrays once, in :meth:`build`.

    Examples
    --------
    >>> rec = TraceRecorder(controller="pi", scenario="circle", seed=0)
    >>> rec.append(t=0.0, x=0.0, ...)  # doctest: +SKIP
    >>> trace = rec.build(solver_failures=0)  # doctest: +SKIP
    """

    def __init__(self, controller: str = "", scenario: str = "", seed: int | None = None):
        self.controller = controller
        self.scenario = scenario
        self.seed = seed
        self._columns: dict[str, list[float]] = {}

    def __len__(self) -> int:
        return len(self._columns.get("t", []))

    def append(self, **row: float) -> None:
        """Record one control step; every standard column is required."""
        missing = [name for name in TRACE_COLUMNS if name not in row]
        if missing:
            raise ValueError(f"step {len(self)} lacks columns {missing}")
        if not self._columns:
            extra = [name for name in row if name not in TRACE_COLUMNS]
            self._columns = {name: [] for name in (*TRACE_COLUMNS, *extra)}
        if row.keys() != self._columns.keys():
            raise ValueError(
                f"step {len(self)} has columns {sorted(row)}, "
                f"but the first step had {sorted(self._columns)}"
            )
        for name, value in row.items():
            self._columns[name].append(float(value))

    def build(self, solver_failures: int = 0) -> Trace:
        """Return the recorded steps as a :class:`Trace`."""
        if not self._columns:
            raise ValueError("no steps recorded")
        arrays = {name: np.asarray(values) for name, values in self._columns.items()}
        standard = {name: arrays.pop(name) for name in TRACE_COLUMNS}
        return Trace(
            **standard,
            controller=self.controller,
            scenario=self.scenario,
            seed=self.seed,
            solver_failures=solver_failures,
            extra=arrays,
        )
