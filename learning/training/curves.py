"""Learning curves and sample efficiency over training seeds (the paper's Fig. 7 and its
episodes-to-convergence row).

Usage::

    python -m learning.curves runs/td3-seed0 runs/td3-seed1 runs/td3_lstm-seed0 ... \\
        --out docs/figures/curves

A run folder is what ``python -m learning.train --out DIR`` writes: ``manifest.json`` (the
agent, its seed and its config, whose ``train`` section holds the tracking targets) and
``evaluations.csv``, one row per periodic evaluation (``steps``: environment steps;
``episodes``: training episodes completed; ``wall_s``: training wall time, s, the periodic
evaluations included; ``mean_episode_reward`` over the episodes since the previous row;
``lemniscate_pos_rmse``, ``square_pos_rmse``: worst evaluation seed, m). Columns that an
older run lacks read as nan.

Curves (:func:`aggregate`): each run's column is interpolated linearly onto the union of the
runs' step counts, inside that run's own range only (never extrapolated); at each step the
curve is the mean over the runs that cover it and the band its 95 % confidence interval,
``mean +- t_{0.975, n-1} s / sqrt(n)`` (Student t, s the sample standard deviation over the
n training seeds; no band where n < 2). :func:`plot_families` draws one figure per family
(MLP, LSTM: ``AgentSpec.recurrent``), one line and band per agent.

Sample efficiency (:func:`time_to_target`, :func:`sample_efficiency`): a run reaches the
nominal targets at its first row with ``lemniscate_pos_rmse <= target_lemniscate`` and
``square_pos_rmse <= target_square``; the table gives, per agent, how many seeds reached
them and the mean and 95 % interval (as above) of the steps, episodes and wall time that
took, over the seeds that did.

Convergence (:func:`final_change`, :func:`convergence`): the relative change of a curve over
the last :data:`FINAL_FRACTION` of a run's steps, ``(f(s_end) - f(s_start)) / mean(y)`` with
``f`` the least-squares line through the evaluation rows ``y`` in that window: a curve is
called flat where the worst-seed pos_rmse on both references changed by at most
:data:`FLAT_TOLERANCE` of its level there. The table gives, per agent, the mean over seeds of
the env steps and CPU time (the manifest's ``cpu_time_s``: the run's own process, periodic
evaluations included) and of each reference's final change, and how many seeds were flat.

Bad input (a folder without those files, a malformed file) prints ``error: ...`` and exits
with status 2.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import stats

from analysis.tables import log_t_interval
from harness.userfiles import read_json
from learning.algos.table import TRAINABLE, get_spec

CURVES = {
    "mean_episode_reward": "mean episode reward",
    "lemniscate_pos_rmse": "lemniscate pos_rmse (m)",
    "square_pos_rmse": "square pos_rmse (m)",
}
"""The plotted columns of ``evaluations.csv`` and their axis labels."""

COLUMNS = ("steps", "episodes", "wall_s", *CURVES)

FINAL_FRACTION = 0.2
"""The last part of a run, as a fraction of its steps, over which :func:`final_change` looks."""

FLAT_TOLERANCE = 0.10
"""Largest relative change over the final part for a curve to count as flat."""


class CurveError(ValueError):
    """A run folder that cannot be read; the message says which and why."""


@dataclass(frozen=True)
class Run:
    """One training run's history.

    Attributes
    ----------
    folder : Path
    agent : str
    seed : int
    targets : (float, float)
        Position-RMSE targets on the lemniscate and the square, m.
    history : dict of str to ndarray
        Each column of :data:`COLUMNS` over the rows (nan where missing).
    cpu_s : float
        The run's CPU time, s (the manifest's ``cpu_time_s``; nan where it has none).
    """

    folder: Path
    agent: str
    seed: int
    targets: tuple[float, float]
    history: dict[str, np.ndarray]
    cpu_s: float = math.nan


def load_run(folder) -> Run:
    """Read a run folder (module docstring); CurveError says what is missing."""
    folder = Path(folder)
    manifest_path, history_path = folder / "manifest.json", folder / "evaluations.csv"
    for path in (manifest_path, history_path):
        if not path.is_file():
            raise CurveError(f"{folder} is not a training run folder: no {path.name}")
    try:
        manifest = read_json(manifest_path)
        train = manifest["config"]["train"]
        targets = (float(train["target_lemniscate"]), float(train["target_square"]))
        agent, seed = str(manifest["agent"]), int(manifest["seed"])
        cpu_s = float(manifest.get("cpu_time_s", math.nan))
    except (ValueError, KeyError, TypeError) as error:
        raise CurveError(f"{manifest_path}: not a training manifest ({error!r})") from None
    if agent not in TRAINABLE:
        raise CurveError(
            f"{manifest_path}: unknown agent {agent!r}; agents: {', '.join(TRAINABLE)}"
        )
    with history_path.open(newline="") as file:
        rows = list(csv.DictReader(file))
    if not rows or "steps" not in rows[0]:
        raise CurveError(f"{history_path}: no evaluation rows with a 'steps' column")
    try:
        history = {c: np.array([_number(row.get(c)) for row in rows]) for c in COLUMNS}
    except ValueError as error:
        raise CurveError(f"{history_path}: {error}") from None
    return Run(folder, agent, seed, targets, history, cpu_s)


def _number(text) -> float:
    return math.nan if text in (None, "") else float(text)


def family(agent: str) -> str:
    """ "LSTM" for a recurrent agent, else "MLP"."""
    return "LSTM" if get_spec(agent).recurrent else "MLP"


def band(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and 95 % confidence interval over axis 0, ignoring nan (module docstring).

    Parameters
    ----------
    values : ndarray (n_runs, n_points)

    Returns
    -------
    mean, low, high : ndarray (n_points,)
        nan where no run has a value; ``low = high = mean`` where only one has.
    """
    values = np.asarray(values, dtype=float)
    n = np.sum(~np.isnan(values), axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.nansum(values, axis=0) / n
        deviation = np.sqrt(np.nansum((values - mean) ** 2, axis=0) / (n - 1))
        half = stats.t.ppf(0.975, np.maximum(n - 1, 1)) * deviation / np.sqrt(n)
    half = np.where(n >= 2, half, 0.0)
    mean = np.where(n >= 1, mean, np.nan)
    return mean, mean - half, mean + half


def aggregate(runs: list[Run], column: str) -> tuple[np.ndarray, ...]:
    """``(steps, mean, low, high)`` of ``column`` over ``runs`` (module docstring)."""
    grid = np.unique(np.concatenate([run.history["steps"] for run in runs]))
    curves = np.full((len(runs), len(grid)), np.nan)
    for i, run in enumerate(runs):
        steps, values = run.history["steps"], run.history[column]
        ok = ~np.isnan(values)
        if ok.sum() == 0:
            continue
        inside = (grid >= steps[ok].min()) & (grid <= steps[ok].max())
        curves[i, inside] = np.interp(grid[inside], steps[ok], values[ok])
    return (grid, *band(curves))


def time_to_target(run: Run) -> dict[str, float] | None:
    """``{"steps", "episodes", "wall_s"}`` at the first row meeting both targets, or None."""
    h = run.history
    met = (h["lemniscate_pos_rmse"] <= run.targets[0]) & (h["square_pos_rmse"] <= run.targets[1])
    if not met.any():
        return None
    row = int(np.argmax(met))
    return {key: float(h[key][row]) for key in ("steps", "episodes", "wall_s")}


def by_agent(runs: list[Run]) -> dict[str, list[Run]]:
    """Runs grouped by agent, seeds ascending; CurveError on a repeated (agent, seed)."""
    groups: dict[str, list[Run]] = {}
    for run in sorted(runs, key=lambda r: (r.agent, r.seed)):
        group = groups.setdefault(run.agent, [])
        if group and group[-1].seed == run.seed:
            raise CurveError(
                f"two runs of {run.agent} seed {run.seed}: {group[-1].folder}, {run.folder}"
            )
        group.append(run)
    return groups


def sample_efficiency(runs: list[Run]) -> list[dict]:
    """One row per agent: family, seeds, seeds that reached the targets and the geometric
    mean and 95 % interval ``(centre, low, high)`` of their steps, episodes and wall time
    (s), by :func:`analysis.tables.log_t_interval` (a t-interval of the logs: these are
    positive, and so is every bound)."""
    table = []
    for agent, group in by_agent(runs).items():
        reached = [t for t in map(time_to_target, group) if t is not None]
        row = {
            "agent": agent,
            "family": family(agent),
            "seeds": len(group),
            "reached": len(reached),
        }
        for key in ("steps", "episodes", "wall_s"):
            row[key] = log_t_interval([t[key] for t in reached], 0.95)
        table.append(row)
    return table


def format_table(table: list[dict]) -> str:
    """:func:`sample_efficiency` as a markdown table: geometric means [95 % interval]
    (wall time in minutes)."""
    lines = [
        "| agent | family | reached | steps, geometric mean [95 % CI] | episodes | "
        "wall time (min) |",
        "|---|---|---|---|---|---|",
    ]
    for row in table:
        steps, episodes, wall = row["steps"], row["episodes"], row["wall_s"]
        lines.append(
            f"| {row['agent']} | {row['family']} | {row['reached']}/{row['seeds']} "
            f"| {_interval(steps, '.0f')} | {_interval(episodes, '.0f')} "
            f"| {_interval(tuple(v / 60 for v in wall), '.1f')} |"
        )
    return "\n".join(lines)


def _interval(value: tuple[float, float, float], spec: str) -> str:
    mean, low, high = value
    if math.isnan(mean):
        return "-"
    if high == low:
        return format(mean, spec)
    return f"{mean:{spec}} [{low:{spec}}, {high:{spec}}]"


def final_change(run: Run, column: str, fraction: float = FINAL_FRACTION) -> float:
    """Relative change of ``column`` over the last ``fraction`` of the run's steps
    (module docstring); nan with fewer than two finite rows there."""
    steps, values = run.history["steps"], run.history[column]
    ok = np.isfinite(steps) & np.isfinite(values)
    steps, values = steps[ok], values[ok]
    if len(steps) < 2:
        return math.nan
    window = steps >= (1.0 - fraction) * steps.max() - 1e-9
    if window.sum() < 2:
        return math.nan
    slope, _ = np.polyfit(steps[window], values[window], 1)
    return float(slope * (steps[window].max() - steps[window].min()) / values[window].mean())


def convergence(runs: list[Run]) -> list[dict]:
    """One row per agent: seeds, mean env steps and CPU time (s), the mean final change of
    each reference's worst-seed pos_rmse and the number of seeds flat on both (module
    docstring)."""
    table = []
    for agent, group in by_agent(runs).items():
        changes = {
            ref: [final_change(run, f"{ref}_pos_rmse") for run in group]
            for ref in ("lemniscate", "square")
        }
        flat = [
            all(abs(changes[ref][i]) <= FLAT_TOLERANCE for ref in changes)
            for i in range(len(group))
        ]
        table.append(
            {
                "agent": agent,
                "seeds": len(group),
                "steps": float(np.mean([np.nanmax(run.history["steps"]) for run in group])),
                "cpu_s": float(np.mean([run.cpu_s for run in group])),
                **{f"{ref}_change": float(np.mean(v)) for ref, v in changes.items()},
                "flat": sum(flat),
            }
        )
    return table


def format_convergence(table: list[dict]) -> str:
    """:func:`convergence` as a markdown table (CPU time in minutes, changes in %)."""
    last = f"{FINAL_FRACTION:.0%}"
    lines = [
        f"| agent | seeds | env steps | CPU time (min) | lemniscate change, last {last} "
        f"| square change, last {last} | flat (within {FLAT_TOLERANCE:.0%}) |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in table:
        changes = [row[f"{ref}_change"] for ref in ("lemniscate", "square")]
        text = ["-" if math.isnan(c) else f"{c:+.0%}" for c in changes]
        cpu = "-" if math.isnan(row["cpu_s"]) else f"{row['cpu_s'] / 60:.1f}"
        lines.append(
            f"| {row['agent']} | {row['seeds']} | {row['steps']:.0f} | {cpu} | {text[0]} "
            f"| {text[1]} | {row['flat']}/{row['seeds']} |"
        )
    return "\n".join(lines)


def plot_families(runs: list[Run], out_dir, stem: str = "curves") -> list[Path]:
    """One figure per family (``<stem>_mlp.png``, ``<stem>_lstm.png``) in ``out_dir``: a
    panel per column of :data:`CURVES` against environment steps, each agent's mean and 95 %
    band, the targets dashed; returns the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    groups = by_agent(runs)
    paths = []
    for name in ("MLP", "LSTM"):
        agents = {a: g for a, g in groups.items() if family(a) == name}
        if not agents:
            continue
        fig, axes = plt.subplots(len(CURVES), 1, figsize=(7, 8), sharex=True)
        for agent, group in agents.items():
            for ax, column in zip(axes, CURVES):
                steps, mean, low, high = aggregate(group, column)
                ok = ~np.isnan(mean)
                (line,) = ax.plot(steps[ok], mean[ok], label=f"{agent} (n={len(group)})")
                ax.fill_between(steps[ok], low[ok], high[ok], color=line.get_color(), alpha=0.2)
        targets = next(iter(agents.values()))[0].targets
        for ax, column in zip(axes, CURVES):
            ax.set_ylabel(CURVES[column])
            if column.endswith("pos_rmse"):
                ax.set_yscale("log")
                ax.axhline(targets[0 if "lemniscate" in column else 1], ls="--", c="k", lw=0.8)
        axes[0].legend(fontsize="small")
        axes[0].set_title(f"{name} agents: mean and 95 % interval over training seeds")
        axes[-1].set_xlabel("environment steps")
        fig.tight_layout()
        path = out_dir / f"{stem}_{name.lower()}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        paths.append(path)
    return paths


def main(argv=None) -> int:
    """Entry point: plot the families and print the sample-efficiency table."""
    parser = argparse.ArgumentParser(
        prog="python -m learning.curves",
        description="Learning curves and episodes-to-target over training seeds.",
    )
    parser.add_argument("runs", nargs="+", help="run folders written by python -m learning.train")
    parser.add_argument("--out", default="docs/figures/curves", help="folder for the figures")
    args = parser.parse_args(argv)
    try:
        runs = [load_run(folder) for folder in args.runs]
        table = sample_efficiency(runs)
        paths = plot_families(runs, args.out)
    except CurveError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(format_table(table))
    print()
    print(format_convergence(convergence(runs)))
    for path in paths:
        print(f"wrote {path}")
    return 0
