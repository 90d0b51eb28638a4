"""Tables, figures and the results report of the experiment suite.

Everything here is computed from the suite's metric rows and saved traces; the report's
findings compare measured means and say, for each of the paper's claims, whether our
measurements reproduce it.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from analysis import plots, tables
from analysis.metrics import TRACKING_METRICS
from analysis.trace import Trace
from controllers import registry

SHORT_METRICS = ("pos_rmse", "pos_max", "pos_iae", "psi_iae", "v_iae", "tvu")
TEST_TITLES = {
    "lemniscate": "Lemniscate, nominal (paper Table 4)",
    "square": "Square, nominal (paper Table 5)",
    "mine": "Mine path A-B-C (paper Table 6), with tunnel clearance",
    "terrain": "Terrain disturbances: flat -> slippery uneven -> mud (paper 7.7)",
    "params": "True b1, b2 raised +0 % to +25 % (paper 7.8)",
    "oracle": "Oracle estimator (true state): the cost of partial observability",
    "memory": "MLP vs LSTM on slippery uneven ground with b1, b2 at +25 %",
}
#: The report's first line: a file that starts otherwise was not written by the suite.
REPORT_TITLE = "# Results: classical and learned SSMR tracking controllers side by side"
#: The learned agents without memory (each has an ``<name>_lstm`` version).
MLP = tuple(n for n in registry.names(kind="learned") if not n.endswith("_lstm"))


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


def _means(rows: list[dict], metric: str) -> dict[str, float]:
    out: dict[str, list[float]] = {}
    for row in rows:
        out.setdefault(row["controller"], []).append(row[metric])
    return {k: float(np.mean(v)) for k, v in out.items()}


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
        rows = [r for r in rows_by_test.get("params", []) if r["variant"].startswith(ref)]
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
            for a, b in pairs:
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
    compare(
        "the study's question: with slip hidden behind the EKF (slippery uneven ground, b1 and "
        "b2 at +25 %), each LSTM agent tracks better (pos_iae) than its MLP version",
        [(f"{a}_lstm", a) for a in MLP],
        "pos_iae",
        lower,
        tuple(t for t in means if t.startswith("memory/")),
    )
    return out


def group_means(groups) -> dict[str, dict[str, float]]:
    return {g.key["controller"]: g.mean for g in groups if "variant" not in g.key}


def finding_means(groups: dict) -> dict[str, dict[str, dict[str, float]]]:
    """Means per test (nominal tests) and per ``memory/<variant>`` for :func:`findings`."""
    means = {t: group_means(g) for t, g in groups.items() if t != "memory"}
    for g in groups.get("memory", []):
        means.setdefault(f"memory/{g.key['variant']}", {})[g.key["controller"]] = g.mean
    return means


def _in_report(name: str) -> bool:
    """The scoreboard, paths and errors of every variant (of the parameter test only at
    +25 %), the curves."""
    if name == "scoreboard.png" or (name.startswith("params_") and not name.startswith("params__")):
        return True
    if not name.endswith(("_paths.png", "_errors.png")):
        return False
    return not name.startswith("params__") or "_b1.25_" in name


def write_report(path: Path, rows_by_test, groups, figures, wall, commit, command, rows) -> None:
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
        *findings(finding_means(groups)),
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
            if test == "params" and fig.name.startswith("params_"):
                lines.append(f"![{fig.stem}](figures/{fig.name})")
        lines.append("")
    lines += [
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
    groups = write_tables(rows_by_test, out / "tables")
    (out / "tables" / "compute_time.md").write_text(compute_time_table(rows) + "\n")
    (out / "tables" / "oracle_ablation.md").write_text(oracle_ablation(rows_by_test) + "\n")
    figures = write_figures(rows_by_test, out)
    if report is not None:
        write_report(report, rows_by_test, groups, figures, wall, commit, command, rows)
