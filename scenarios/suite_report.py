"""Tables, figures and the results report of the experiment suite.

Everything here is computed from the suite's metric rows and saved traces; the report's
findings compare measured means and say, for each of the paper's claims, whether our
measurements reproduce it.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from analysis import plots, tables
from analysis.metrics import TRACKING_METRICS
from analysis.trace import Trace
from controllers import registry
from scenarios.suite_plan import SEED_VERSIONS, TRAINING_SEED_TESTS

SHORT_METRICS = ("pos_rmse", "pos_max", "pos_iae", "psi_iae", "v_iae", "tvu")
TEST_TITLES = {
    "lemniscate": "Lemniscate, nominal (Alcayaga et al. 2025, Table 4)",
    "square": "Square, nominal (Alcayaga et al. 2025, Table 5)",
    "mine": "Mine path A-B-C (Alcayaga et al. 2025, Table 6), with tunnel clearance",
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


def training_seed(name: str) -> int | None:
    """The training seed of a study agent's registered name (``td3`` 0, ``td3_seed2`` 2),
    None for anything else (classical controllers, flat-trained versions)."""
    if name in registry.AGENTS:
        return 0
    for tag in SEED_VERSIONS:
        if name.endswith(f"_{tag}") and registry.agent_of(name) != name:
            return int(tag.removeprefix("seed"))
    return None


def shipped(rows: list[dict]) -> list[dict]:
    """Rows of everything but the extra training seeds: what the per-test tables show."""
    return [r for r in rows if not (training_seed(r["controller"]) or 0)]


def with_training_seeds(rows: list[dict]) -> list[dict]:
    """The study agents' rows, each with its ``agent`` and ``training_seed``."""
    out = []
    for row in rows:
        seed = training_seed(row["controller"])
        if seed is not None:
            out.append(
                {**row, "agent": registry.agent_of(row["controller"]), "training_seed": seed}
            )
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
    half = "" if np.isnan(g.half_width) else f" ± {g.half_width:.4f}"
    return f"{g.mean:.4f}{half}"


def training_seed_table(rows: list[dict]) -> str:
    """Per variant and agent: pos_rmse and pos_iae over training seeds (mean of the seeds'
    means with a 95 % t-interval over seeds, the interquartile mean of all runs, the worst
    seed's mean)."""
    rows = [r for r in rows if r["test"] in TRAINING_SEED_TESTS]
    rmse, iae = seed_stats(rows, "pos_rmse"), seed_stats(rows, "pos_iae")
    if not rmse:
        return ""
    lines = [
        "| test | variant | agent | training seeds | runs | pos_rmse (m): mean ± 95 % CI | IQM | "
        "worst seed | pos_iae (m s): mean ± 95 % CI | IQM |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, g in rmse.items():
        h = iae[key]
        lines.append(
            f"| {key[0]} | {key[1]} | {key[2]} | {len(g.unit_means)} | {g.n_runs} | {_ci(g)} | "
            f"{g.iqm:.4f} | {g.worst:.4f} | {_ci(h)} | {h.iqm:.4f} |"
        )
    return "\n".join(lines)


def randomization_table(rows_by_test: dict) -> str:
    """Flat-trained (seed 0) against randomized agents (seed 0, and the mean over training
    seeds) on the memory and terrain variants, pos_rmse in m."""
    flat = _means(rows_by_test.get("randomization", []), "pos_rmse", by_variant=True)
    if not flat:
        return ""
    lines = [
        "| variant | agent | flat-trained | randomized, seed 0 | randomized, mean ± 95 % CI "
        "over training seeds | flat / randomized |",
        "|---|---|---|---|---|---|",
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
            lines.append(
                f"| {variant} | {agent} | {value:.4f} | {shipped_value:.4f} | {_ci(g)} | "
                f"{value / g.mean:.2f} |"
            )
    return "\n".join(lines)


def by_test(rows: list[dict]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for row in rows:
        out.setdefault(row["test"], []).append(row)
    return out


def grouping(test: str) -> tuple[str, ...]:
    return (
        ("controller",) if test in ("lemniscate", "square", "mine") else ("variant", "controller")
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
    from learning.deploy.integrity import AGENT_DIR

    names = [n for a in registry.AGENTS for n in (a, *(f"{a}_{v}" for v in SEED_VERSIONS))]
    return [AGENT_DIR / n for n in names if (AGENT_DIR / n / "manifest.json").is_file()]


def learning_curves(figures: Path) -> tuple[str, list[Path]]:
    """The sample-efficiency table and the learning-curve figures (one per family) of the
    shipped training seeds (:mod:`learning.curves`)."""
    from learning.training.curves import format_table, load_run, plot_families, sample_efficiency

    runs = [load_run(folder) for folder in study_checkpoints()]
    if not runs:
        return "", []
    return format_table(sample_efficiency(runs)), plot_families(runs, figures)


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


def write_figures(rows_by_test: dict, out: Path) -> list[Path]:
    """The scoreboard; path, error and control figures per variant (seed 0), controllers in
    the suite's order; and the robustness curves."""
    from scenarios.mine_map import shipped_map

    figures = out / "figures"
    figures.mkdir(exist_ok=True)
    rows = [row for test_rows in rows_by_test.values() for row in test_rows]
    made = [plots.plot_scoreboard(rows, figures / "scoreboard.png", column=column_label)]
    order = {name: i for i, name in enumerate(dict.fromkeys(r["controller"] for r in rows))}
    for folder in sorted((out / "traces").iterdir()):
        traces = [Trace.from_csv(p) for p in folder.glob("*_seed0.csv")]
        traces = [t for t in traces if not (training_seed(t.controller) or 0)]
        traces.sort(key=lambda trace: (order.get(trace.controller, len(order)), trace.controller))
        if not traces:
            continue
        background = shipped_map().draw if folder.name.startswith("mine") else None
        made.append(
            plots.plot_paths(
                traces,
                figures / f"{folder.name}_paths.png",
                background=background,
                title=folder.name,
            )
        )
        made.append(plots.plot_errors(traces, figures / f"{folder.name}_errors.png"))
        made.append(plots.plot_controls(traces, figures / f"{folder.name}_controls.png"))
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
    """The scoreboard, the curves, and the paths and errors of every variant (of the
    parameter test only at b1, b2 x 2)."""
    if name == "scoreboard.png" or name.startswith("curves_") or _is_curve(name):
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


def write_report(
    path: Path, rows_by_test, groups, figures, wall, commit, command, rows, curves_table=""
) -> None:
    figures = [f for f in figures if _in_report(f.name)]
    fig_dir = path.parent / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    for fig in figures:
        shutil.copy(fig, fig_dir / fig.name)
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
        "## What our measurements say about the paper's findings",
        "",
        *findings(finding_means(groups, rows_by_test)),
        "",
        "## Scoreboard",
        "",
        "Each cell: a controller's mean pos_rmse over seeds divided by the NMPC's in the "
        "same test (below 1, blue: more precise than the NMPC; above 1, red: less); the "
        "NMPC's row gives its own pos_rmse in m.",
        "",
        "![scoreboard](figures/scoreboard.png)",
        "",
    ]
    for test, g in groups.items():
        lines += [
            f"## {TEST_TITLES.get(test, test)}",
            "",
            tables.render_markdown(
                g, (*SHORT_METRICS, *(("min_clearance", "wall_contacts") if test == "mine" else ()))
            ),
            "",
        ]
        for fig in figures:
            if fig.name.startswith(f"{test}__") and fig.name.endswith(
                ("_paths.png", "_errors.png")
            ):
                lines.append(f"![{fig.stem}](figures/{fig.name})")
            if test == "params" and _is_curve(fig.name):
                lines.append(f"![{fig.stem}](figures/{fig.name})")
        lines.append("")
    lines += [
        "## Over training seeds",
        "",
        "Each learned agent was trained under the randomized distribution with every seed "
        "that is shipped (`td3` is seed 0, `td3_seed1` seed 1; the column says how many). "
        "A seed's value is its "
        "mean over the evaluation seeds; the interval is the 95 % t-interval over the "
        "training seeds' values, so it speaks of how much training varies; IQM is the "
        "interquartile mean of all runs (Agarwal et al. 2021).",
        "",
        training_seed_table(rows),
        "",
        "## Flat-trained against randomized agents",
        "",
        "The shipped agents before this round were trained on flat ground with the nominal "
        "model (now `td3_flat` and so on); the randomized agents met slip, terrain changes, "
        "model changes and sensor-noise changes in training.",
        "",
        randomization_table(rows_by_test),
        "",
        "## Learning curves and sample efficiency",
        "",
        "Mean episode reward and the periodic evaluation's worst-seed pos_rmse (nominal "
        "lemniscate and square) against environment steps, mean and 95 % band over the "
        "training seeds; the table gives the steps, episodes and wall time each agent took to "
        "first meet both nominal targets (dashed), over the seeds that did (`python -m "
        "learning.curves` draws the same from any run folders).",
        "",
        curves_table,
        "",
        *(f"![{f.stem}](figures/{f.name})" for f in figures if f.name.startswith("curves_")),
        "",
        "## Mean against sampled actions",
        "",
        "The stochastic agents' final evaluations (5 seeds, nominal, from each manifest) "
        "with the mean action, as every table above runs them, and with actions sampled "
        "from the policy, as the paper may have run them.",
        "",
        action_modes_table(),
        "",
        *ablations_section(path.parent / "ablations.md"),
        "## Compute time per control step",
        "",
        compute_time_table(rows),
        "",
        "## Oracle ablation",
        "",
        oracle_ablation(rows_by_test),
        "",
        "Full tables with every paper metric (IAE, ISE, ITAE, ITSE of position, "
        "orientation and speed, TV_v, TV_omega, TVu) are in the suite output's "
        "`tables/` folder as Markdown, CSV and LaTeX.",
        "",
    ]
    path.write_text("\n".join(lines))


def write_outputs(
    rows, out: Path, report: Path | None, wall: float, commit: str, command: str
) -> None:
    tables.write_metrics_csv(rows, out / "metrics.csv")
    rows_by_test = by_test(rows)
    shown = by_test(shipped(rows))
    groups = write_tables(shown, out / "tables")
    (out / "tables" / "compute_time.md").write_text(compute_time_table(rows) + "\n")
    (out / "tables" / "oracle_ablation.md").write_text(oracle_ablation(rows_by_test) + "\n")
    (out / "tables" / "training_seeds.md").write_text(training_seed_table(rows) + "\n")
    (out / "tables" / "randomization_vs_flat.md").write_text(
        randomization_table(rows_by_test) + "\n"
    )
    figures = write_figures(shown, out)
    curves_table, curves = learning_curves(out / "figures")
    (out / "tables" / "sample_efficiency.md").write_text(curves_table + "\n")
    if report is not None:
        write_report(
            report,
            rows_by_test,
            groups,
            figures + curves,
            wall,
            commit,
            command,
            rows,
            curves_table,
        )
