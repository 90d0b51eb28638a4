"""The suite's report fits the run: a report inside --output, sections only for the tests
that ran, the learning curves only with learned agents, titles that fit a small figure."""

from __future__ import annotations

import re

import pytest
from matplotlib.text import Text

from analysis import plots
from analysis.plots import fit_title
from scenarios import suite
from scenarios.suite_report import report_clash, section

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


def test_only_the_sections_of_what_ran(small_suite):
    out, report = small_suite
    shown = headings(report.read_text())
    assert shown == [
        "## Lemniscate, nominal (Alcayaga et al. 2025, Table 4)",
        "## Compute time per control step",
    ]
    # no NMPC ran, so no scoreboard (its cells are ratios to the NMPC); no learned agent,
    # so none of the shipped agents' learning curves
    figures = {p.name for p in (out / "figures").iterdir()}
    assert "scoreboard.png" not in figures and not any(f.startswith("curves_") for f in figures)
    written = {p.name for p in (out / "tables").iterdir()}
    assert {"training_seeds.md", "oracle_ablation.md", "sample_efficiency.md"}.isdisjoint(written)
    assert {"lemniscate.md", "compute_time.md"} <= written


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
