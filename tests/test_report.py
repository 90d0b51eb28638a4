"""The suite's report fits the run: a report inside --output, sections only for the tests
that ran, the learning curves only with learned agents, titles that fit a small figure."""

from __future__ import annotations

import functools
import re

import numpy as np
import pytest
from matplotlib.text import Text

from analysis import plots, statistics
from analysis.plots import fit_title
from analysis.tables import read_metrics_csv
from controllers import registry
from controllers.agents import line_seeds, training_line
from scenarios import suite
from scenarios.suite_plan import controllers_for
from scenarios.suite_report import (
    by_agent,
    group_scores,
    improvement_pairs,
    improvement_table,
    iqm_table,
    randomization_table,
    report_clash,
    safety_table,
    section,
    shipped,
    training_seed_table,
)

SMALL = ["--quick", "--tests", "lemniscate", "--controllers", "pi,smc", "--workers", "1"]


@pytest.fixture(scope="module")
def small_suite(tmp_path_factory):
    out = tmp_path_factory.mktemp("suite") / "small"
    report = out / "report.md"  # inside --output: shares the suite's figures/
    assert suite.main([*SMALL, "--output", str(out), "--report", str(report)]) == 0
    return out, report


def headings(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith("## ")]


def test_a_report_inside_the_output_is_written(small_suite):
    out, report = small_suite
    text = report.read_text()
    assert "## Lemniscate, nominal (Alcayaga et al. 2025, Table 4)" in text
    for link in re.findall(r"\]\((figures/[^)]+)\)", text):
        assert (out / link).is_file(), link


def test_every_heading_has_a_body(small_suite):
    _, report = small_suite
    lines = [line for line in report.read_text().splitlines() if line.strip()]
    for line, after in zip(lines, lines[1:], strict=False):
        if line.startswith("## "):
            assert not after.startswith("## "), f"empty section {line!r}"
    assert not lines[-1].startswith("## ")


def test_no_plot_writes_the_tables_and_the_report_without_figures(tmp_path, small_suite):
    out, report = tmp_path / "small", tmp_path / "report.md"
    assert suite.main([*SMALL, "--no-plot", "--output", str(out), "--report", str(report)]) == 0
    assert not list(out.glob("figures/*.png"))
    text = report.read_text()
    assert "![" not in text and headings(text) == headings(small_suite[1].read_text())
    # the same runs as with the figures, timings aside
    timing = ("step_ms_median", "step_ms_p95", "wall_s")
    plain, plotted = (read_metrics_csv(o / "metrics.csv") for o in (out, small_suite[0]))
    for mine, theirs in zip(plain, plotted, strict=True):
        assert {k: repr(v) for k, v in mine.items() if k not in timing} == {
            k: repr(v) for k, v in theirs.items() if k not in timing
        }  # repr: nan equals nan


def test_only_the_sections_of_what_ran(small_suite):
    out, report = small_suite
    shown = headings(report.read_text())
    assert shown == [
        "## Lemniscate, nominal (Alcayaga et al. 2025, Table 4)",
        "## Statistics over runs and training seeds",
        "## Safety and constraints",
        "## Compute time per control step",
    ]
    # no NMPC ran, so no scoreboard (its cells are ratios to the NMPC); no learned agent,
    # so none of the shipped agents' learning curves
    figures = {p.name for p in (out / "figures").iterdir()}
    assert "scoreboard.png" not in figures and not any(f.startswith("curves_") for f in figures)
    written = {p.name for p in (out / "tables").iterdir()}
    assert {"training_seeds.md", "oracle_ablation.md", "sample_efficiency.md"}.isdisjoint(written)
    assert {"lemniscate.md", "compute_time.md", "statistics.md", "safety.md"} <= written
    assert "profile_nominal.png" in figures and "profile_memory.png" not in figures


def test_the_safety_table_holds_the_runs_values(small_suite):
    out, report = small_suite
    rows = {r["controller"]: r for r in read_metrics_csv(out / "metrics.csv")}
    table = (out / "tables" / "safety.md").read_text()
    assert table in report.read_text()
    for line in table.splitlines()[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        row = rows[cells[2]]  # test, variant, controller, n, then the metrics
        shown = [row[m] for m in ("input_limit_frac", "lat_max", "corridor_frac", "failed")]
        assert [float(c) for c in cells[4:8]] == pytest.approx(shown, rel=5e-3, abs=1e-12)
        assert float(cells[8]) == pytest.approx(row["pos_cvar95"], rel=5e-3)


@pytest.mark.slow
def test_the_same_command_again_rewrites_the_report(small_suite, capsys):
    out, report = small_suite
    report.write_text(report.read_text() + "\nstale line\n")
    assert suite.main([*SMALL, "--output", str(out), "--report", str(report)]) == 0
    assert "stale line" not in report.read_text()
    assert "2 cached, 0 to run" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["metrics.csv", "suite.json", "tables/lemniscate.md"])
def test_a_report_onto_the_suites_own_files_is_refused_before_any_run(tmp_path, capsys, name):
    out = tmp_path / "suite"
    assert suite.main([*SMALL, "--output", str(out), "--report", str(out / name)]) == 2
    err = capsys.readouterr().err
    assert "would replace a file the suite writes" in err and err.count("\n") == 1
    assert not (out / "cache").exists()


def test_report_clash_allows_a_report_beside_the_suites_files(tmp_path):
    assert report_clash(tmp_path / "report.md", tmp_path) == ""
    assert report_clash(None, tmp_path) == ""
    assert report_clash(tmp_path / "figures" / "r.md", tmp_path) != ""


def test_an_empty_section_has_no_heading():
    assert section("Oracle ablation", "intro", "", "") == []
    assert section("T", "", "body") == ["## T", "", "body", ""]


def test_a_small_scoreboard_s_title_is_not_cut_off(tmp_path, monkeypatch):
    """Two controllers in one test give the narrowest scoreboard; its title, drawn and laid
    out, lies inside the figure."""
    drawn = {}
    save = plots._save

    def keep(fig, path, legend_margin=0.0):
        fig.tight_layout()  # as _save lays it out, measured on screen (100 dpi)
        fig.canvas.draw()
        (title,) = [t for t in fig.findobj(Text) if t.get_text().startswith("pos_rmse rel")]
        drawn.update(text=title.get_text(), extent=title.get_window_extent(), box=fig.bbox)
        return save(fig, path, legend_margin)

    monkeypatch.setattr(plots, "_save", keep)
    rows = [
        {"controller": name, "scenario": "lemniscate", "pos_rmse": value}
        for name, value in (("nmpc", 0.02), ("pi", 0.03))
    ]
    plots.plot_scoreboard(rows, tmp_path / "scoreboard.png")
    text, extent, box = drawn["text"], drawn["extent"], drawn["box"]
    assert box.x0 <= extent.x0 and extent.x1 <= box.x1 and extent.y1 <= box.y1
    assert "\n" in text  # it was wrapped to fit


def test_fit_title_only_breaks_lines():
    title = "pos_rmse relative to nmpc (< 1: better); nmpc's row: its own pos_rmse (m)"
    wrapped = fit_title(title, 5.0, 10)
    assert wrapped.replace("\n", " ") == title
    assert fit_title("short", 5.0, 10) == "short"


# --- the statistics over runs and training seeds, on made-up rows ------------------------


def study_rows() -> list[dict]:
    """pos_rmse of nmpc and of td3 and td3_lstm (three training seeds each), two evaluation
    seeds, in both nominal tests and both memory variants; the three never overlap. Every
    run of evaluation seed 1 failed."""
    base = {"nmpc": 0.01, "td3_lstm": 0.02, "td3": 0.05}
    tasks = [("lemniscate", "nominal"), ("square", "nominal")]
    tasks += [("memory", "lemniscate"), ("memory", "square")]
    rows = []
    for test, variant in tasks:
        for agent, value in base.items():
            versions = [agent]
            if agent in registry.AGENTS:
                versions += [registry.version(agent, v) for v in ("seed1", "seed2")]
            for k, name in enumerate(versions):
                for seed in (0, 1):
                    rmse = value + 1e-3 * k + 1e-4 * seed
                    row = {"test": test, "variant": variant, "controller": name, "seed": seed}
                    rows.append({**row, "pos_rmse": rmse, "failed": seed})
    return rows


@pytest.fixture
def few_resamples(monkeypatch):
    """The report's bootstrap with 100 resamples: the plumbing, in a fraction of the time."""
    for name in ("iqm_interval", "improvement_interval"):
        monkeypatch.setattr(
            statistics, name, functools.partial(getattr(statistics, name), reps=100)
        )


def test_training_seeds_pool_into_one_agents_runs(few_resamples):
    scores = group_scores(study_rows())
    assert list(scores) == ["nominal", "memory"]
    nominal = scores["nominal"]
    assert nominal["td3"].matrix.shape == (6, 2)  # 3 training x 2 evaluation seeds, 2 tasks
    assert nominal["nmpc"].matrix.shape == (2, 2)
    assert nominal["td3"].tasks == [("lemniscate", "nominal"), ("square", "nominal")]
    values = sorted(0.05 + 1e-3 * k + 1e-4 * s for k in range(3) for s in (0, 1)) * 2
    assert nominal["td3"].iqm.point == pytest.approx(np.mean(sorted(values)[3:9]))
    assert "| nominal | td3 | 6 x 2 | 0.0510 |" in iqm_table(scores)


def test_the_study_s_pairs_and_their_probabilities(few_resamples):
    scores = group_scores(study_rows())
    # no nmpc_adaptive ran: its pair is left out; td3_lstm is the best learned agent
    assert improvement_pairs(scores["memory"]) == [("td3_lstm", "td3"), ("td3_lstm", "nmpc")]
    table = improvement_table(scores).splitlines()
    assert "| memory | td3_lstm | td3 | 1.00 | [1.00, 1.00] |" in table
    assert "| memory | td3_lstm | nmpc | 0.00 | [0.00, 0.00] |" in table


def test_the_safety_table_gives_the_failure_rate():
    same = dict.fromkeys(("input_limit_frac", "lat_max", "corridor_frac", "pos_cvar95"), 0.1)
    rows = [{**r, **same} for r in shipped(study_rows())]  # as the report passes them
    by_test = {}
    for row in rows:
        by_test.setdefault(row["test"], []).append(row)
    table = safety_table(by_test)
    # nmpc failed in one of its two runs (seed 1) in every test: a rate of 0.5
    assert "td3_seed1" not in table
    constant = "0.100 ± 0"
    want = f"| square | nominal | nmpc | 2 | {constant} | {constant} | {constant} | 0.500 ± 0.707 |"
    assert f"{want} {constant} |" in table


@pytest.mark.parametrize(
    "name, line",
    [
        ("td3", ("td3", 0)),
        ("td3_seed2", ("td3", 2)),
        ("td3_lstm_seed1", ("td3_lstm", 1)),
        ("td3_paths", ("td3_paths", 0)),
        ("td3_lstm_paths_seed2", ("td3_lstm_paths", 2)),
        ("td3_flat", None),
        ("td3_lstm_flat", None),
        ("nmpc_distilled", ("nmpc_distilled", 0)),
        ("nmpc_distilled_lstm_seed2", ("nmpc_distilled_lstm", 2)),
        ("td3_residual_seed1", ("td3_residual", 1)),
        ("nmpc", None),
    ],
)
def test_a_name_s_training_line_and_seed(name, line):
    assert training_line(name) == line
    if line is not None:
        assert name in line_seeds(line[0]) and line_seeds(line[0])[line[1]] == name


def test_a_training_line_s_head_runs_with_its_seeds_in_the_seed_tests():
    assert controllers_for("memory", ["ppo_paths", "nmpc"]) == [
        "ppo_paths",
        "ppo_paths_seed1",
        "ppo_paths_seed2",
        "nmpc",
    ]
    assert controllers_for("mine", ["ppo_paths"]) == ["ppo_paths"]
    assert controllers_for("randomization", ["ppo_paths", "ppo"]) == ["ppo_flat"]
    with pytest.raises(ValueError, match="heads no training line"):
        line_seeds("ppo_paths_seed1")


def test_the_fair_fight_s_seeds_pool_under_their_line_apart_from_the_study_s():
    rows = [
        {"test": "memory", "variant": "square", "controller": c, "seed": 0, "pos_rmse": v}
        for c, v in [
            ("ppo", 0.1),
            ("ppo_seed1", 0.2),
            ("ppo_paths", 0.03),
            ("ppo_paths_seed2", 0.05),
        ]
    ]
    pooled = {(r["agent"], r["training_seed"]) for r in by_agent(rows)}
    assert pooled == {("ppo", 0), ("ppo", 1), ("ppo_paths", 0), ("ppo_paths", 2)}
    assert [r["controller"] for r in shipped(rows)] == ["ppo", "ppo_paths"]
    table = training_seed_table(rows)
    assert "| memory | square | ppo_paths | 2 | 2 | 0.0400 |" in table
    assert "| memory | square | ppo | 2 | 2 | 0.1500 |" in table


def test_the_randomization_table_reads_flat_then_lemniscates_then_many_paths():
    def row(test, variant, controller, value):
        return {"test": test, "variant": variant, "controller": controller, "seed": 0,
                "pos_rmse": value}  # fmt: skip

    rows_by_test = {
        "randomization": [row("randomization", "memory_square", "ppo_flat", 0.4)],
        "memory": [
            row("memory", "square", "ppo", 0.2),
            row("memory", "square", "ppo_seed1", 0.3),
            row("memory", "square", "ppo_paths", 0.1),
            row("memory", "square", "ppo_paths_seed1", 0.15),
            row("memory", "square", "td3", 0.3),  # no flat-trained run: no line
        ],
    }
    lines = randomization_table(rows_by_test).splitlines()
    assert len(lines) == 3
    cells = [c.strip() for c in lines[2].split("|")[1:-1]]
    assert cells[:4] == ["memory_square", "ppo", "0.4000", "0.2000"]
    # geometric means sqrt(0.2 * 0.3) and sqrt(0.1 * 0.15); ratios to the seeds' means
    assert cells[4].startswith("0.2449 [") and cells[5] == "1.60"
    assert cells[6].startswith("0.1225 [") and cells[7] == "3.20"
    del rows_by_test["memory"][2:4]  # no many-paths run: its cells say so
    assert randomization_table(rows_by_test).splitlines()[2].endswith("| - | - |")
