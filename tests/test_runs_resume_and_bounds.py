"""Interrupted and failed runs keep their work, suite tables aggregate
every cached run, stale and corrupt cache entries are recomputed, and every bound is
checked before any work with a message naming the value and the range."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from analysis import tables
from controllers import registry
from plant.interface import Plant, PlantConfig
from plant.params import ModelParams
from plant.sensors import SensorSpec
from plant.terrain import SlipPatch
from scenarios import mine, square, suite
from scenarios.experiment import LEARNED_SOURCES, code_fingerprint
from sim.references import WaypointPath

ROOT = Path(__file__).resolve().parents[1]


def _default_ctrl_c() -> None:
    """In the child before it starts: Ctrl-C at its default, even where pytest itself was
    started in the background of a non-interactive shell (which starts it, and so every child,
    with SIGINT ignored, and a Python started so never raises KeyboardInterrupt)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(module: str, *args: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        [sys.executable, "-m", module, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        preexec_fn=_default_ctrl_c,
    )


def _wait_for(path_glob, folder: Path, count: int, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while len(list(folder.glob(path_glob))) < count:
        assert time.monotonic() < deadline, f"no {path_glob} in {folder} after {timeout} s"
        time.sleep(0.2)


def _wait_for_rows(metrics_csv: Path, count: int, timeout: float = 120.0) -> None:
    """Wait until ``metrics_csv`` holds ``count`` data rows (below its header)."""
    deadline = time.monotonic() + timeout
    while True:
        lines = metrics_csv.read_text().splitlines() if metrics_csv.exists() else []
        rows = [line for line in lines if line and not line.startswith("#")]
        if len(rows) - 1 >= count:
            return
        assert time.monotonic() < deadline, f"fewer than {count} rows in {metrics_csv}"
        time.sleep(0.05)


# ---- item 3: interrupts and failures keep finished work ------------------------------


@pytest.mark.slow
def test_cli_ctrl_c_keeps_finished_runs_and_the_same_command_completes(tmp_path):
    out = tmp_path / "run"
    # runs long enough (about 0.2 s each) that the interrupt lands before the last one
    args = ["--controller", "pi", "--seeds", "20", "--duration", "200", "--no-plot"]
    proc = _start("scenarios.square", *args, "--output", str(out))
    _wait_for_rows(out / "metrics.csv", 2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert "run the same command again" in err and "Traceback" not in err
    kept = tables.read_metrics_csv(out / "metrics.csv")
    assert 2 <= len(kept) < 20
    assert (
        code_fingerprint("pi") == json.loads((out / "run.json").read_text())["fingerprints"]["pi"]
    )
    # the runs whose metrics row was written (a trace may be written just before its row)
    finished = [out / "traces" / f"pi_seed{r['seed']}.csv" for r in kept]
    before = {p.name: p.stat().st_mtime_ns for p in finished}
    assert square.main([*args, "--output", str(out)]) == 0
    rows = tables.read_metrics_csv(out / "metrics.csv")
    assert [r["seed"] for r in rows] == list(range(20))
    for name, mtime in before.items():  # finished runs were not redone
        assert (out / "traces" / name).stat().st_mtime_ns == mtime
    for old in kept:  # and their rows are the same numbers
        new = next(r for r in rows if r["seed"] == old["seed"])
        assert new["pos_rmse"] == old["pos_rmse"]


def test_cli_adds_controllers_and_refuses_other_conditions(tmp_path, capsys):
    out = str(tmp_path / "run")
    base = ["--duration", "11", "--no-plot", "--output", out, "--compare", ""]
    assert square.main(["--controller", "pi", *base]) == 0
    assert square.main(["--controller", "smc", *base]) == 0
    rows = tables.read_metrics_csv(Path(out) / "metrics.csv")
    assert sorted(r["controller"] for r in rows) == ["pi", "smc"]
    capsys.readouterr()
    assert square.main(["--controller", "pi", "--terrain", "mud", *base]) == 2
    err = capsys.readouterr().err
    assert "other conditions (differing: terrain)" in err and "--force" in err


def test_cli_force_removes_only_the_files_its_record_lists(tmp_path, capsys):
    out = tmp_path / "run"
    base = ["--duration", "11", "--no-plot", "--output", str(out)]
    assert square.main(["--controller", "smc", "--seeds", "2", *base]) == 0
    (out / "notes.txt").write_text("mine")
    (out / "traces" / "mine_seed9.csv").write_text("my own trace")
    assert square.main(["--controller", "pi", "--terrain", "mud", *base, "--force"]) == 0
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "traces" / "mine_seed9.csv").read_text() == "my own trace"
    assert sorted(p.name for p in (out / "traces").iterdir()) == ["mine_seed9.csv", "pi_seed0.csv"]
    record = json.loads((out / "run.json").read_text())
    assert record["files"] == ["metrics.csv", "summary.md", "traces/pi_seed0.csv"]


def test_cli_force_without_a_record_refuses_and_names_what_it_would_touch(tmp_path, capsys):
    """A folder the tool never wrote (no run.json): --force used to delete the user's
    metrics.csv and params.yaml; now it refuses, names them and leaves every file."""
    out = tmp_path / "mine"
    (out / "figures").mkdir(parents=True)
    (out / "tables").mkdir()
    (out / "traces").mkdir()
    files = {
        "metrics.csv": "my metrics",
        "params.yaml": "my params",
        "figures/fig.png": "png",
        "tables/t.md": "table",
        "traces/smc_seed3.csv": "my trace",
    }
    for name, text in files.items():
        (out / name).write_text(text)
    args = ["--controller", "pi", "--duration", "11", "--no-plot", "--output", str(out)]
    assert square.main([*args, "--force"]) == 2
    err = capsys.readouterr().err
    assert "metrics.csv, params.yaml, traces/smc_seed3.csv" in err and "no run.json" in err
    assert {name: (out / name).read_text() for name in files} == files
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["figures", "tables", "traces", *[n for n in files if "/" not in n]]
    )


def test_cli_refuses_to_write_over_a_file_its_record_does_not_list(tmp_path, capsys):
    out = tmp_path / "run"
    base = ["--duration", "11", "--no-plot", "--output", str(out)]
    assert square.main(["--controller", "pi", *base]) == 0
    (out / "traces" / "smc_seed0.csv").write_text("the user's")
    assert square.main(["--controller", "smc", *base]) == 2
    assert "holds traces/smc_seed0.csv, which its run.json does not list" in capsys.readouterr().err
    assert (out / "traces" / "smc_seed0.csv").read_text() == "the user's"


def test_two_cli_commands_on_one_output_lose_no_run(tmp_path, capsys):
    """pi x 12 seeds running, then smc x 12 on the same --output: the second is refused
    while the first writes (naming its pid and command), then adds its runs to the 12."""
    out = tmp_path / "run"
    args = ["--seeds", "12", "--duration", "11", "--no-plot", "--output", str(out)]
    proc = _start("scenarios.square", "--controller", "pi", *args)
    try:
        _wait_for_rows(out / "metrics.csv", 1)
        assert square.main(["--controller", "smc", *args]) == 2
        err = capsys.readouterr().err
        assert f"pid {proc.pid}" in err and "python -m scenarios.square --controller pi" in err
    finally:
        _, first_err = proc.communicate(timeout=300)
    assert proc.returncode == 0, first_err
    assert square.main(["--controller", "smc", *args]) == 0
    rows = tables.read_metrics_csv(out / "metrics.csv")
    assert sorted((r["controller"], r["seed"]) for r in rows) == sorted(
        (c, s) for c in ("pi", "smc") for s in range(12)
    )
    assert not (out / ".writer.lock").exists()


def test_cli_failed_run_keeps_the_finished_ones(tmp_path, monkeypatch, capsys):
    from scenarios import cli

    real = cli.run_one

    def failing(controller, experiment, seed, progress=None):
        if seed == 2:
            raise FloatingPointError("plant state diverged")
        return real(controller, experiment, seed, progress)

    monkeypatch.setattr(cli, "run_one", failing)
    out = tmp_path / "run"
    args = ["--controller", "pi", "--seeds", "3", "--duration", "11", "--no-plot"]
    assert square.main([*args, "--output", str(out)]) == 1
    err = capsys.readouterr().err
    assert "run pi seed 2 failed (FloatingPointError" in err and "2 finished run(s) kept" in err
    assert len(tables.read_metrics_csv(out / "metrics.csv")) == 2
    monkeypatch.setattr(cli, "run_one", real)
    assert square.main([*args, "--output", str(out)]) == 0
    assert "1 to run" in capsys.readouterr().err


@pytest.mark.slow
def test_long_runs_report_progress(tmp_path, capsys):
    out = str(tmp_path / "run")
    assert (
        square.main(["--controller", "pi", "--duration", "700", "--no-plot", "--output", out]) == 0
    )
    err = capsys.readouterr().err
    assert "pi seed 0: 50 % (t = 350 of 700 s" in err


def _start_long_suite(out: Path) -> tuple[subprocess.Popen, list[int]]:
    """A suite of 240 full-length runs into ``out``, once its first run is cached: the
    process and its worker pids (long enough that a signal lands mid-suite)."""
    args = ["--tests", "params", "--controllers", "pi,smc", "--seeds", "10", "--workers", "2"]
    proc = _start("scenarios.suite", *args, "--output", str(out))
    _wait_for("cache/*.json", out, 1)
    return proc, _children(proc.pid)


@pytest.mark.slow
def test_suite_ctrl_c_stops_within_seconds_and_workers_exit(tmp_path):
    proc, workers = _start_long_suite(tmp_path / "suite")
    assert workers
    tic = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert time.monotonic() - tic < 10
    assert proc.returncode == 130, err
    assert "interrupted" in err and "cached in" in err and "Traceback" not in err
    time.sleep(1.0)
    assert not [pid for pid in workers if _alive(pid)]


def _ignore_ctrl_c() -> None:
    """In the child before it starts: Ctrl-C ignored, as for a job a script put in the
    background with ``&``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@pytest.mark.slow  # a suite process; its Ctrl-C twin stays in the fast tier (17 s)
def test_suite_in_the_background_stops_on_kill_and_keeps_its_runs(tmp_path):
    # where Ctrl-C is ignored, SIGTERM (plain ``kill``) is the way to stop: the suite takes
    # it as Ctrl-C, keeps its cached runs and says how to resume, and its workers exit
    out = tmp_path / "suite"
    args = ["--tests", "params", "--controllers", "pi,smc", "--seeds", "10", "--workers", "2"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "scenarios.suite", *args, "--output", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        preexec_fn=_ignore_ctrl_c,
    )
    _wait_for("cache/*.json", out, 1)
    workers = _children(proc.pid)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert list((out / "cache").glob("*.json"))
    time.sleep(1.0)
    assert not [pid for pid in workers if _alive(pid)]


@pytest.mark.slow
def test_suite_workers_exit_when_the_parent_is_killed(tmp_path):
    proc, workers = _start_long_suite(tmp_path / "suite")
    proc.kill()
    proc.communicate(timeout=30)
    deadline = time.monotonic() + 10
    while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not [pid for pid in workers if _alive(pid)]


def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    if not path.exists():
        pytest.skip("needs Linux /proc")
    return [int(p) for p in path.read_text().split()]


def _alive(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/stat").read_text().split()[2]
    except FileNotFoundError:
        return False
    return status != "Z"


# ---- item 4: suite tables, duplicates, --force, corrupt and stale cache ----------------


@pytest.fixture(scope="module")
def small_suite(tmp_path_factory):
    out = tmp_path_factory.mktemp("safety") / "suite"
    argv = ["--quick", "--tests", "square", "--controllers", "pi,pi", "--output", str(out)]
    assert suite.main([*argv, "--workers", "1"]) == 0
    return out, argv


def test_suite_counts_repeated_names_once(small_suite):
    out, _ = small_suite
    assert len(tables.read_metrics_csv(out / "metrics.csv")) == 1


@pytest.mark.slow
def test_narrower_selection_keeps_every_cached_run_in_the_tables(small_suite, tmp_path):
    out, _ = small_suite
    wide = tmp_path / "wide"
    (wide / "cache").mkdir(parents=True)
    (wide / "suite.json").write_text((out / "suite.json").read_text())
    for path in (out / "cache").glob("*.json"):
        (wide / "cache" / path.name).write_text(path.read_text())
    assert (
        suite.main(
            [
                "--quick",
                "--tests",
                "square",
                "--controllers",
                "smc",
                "--output",
                str(wide),
                "--workers",
                "1",
            ]
        )
        == 0
    )
    rows = tables.read_metrics_csv(wide / "metrics.csv")
    assert sorted(r["controller"] for r in rows) == ["pi", "smc"]
    assert "| pi " in (wide / "tables" / "square.md").read_text()


def test_corrupt_cache_entry_is_named_and_recomputed(small_suite, capsys):
    out, argv = small_suite
    entry = next((out / "cache").glob("*.json"))
    good = json.loads(entry.read_text())
    entry.write_text(entry.read_text()[:40])
    assert suite.main([*argv, "--workers", "1"]) == 0
    err = capsys.readouterr().err
    assert f"cache entry {entry} is corrupt" in err and "1 to run" in err
    assert json.loads(entry.read_text())["pos_rmse"] == pytest.approx(good["pos_rmse"], rel=1e-9)


@pytest.mark.slow
def test_stale_cache_entry_is_recomputed(small_suite, capsys):
    out, argv = small_suite
    entry = next((out / "cache").glob("*.json"))
    row = json.loads(entry.read_text())
    entry.write_text(json.dumps({**row, "fingerprint": "other-code", "pos_rmse": 99.0}))
    assert suite.main([*argv, "--workers", "1"]) == 0
    err = capsys.readouterr().err
    assert "1 cached run(s) were computed by other code" in err
    assert json.loads(entry.read_text())["pos_rmse"] == pytest.approx(row["pos_rmse"])


def _copy_suite(source: Path, target: Path) -> Path:
    """A copy of a suite folder's record and cache (a folder the suite wrote)."""
    (target / "cache").mkdir(parents=True)
    (target / "suite.json").write_text((source / "suite.json").read_text())
    for path in (source / "cache").glob("*.json"):
        (target / "cache" / path.name).write_text(path.read_text())
    return target


def test_suite_force_clears_the_files_its_record_lists_only(small_suite, tmp_path):
    out, argv = small_suite
    folder = _copy_suite(out, tmp_path / "forced")
    (folder / "traces" / "old__variant").mkdir(parents=True)
    (folder / "traces" / "old__variant" / "nmpc_seed3.csv").write_text("the user's")
    (folder / "notes.txt").write_text("mine")
    forced = ["--quick", "--tests", "square", "--controllers", "smc", "--output", str(folder)]
    assert suite.main([*forced, "--workers", "1", "--force"]) == 0
    assert (folder / "notes.txt").read_text() == "mine"
    assert (folder / "traces" / "old__variant" / "nmpc_seed3.csv").read_text() == "the user's"
    assert [p.name for p in (folder / "cache").iterdir()] == ["square__nominal__smc__seed0.json"]


def test_suite_force_without_a_record_refuses_and_names_the_files(tmp_path, capsys):
    folder = tmp_path / "mine"
    (folder / "figures").mkdir(parents=True)
    (folder / "tables").mkdir()
    files = {"metrics.csv": "m", "figures/a.png": "png", "tables/b.md": "t", "params.yaml": "p"}
    for name, text in files.items():
        (folder / name).write_text(text)
    argv = ["--quick", "--tests", "square", "--controllers", "pi", "--output", str(folder)]
    assert suite.main([*argv, "--force"]) == 2
    err = capsys.readouterr().err
    assert "figures/a.png, metrics.csv, tables/b.md" in err and "no suite.json" in err
    assert {name: (folder / name).read_text() for name in files} == files
    assert not (folder / "cache").exists()


@pytest.mark.slow
def test_a_copied_cache_entry_counts_once(small_suite, tmp_path, capsys):
    """A cache entry copied under another name is the same run: read only if suite.json
    lists it, and counted by its content, so the table shows n = 1."""
    out, argv = small_suite
    folder = _copy_suite(out, tmp_path / "copied")
    (entry,) = (folder / "cache").glob("*.json")
    (folder / "cache" / "copy.json").write_text(entry.read_text())
    copied = [*argv[:-1], str(folder), "--workers", "1"]
    assert suite.main(copied) == 0
    assert "ignoring 1 file(s)" in capsys.readouterr().err
    assert len(tables.read_metrics_csv(folder / "metrics.csv")) == 1
    record = json.loads((folder / "suite.json").read_text())
    record["files"].append("cache/copy.json")  # listed too: still one run
    (folder / "suite.json").write_text(json.dumps(record))
    assert suite.main(copied) == 0
    assert "1 runs: 1 cached, 0 to run" in capsys.readouterr().err
    assert len(tables.read_metrics_csv(folder / "metrics.csv")) == 1
    assert "| pi " in (folder / "tables" / "square.md").read_text()


@pytest.mark.parametrize(
    "change, reason",
    [
        ({"pos_rmse": [0.1, 0.2]}, "metric 'pos_rmse' is [0.1, 0.2], not a number"),
        # the other two shapes in the slow tier: the same code path, about 5 s each
        pytest.param({"seed": "0"}, "'seed' missing or not int", marks=pytest.mark.slow),
        pytest.param({"extra": {"a": 1}}, "'extra' is a dict", marks=pytest.mark.slow),
    ],
)
def test_a_cache_entry_of_the_wrong_shape_is_named_and_recomputed(
    small_suite, tmp_path, capsys, change, reason
):
    out, argv = small_suite
    folder = _copy_suite(out, tmp_path / "shape")
    (entry,) = (folder / "cache").glob("*.json")
    good = json.loads(entry.read_text())
    entry.write_text(json.dumps({**good, **change}))
    assert suite.main([*argv[:-1], str(folder), "--workers", "1"]) == 0
    err = capsys.readouterr().err
    assert f"cache entry {entry} is corrupt" in err and reason in err and "1 to run" in err
    assert json.loads(entry.read_text())["pos_rmse"] == pytest.approx(good["pos_rmse"], rel=1e-9)


def test_suite_report_paths_are_checked_before_any_run(small_suite, tmp_path, capsys):
    _, argv = small_suite
    out = tmp_path / "new"
    run = [*argv[:-1], str(out), "--workers", "1"]
    (tmp_path / "taken").mkdir()
    cases = [
        (["--report", str(tmp_path / "taken"), "--force"], "is a folder; give a file name"),
        (["--report", str(out / "metrics.csv")], "would replace a file the suite writes"),
        (["--report", str(out / "tables" / "r.md")], "would replace a file the suite writes"),
        (["--report", str(tmp_path / "file" / "r.md")], "is not a folder"),
    ]
    (tmp_path / "file").write_text("")
    if Path("/proc/self").is_dir():  # read-only even for root
        cases.append((["--report", "/proc/ssmr-report/results.md"], "cannot write to --report"))
    for extra, message in cases:
        assert suite.main([*run, *extra]) == 2
        assert message in capsys.readouterr().err, extra
        assert not out.exists()  # refused before any run


def test_a_second_suite_on_one_folder_is_refused(small_suite, tmp_path, capsys):
    from harness.store import FolderLock

    out, argv = small_suite
    with FolderLock(out, "python -m scenarios.suite --quick (the first)"):
        assert suite.main([*argv, "--workers", "1"]) == 2
    err = capsys.readouterr().err
    assert f"pid {os.getpid()}" in err and "(the first)" in err


def test_suite_keeps_a_report_it_did_not_write(small_suite, tmp_path, capsys):
    _, argv = small_suite
    readme = tmp_path / "README.md"
    readme.write_text("# my project\n")
    assert suite.main([*argv, "--report", str(readme)]) == 2
    assert "was not written by the suite" in capsys.readouterr().err
    assert readme.read_text() == "# my project\n"


# ---- item 5: bounds checked before any work ------------------------------------------

CLI_BOUNDS = [
    (["--seeds", "1000000000"], "--seeds must be at least 1 and at most 10000, got 1000000000"),
    (["--duration", "1e9"], "up to 7200, got 1000000000.0"),
    (["--duration", "inf"], "up to 7200, got inf"),
    (["--duration", "nan"], "got nan"),
    (["--settle-time", "nan"], "--settle-time must be a finite time >= 0 s, got nan"),
    (["--settle-time", "inf"], "got inf"),
    (["--settle-time", "333.3"], "at most the last sample time (333.2 s of the 333.3"),
    (["--duration", "20", "--settle-time", "20"], "(19.9 s of the 20-s run)"),
    (["--beta-scale", "1e-9"], "--beta-scale must be in [0.25, 4], got 1e-09"),
    (["--beta-scale", "1e9"], "--beta-scale must be in [0.25, 4], got 1000000000.0"),
]


@pytest.mark.parametrize("args, message", CLI_BOUNDS)
def test_cli_bounds(args, message, tmp_path, capsys):
    code = square.main(["--controller", "pi", *args, "--output", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and message in err and "Traceback" not in err, err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "speed, message",
    [("inf", "--speed must be > 0 m/s, got inf"), ("1e9", "must be in (0, 1] m/s")],
)
def test_speed_bounds(speed, message, tmp_path, capsys):
    code = mine.main(["--controller", "pi", "--speed", speed, "--output", str(tmp_path / "o")])
    assert code == 2 and message in capsys.readouterr().err


def test_suite_seed_bound(tmp_path, capsys):
    code = suite.main(["--quick", "--seeds", "1000000000", "--output", str(tmp_path / "o")])
    assert code == 2 and "at most 10000, got 1000000000" in capsys.readouterr().err


def _csv(tmp_path, data: bytes) -> Path:
    path = tmp_path / "wp.csv"
    path.write_bytes(data)
    return path


def test_waypoint_csv_with_a_bom_reads_like_without(tmp_path):
    text = b"x,y\n0,0\n4,0\n4,3\n"
    plain = WaypointPath.from_csv(_csv(tmp_path, text), speed=0.3)
    bom = WaypointPath.from_csv(_csv(tmp_path, b"\xef\xbb\xbf" + text), speed=0.3)
    assert bom.duration == plain.duration and (bom.points == plain.points).all()


@pytest.mark.parametrize(
    "data, message",
    [
        (b"x,y,x\n0,0,9\n4,0,9\n", "column(s) ['x'] more than once"),
        (b"x,y\n0," + b"1" * 200_000 + b"\n4,0\n", "field larger than field limit"),
    ],
)
def test_waypoint_csv_refusals(data, message, tmp_path):
    with pytest.raises(ValueError, match=re.escape(message)):
        WaypointPath.from_csv(_csv(tmp_path, data), speed=0.3)


CONSTRUCTORS = [
    (lambda: Plant("ekf"), TypeError, "Plant takes a PlantConfig"),
    (lambda: ModelParams(x_c=0), ValueError, r"0.01 <= \|x_c\| <= 1.0 m .*got 0"),
    (lambda: ModelParams(x_c="0.1"), ValueError, "x_c must be a number"),
    (lambda: ModelParams(beta=(1, 1, 0, 1, 0, math.nan)), ValueError, "b6 must be finite"),
    (lambda: registry.make("pi", gain=-5), ValueError, "PI gain must be a positive.*-5"),
    (lambda: registry.make("pi", gain=math.nan), ValueError, "PI gain must be finite, got nan"),
    (lambda: registry.make("smc", boundary_layer=0), ValueError, "SMC boundary_layer"),
    (
        lambda: SlipPatch(rolling_resistance=1e6),
        ValueError,
        r"rolling_resistance .* must be in \[0, 2\] m/s\^2, got 1000000.0",
    ),
    (lambda: SlipPatch(slip_ratio=True), ValueError, "slip_ratio .* must be a number"),
    (lambda: SensorSpec(rate_hz=1e6), ValueError, r"sensor rate must be in \(0, 1000\] Hz"),
    (lambda: SensorSpec(outlier_prob=math.nan), ValueError, "outlier_prob must be finite"),
    (lambda: PlantConfig(params="pioneer"), ValueError, "params must be a ModelParams"),
]


@pytest.mark.parametrize("build, error, message", CONSTRUCTORS)
def test_public_constructors_check_types_and_ranges(build, error, message):
    with pytest.raises(error, match=message):
        build()


def test_values_inside_the_bounds_still_run():
    """The bounds' edges are usable: the plant steps finitely at each of them."""
    patch = SlipPatch(rolling_resistance=2.0, unevenness=2.0, unevenness_bandwidth=50.0)
    from plant.sensors import SensorConfig
    from plant.terrain import Terrain

    config = PlantConfig(
        params=ModelParams(x_c=0.01).scaled(0.25),
        terrain=Terrain(patch),
        sensors=SensorConfig(position=SensorSpec(1000.0, 0.05)),
    )
    plant = Plant(config)
    out = plant.reset(0, [0, 0, 0, 0, 0])
    for _ in range(20):
        out = plant.step([0.5, 0.3])
    assert all(math.isfinite(v) for v in out.state)
    assert 90 <= sum(m.sensor == "position" for m in out.measurements) <= 110


def _reciprocal(x: float) -> float:
    return 1.0 / x


def test_a_failed_local_map_restores_the_ctrl_c_handler():
    """The pool's cleanup ignores a second Ctrl-C; afterwards this process (and every child
    it starts, which inherits an ignored SIGINT) must take Ctrl-C again."""
    from harness.executors import LocalBackend

    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(ZeroDivisionError):
        list(LocalBackend(1).map_unordered(_reciprocal, [0.0]))
    assert signal.getsignal(signal.SIGINT) is before


#: Runs one short episode of each named controller in a fresh interpreter and prints the
#: file of every ``learning`` module that was imported.
_IMPORTS_OF_A_RUN = """
import sys
from controllers import registry
from plant.interface import PlantConfig
from scenarios.experiment import Experiment, run_one
from sim.references import Lemniscate

short = Experiment("check", Lemniscate(), PlantConfig(), duration=0.5, settle_time=0.0)
for name in sys.argv[1:]:
    run_one(registry.make(name), short, 0)
for name, module in sorted(sys.modules.items()):
    if name.split(".")[0] == "learning" and getattr(module, "__file__", None):
        print(module.__file__)
"""


def test_the_learned_fingerprint_covers_every_learning_module_a_run_imports():
    """An MLP, a privileged MLP, the off-policy and the PPO LSTM, a distilled student: each
    module of ``learning`` their runs import lies under LEARNED_SOURCES, and the training
    side (the trainer, the commands, the configs) is not imported."""
    agents = ["td3", "ppo_paths", "td3_lstm_paths", "ppo_lstm_paths", "nmpc_distilled_lstm"]
    done = subprocess.run(
        [sys.executable, "-c", _IMPORTS_OF_A_RUN, *agents],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        cwd=ROOT,
        check=True,
    )
    imported = [Path(line).resolve() for line in done.stdout.split()]
    assert len(imported) > 10
    sources = [ROOT / s for s in LEARNED_SOURCES]
    outside = [p for p in imported if not any(p == s or s in p.parents for s in sources)]
    assert outside == []
    assert not any("training" in p.relative_to(ROOT).parts for p in imported)
