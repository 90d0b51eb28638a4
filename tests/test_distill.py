"""DAgger distillation of the adaptive NMPC (``python -m learning.distill``).

The runs here are tiny (2 rounds of 2 episodes of 3 s on flat ground: 60 labelled states a
round) and check the procedure, not the quality of the students: the aggregate datasets,
the beta schedule, the fit, resuming after an interrupt, the run folder's manifest, hashes
and ONNX export, and the command's errors.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from learning.algos import distilled, table
from learning.algos.distilled import (
    STUDENTS,
    DistillConfig,
    DistilledStudent,
    beta,
    fit,
    history_windows,
)
from learning.algos.recurrent.history import empty_state, push
from learning.deploy.controller import LearnedController
from learning.deploy.integrity import sha256_file, verify, verify_export
from learning.training.distill import FIELDS, aggregate, load_samples, main, round_folder

ROOT = Path(__file__).resolve().parents[1]
#: Two 3-s episodes a round; a final evaluation of one 12-s run per reference.
EVALUATION = {"final_seeds": [0], "lemniscate_duration": 12.0, "square_duration": 12.0}
TINY = {
    "agent": "td3",
    "seed": 3,
    "env": {"episode_length": 3.0},
    "train": {**EVALUATION, "check_duration": 12.0},
}
RUN = ["--teacher", "nmpc_adaptive", "--rounds", "2", "--episodes", "2"]


@pytest.fixture(autouse=True, scope="module")
def distilled_agents():
    """Resolve the distilled agents' names to :mod:`learning.algos.distilled` where the
    agent table does not list them yet (a no-op once it does)."""
    names = tuple(STUDENTS.values())
    if names[0] in table.AGENTS:
        yield
        return
    patch = pytest.MonkeyPatch()
    original = table.spec_module
    patch.setattr(table, "AGENTS", (*table.AGENTS, *names))
    patch.setattr(
        table, "spec_module", lambda name: distilled.__name__ if name in names else original(name)
    )
    yield
    patch.undo()


def distil(folder: Path, student: str, *extra: str) -> int:
    config = folder.parent / "tiny.yaml"
    config.write_text(yaml.safe_dump(TINY))
    return main([*RUN, "--student", student, "--config", str(config), "--out", str(folder), *extra])


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One uninterrupted tiny run of the LSTM student (the MLP's is a slow test)."""
    folder = tmp_path_factory.mktemp("lstm") / "run"
    assert distil(folder, "lstm") == 0
    return folder


def manifest_of(folder: Path) -> dict:
    import json

    return json.loads((folder / "manifest.json").read_text())


def test_beta_schedule_starts_with_the_teacher_and_decays_geometrically():
    assert beta(0, 0.5) == 1.0
    assert [beta(k, 0.5) for k in (1, 2, 3)] == [0.5, 0.25, 0.125]
    assert beta(1, 0.0) == 0.0  # p = 0: plain DAgger after round 0
    with pytest.raises(ValueError, match="round index"):
        beta(-1, 0.5)
    with pytest.raises(ValueError, match="beta_decay"):
        DistillConfig(beta_decay=1.0)


def test_history_windows_are_the_windows_push_builds_step_by_step():
    """The training windows of a dataset equal, sample for sample, what the deployed
    policy's :func:`push` holds (an independent construction), across an episode boundary
    and a full window that drops its oldest step."""
    rng = np.random.default_rng(0)
    steps = np.concatenate([np.arange(5), np.arange(7)])  # two episodes of 5 and 7 steps
    obs = rng.uniform(-1, 1, (12, 3)).astype(np.float32)
    actions = rng.uniform(-1, 1, (12, 2)).astype(np.float32)
    prev = np.where((steps == 0)[:, None], 0.0, np.roll(actions, 1, axis=0)).astype(np.float32)
    windows, lengths = history_windows(obs, prev, steps, window=4)
    state = empty_state(1, 4, 3, 2)
    for i in range(12):
        state = push(state, obs[i : i + 1], np.array([steps[i] == 0]))
        np.testing.assert_array_equal(windows[i], state.steps[0])
        assert lengths[i] == state.lengths[0]
        state = state._replace(last_action=actions[i : i + 1])


@pytest.mark.slow  # the tiny distillation (its teacher's NMPC compiles): about 56 s
def test_round_k_holds_exactly_the_samples_of_rounds_0_to_k(run):
    rounds = manifest_of(run)["rounds"]
    assert [r["round"] for r in rounds] == [0, 1]
    assert rounds[0]["beta"] == 1.0 and rounds[0]["teacher_share"] == 1.0
    assert rounds[1]["beta"] == 0.5 and 0.0 < rounds[1]["teacher_share"] < 1.0
    for k in range(2):
        own = [load_samples(round_folder(run, j) / "samples.npz") for j in range(k + 1)]
        data = aggregate(run, k)
        counts = [r["samples"] for r in rounds[: k + 1]]
        assert len(data["label"]) == sum(counts) == rounds[k]["aggregate_samples"]
        for name in FIELDS:
            np.testing.assert_array_equal(data[name], np.concatenate([o[name] for o in own]))
        assert [int(np.sum(data["round"] == j)) for j in range(k + 1)] == counts
        assert set(np.unique(data["round"])) == set(range(k + 1))
    episodes = aggregate(run, 1)["episode"]
    assert np.array_equal(np.unique(episodes), np.arange(4))  # numbered across rounds


@pytest.mark.slow  # the tiny distillation (its teacher's NMPC compiles): about 56 s
def test_the_student_fits_the_teacher_on_its_training_states(run):
    """On the run's 120 teacher-labelled states (18 entries each) the MLP student must fit
    the labels to a mean absolute error below 0.02 (normalised: 0.02 m/s and 0.04 rad/s, a
    twenty-fifth of the NMPC's largest change of u_v in one period), under a fifth of the
    labels' mean deviation from their mean, so no constant action passes."""
    data = aggregate(run, 1)
    labels = data["label"]
    spread = np.mean(np.abs(labels - labels.mean(axis=0)))
    assert 0.02 < 0.2 * spread  # the labels vary: the bound is a real fit
    config = DistillConfig(epochs=400, batch_size=128, learning_rate=1e-2)
    torch.manual_seed(0)
    student = DistilledStudent(STUDENTS["mlp"], data["obs"].shape[1], config)
    result = fit(student, data, seed=0)
    predicted, _ = student.predict(data["obs"])
    mae = float(np.mean(np.abs(predicted - labels)))
    assert mae == pytest.approx(result["mae"], abs=1e-6)
    assert mae < 0.02


def check_run_folder(folder: Path, student: str) -> None:
    """The run's manifest, hashes and export, and the export's actions equal torch's."""
    manifest = manifest_of(folder)
    assert manifest["agent"] == STUDENTS[student] and manifest["status"] == "complete"
    assert manifest["labelled_states"] == sum(r["samples"] for r in manifest["rounds"]) == 120
    evaluation, check = manifest["evaluation"], manifest["check"]  # the agents' records
    assert evaluation["seeds"] == [0] and evaluation["durations_s"] == {
        "lemniscate": 12.0,
        "square": 12.0,
    }
    assert all(len(evaluation[ref]) == 1 and evaluation[ref][0] > 0 for ref in check["durations_s"])
    verify(folder / "model.zip", folder / "config.yaml")
    verify_export(folder, "re-export")
    for relative, digest in manifest["round_files"].items():
        assert sha256_file(folder / relative) == digest
    assert sha256_file(folder / "model.zip") == sha256_file(round_folder(folder, 1) / "model.zip")
    torch_policy = LearnedController.from_checkpoint(folder, trust=True).model
    onnx_policy = LearnedController.from_checkpoint(folder, runtime="onnx", trust=True).model
    data = aggregate(folder, 1)
    states = {"torch": None, "onnx": None}
    for i, obs in enumerate(data["obs"][:40]):  # longer than the window: it rolls
        start = np.array([data["step"][i] == 0])
        a_torch, states["torch"] = torch_policy.predict(obs[None], states["torch"], start)
        a_onnx, states["onnx"] = onnx_policy.predict(obs[None], states["onnx"], start)
        np.testing.assert_allclose(a_onnx, a_torch, atol=1e-5, rtol=0)


@pytest.mark.slow  # the tiny distillation (its teacher's NMPC compiles): about 56 s
def test_an_lstm_run_folder_has_the_manifest_hashes_and_an_export_equal_to_torch(run):
    check_run_folder(run, "lstm")


@pytest.mark.slow
def test_an_mlp_run_folder_has_the_manifest_hashes_and_an_export_equal_to_torch(tmp_path):
    assert distil(tmp_path / "run", "mlp") == 0
    check_run_folder(tmp_path / "run", "mlp")


@pytest.mark.slow  # the tiny distillation (its teacher's NMPC compiles): about 56 s
def test_the_student_runs_behind_the_controller_contract(run):
    from plant.interface import PlantConfig
    from sim.references import Lemniscate
    from sim.runner import run_episode

    controller = LearnedController.from_checkpoint(run, trust=True)
    trace = run_episode(controller, Lemniscate(), PlantConfig(), seed=0, duration=2.0)
    u = np.column_stack([trace.u_v, trace.u_omega])
    assert u.shape == (20, 2) and np.all(np.isfinite(u))
    assert np.all(np.abs(u) <= [1.0, 2.0])


@pytest.mark.slow
def test_resume_after_an_interrupt_gives_the_uninterrupted_run(run, tmp_path, monkeypatch):
    """Ctrl-C in round 1's fit keeps round 0 and drops round 1; --resume then continues at
    round 1 and ends with the same samples and weights as the run never interrupted."""
    calls = []

    def interrupted_fit(student, dataset, seed):
        calls.append(seed)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return fit(student, dataset, seed)

    monkeypatch.setattr(distilled, "fit", interrupted_fit)
    folder = tmp_path / "run"
    assert distil(folder, "lstm") == 130
    manifest = manifest_of(folder)
    assert manifest["status"] == "interrupted" and len(manifest["rounds"]) == 1
    assert not round_folder(folder, 1).exists() and not (folder / "policy.onnx").exists()
    monkeypatch.setattr(distilled, "fit", fit)
    resume = ["--teacher", "nmpc_adaptive", "--student", "lstm", "--out", str(folder)]
    assert main([*resume, "--resume"]) == 0
    manifest = manifest_of(folder)
    assert manifest["status"] == "complete" and len(manifest["rounds"]) == 2
    for k in range(2):
        mine, theirs = (load_samples(round_folder(f, k) / "samples.npz") for f in (folder, run))
        for name in FIELDS:
            np.testing.assert_array_equal(mine[name], theirs[name])
    mine, theirs = (
        DistilledStudent.load(f / "model.zip").policy.state_dict() for f in (folder, run)
    )
    assert mine.keys() == theirs.keys()
    for name, tensor in theirs.items():
        assert torch.equal(mine[name], tensor), name


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--teacher", "pi", "--student", "mlp"], "unknown teacher 'pi'"),
        (["--teacher", "nmpc_adaptive", "--student", "gru"], "unknown student 'gru'"),
        (["--teacher", "nmpc_adaptive", "--student", "mlp", "--rounds", "0"], "--rounds must be"),
        (["--teacher", "nmpc_adaptive", "--student", "mlp", "--rounds", "two"], "invalid int"),
    ],
)
def test_bad_command_lines_are_one_line_errors_with_status_2(argv, message, tmp_path, capsys):
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump(TINY))
    assert main([*argv, "--config", str(config), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.slow  # a fresh interpreter imports the plant and torch: seconds
def test_the_command_exits_2_with_one_line_from_a_shell(tmp_path):
    argv = ["--teacher", "nmpc_adaptive", "--student", "mlp", "--rounds", "-1"]
    result = subprocess.run(
        [sys.executable, "-m", "learning.distill", *argv, "--config", "x.yaml", "--out", "o"],
        cwd=tmp_path, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)},
    )  # fmt: skip
    assert result.returncode == 2
    assert result.stderr == "error: --rounds must be a positive integer, got -1\n"


@pytest.mark.slow  # the tiny distillation (its teacher's NMPC compiles): about 56 s
def test_resume_refuses_a_folder_without_a_run_and_another_student(run, tmp_path, capsys):
    resume = ["--teacher", "nmpc_adaptive", "--resume"]
    assert main([*resume, "--student", "mlp", "--out", str(tmp_path)]) == 2
    assert "no manifest.json" in capsys.readouterr().err
    assert main([*resume, "--student", "mlp", "--out", str(run)]) == 2
    assert "not nmpc_adaptive into nmpc_distilled" in capsys.readouterr().err
