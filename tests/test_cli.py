"""The scenario command lines: a smoke run, the output folder, and every bad input."""

from __future__ import annotations

import csv
import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from analysis.metrics import METRIC_COLUMNS
from analysis.trace import TRACE_COLUMNS, Trace
from scenarios import lemniscate, mine, square

ROOT = Path(__file__).resolve().parents[1]


def _run(module, *args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", f"scenarios.{module}", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
    )


def test_square_smoke_writes_everything(tmp_path):
    out = tmp_path / "run"
    result = _run(
        "square", "--controller", "pi,smc", "--seeds", "2", "--duration", "20", "--output", str(out)
    )
    assert result.returncode == 0, result.stderr
    assert "pos_rmse" in result.stdout and "smc" in result.stdout
    with open(out / "metrics.csv") as f:
        header = next(csv.reader(f))
    assert tuple(header[: len(METRIC_COLUMNS)]) == METRIC_COLUMNS
    with open(out / "metrics.csv") as f:
        assert sum(1 for _ in f) == 1 + 4  # header + 2 controllers x 2 seeds
    trace = Trace.from_csv(out / "traces" / "smc_seed1.csv")
    assert trace.column_names[: len(TRACE_COLUMNS)] == TRACE_COLUMNS
    assert len(trace) == 200
    for png in ("paths.png", "errors.png", "controls.png"):
        assert (out / png).stat().st_size > 10_000
    assert "± " in (out / "summary.md").read_text()


@pytest.mark.slow
def test_default_output_folder_is_new_under_runs(tmp_path):
    for _ in range(2):
        result = _run(
            "lemniscate", "--controller", "pi", "--duration", "11", "--no-plot", cwd=tmp_path
        )
        assert result.returncode == 0, result.stderr
    folders = sorted(p.name for p in (tmp_path / "runs").iterdir())
    assert len(folders) == 2 and all(f.startswith("lemniscate_") for f in folders)


def test_mine_reports_clearance(tmp_path):
    assert (
        mine.main(
            ["--controller", "pi", "--duration", "30", "--no-plot", "--output", str(tmp_path / "m")]
        )
        == 0
    )
    with open(tmp_path / "m" / "metrics.csv") as f:
        row = next(csv.DictReader(f))
    assert float(row["min_clearance"]) > 0.5
    assert row["wall_contacts"] == "0"


def test_existing_output_is_not_overwritten(tmp_path, capsys):
    out = tmp_path / "keep"
    out.mkdir()
    (out / "mine.txt").write_text("precious")
    code = square.main(["--controller", "pi", "--duration", "11", "--output", str(out)])
    assert code == 2
    assert "pass --force" in capsys.readouterr().err
    assert (out / "mine.txt").read_text() == "precious"


def _csv(tmp_path, text):
    path = tmp_path / "wp.csv"
    path.write_text(text)
    return str(path)


BAD = [
    (["--controller", "nope"], "unknown controller 'nope'; registered controllers: pi"),
    (["--compare", "pi,nope2"], "unknown controller 'nope2'"),
    (["--seeds", "0"], "--seeds must be at least 1"),
    (["--duration", "-5"], "--duration must be a positive"),
    (["--beta-scale", "-1"], "--beta-scale must be in [0.25, 4], got -1.0"),
    (["--terrain", "lava"], "unknown terrain preset 'lava'"),
]


@pytest.mark.parametrize("args, message", BAD)
def test_bad_options_give_a_clear_error(args, message, tmp_path, capsys):
    code = square.main(["--controller", "pi", *args, "--output", str(tmp_path / "o")])
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "text, message",
    [
        ("x,y\n0,0\n1,nan\n", "NaN"),
        ("x,y\n0,0\n", "at least 2"),
        ("x,y\n0,0\n0,0\n1,1\n", "repeated"),
        ("a,b\n0,0\n1,1\n", "x"),
    ],
)
def test_bad_waypoint_files(text, message, tmp_path, capsys):
    code = mine.main(
        ["--controller", "pi", "--waypoints", _csv(tmp_path, text), "--output", str(tmp_path / "o")]
    )
    assert code == 2
    assert message in capsys.readouterr().err


def test_missing_waypoint_file(tmp_path, capsys):
    code = mine.main(["--controller", "pi", "--waypoints", str(tmp_path / "none.csv")])
    assert code == 2
    assert "none.csv" in capsys.readouterr().err


def test_unwritable_output(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    code = lemniscate.main(["--controller", "pi", "--output", str(blocker / "sub")])
    assert code == 2
    assert "cannot write to output folder" in capsys.readouterr().err


def test_help_explains_every_option():
    result = _run("mine", "--help")
    for option in (
        "--controller",
        "--compare",
        "--seeds",
        "--duration",
        "--terrain",
        "--beta-scale",
        "--estimator",
        "--waypoints",
        "--output",
        "--no-plot",
    ):
        assert option in result.stdout


def test_a_classical_run_imports_neither_torch_nor_casadi(tmp_path):
    code = (
        "import sys; from scenarios import square;"
        f"square.main(['--controller', 'pi', '--compare', '', '--duration', '11', '--no-plot',"
        f" '--output', r'{tmp_path / 'o'}']);"
        "print('torch' in sys.modules, 'casadi' in sys.modules)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.stdout.split()[-2:] == ["False", "False"], result.stderr


def test_run_json_holds_the_command_as_typed_and_it_reruns(tmp_path):
    """``python -m scenarios.lemniscate ...`` with an absolute --output inside the current
    folder: run.json holds the module, not a file path, and the output relative to where
    it was typed; running that text again there resumes the folder."""
    out = tmp_path / "out"
    typed = ["--controller", "pi", "--duration", "11", "--no-plot", "--output", str(out)]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    first = subprocess.run(
        [sys.executable, "-m", "scenarios.lemniscate", *typed],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
    )
    assert first.returncode == 0, first.stderr
    text = (out / "run.json").read_text()
    record = json.loads(text)
    assert record["command"] == (
        "python -m scenarios.lemniscate --controller pi --duration 11 --no-plot --output out"
    )
    assert str(tmp_path) not in text and str(ROOT) not in text
    python, *rest = shlex.split(record["command"])
    assert python == "python"
    again = subprocess.run(
        [sys.executable, *rest], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert again.returncode == 0, again.stderr
    assert "1 runs: 1 already in out/, 0 to run" in again.stderr
