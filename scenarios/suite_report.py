"""Tables, figures and the results report of the experiment suite.

Everything here is computed from the suite's metric rows and saved traces; the report's
findings compare measured means and say, for each of the paper's claims, whether our
measurements reproduce it.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from analysis import plots, tables
from analysis.metrics import (
    CORRIDOR_HALF_WIDTH,
    CVAR_LEVEL,
    DEFAULT_SETTLE_TIME,
    FAILURE_DURATION,
    FAILURE_ERROR,
    INPUT_LIMIT_TOLERANCE,
    TRACKING_METRICS,
)
from analysis.trace import Trace
from controllers import registry
from controllers.agents import LINES, line_seeds
from scenarios.mine_map import CLEARANCE_MARGIN
from scenarios.suite_plan import TRAINING_SEED_TESTS
from scenarios.targets import agent_line, line_of, summary_table, targets_table

if TYPE_CHECKING:  # rliable takes seconds to import: analysis.statistics only for a report
    from analysis.statistics import Estimate

SHORT_METRICS = ("pos_rmse", "pos_max", "pos_iae", "psi_iae", "v_iae", "tvu")
TEST_TITLES = {
    "lemniscate": "Lemniscate, nominal (Alcayaga et al. 2025, Table 4)",
    "square": "Square, nominal (Alcayaga et al. 2025, Table 5)",
    "mine": "Mine path A-B-C (Alcayaga et al. 2025, Table 6), with tunnel clearance",
    "unseen": "A waypoint path no training draws (scenarios/data/unseen_zigzag.csv, 0.3 m/s)",
    "terrain": "Terrain disturbances: flat -> slippery uneven -> mud (Alcayaga et al. 2025, "
    "Sec. 7.7)",
    "params": "True b1, b2 at 0.5 to 2 times (Alcayaga et al. 2025, Sec. 7.8, go to 1.25), "
    "b4, b6 at -30 % "
    "and +30 %",
    "oracle": "Oracle estimator (true state): the cost of partial observability",
    "memory": "MLP vs LSTM on slippery uneven ground with b1, b2 at +25 %",
    "randomization": "Flat-trained agents (the paper's distribution) under the memory and "
    "terrain conditions",
}
#: The report's first line: a file that starts otherwise was not written by the suite.
REPORT_TITLE = "# Results: classical and learned SSMR tracking controllers side by side"
#: First line of the file ``python -m scenarios.ablation`` writes (embedded in the report).
ABLATIONS_TITLE = "# Ablations of the robust agents"
#: The first lines that mark a file as that tool's: today's title and the one it wrote
#: before 2026-12-18, so an older report is still updated in place and still embedded.
ABLATIONS_TITLES = (ABLATIONS_TITLE, "# Ablations of the robust agents (issue 11)")
#: The learned agents without memory (each has an ``<name>_lstm`` version).
MLP = tuple(n for n in registry.AGENTS if not n.endswith("_lstm"))
CONFIDENCE = 0.95
#: The statistics section's groups of tests: its tasks are the groups' variants.
STATISTICS_TESTS = {"nominal": ("lemniscate", "square"), "memory": ("memory",)}
#: The safety table's metrics (:data:`analysis.metrics.SAFETY_METRICS` less the failure
#: time, which has no mean over runs that did not fail), and the mine's clearance metrics.
SAFETY_SHOWN = ("input_limit_frac", "lat_max", "corridor_frac", "failed", "pos_cvar95")
MINE_SAFETY = ("min_clearance", "wall_contacts", "clearance_margin_frac")
#: Thresholds of a performance profile, from 0 to the largest pos_rmse of its tests.
PROFILE_POINTS = 51


def training_seed(name: str) -> int | None:
    """The training seed of a training line's member (``td3`` 0, ``td3_paths_seed2`` 2),
    None for anything else."""
    line = line_of(name)
    return None if line is None else line[1]


def shipped(rows: list[dict]) -> list[dict]:
    """Rows of everything but the extra training seeds: what the per-test tables show."""
    return [r for r in rows if not (training_seed(r["controller"]) or 0)]


def with_training_seeds(rows: list[dict]) -> list[dict]:
    """The training lines' rows, each with its ``agent`` (the line's head, ``td3`` or
    ``td3_paths``) and ``training_seed``."""
    out = []
    for row in rows:
        if line := line_of(row["controller"]):
            out.append({**row, "agent": line[0], "training_seed": line[1]})
    return out


def seed_stats(rows: list[dict], metric: str) -> dict[tuple, tables.NestedStats]:
    """(test, variant, agent) -> ``metric`` over training seeds
    (:func:`analysis.tables.aggregate_nested`)."""
    by = ("test", "variant", "agent")
    stats = tables.aggregate_nested(
        with_training_seeds(rows), by, "training_seed", metric, CONFIDENCE
    )
    return {tuple(g.key[k] for k in by): g for g in stats}


def _ci(g: tables.NestedStats) -> str:
    """The geometric mean over training seeds with its 95 % interval
    (:func:`analysis.tables.log_t_interval`: a t-interval of the logs, so it stays above 0
    as an error does); the geometric mean alone for one seed."""
    centre, low, high = g.geometric
    if np.isnan(centre):
        return "-"
    return f"{centre:.4f}" if low == high else f"{centre:.4f} [{low:.4f}, {high:.4f}]"


def training_seed_table(rows: list[dict]) -> str:
    """Per variant and agent: pos_rmse and pos_iae over training seeds (mean of the seeds'
    means, their geometric mean with a 95 % interval from a t-interval of the logs
    (:func:`_ci`), the interquartile mean of all runs, the worst seed's mean)."""
    rows = [r for r in rows if r["test"] in TRAINING_SEED_TESTS]
    rmse, iae = seed_stats(rows, "pos_rmse"), seed_stats(rows, "pos_iae")
    if not rmse:
        return ""
    lines = [
        "| test | variant | agent | training seeds | runs | pos_rmse (m): mean | geometric mean "
        "[95 % CI] | IQM | worst seed | pos_iae (m s): mean | geometric mean [95 % CI] | IQM |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, g in rmse.items():
        h = iae[key]
        lines.append(
            f"| {key[0]} | {key[1]} | {key[2]} | {len(g.unit_means)} | {g.n_runs} | "
            f"{g.mean:.4f} | {_ci(g)} | {g.iqm:.4f} | {g.worst:.4f} | {h.mean:.4f} | {_ci(h)} | "
            f"{h.iqm:.4f} |"
        )
    return "\n".join(lines)


def randomization_table(rows_by_test: dict) -> str:
    """Flat-trained (seed 0) against randomized agents on lemniscates (seed 0, and the
    geometric mean over training seeds) and on many paths (the fair fight's line
    ``<agent>_paths`` over its training seeds, where it ran) on the memory and terrain
    variants, pos_rmse in m."""
    flat = _means(rows_by_test.get("randomization", []), "pos_rmse", by_variant=True)
    if not flat:
        return ""
    lines = [
        "| variant | agent | flat-trained | randomized, seed 0 | randomized, geometric mean "
        "[95 % CI] over training seeds | flat / randomized (mean over seeds) | many paths, "
        "geometric mean [95 % CI] over training seeds | flat / many paths |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for test in ("memory", "terrain"):
        test_rows = rows_by_test.get(test, [])
        seeds, first = seed_stats(test_rows, "pos_rmse"), _means(test_rows, "pos_rmse", True)
        for (variant, name), value in flat.items():
            agent = registry.agent_of(name)
            if not variant.startswith(f"{test}_"):
                continue
            own = variant.removeprefix(f"{test}_")
            g, shipped_value = seeds.get((test, own, agent)), first.get((own, agent))
            if g is None or shipped_value is None:
                continue
            paths = seeds.get((test, own, f"{agent}_paths"))
            on_paths = f"{_ci(paths)} | {value / paths.mean:.2f}" if paths else "- | -"
            lines.append(
                f"| {variant} | {agent} | {value:.4f} | {shipped_value:.4f} | {_ci(g)} | "
                f"{value / g.mean:.2f} | {on_paths} |"
            )
    return "\n".join(lines)


# --- statistics over runs and training seeds (rliable) --------------------------------


@dataclass(frozen=True)
class Scores:
    """One controller's pos_rmse (m) in a group of tests: the (runs x tasks) ``matrix`` of
    :func:`analysis.statistics.score_matrix`, its ``tasks`` (test, variant) and its IQM with
    the stratified-bootstrap interval."""

    matrix: np.ndarray
    tasks: list
    iqm: Estimate


def by_agent(rows: list[dict]) -> list[dict]:
    """Each row with its ``agent`` (a training line's seeds pooled under its head's name,
    any other controller under its own) and ``training_seed`` (0 for the others)."""
    out = []
    for row in rows:
        agent, seed = line_of(row["controller"]) or (row["controller"], 0)
        out.append({**row, "agent": agent, "training_seed": seed})
    return out


def group_scores(rows: list[dict]) -> dict[str, dict[str, Scores]]:
    """{group of :data:`STATISTICS_TESTS`: {controller: Scores}} of the groups that ran; a
    run is one (training seed, evaluation seed) pair, a task one (test, variant)."""
    from analysis import statistics

    out = {}
    for group, tests in STATISTICS_TESTS.items():
        members = tables.group_rows(by_agent([r for r in rows if r["test"] in tests]), ("agent",))
        scores = {}
        for (agent,), agent_rows in members.items():
            matrix, tasks = statistics.score_matrix(
                agent_rows, ("test", "variant"), ("training_seed", "seed"), "pos_rmse"
            )
            if matrix.size:
                scores[agent] = Scores(matrix, tasks, statistics.iqm_interval(matrix))
        if scores:
            out[group] = scores
    return out


def iqm_table(scores: dict[str, dict[str, Scores]]) -> str:
    """Per group and controller: the runs and tasks, the IQM of pos_rmse and its 95 %
    stratified-bootstrap interval."""
    if not scores:
        return ""
    lines = [
        "| tests | controller | runs x tasks | pos_rmse (m): IQM | 95 % CI |",
        "|---|---|---|---|---|",
    ]
    for group, by_name in scores.items():
        for name, s in by_name.items():
            runs, tasks = s.matrix.shape
            lines.append(
                f"| {group} | {name} | {runs} x {tasks} | {s.iqm.point:.4f} | "
                f"[{s.iqm.low:.4f}, {s.iqm.high:.4f}] |"
            )
    return "\n".join(lines)


def improvement_pairs(by_name: dict[str, Scores]) -> list[tuple[str, str]]:
    """The study's pairs present over the same tasks: each LSTM agent against its MLP
    version in each training line (``td3_lstm`` against ``td3``, ``td3_lstm_paths`` against
    ``td3_paths``), the line of lowest IQM against ``nmpc`` and ``nmpc_adaptive``."""
    suffixes = ("", *(f"_{line}" for line in LINES))
    pairs = [(f"{a}_lstm{tail}", f"{a}{tail}") for tail in suffixes for a in MLP]
    learned = {a: s.iqm.point for a, s in by_name.items() if agent_line(a) and line_of(a) == (a, 0)}
    if learned:
        best = min(learned, key=learned.get)
        pairs += [(best, baseline) for baseline in ("nmpc", "nmpc_adaptive")]
    return [
        (x, y)
        for x, y in pairs
        if x in by_name and y in by_name and by_name[x].tasks == by_name[y].tasks
    ]


def improvement_table(scores: dict[str, dict[str, Scores]]) -> str:
    """Per group, the probability that a run of X tracks more precisely (lower pos_rmse)
    than a run of Y on the same task, with its 95 % bootstrap interval."""
    from analysis import statistics

    lines = []
    for group, by_name in scores.items():
        for x, y in improvement_pairs(by_name):
            p = statistics.improvement_interval(by_name[x].matrix, by_name[y].matrix)
            lines.append(f"| {group} | {x} | {y} | {p.point:.2f} | [{p.low:.2f}, {p.high:.2f}] |")
    if not lines:
        return ""
    header = (
        "| tests | X | Y | P(X more precise than Y), pos_rmse | 95 % CI |\n|---|---|---|---|---|"
    )
    return "\n".join([header, *lines])


def profile_figures(scores: dict[str, dict[str, Scores]], figures: Path) -> list[Path]:
    """One performance profile of pos_rmse per group: the fraction of runs below each
    threshold, per controller, with 95 % bootstrap bands."""
    from analysis import statistics

    made = []
    for group, by_name in scores.items():
        top = max(float(s.matrix.max()) for s in by_name.values())
        taus = np.linspace(0.0, top, PROFILE_POINTS)
        profiles = {
            name: statistics.performance_profile(s.matrix, taus) for name, s in by_name.items()
        }
        made.append(
            plots.plot_performance_profiles(
                profiles,
                taus,
                figures / f"profile_{group}.png",
                xlabel="threshold on pos_rmse (m)",
                title=f"pos_rmse profile, {group} tests",
            )
        )
    return made


def statistics_text(scores: dict[str, dict[str, Scores]]) -> str:
    """The statistics tables (IQM, probability of improvement) as one Markdown text."""
    return "\n\n".join(part for part in (iqm_table(scores), improvement_table(scores)) if part)


def safety_table(rows_by_test: dict) -> str:
    """Safety and constraint metrics per controller (mean ± std over the runs) in the
    nominal and memory tests, and the mine's clearance metrics."""
    rows = [r for t in (*STATISTICS_TESTS["nominal"], "memory") for r in rows_by_test.get(t, [])]
    parts = []
    if rows:
        g = tables.aggregate(rows, by=("test", "variant", "controller"), metrics=SAFETY_SHOWN)
        parts.append(tables.render_markdown(g, SAFETY_SHOWN).rstrip("\n"))
    mine = [r for r in rows_by_test.get("mine", []) if "clearance_margin_frac" in r]
    if mine:
        g = tables.aggregate(mine, by=("controller",), metrics=MINE_SAFETY)
        parts.append(tables.render_markdown(g, MINE_SAFETY).rstrip("\n"))
    return "\n\n".join(parts)


#: The tests of the paths table: the nominal references, the memory test and the mine.
PATHS_TESTS = ("lemniscate", "square", "memory", "mine", "unseen")


def paths_table(rows_by_test: dict) -> str:
    """Each agent trained on many paths (``<agent>_paths``, seed 0) against the same agent
    trained on lemniscates only (``<agent>``, seed 0): mean pos_rmse (m) over the runs per
    test and variant, and their ratio; empty unless a ``_paths`` version ran."""
    lines = [
        "| test | variant | agent | lemniscates only | many paths | paths / lemniscates |",
        "|---|---|---|---|---|---|",
    ]
    for test in PATHS_TESTS:
        means = _means(rows_by_test.get(test, []), "pos_rmse", by_variant=True)
        for (variant, name), value in means.items():
            if name not in registry.AGENTS or (variant, f"{name}_paths") not in means:
                continue
            paths = means[(variant, f"{name}_paths")]
            lines.append(
                f"| {test} | {variant} | {name} | {value:.4f} | {paths:.4f} | {paths / value:.2f} |"
            )
    return "\n".join(lines) if len(lines) > 2 else ""


#: The hybrid table's tests and metrics.
HYBRID_TESTS = ("lemniscate", "square", "memory")
HYBRID_METRICS = ("pos_rmse", "pos_iae", "tvu", "step_ms_median")


def best_paper_agent(rows_by_test: dict) -> str | None:
    """The paper's agent (seed 0) with the lowest pos_rmse over the nominal references (the
    mean of its two references' means), None if none ran."""
    means = [_means(rows_by_test.get(ref, []), "pos_rmse") for ref in ("lemniscate", "square")]
    scores = {
        name: (means[0][name] + means[1][name]) / 2
        for name in means[0]
        if name in means[1] and name in registry.AGENTS
    }
    return min(scores, key=scores.get) if scores else None


def hybrid_table(rows_by_test: dict) -> str:
    """The hybrids next to the best paper agent and the classical controllers: pos_rmse
    (m), pos_iae (m s), TVu and the control step's median compute time (ms), mean ± std
    over runs, per test and variant; empty unless a hybrid ran."""
    rows = [r for t in HYBRID_TESTS for r in rows_by_test.get(t, [])]
    hybrids = [n for n in dict.fromkeys(r["controller"] for r in rows) if _is_hybrid(n)]
    if not hybrids:
        return ""
    best = best_paper_agent(rows_by_test)
    classical = registry.names(kind="classical")
    shown = [*classical, *([best] if best else []), *hybrids]
    order = {name: k for k, name in enumerate(shown)}
    picked = sorted(
        (r for r in rows if r["controller"] in order),
        key=lambda r: (HYBRID_TESTS.index(r["test"]), r["variant"], order[r["controller"]]),
    )
    groups = tables.aggregate(picked, by=("test", "variant", "controller"), metrics=HYBRID_METRICS)
    return tables.render_markdown(groups, HYBRID_METRICS).rstrip("\n")


def _is_hybrid(name: str) -> bool:
    """True for a registered hybrid agent (residual or distilled)."""
    return name in registry.names(kind="hybrid")


def robustness_text(sweep) -> tuple[str, list[Path]]:
    """The robustness sweep's first-failure tables (per reference, at
    :data:`analysis.robustness.FAILURE_RMSE`) and its curve figures, from ``sweep`` =
    ``(folder, rows, command)``; ``("", [])`` without one."""
    if sweep is None:
        return "", []
    from analysis.robustness import FAILURE_RMSE, REFERENCES, failure_table

    folder, rows, command = sweep
    parts = [
        f"From `{command}` ({len(rows)} rows). The first level at which a controller's mean "
        f"pos_rmse over seeds exceeds {FAILURE_RMSE:g} m (`ok`: none up to the strongest "
        "level; `-`: not run); the curves give pos_rmse against the level, the mean over "
        "seeds with a band from the smallest to the largest."
    ]
    for ref in REFERENCES:
        parts += [f"**{ref}**", failure_table(rows, ref, FAILURE_RMSE)]
    return "\n\n".join(parts), sorted(Path(folder, "figures").glob("robustness_*.png"))


def by_test(rows: list[dict]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for row in rows:
        out.setdefault(row["test"], []).append(row)
    return out


def grouping(test: str) -> tuple[str, ...]:
    return (
        ("controller",)
        if test in ("lemniscate", "square", "mine", "unseen")
        else ("variant", "controller")
    )


def metrics_for(test: str) -> tuple[str, ...]:
    extra = ("min_clearance", "wall_contacts") if test == "mine" else ()
    return (*TRACKING_METRICS, *extra)


def write_tables(rows_by_test: dict, folder: Path) -> dict[str, list]:
    """Markdown, CSV and LaTeX per test (95 % t-intervals in the CSV); returns the groups."""
    folder.mkdir(parents=True, exist_ok=True)
    groups = {}
    for test, rows in rows_by_test.items():
        g = tables.aggregate(rows, by=grouping(test), metrics=metrics_for(test), confidence=0.95)
        groups[test] = g
        (folder / f"{test}.md").write_text(tables.render_markdown(g, metrics_for(test)) + "\n")
        (folder / f"{test}.csv").write_text(tables.render_csv(g, metrics_for(test)))
        (folder / f"{test}.tex").write_text(tables.render_latex(g, metrics_for(test)) + "\n")
    return groups


#: What the compute-time section's figures are.
COMPUTE_NOTE = (
    "Wall time of one control step (ms) on the machine and under the load the suite ran on. "
    "A learned agent's runs (not the residual ones) ran as batched episodes: a robot's step "
    "is then its own policy call plus its share of the batched observation, less than one "
    "robot's act() alone; `python -m benchmarks.bench_inference` times that one-robot step "
    "(`--unbatched` runs the suite so)."
)


def compute_time_table(rows: list[dict]) -> str:
    g = tables.aggregate(rows, metrics=("step_ms_median", "step_ms_p95", "solver_failures"))
    return tables.render_markdown(g, ("step_ms_median", "step_ms_p95", "solver_failures"))


def oracle_ablation(rows_by_test: dict) -> str:
    """pos_rmse with the EKF (nominal tests) and with the oracle, per controller."""
    if "oracle" not in rows_by_test:
        return ""
    lines = [
        "| controller | reference | pos_rmse EKF (m) | pos_rmse oracle (m) | EKF / oracle |",
        "|---|---|---|---|---|",
    ]
    for ref in ("lemniscate", "square"):
        ekf = _means(rows_by_test.get(ref, []), "pos_rmse")
        oracle = _means([r for r in rows_by_test["oracle"] if r["variant"] == ref], "pos_rmse")
        for name, value in oracle.items():
            if name in ekf:
                lines.append(
                    f"| {name} | {ref} | {ekf[name]:.4f} | {value:.4f} | {ekf[name] / value:.2f} |"
                )
    return "\n".join(lines)


def _means(rows: list[dict], metric: str, by_variant: bool = False) -> dict:
    """Mean of ``metric`` per controller, or per (variant, controller) if ``by_variant``."""
    out: dict = {}
    for row in rows:
        key = (row["variant"], row["controller"]) if by_variant else row["controller"]
        out.setdefault(key, []).append(row[metric])
    return {k: float(np.mean(v)) for k, v in out.items()}


def study_checkpoints() -> list[Path]:
    """The shipped folders of every training seed of the study's agents (flat-trained
    versions left out)."""
    return _shipped_folders([n for a in registry.AGENTS for n in line_seeds(a)])


def paths_checkpoints() -> list[Path]:
    """The shipped folders of the fair fight's agents in their training seeds
    (``<agent>_paths``, ``<agent>_paths_seed1``, ...)."""
    return _shipped_folders([n for a in registry.AGENTS for n in line_seeds(f"{a}_paths")])


def _shipped_folders(names) -> list[Path]:
    """The folders ``learning/agents/<name>`` of ``names`` that hold a manifest."""
    from learning.deploy.integrity import AGENT_DIR

    return [AGENT_DIR / n for n in names if (AGENT_DIR / n / "manifest.json").is_file()]


def learning_curves(figures: Path, folders=None, stem: str = "curves") -> tuple[str, list[Path]]:
    """The sample-efficiency and convergence tables and the learning-curve figures (one per
    family, ``<stem>_mlp.png`` ...) of the shipped run ``folders`` (default: the study's
    training seeds; :mod:`learning.curves`)."""
    from learning.training import curves

    runs = [curves.load_run(f) for f in (study_checkpoints() if folders is None else folders)]
    if not runs:
        return "", []
    text = "\n\n".join(
        (
            curves.format_table(curves.sample_efficiency(runs)),
            curves.format_convergence(curves.convergence(runs)),
        )
    )
    return text, curves.plot_families(runs, figures, stem)


def action_modes_table() -> str:
    """The stochastic agents' final evaluations (from their manifests) with the mean action
    and with sampled actions: pos_rmse (m) and TVu, means over evaluation and training
    seeds."""
    per_agent: dict[str, list[dict]] = {}
    for folder in study_checkpoints():
        manifest = json.loads((folder / "manifest.json").read_text())
        if "sampled" in manifest.get("evaluation", {}):
            per_agent.setdefault(manifest["agent"], []).append(manifest["evaluation"])
    if not per_agent:
        return ""
    lines = [
        "| agent | training seeds | reference | pos_rmse, mean action | pos_rmse, sampled | "
        "TVu, mean action | TVu, sampled |",
        "|---|---|---|---|---|---|---|",
    ]
    for agent, evaluations in per_agent.items():
        for ref in ("lemniscate", "square"):

            def mean_of(pick, evaluations=evaluations, ref=ref) -> float:
                return float(np.mean([np.mean(pick(e)[ref]) for e in evaluations]))

            lines.append(
                f"| {agent} | {len(evaluations)} | {ref} | {mean_of(lambda e: e):.4f} | "
                f"{mean_of(lambda e: e['sampled']):.4f} | {mean_of(lambda e: e['tvu']):.0f} | "
                f"{mean_of(lambda e: e['sampled']['tvu']):.0f} |"
            )
    return "\n".join(lines)


def column_label(row: dict) -> str:
    """The scoreboard column of a metric row: the test, with its variant unless nominal."""
    return row["test"] if row["variant"] == "nominal" else f"{row['test']}/{row['variant']}"


def write_figures(rows_by_test: dict, out: Path, workers: int = 1) -> list[Path]:
    """The scoreboard; path, error and control figures per variant (seed 0), controllers in
    the suite's order, drawn on ``workers`` processes; and the parameter curves."""
    from harness.executors import LocalBackend

    figures = out / "figures"
    figures.mkdir(exist_ok=True)
    rows = [row for test_rows in rows_by_test.values() for row in test_rows]
    made = []
    if any(row["controller"] == plots.BASELINE for row in rows):  # cells are ratios to it
        made.append(plots.plot_scoreboard(rows, figures / "scoreboard.png", column=column_label))
    order = tuple(dict.fromkeys(r["controller"] for r in rows))
    tasks = [(folder, figures, order) for folder in sorted((out / "traces").iterdir())]
    if workers > 1 and len(tasks) > 1:
        drawn = dict(LocalBackend(min(workers, len(tasks))).map_unordered(_variant_figures, tasks))
    else:
        drawn = dict(map(_variant_figures, tasks))
    made += [path for task in tasks for path in drawn[task[0]]]  # in the folders' order
    for ref in ("lemniscate", "square"):
        rows = [
            r
            for r in rows_by_test.get("params", [])
            if r["variant"].startswith(ref) and r["b46_scale"] == 1.0
        ]
        for metric, label in (
            ("pos_rmse", "position RMSE after 10 s (m)"),
            ("psi_iae", "orientation IAE (rad s)"),
            ("tvu", "TVu"),
        ):
            if rows:
                made.append(
                    plots.plot_metric_curve(
                        rows,
                        "beta_scale",
                        metric,
                        figures / f"params_{ref}_{metric}.png",
                        xlabel="scale of the true b1 and b2",
                        ylabel=label,
                    )
                )
    return made


def _variant_figures(task) -> tuple[Path, list[Path]]:
    """``(folder, [paths, errors, controls figures])`` of one trace folder of ``task =
    (folder, figures, order)``: its seed-0 traces of study seed 0, ``order`` first."""
    from scenarios.mine_map import shipped_map

    folder, figures, order = task
    rank = {name: i for i, name in enumerate(order)}
    traces = [Trace.from_csv(p) for p in folder.glob("*_seed0.csv")]
    traces = [t for t in traces if not (training_seed(t.controller) or 0)]
    traces.sort(key=lambda trace: (rank.get(trace.controller, len(rank)), trace.controller))
    if not traces:
        return folder, []
    background = shipped_map().draw if folder.name.startswith("mine") else None
    name = folder.name
    return folder, [
        plots.plot_paths(traces, figures / f"{name}_paths.png", background=background, title=name),
        plots.plot_errors(traces, figures / f"{name}_errors.png"),
        plots.plot_controls(traces, figures / f"{name}_controls.png"),
    ]


def findings(means: dict[str, dict[str, dict[str, float]]]) -> list[str]:
    """Each of the paper's claims against our means; ``means[test][controller][metric]``."""
    out = []
    nominal = [t for t in ("lemniscate", "square", "mine") if t in means]

    def compare(claim, pairs, metric, better, tests=tuple(nominal)):
        results = []
        for test in tests:
            m = means[test]
            for a, b in pairs(test) if callable(pairs) else pairs:
                if a in m and b in m:
                    ok = better(m[a][metric], m[b][metric])
                    results.append(
                        f"{test}: {a} {m[a][metric]:.4g} vs {b} {m[b][metric]:.4g}"
                        f" ({'yes' if ok else 'no'})"
                    )
        if results:
            yes = sum(r.endswith("(yes)") for r in results)
            verdict = (
                "reproduced"
                if yes == len(results)
                else "not reproduced"
                if yes == 0
                else f"partly reproduced ({yes} of {len(results)})"
            )
            out.append(f"- **{claim}**: {verdict}. " + "; ".join(results) + ".")

    lower = lambda a, b: a < b  # noqa: E731
    compare(
        "LSTM reduces position tracking error (pos_iae) for DDPG, TD3 and SAC",
        [(f"{a}_lstm", a) for a in ("ddpg", "td3", "sac")],
        "pos_iae",
        lower,
    )
    compare(
        "PPO-LSTM and SAC-LSTM have much higher control variation (TVu) than their MLP "
        "versions (more than twice)",
        [("ppo_lstm", "ppo"), ("sac_lstm", "sac")],
        "tvu",
        lambda a, b: a > 2 * b,
    )
    compare(
        "deterministic agents are smoother (lower TVu) than stochastic ones",
        [(d, s) for d in ("ddpg", "td3") for s in ("ppo", "sac")],
        "tvu",
        lower,
    )
    compare(
        "NMPC (model-based, our addition) tracks more precisely than each learned agent (pos_rmse)",
        [("nmpc", a) for a in (*MLP, *(f"{x}_lstm" for x in MLP))],
        "pos_rmse",
        lower,
    )
    memory_tests = tuple(t for t in means if t.startswith("memory/"))
    compare(
        "the study's question: with slip hidden behind the EKF (slippery uneven ground, b1 and "
        "b2 at +25 %), each LSTM agent tracks better (pos_iae, mean over training seeds) than "
        "its MLP version",
        [(f"{a}_lstm", a) for a in MLP],
        "pos_iae",
        lower,
        memory_tests,
    )

    def best_learned(test: str) -> str | None:
        learned = {a: m["pos_rmse"] for a, m in means[test].items() if a in registry.AGENTS}
        return min(learned, key=learned.get) if learned else None

    for baseline in ("nmpc", "nmpc_adaptive"):
        compare(
            f"under hidden slip the best learned agent (mean over training seeds) tracks at "
            f"least as precisely (pos_rmse) as {baseline}",
            lambda test, baseline=baseline: [(best_learned(test), baseline)],
            "pos_rmse",
            lambda a, b: a <= b,
            memory_tests,
        )
    return out


def group_means(groups) -> dict[str, dict[str, float]]:
    return {g.key["controller"]: g.mean for g in groups if "variant" not in g.key}


def finding_means(groups: dict, rows_by_test: dict) -> dict[str, dict[str, dict[str, float]]]:
    """Means per test (nominal tests) and per ``memory/<variant>`` for :func:`findings`; a
    study agent's memory means are over its training seeds (each seed's mean over runs)."""
    means = {t: group_means(g) for t, g in groups.items() if t != "memory"}
    for g in groups.get("memory", []):
        means.setdefault(f"memory/{g.key['variant']}", {})[g.key["controller"]] = dict(g.mean)
    memory = rows_by_test.get("memory", [])
    for metric in ("pos_rmse", "pos_iae"):
        for (_, variant, agent), g in seed_stats(memory, metric).items():
            means[f"memory/{variant}"][agent][metric] = g.mean
    return means


def _is_curve(name: str) -> bool:
    """A robustness curve of the params test (``params_<ref>_<metric>.png``)."""
    return name.startswith("params_") and "__" not in name


def _in_report(name: str) -> bool:
    """The scoreboard, the learning and robustness curves, the performance profiles, and
    the paths and errors of every variant (of the parameter test only at b1, b2 x 2)."""
    prefixes = ("curves_", "profile_", "robustness_")
    if name == "scoreboard.png" or name.startswith(prefixes) or _is_curve(name):
        return True
    if not name.endswith(("_paths.png", "_errors.png")):
        return False
    return not name.startswith("params__") or "_b2.00_" in name


def ablations_section(path: Path) -> list[str]:
    """The tables of ``python -m scenarios.ablation --out <report folder>/ablations.md``,
    with its provenance line, if that file is there."""
    if not path.is_file():
        return []
    body = path.read_text().split("\n")
    if body[0] not in ABLATIONS_TITLES:
        return []
    return [
        f"## Ablations (from [{path.name}]({path.name}))",
        "",
        *(line.replace("## ", "### ", 1) if line.startswith("## ") else line for line in body[1:]),
        "",
    ]


def summary_text(rows_by_test: dict) -> list[str]:
    """The fair fight's summary table (:func:`scenarios.targets.summary_table`) with its
    caption, or nothing if it is empty."""
    table = summary_table(rows_by_test)
    caption = (
        "The fair fight in one table: pos_rmse (m) on the nominal references, under hidden "
        "slip (the memory test) and on the two routes; a line with several training seeds "
        "shows their mean on the first four columns and seed 0 on the routes."
    )
    return [caption, table] if table else []


def section(title: str, intro: str, *body: str) -> list[str]:
    """A report section's lines, or none when its body is empty (a test that did not run)."""
    body = [part for part in body if part]
    if not body:
        return []
    lines = [f"## {title}", "", *([intro, ""] if intro else [])]
    for part in body:
        lines += [part, ""]
    return lines


def report_clash(report: Path | None, out: Path) -> str:
    """Why ``report`` cannot be written (it would replace a file the suite writes into
    ``out``), or "". A report elsewhere inside ``out`` is fine: its figures are the suite's
    own ``figures/``, which are then not copied onto themselves."""
    if report is None:
        return ""
    target = report.resolve()
    own = {(out / name).resolve() for name in ("metrics.csv", "suite.json")}
    inside = [(out / folder).resolve() for folder in ("cache", "traces", "tables", "figures")]
    if target in own or any(target.is_relative_to(folder) for folder in inside):
        return (
            f"--report {report} would replace a file the suite writes into {out}; write it "
            f"beside them, e.g. --report {out / 'report.md'}"
        )
    return ""


def copy_figures(figures: list[Path], folder: Path) -> None:
    """Copy ``figures`` into ``folder`` (created), skipping those already there (a report
    inside the suite's output shares its ``figures/``)."""
    folder.mkdir(parents=True, exist_ok=True)
    for fig in figures:
        target = folder / fig.name
        if not (target.exists() and target.resolve() == fig.resolve()):
            shutil.copy(fig, target)


def _statistics_intro() -> str:
    """The statistics section's intro, with the bootstrap's settings."""
    from analysis.statistics import BOOTSTRAP_REPS, CONFIDENCE, SEED

    return (
        "After Agarwal et al. (2021), Deep Reinforcement Learning at the Edge of the "
        "Statistical Precipice, with their rliable library. A run is one training seed "
        "(learned agents: `td3`, `td3_seed1`, ... pooled) with one evaluation seed; a task is "
        "one reference (nominal: the lemniscate and the square tests; memory: its two "
        "references). IQM is the interquartile mean of pos_rmse over all runs and tasks (the "
        f"mean of the middle 50 %); its {100 * CONFIDENCE:g} % interval is the percentile interval "
        "of a stratified bootstrap (runs resampled within each task, "
        f"{BOOTSTRAP_REPS} resamples, seed {SEED}). P(X more precise than Y) is, per task, "
        "the chance that a run of X has a lower pos_rmse than a run of Y (ties count one "
        "half), averaged over the tasks: 0.5 is a toss-up, 1 means every run of X beats "
        "every run of Y; its interval resamples X's and Y's runs independently. The "
        "profiles give the fraction of runs below each pos_rmse threshold (higher is "
        "better), with pointwise bootstrap bands."
    )


SAFETY_INTRO = (
    "Mean ± std over the runs (the shipped seed 0 of each learned agent). input_limit_frac: "
    f"time fraction with either input within {INPUT_LIMIT_TOLERANCE:g} (m/s, rad/s) of its "
    "limit; "
    f"lat_max: largest cross-track error after {DEFAULT_SETTLE_TIME:g} s, m; corridor_frac: "
    f"time fraction after {DEFAULT_SETTLE_TIME:g} s with the position error above "
    f"{CORRIDOR_HALF_WIDTH:g} m; failed: fraction of runs whose position error stayed above "
    f"{FAILURE_ERROR:g} m for {FAILURE_DURATION:g} s or more; pos_cvar95: mean of the worst "
    f"{100 * (1 - CVAR_LEVEL):.0f} % of the position error after {DEFAULT_SETTLE_TIME:g} s, "
    "m. On the mine path, clearance_margin_frac is the time fraction with the robot centre's wall "
    f"clearance below {CLEARANCE_MARGIN:g} m."
)


CURVES_INTRO = (
    "Mean episode reward and the periodic evaluation's worst-seed pos_rmse (nominal "
    "lemniscate and square) against environment steps, mean and 95 % band over the "
    "training seeds; the first table gives the steps, episodes and wall time each agent took "
    "to first meet both nominal targets (dashed), over the seeds that did: their geometric "
    "mean and its 95 % interval, the t-interval of the logs, which stays above 0; the second "
    "each agent's env steps and CPU time and the relative change of its curves over the last "
    "20 % of training, mean over seeds (`python -m learning.curves` draws the same from any "
    "run folders)."
)


def write_report(
    path: Path,
    rows_by_test,
    groups,
    figures,
    wall,
    commit,
    command,
    rows,
    curves_table="",
    statistics="",
    safety="",
    robustness=("", []),
    paths_curves="",
) -> None:
    """The results report, with the sections of the tests that ran only
    (:func:`section`); ``statistics`` and ``safety`` are :func:`statistics_text` and
    :func:`safety_table`; ``curves_table`` and ``paths_curves`` the :func:`learning_curves`
    texts of the study's training seeds and of the fair fight's agents."""
    figures = [f for f in figures if _in_report(f.name)]
    copy_figures(figures, path.parent / "figures")
    seeds = sorted({r["seed"] for r in rows})
    lines = [
        REPORT_TITLE,
        "",
        f"Written by `{command}` at git commit `{commit}`: {len(rows)} runs, seeds "
        f"{seeds[0]}..{seeds[-1]}, {wall:.0f} s wall for this invocation "
        f"({sum(r['wall_s'] for r in rows):.0f} s of runs in all, cached ones included). "
        "Every number below comes from that "
        "command; rerun it to reproduce. Metrics are SI (m, rad, m/s, s): IAE = "
        "integral |e| dt etc.; pos_rmse is taken over t >= 10 s. Cells are mean ± std over "
        "seeds; the CSV tables in the suite's output hold 95 % t-intervals.",
        "",
    ]
    lines += section(
        "What our measurements say about the paper's findings",
        "",
        "\n".join(findings(finding_means(groups, rows_by_test))),
    )
    lines += section(
        "Targets of the fair fight and the hybrids",
        'Each target of the issues "a fair fight" and "learned and classical together", '
        "checked against these runs (`scenarios/targets.py` defines each): the threshold, "
        "the controller closest to it and its values. A learned agent's value on the "
        "lemniscate, square and memory tests is the mean over its training seeds (the "
        "column says how many ran), on the mine and unseen routes the mean over seed 0's "
        "runs. A verdict over fewer training seeds than the issue asks for is provisional.",
        targets_table(rows_by_test),
        *summary_text(rows_by_test),
    )
    if any(f.name == "scoreboard.png" for f in figures):
        lines += section(
            "Scoreboard",
            "Each cell: a controller's mean pos_rmse over seeds divided by the NMPC's in the "
            "same test (below 1, blue: more precise than the NMPC; above 1, red: less); the "
            "NMPC's row gives its own pos_rmse in m.",
            "![scoreboard](figures/scoreboard.png)",
        )
    for test, g in groups.items():
        metrics = (*SHORT_METRICS, *(("min_clearance", "wall_contacts") if test == "mine" else ()))
        table = tables.render_markdown(g, metrics)
        lines += section(TEST_TITLES.get(test, test), "", table, *_test_figures(test, figures))
    lines += section(
        "Over training seeds",
        "Each learned agent was trained under the randomized distribution with every seed "
        "that is shipped (`td3` is seed 0, `td3_seed1` seed 1; the column says how many). "
        "A seed's value is its mean over the evaluation seeds. The interval is a 95 % "
        "interval of the training seeds' geometric mean: the Student-t interval of the "
        "logarithms of their values, exponentiated (exp(m ± t s / sqrt(n)) for the logs' "
        "mean m and std s over n seeds), so it speaks of how much training varies and, as "
        "an error cannot, never reaches below 0; IQM is the interquartile mean of all runs "
        "(Agarwal et al. 2021).",
        training_seed_table(rows),
    )
    profiles = [f for f in figures if f.name.startswith("profile_")]
    lines += section(
        "Statistics over runs and training seeds",
        _statistics_intro(),
        statistics,
        "\n".join(f"![{f.stem}](figures/{f.name})" for f in profiles),
    )
    lines += section("Safety and constraints", SAFETY_INTRO, safety)
    robustness_table, robustness_figures = robustness
    lines += section(
        "Robustness to disturbances: curves over levels",
        "",
        robustness_table,
        "\n".join(f"![{f.stem}](figures/{f.name})" for f in robustness_figures),
    )
    lines += section(
        "Many paths against lemniscates only",
        "The fair fight's agents (`<agent>_paths`: randomized ground on lemniscates, "
        "polygons with 3-8 corners and splines, a 10-point preview over 2 s, error integral "
        "and rate terms, a privileged critic; learning/configs/paths/) against the same "
        "agents trained on lemniscates only with a 3-point preview (seed 0 each).",
        paths_table(rows_by_test),
    )
    lines += section(
        "Learned and classical together",
        "The hybrid agents (residual TD3 on the NMPC's command, policies distilled from the "
        "adaptive NMPC; docs/hybrids.md) beside the classical controllers and the paper's "
        "agent with the lowest nominal pos_rmse: mean ± std over the runs; step_ms as in "
        "the section on compute time.",
        hybrid_table(rows_by_test),
    )
    lines += section(
        "Flat-trained against randomized agents",
        "The shipped agents before this round were trained on flat ground with the nominal "
        "model (now `td3_flat` and so on); the randomized agents met slip, terrain changes, "
        "model changes and sensor-noise changes in training, on lemniscates; the fair "
        "fight's agents (`td3_paths` and its seeds, where they ran) met the same on many "
        "paths with corners, with a denser preview and a privileged critic.",
        randomization_table(rows_by_test),
    )
    curve_figures = [f for f in figures if f.name.startswith("curves_")]
    lines += section(
        "Learning curves and sample efficiency",
        CURVES_INTRO,
        curves_table,
        "\n".join(
            f"![{f.stem}](figures/{f.name})"
            for f in curve_figures
            if not f.name.startswith("curves_paths_")
        ),
    )
    lines += section(
        "Many paths: learning curves and convergence",
        "The fair fight's agents (`<agent>_paths`), as the section above: a curve counts as "
        "flat where the worst-seed pos_rmse on both references changed by at most 10 % over "
        "the last 20 % of the training steps (the least-squares line through those "
        "evaluations).",
        paths_curves,
        "\n".join(
            f"![{f.stem}](figures/{f.name})"
            for f in curve_figures
            if f.name.startswith("curves_paths_")
        ),
    )
    if curves_table:  # the shipped agents' manifests: shown when learned agents ran
        lines += section(
            "Mean against sampled actions",
            "The stochastic agents' final evaluations (5 seeds, nominal, from each manifest) "
            "with the mean action, as every table above runs them, and with actions sampled "
            "from the policy, as the paper may have run them.",
            action_modes_table(),
        )
    lines += ablations_section(path.parent / "ablations.md")
    lines += section("Compute time per control step", COMPUTE_NOTE, compute_time_table(rows))
    lines += section("Oracle ablation", "", oracle_ablation(rows_by_test))
    lines += [
        "Full tables with every paper metric (IAE, ISE, ITAE, ITSE of position, "
        "orientation and speed, TV_v, TV_omega, TVu) are in the suite output's "
        "`tables/` folder as Markdown, CSV and LaTeX.",
        "",
    ]
    path.write_text("\n".join(lines))


def _test_figures(test: str, figures: list[Path]) -> list[str]:
    """The report's figure lines of ``test``: its paths and errors, the params curves."""
    return [
        f"![{fig.stem}](figures/{fig.name})"
        for fig in figures
        if (fig.name.startswith(f"{test}__") and fig.name.endswith(("_paths.png", "_errors.png")))
        or (test == "params" and _is_curve(fig.name))
    ]


def learned_agents_ran(rows: list[dict]) -> bool:
    """True if any of the study's shipped agents (any training seed) is among ``rows``."""
    return any(training_seed(r["controller"]) is not None for r in rows)


def write_table(path: Path, text: str) -> None:
    """``text`` to ``path``, or, for an empty table (its test did not run), no file (an
    earlier one removed)."""
    if text:
        path.write_text(text + "\n")
    else:
        path.unlink(missing_ok=True)


def write_outputs(
    rows,
    out: Path,
    report: Path | None,
    wall: float,
    commit: str,
    command: str,
    sweep=None,
    workers: int = 1,
    plot: bool = True,
) -> None:
    """``metrics.csv``, ``tables/`` and (if ``plot``) ``figures/`` in ``out`` (the
    per-variant figures on ``workers`` processes) and, if ``report``, the report; the
    shipped agents' learning curves only when some of them ran; ``sweep``
    (:func:`robustness_text`) adds the robustness sweep's tables and curves."""
    tables.write_metrics_csv(rows, out / "metrics.csv")
    rows_by_test = by_test(rows)
    shown = by_test(shipped(rows))
    groups = write_tables(shown, out / "tables")
    folder = out / "tables"
    write_table(folder / "compute_time.md", compute_time_table(rows))
    write_table(folder / "oracle_ablation.md", oracle_ablation(rows_by_test))
    write_table(folder / "training_seeds.md", training_seed_table(rows))
    write_table(folder / "targets.md", targets_table(rows_by_test))
    write_table(folder / "fair_fight.md", summary_table(rows_by_test))
    write_table(folder / "randomization_vs_flat.md", randomization_table(rows_by_test))
    scores = group_scores(rows)
    statistics, safety = statistics_text(scores), safety_table(shown)
    write_table(folder / "statistics.md", statistics)
    write_table(folder / "safety.md", safety)
    write_table(folder / "hybrids.md", hybrid_table(shown))
    write_table(folder / "paths_vs_lemniscates.md", paths_table(shown))
    figures = []
    if plot:
        figures = write_figures(shown, out, workers) + profile_figures(scores, out / "figures")
    (curves_table, curves), (paths_curves, more_curves) = ("", []), ("", [])
    if plot and learned_agents_ran(rows):
        curves_table, curves = learning_curves(out / "figures")
        paths_curves, more_curves = learning_curves(
            out / "figures", paths_checkpoints(), "curves_paths"
        )
    write_table(folder / "sample_efficiency.md", curves_table)
    write_table(folder / "paths_convergence.md", paths_curves)
    robustness = robustness_text(sweep)
    if report is not None:
        write_report(
            report,
            rows_by_test,
            groups,
            figures + curves + more_curves + robustness[1],
            wall,
            commit,
            command,
            rows,
            curves_table,
            statistics,
            safety,
            robustness,
            paths_curves,
        )
