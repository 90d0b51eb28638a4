"""python -m analysis.score: a robot's own log scored with the toolkit's metrics."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from analysis import score
from analysis.metrics import TRACKING_METRICS
from analysis.tables import read_metrics_csv
from analysis.trace import Trace
from scenarios import square
from sim.references import Square

LOG_COLUMNS = ("t", "x", "y", "psi", "v", "omega", "u_v", "u_omega", "step_ms")


@pytest.fixture(scope="module")
def scenario_run(tmp_path_factory):
    """A 12-s PI run on the square: its trace and its metrics.csv row."""
    out = tmp_path_factory.mktemp("square") / "run"
    argv = ["--controller", "pi", "--duration", "12", "--no-plot", "--output", str(out)]
    assert square.main(argv) == 0
    trace = Trace.from_csv(out / "traces" / "pi_seed0.csv")
    return trace, read_metrics_csv(out / "metrics.csv")[0]


def write_log(path, trace: Trace, columns) -> None:
    """The trace's ``columns`` only: what a robot would log (no estimate, no reference)."""
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        for k in range(len(trace)):
            writer.writerow([repr(float(trace.column(c)[k])) for c in columns])


def test_a_scenario_trace_scores_as_its_metrics_row(scenario_run, tmp_path, capsys):
    trace, expected = scenario_run
    log = tmp_path / "robot.csv"
    write_log(log, trace, LOG_COLUMNS)
    out = tmp_path / "scored.csv"
    argv = [str(log), "--reference", "square", "--output", str(out), "--name", "pi"]
    assert score.main(argv) == 0
    row = read_metrics_csv(out)[0]
    for metric in (*TRACKING_METRICS, "step_ms_median", "step_ms_p95"):
        assert row[metric] == pytest.approx(expected[metric], rel=1e-12, abs=1e-15), metric
    assert row["controller"] == "pi" and row["scenario"] == "square"
    assert row["solver_failures"] is None  # a log cannot know it: empty, not 0
    assert "pos_rmse" in capsys.readouterr().out


def test_missing_optional_columns_are_not_available_not_zero(scenario_run, tmp_path):
    trace, expected = scenario_run
    log = tmp_path / "pose_only.csv"
    write_log(log, trace, ("t", "x", "y", "psi"))
    row = score.score_log(score.read_log(log), Square(), "pose")
    for metric in ("v_iae", "v_ise", "v_itae", "v_itse", "tv_v", "tv_omega", "tvu"):
        assert row[metric] is None, metric
    assert row["step_ms_median"] is None and row["step_ms_p95"] is None
    for metric in ("pos_iae", "pos_itse", "psi_iae", "pos_rmse", "pos_max"):
        assert row[metric] == pytest.approx(expected[metric], rel=1e-12), metric
    assert "n/a" in score.format_row(row)


def test_a_constant_sideways_offset_gives_the_closed_form_errors(tmp_path):
    """On the square's first edge (heading 0), a robot 0.1 m to the left at the reference's
    heading has e_p = 0.1 and e_psi = 0: pos_rmse = pos_max = 0.1 m, pos_iae = 0.1 N dt."""
    reference, dt, n = Square(), 0.1, 50
    t = np.arange(n) * dt
    ref = np.array([reference.state(tk) for tk in t])
    log = {"t": t, "x": ref[:, 0], "y": ref[:, 1] + 0.1, "psi": ref[:, 2]}
    row = score.score_log(log, reference, "offset", settle_time=0.0)
    assert row["pos_rmse"] == pytest.approx(0.1, rel=1e-12)
    assert row["pos_max"] == pytest.approx(0.1, rel=1e-12)
    assert row["pos_iae"] == pytest.approx(0.1 * n * dt, rel=1e-12)
    assert row["psi_iae"] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("t,x,y\n0,0,0\n0.1,0,0\n", "lacks the required column(s) psi"),
        ("t,x,y,psi\n0,0,0,0\n0.1,zero,0,0\n", "row 3: x = 'zero' is not a number"),
        ("t,x,y,psi\n0,0,0,0\n", "scoring needs at least 2"),
        ("t,x,y,psi\n0,0,0,0\n0,0,0,0\n", "strictly increasing"),
        ("t,x,y,psi\n0,0,0,0\n0.1,0,0\n", "row 3: 3 cells, the header has 4"),
        ("", "is empty"),
    ],
)
def test_a_bad_log_is_refused_in_one_line(tmp_path, capsys, text, message):
    log = tmp_path / "bad.csv"
    log.write_text(text)
    assert score.main([str(log), "--reference", "square", "--settle-time", "0"]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--reference", "circle"], "use lemniscate, square or a waypoint file"),
        (["--reference", "nowhere.csv"], "no such file"),
        (["--reference", "square", "--settle-time", "nan"], "--settle-time must be"),
        (["--reference", "square", "--settle-time", "100"], "no samples at t >= settle_time"),
    ],
)
def test_bad_options_are_refused_in_one_line(tmp_path, capsys, argv, message):
    log = tmp_path / "ok.csv"
    log.write_text("t,x,y,psi\n0,0,0,0\n0.1,0,0,0\n")
    assert score.main([str(log), *argv]) == 2
    assert message in capsys.readouterr().err


def test_an_existing_output_is_kept_without_force(tmp_path, capsys):
    log, out = tmp_path / "ok.csv", tmp_path / "mine.csv"
    log.write_text("t,x,y,psi\n0,0,0,0\n0.1,0,0,0\n")
    out.write_text("my notes\n")
    argv = [str(log), "--reference", "square", "--settle-time", "0", "--output", str(out)]
    assert score.main(argv) == 2
    assert out.read_text() == "my notes\n"
    assert "pass --force" in capsys.readouterr().err
    assert score.main([*argv, "--force"]) == 0
    assert read_metrics_csv(out)[0]["controller"] == "ok"
