"""Tuning, sweeps and executors: a 3-trial tune writes a loadable best config, two tuners on
one journal share a study without losing a trial while two studies on one --out keep their
own folders, the suite on a local Ray head gives the local executor's metrics and caches, a
dead Ray address fails in one line (and Ctrl-C ends the wait), a killed sweep resumes
without retraining what finished and continues an unfinished training from its checkpoint
and replay buffer, and a second sweep on the same folder is refused."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from harness.commands import UsageError
from harness.executors import RAY_MISSING, LocalBackend, make_backend, wait_for_address
from harness.store import MAX_SEEDS
from learning.config import load_run_config
from learning.training import sweep, tune
from scenarios import suite
from tests.conftest import TINY_TRAIN, write_tiny_config

ROOT = Path(__file__).resolve().parents[1]
SPACE = {
    "params": {
        "algorithm.actor_learning_rate": {
            "type": "float",
            "low": 1.0e-4,
            "high": 3.0e-3,
            "log": True,
        },
        "algorithm.gamma": {"type": "categorical", "choices": [0.9, 0.95]},
        "algorithm.batch_size": {"type": "int", "low": 16, "high": 64},
    }
}
#: Columns that time the run (wall clock, controller step time), not its outcome.
TIMING = {"wall_s", "step_ms_median", "step_ms_p95"}


@pytest.fixture
def tiny(tmp_path):
    """The tiny td3 config (in a folder of its own) and a search space, as ``(config, space)``."""
    (tmp_path / "space.yaml").write_text(yaml.safe_dump(SPACE))
    return write_tiny_config(tmp_path / "configs", "td3"), tmp_path / "space.yaml"


def _tune_args(config, space, out, *extra):
    return ["--agent", "td3", "--config", str(config), "--search", str(space)] + [
        "--out",
        str(out),
        *extra,
    ]


def _read_trials(out: Path) -> list[dict]:
    with (out / "trials.csv").open(newline="") as file:
        return list(csv.DictReader(file))


@pytest.mark.slow  # three tiny trainings in Optuna (16 s)
def test_three_trial_tune_writes_a_loadable_best_config(tiny, tmp_path):
    config, space = tiny
    assert tune.main(_tune_args(config, space, tmp_path, "--trials", "3", "--pruner", "none")) == 0
    out = tmp_path / "tune-td3"  # <out>/<study name>
    rows = _read_trials(out)
    assert [r["state"] for r in rows] == ["COMPLETE"] * 3
    best_row = min(rows, key=lambda r: float(r["value"]))
    best = load_run_config(out / "best.yaml")  # what learning.train --config reads
    assert best.algorithm.actor_learning_rate == pytest.approx(
        float(best_row["algorithm.actor_learning_rate"])
    )
    assert best.algorithm.batch_size == int(best_row["algorithm.batch_size"])
    assert best.algorithm.gamma == float(best_row["algorithm.gamma"])
    assert 16 <= best.algorithm.batch_size <= 64 and best.algorithm.gamma in (0.9, 0.95)
    assert best.train.total_steps == TINY_TRAIN["total_steps"]
    # the objective is the worst seed and scenario of the trial's own final evaluation
    manifest = json.loads((Path(best_row["folder"]) / "manifest.json").read_text())
    worst = manifest["evaluation"]["worst"]
    assert float(best_row["value"]) == pytest.approx(max(worst["lemniscate"], worst["square"]))
    assert (out / "history.png").stat().st_size > 0


@pytest.mark.slow
def test_two_tuners_on_one_journal_share_the_study(tiny, tmp_path):
    import optuna

    config, space = tiny
    out = tmp_path / "shared"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "learning.tune"]
            + _tune_args(config, space, out, "--trials", "2", "--seed", str(seed))
            + ["--steps", "128"],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        for seed in (1, 2)
    ]
    for proc in procs:
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err[-2000:]
    storage = optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(str(out / "tune-td3" / "journal.log"))
    )
    trials = optuna.load_study(study_name="tune-td3", storage=storage).trials
    assert sorted(t.number for t in trials) == [0, 1, 2, 3]
    finished = {optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED}
    assert all(t.state in finished for t in trials)
    assert len({t.user_attrs["folder"] for t in trials}) == 4


@pytest.mark.slow
def test_two_studies_on_one_out_keep_their_own_trials_and_best_config(tiny, tmp_path):
    config, space = tiny
    for name in ("study-a", "study-b"):
        argv = _tune_args(config, space, tmp_path, "--trials", "1", "--steps", "128")
        assert tune.main([*argv, "--study-name", name, "--pruner", "none"]) == 0
    folders = {}
    for name in ("study-a", "study-b"):  # read after both ran: study-b left study-a's alone
        (row,) = _read_trials(tmp_path / name)
        assert (
            row["state"] == "COMPLETE" and Path(row["folder"]).parent == tmp_path / name / "trials"
        )
        best = (tmp_path / name / "best.yaml").read_text()
        assert f"best of study {name!r}: trial 0" in best
        manifest = json.loads((Path(row["folder"]) / "manifest.json").read_text())
        # the trial that wrote best.yaml is this study's own, trained once in its own folder
        assert yaml.safe_load(best) == manifest["config"]
        assert manifest["commands"] == ["python -m learning.tune (trial 0)"]
        folders[name] = row["folder"]
    assert folders["study-a"] != folders["study-b"]


def test_search_space_errors_name_the_path(tiny, tmp_path, capsys):
    config, _ = tiny
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"params": {"algorithm.gama": {"type": "float"}}}))
    assert tune.main(_tune_args(config, bad, tmp_path / "o")) == 2
    assert "algorithm.gama: no such field" in capsys.readouterr().err


@pytest.fixture(scope="module")
def ray_head():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


QUICK_FEW = ["--quick", "--tests", "lemniscate,square", "--controllers", "pi,smc"]


def _cache(out: Path) -> dict[str, dict]:
    return {p.stem: json.loads(p.read_text()) for p in sorted((out / "cache").glob("*.json"))}


def _outcome(row: dict) -> dict:
    return {k: v for k, v in row.items() if k not in TIMING}


@pytest.mark.slow
def test_ray_backend_gives_the_local_metrics_and_caches(ray_head, tmp_path, capsys):
    local, remote = tmp_path / "local", tmp_path / "ray"
    assert suite.main([*QUICK_FEW, "--output", str(local), "--workers", "2"]) == 0
    assert suite.main([*QUICK_FEW, "--output", str(remote), "--executor", "ray"]) == 0
    a, b = _cache(local), _cache(remote)
    assert len(a) == 4 and a.keys() == b.keys()
    for key in a:
        assert _outcome(a[key]) == _outcome(b[key]), key
    # a suite started on Ray resumes on the local backend and recomputes only what is missing
    (remote / "cache" / f"{sorted(b)[0]}.json").unlink()
    capsys.readouterr()
    assert suite.main([*QUICK_FEW, "--output", str(remote)]) == 0
    assert "4 runs: 3 cached, 1 to run" in capsys.readouterr().err
    assert _outcome(_cache(remote)[sorted(b)[0]]) == _outcome(a[sorted(b)[0]])


def test_missing_ray_names_the_extra(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    with pytest.raises(UsageError, match=r"\.\[cluster\]"):
        make_backend("ray", 1)
    assert suite.main([*QUICK_FEW, "--output", str(tmp_path / "o"), "--backend", "ray"]) == 2
    assert RAY_MISSING in capsys.readouterr().err


def test_missing_optuna_names_the_extra(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "optuna", None)
    assert tune.main(["--agent", "td3"]) == 2
    assert '".[tune]"' in capsys.readouterr().err


def test_address_needs_the_ray_backend():
    with pytest.raises(UsageError, match="--address applies only to --executor ray"):
        make_backend("local", 2, "ray://head:10001")


def test_executor_is_the_option_and_backend_its_hidden_alias(capsys):
    assert suite.parse_args(["--backend", "ray"]).executor == "ray"
    assert sweep.parse_args(["--agents", "td3", "--executor", "ray"]).executor == "ray"
    assert suite.parse_args([]).executor == "local"
    with pytest.raises(SystemExit):
        suite.parse_args(["--help"])
    text = capsys.readouterr().out
    assert "--executor {local,ray}" in text and "--connect-timeout S" in text
    assert "--backend" not in text


def test_a_dead_ray_address_fails_in_one_line_before_any_run(tmp_path, capsys):
    pytest.importorskip("ray")
    with pytest.raises(UsageError, match=r"no Ray cluster answered at 127\.0\.0\.1:1 within 1 s"):
        make_backend("ray", 1, "127.0.0.1:1", connect_timeout=1)
    out = tmp_path / "o"
    argv = [*QUICK_FEW, "--output", str(out), "--executor", "ray", "--address", "127.0.0.1:1"]
    assert suite.main([*argv, "--connect-timeout", "1"]) == 2
    err = capsys.readouterr().err
    assert "127.0.0.1:1" in err and "ray status" in err and "Traceback" not in err
    assert not out.exists()
    with pytest.raises(UsageError, match="not HOST:PORT"):
        wait_for_address("head-without-port", 1)
    with pytest.raises(UsageError, match="--connect-timeout must be a positive"):
        make_backend("ray", 1, "127.0.0.1:1", connect_timeout=0)


def test_ctrl_c_ends_the_wait_for_a_ray_address(tmp_path, monkeypatch, capsys):
    code = (
        "from harness.executors import wait_for_address; print('waiting', flush=True); "
        "wait_for_address('127.0.0.1:1', 120)"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    assert proc.stdout.readline().strip() == "waiting"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)  # long before the 120-s connection timeout
    assert proc.returncode != 0 and "KeyboardInterrupt" in err
    # the commands turn that Ctrl-C into exit status 130, before any run
    pytest.importorskip("ray")

    def interrupted(address, timeout):
        raise KeyboardInterrupt

    monkeypatch.setattr("harness.executors.wait_for_address", interrupted)
    argv = ["--output", str(tmp_path / "o"), "--executor", "ray", "--address", "127.0.0.1:1"]
    assert suite.main([*QUICK_FEW, *argv]) == 130
    assert "interrupted before any run" in capsys.readouterr().err
    assert sweep.main(["--agents", "td3", "--out", str(tmp_path / "s"), *argv[2:]]) == 130


def _threads(_) -> tuple[int, int]:
    """Worker: (most threads of any BLAS/OpenMP pool, torch threads) in this process."""
    import torch
    from threadpoolctl import threadpool_info

    return max(pool["num_threads"] for pool in threadpool_info()), torch.get_num_threads()


def test_workers_sharing_the_machine_run_one_thread_each():
    assert list(LocalBackend(2).map_unordered(_threads, [0, 1])) == [(1, 1), (1, 1)]


def _manifest(folder: Path) -> dict:
    path = folder / "manifest.json"
    return json.loads(path.read_text()) if path.is_file() else {}


@pytest.mark.slow
def test_killed_sweep_resumes_without_retraining_finished_runs(tiny, tmp_path, capsys):
    config, _ = tiny
    out = tmp_path / "sweep"
    argv = ["--agents", "td3", "--seeds", "0-1", "--configs", str(config.parent)]
    argv += ["--out", str(out), "--workers", "1"]
    runs = sweep.plan(sweep.parse_args(argv))
    first = Path(runs[0].out)
    proc = subprocess.Popen(
        [sys.executable, "-m", "learning.sweep", *argv],
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # its own process group: the pool's worker dies with it
    )
    deadline = time.monotonic() + 300
    while not any(_manifest(Path(r.out)).get("status") == "complete" for r in runs):
        assert proc.poll() is None and time.monotonic() < deadline, "sweep ended early"
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = next(r for r in runs if _manifest(Path(r.out)).get("status") == "complete")
    first = Path(done.out)
    model_time = (first / "model.zip").stat().st_mtime_ns
    commands = _manifest(first)["commands"]
    capsys.readouterr()
    assert sweep.main(argv) == 0
    assert "2 runs: 1 finished, 1 to train" in capsys.readouterr().err
    assert (first / "model.zip").stat().st_mtime_ns == model_time
    assert _manifest(first)["commands"] == commands
    with (out / "sweep.csv").open(newline="") as file:
        rows = list(csv.DictReader(file))
    assert [(r["seed"], r["status"]) for r in rows] == [("0", "complete"), ("1", "complete")]
    assert all(float(r["lemniscate_worst_pos_rmse"]) > 0 for r in rows)


@pytest.mark.slow  # a real kill -9 of a 1536-step training, and its rerun: about 20 s
def test_a_killed_training_continues_from_its_checkpoint_and_replay_buffer(tmp_path, capsys):
    """kill -9 of a sweep in the middle of a 1536-step training, after its first checkpoint
    (512 steps): the rerun resumes it from that checkpoint with the replay buffer it had
    collected and trains only the rest. While the
    first sweep runs, a second one on the same folder is refused, naming it."""
    configs = tmp_path / "configs"
    path = write_tiny_config(configs, "td3", total_steps=1536, eval_freq=512)
    longer = yaml.safe_load(path.read_text())
    longer["algorithm"]["buffer_size"] = 5000
    path.write_text(yaml.safe_dump(longer))
    argv = ["--agents", "td3", "--seeds", "0", "--configs", str(configs)]
    argv += ["--out", str(tmp_path / "sweep"), "--workers", "1"]
    (run,) = sweep.plan(sweep.parse_args(argv))
    folder = Path(run.out)
    proc = subprocess.Popen(
        [sys.executable, "-m", "learning.sweep", *argv],
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # its own process group: the pool's worker dies with it
    )
    try:
        deadline = time.monotonic() + 300
        while _manifest(folder).get("status") != "running":
            assert proc.poll() is None and time.monotonic() < deadline, "sweep ended early"
            time.sleep(0.05)
        assert sweep.main(argv) == 2
        err = capsys.readouterr().err
        assert f"pid {proc.pid}" in err and "learning.sweep --agents td3" in err
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    _wait_for_group_to_end(proc.pid)  # its worker too: it shares the folder's lock
    killed = _manifest(folder)
    assert killed["status"] == "running" and killed["steps"] in (512, 1024)
    assert sweep.main(argv) == 0
    assert f"{run.name}: resumed, exit 0" in capsys.readouterr().err
    manifest = _manifest(folder)
    assert manifest["status"] == "complete" and manifest["steps"] == 1536
    assert manifest["run_id"] == killed["run_id"]
    # SB3 calls the evaluation callback after a step and before storing its transition, so
    # the buffer saved at step N holds N - 1 transitions (one env)
    resumed = {"steps": killed["steps"], "replay_buffer": killed["steps"] - 1}
    assert manifest["resumes"] == [resumed]
    assert manifest["commands"][1] == f"python -m learning.train --resume {folder}"
    with (folder / "evaluations.csv").open(newline="") as file:
        steps = [int(row["steps"]) for row in csv.DictReader(file)]
    assert steps == sorted(set(steps)) and steps[-1] == 1536  # continued, not restarted


def _wait_for_group_to_end(group: int, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            os.killpg(group, 0)
        except ProcessLookupError:
            return
        time.sleep(0.05)
    raise AssertionError(f"process group {group} still alive {timeout} s after SIGKILL")


@pytest.mark.slow  # a sweep process and its workers (19 s)
def test_a_sweep_in_the_background_stops_on_kill_and_its_workers_exit(tiny, tmp_path):
    """Started with Ctrl-C ignored (a script's ``&``), a sweep takes SIGTERM as Ctrl-C: its
    pool's workers end (the training in a worker does not take the pool's SIGTERM as its
    own Ctrl-C and go on), it says how to resume, exit status 130, no traceback."""
    config, _ = tiny
    out = tmp_path / "sweep"
    argv = ["--agents", "td3", "--seeds", "0-3", "--configs", str(config.parent)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "learning.sweep", *argv, "--out", str(out), "--workers", "2"],
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    deadline = time.monotonic() + 120
    while len(list((out / "work").glob("*"))) < 2:  # both workers are training
        assert proc.poll() is None and time.monotonic() < deadline, "sweep ended early"
        time.sleep(0.1)
    workers = [
        int(p) for p in Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
    ]
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted: workers stopped" in err and "Traceback" not in err
    time.sleep(1.0)
    assert not [pid for pid in workers if Path(f"/proc/{pid}").exists()]


def test_sweep_folders_are_keyed_by_the_config_hash():
    base = ["--agents", "td3", "--seeds", "0-2,5"]  # the shipped config
    runs = sweep.plan(sweep.parse_args(base))
    assert [r.seed for r in runs] == [0, 1, 2, 5]
    assert len({r.hash for r in runs}) == 4  # the seed is part of the config
    again = sweep.plan(sweep.parse_args(base))
    assert [r.hash for r in again] == [r.hash for r in runs]
    longer = sweep.plan(sweep.parse_args([*base, "--steps", "512"]))
    assert not {r.hash for r in longer} & {r.hash for r in runs}
    both = sweep.plan(sweep.parse_args([*base, "--distribution", "flat,randomized"]))
    assert [r.distribution for r in both] == ["flat"] * 4 + ["randomized"] * 4
    assert [r.hash for r in both[4:]] == [r.hash for r in runs]  # the shipped config's
    assert not {r.hash for r in both[:4]} & {r.hash for r in runs}


@pytest.mark.parametrize(
    "args, message",
    [
        (["--agents", "td4"], "unknown agent"),
        (["--agents", "td3", "--seeds", "a-b"], "not N or N-M"),
        (["--agents", "td3", "--seeds", "3-1"], "empty range"),
        (["--agents", "td3", "--seeds", "0-100000"], f"names 100001 seeds; at most {MAX_SEEDS}"),
        (["--agents", "td3", "--distribution", "moon"], "unknown randomization"),
    ],
)
def test_sweep_bad_input(args, message, tmp_path, capsys):
    assert sweep.main([*args, "--out", str(tmp_path / "o")]) == 2
    assert message in capsys.readouterr().err


def test_evaluations_report_the_worst_scenario_and_prune():
    import optuna

    study = optuna.create_study(pruner=optuna.pruners.ThresholdPruner(upper=1.0))
    trial = study.ask()
    tune.report_evaluation(
        trial, {"steps": 128, "lemniscate_pos_rmse": 0.4, "square_pos_rmse": 0.9}
    )
    with pytest.raises(optuna.TrialPruned, match="256 steps"):
        tune.report_evaluation(
            trial, {"steps": 256, "lemniscate_pos_rmse": 1.5, "square_pos_rmse": 0.2}
        )
    assert study.trials[0].intermediate_values == {128: 0.9, 256: 1.5}
