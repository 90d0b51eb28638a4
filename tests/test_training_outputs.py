"""What ``python -m learning.train`` may delete, replace and resume.

Reproductions as tests: ``--force`` removed the user's files in ``--out`` and the working
folder; an interrupt during a forced run over a shipped agent left it deleted; ``a/run``
and ``b/run`` shared one working folder; ``--resume`` unpickled whatever the manifest's
``workdir`` pointed at. Training runs use the tiny 256-step config of :mod:`tests.conftest`.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from harness.commands import UsageError
from harness.store import FolderLock
from learning.deploy.controller import AGENT_DIR, LearnedController
from learning.deploy.integrity import verify
from learning.training.run_folder import (
    MARKER,
    STAGED_MODEL,
    claim_workdir,
    default_workdir,
    read_marker,
)
from learning.training.train import main
from learning.training.trainer import Trainer
from tests.conftest import write_tiny_config


def _args(tmp_path, out, *extra, workdir=None) -> list[str]:
    args = [
        "--agent",
        "td3",
        "--config",
        str(write_tiny_config(tmp_path, "td3")),
        "--out",
        str(out),
    ]
    return [*args, *(["--workdir", str(workdir)] if workdir else []), *extra]


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, Path]:
    """One finished 256-step td3 run: ``(out, workdir)``; tests restore what they change."""
    root = tmp_path_factory.mktemp("run")
    out, work = root / "out", root / "work"
    assert main(_args(root, out, workdir=work)) == 0
    return out, work


def test_force_replaces_only_the_files_the_tool_wrote(tmp_path):
    out, work = tmp_path / "out", tmp_path / "work"
    assert main(_args(tmp_path, out, workdir=work)) == 0
    (out / "notes.txt").write_text("mine")
    (out / "data").mkdir()
    (out / "data" / "x.csv").write_text("1,2\n")
    (work / "mine.txt").write_text("mine too")
    old_run = json.loads((out / "manifest.json").read_text())["run_id"]
    assert main(_args(tmp_path, out, "--force", workdir=work)) == 0
    assert (out / "notes.txt").read_text() == "mine" and (out / "data" / "x.csv").is_file()
    assert (work / "mine.txt").read_text() == "mine too"
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["run_id"] != old_run and len(manifest["commands"]) == 1
    history = (out / "evaluations.csv").read_text().splitlines()
    assert len(history) == 1 + 2  # header + evaluations at 128 and 256 steps of this run only
    assert not (out / STAGED_MODEL).exists()


def test_force_refuses_files_without_a_training_manifest(tmp_path, capsys):
    out = tmp_path / "project"
    out.mkdir()
    (out / "config.yaml").write_text("my: own\n")
    (out / "readme.txt").write_text("mine")
    before = _files(out)
    assert main(_args(tmp_path, out, "--force", workdir=tmp_path / "work")) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "did not write them" in err
    assert _files(out) == before


def test_an_interrupt_before_the_first_evaluation_leaves_the_shipped_agent(tmp_path, monkeypatch):
    out = tmp_path / "agents" / "td3"
    shutil.copytree(AGENT_DIR / "td3", out)
    before = _files(out)
    build = Trainer._model

    def interrupted_model(self):
        model = build(self)

        def learn(**kwargs):
            raise KeyboardInterrupt

        model.learn = learn
        return model

    monkeypatch.setattr(Trainer, "_model", interrupted_model)
    assert main(_args(tmp_path, out, "--force", workdir=tmp_path / "work")) == 130
    after = _files(out)
    assert after == {k: v for k, v in before.items() if k != "evaluations.csv"}
    assert LearnedController.from_checkpoint(out, trust=True).name == "td3"


def test_model_zip_is_replaced_by_rename_and_an_interrupted_run_resumes(tmp_path, monkeypatch):
    out, work = tmp_path / "agents" / "td3", tmp_path / "work"
    shutil.copytree(AGENT_DIR / "td3", out)
    old_model = (out / "model.zip").read_bytes()
    checkpoint, seen = Trainer._checkpoint, []

    def checkpoint_then_interrupt(self, callback):
        if not seen:  # the new best is complete beside the old agent, not over it
            seen.append((out / "model.zip").read_bytes() == old_model)
            seen.append((out / STAGED_MODEL).is_file())
        checkpoint(self, callback)
        raise KeyboardInterrupt

    monkeypatch.setattr(Trainer, "_checkpoint", checkpoint_then_interrupt)
    assert main(_args(tmp_path, out, "--force", workdir=work)) == 130
    assert seen == [True, True]
    manifest = verify(out / "model.zip", out / "config.yaml")
    assert manifest["status"] == "interrupted" and manifest["steps"] == 128
    assert (out / "model.zip").read_bytes() != old_model
    assert not (out / STAGED_MODEL).exists()
    monkeypatch.undo()
    assert main(["--resume", str(out)]) == 0
    manifest = verify(out / "model.zip", out / "config.yaml")
    assert manifest["status"] == "complete" and manifest["steps"] >= 256


@pytest.mark.slow
def test_runs_whose_outputs_share_a_name_get_their_own_working_folders(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    first, second = tmp_path / "a" / "run", tmp_path / "b" / "run"
    assert default_workdir(first) != default_workdir(second)
    assert main(_args(tmp_path, first)) == 0
    assert main(_args(tmp_path, second)) == 0
    for out in (first, second):
        assert read_marker(default_workdir(out))["out"] == str(out.resolve())
        manifest = json.loads((out / "manifest.json").read_text())
        assert (out / manifest["workdir"]).resolve() == default_workdir(out).resolve()
    second_last = (default_workdir(second) / "last.zip").read_bytes()
    assert main(["--resume", str(first), "--steps", "384"]) == 0
    assert (default_workdir(second) / "last.zip").read_bytes() == second_last


def test_a_working_folder_of_another_output_or_of_the_user_is_refused(tmp_path):
    work = tmp_path / "work"
    claim_workdir(work, tmp_path / "a" / "run")
    with pytest.raises(UsageError, match="belongs to the run in .*a/run"):
        claim_workdir(work, tmp_path / "b" / "run")
    users = tmp_path / "mine"
    users.mkdir()
    (users / "last.zip").write_text("not ours")
    with pytest.raises(UsageError, match=f"no {MARKER}"):
        claim_workdir(users, tmp_path / "a" / "run")
    assert (users / "last.zip").read_text() == "not ours"


@pytest.fixture
def manifest_restored(trained):
    """The trained run's manifest path; its text is put back after the test."""
    path = trained[0] / "manifest.json"
    text = path.read_text()
    yield path
    path.write_text(text)


def test_resume_refuses_a_manifest_whose_workdir_points_elsewhere(
    trained, manifest_restored, tmp_path, capsys
):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    shutil.copy(trained[1] / "last.zip", elsewhere / "last.zip")
    manifest = json.loads(manifest_restored.read_text())
    manifest["workdir"] = str(elsewhere)
    manifest_restored.write_text(json.dumps(manifest))
    assert main(["--resume", str(trained[0])]) == 2
    assert "not a working folder of this tool" in capsys.readouterr().err


def test_resume_refuses_another_runs_working_folder(trained, tmp_path, capsys):
    other = tmp_path / "other"
    claim_workdir(other, trained[0])  # the same output, a different run id
    shutil.copy(trained[1] / "last.zip", other / "last.zip")
    assert main(["--resume", str(trained[0]), "--workdir", str(other)]) == 2
    assert "belongs to another run" in capsys.readouterr().err


def test_resume_refuses_a_pickle_that_is_not_the_one_saved(trained, capsys):
    last = trained[1] / "last.zip"
    saved = last.read_bytes()
    try:
        last.write_bytes(saved + b"\0")
        assert main(["--resume", str(trained[0])]) == 2
        assert "is not the file this run saved" in capsys.readouterr().err
    finally:
        last.write_bytes(saved)


def test_resume_refuses_an_edited_config_and_a_manifest_without_run_id(trained, capsys):
    config = trained[0] / "config.yaml"
    text = config.read_text()
    try:
        config.write_text(text.replace("- 2.0", "- 4.0"))
        assert main(["--resume", str(trained[0])]) == 2
        assert "config.yaml was changed after training" in capsys.readouterr().err
    finally:
        config.write_text(text)
    assert main(["--resume", str(AGENT_DIR / "td3_flat")]) == 2  # trained before run ids
    assert "records no run id" in capsys.readouterr().err
    assert main(["--resume", str(AGENT_DIR / "td3")]) == 2  # its working folder is not here
    assert "is not a working folder of this tool" in capsys.readouterr().err


def test_a_second_training_into_the_same_out_is_refused_naming_the_first(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with FolderLock(out, "python -m learning.train --agent td3 (the first)"):
        assert main(_args(tmp_path, out, "--force")) == 2
        err = capsys.readouterr().err
        assert f"pid {os.getpid()}" in err and "(the first)" in err
        assert main(["--resume", str(out)]) == 2  # no manifest: refused before the lock
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
