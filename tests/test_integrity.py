"""Checkpoint integrity and trust: hashes, refusals and the trust notice.

Each way a checkpoint can attack is a test: a crafted model.zip that runs code when SB3 loads
it is refused before anything is unpickled; an edited, deleted or hash-less manifest is
refused with the command that records one; a config edit that keeps the observation size
(``preview_times`` 2 s -> 4 s) is caught by the hash; outside checkpoints print the notice.
"""

from __future__ import annotations

import base64
import hashlib
import json
import pickle
import shutil
import zipfile
from pathlib import Path

import pytest
import yaml

from controllers import registry
from learning.algos.table import get_spec
from learning.config import load_run_config
from learning.deploy.controller import AGENT_DIR, CheckpointError, LearnedController
from learning.deploy.integrity import (
    TRUST_ENV,
    integrity_record,
    main,
    record,
    sha256_file,
    verify,
    write_atomic,
)

SHIPPED = [n for n in registry.names(kind="learned", versions=True) if (AGENT_DIR / n).is_dir()]


@pytest.fixture
def td3_copy(tmp_path) -> Path:
    """A copy of the shipped td3 agent outside learning/agents/."""
    folder = tmp_path / "td3"
    shutil.copytree(AGENT_DIR / "td3", folder)
    return folder


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_agent_matches_its_recorded_hashes(name):
    folder = AGENT_DIR / name
    manifest = verify(folder / "model.zip", folder / "config.yaml")
    for file in ("model.zip", "config.yaml"):  # cross-check against hashlib in one piece
        expected = hashlib.sha256((folder / file).read_bytes()).hexdigest()
        assert manifest["integrity"]["sha256"][file] == expected
    size = load_run_config(folder / "config.yaml").env.observation.size
    assert manifest["integrity"]["observation"]["size"] == size


def test_sha256_of_a_file_larger_than_one_read_equals_hashlib(tmp_path):
    data = bytes(range(256)) * 9000  # 2.3 MB: three reads of 1 MiB
    (tmp_path / "big").write_bytes(data)
    assert sha256_file(tmp_path / "big") == hashlib.sha256(data).hexdigest()


def test_a_config_edit_that_keeps_the_observation_size_is_refused(td3_copy):
    config = yaml.safe_load((td3_copy / "config.yaml").read_text())
    before = load_run_config(td3_copy / "config.yaml").env.observation.size
    assert config["env"]["observation"]["preview_times"] == [0.5, 1.0, 2.0]
    config["env"]["observation"]["preview_times"] = [0.5, 1.0, 4.0]
    (td3_copy / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    assert load_run_config(td3_copy / "config.yaml").env.observation.size == before
    with pytest.raises(CheckpointError, match=r"config\.yaml was changed after training"):
        LearnedController.from_checkpoint(td3_copy, trust=True)


def _crafted_zip(source: Path, target: Path, sentinel: Path) -> None:
    """``source`` with a ``:serialized:`` entry whose unpickling creates ``sentinel``."""

    class Payload:
        def __reduce__(self):
            return (Path.touch, (sentinel,))

    with zipfile.ZipFile(source) as original, zipfile.ZipFile(target, "w") as crafted:
        for item in original.infolist():
            content = original.read(item)
            if item.filename == "data":
                data = json.loads(content)
                blob = base64.b64encode(pickle.dumps(Payload())).decode()
                data["lr_schedule"] = {":type:": "<class 'function'>", ":serialized:": blob}
                content = json.dumps(data).encode()
            crafted.writestr(item, content)


def test_a_crafted_zip_is_refused_before_it_is_unpickled(td3_copy, tmp_path):
    sentinel = tmp_path / "code-ran"
    crafted = tmp_path / "crafted.zip"
    _crafted_zip(AGENT_DIR / "td3" / "model.zip", crafted, sentinel)
    get_spec("td3").load(str(crafted))  # the payload is live: SB3's load runs it
    assert sentinel.is_file()
    sentinel.unlink()
    shutil.copy(crafted, td3_copy / "model.zip")
    with pytest.raises(CheckpointError, match=r"model\.zip was changed after training"):
        registry.make("td3", checkpoint=td3_copy, trust=True)
    assert not sentinel.exists()


def test_a_missing_manifest_is_refused_with_the_command_that_records_one(td3_copy, capsys):
    (td3_copy / "manifest.json").unlink()
    with pytest.raises(CheckpointError, match="python -m learning.integrity record"):
        LearnedController.from_checkpoint(td3_copy)
    assert main(["record", str(td3_copy)]) == 0
    controller = LearnedController.from_checkpoint(td3_copy)
    assert controller.name == "td3" and controller.observation.size == 23  # with the EKF correction
    assert set(json.loads((td3_copy / "manifest.json").read_text())) == {"integrity"}


def test_a_manifest_without_hashes_or_with_an_edited_layout_is_refused(td3_copy):
    path = td3_copy / "manifest.json"
    manifest = json.loads(path.read_text())
    path.write_text(json.dumps({k: v for k, v in manifest.items() if k != "integrity"}))
    with pytest.raises(CheckpointError, match="records no file hashes"):
        LearnedController.from_checkpoint(td3_copy)
    manifest["integrity"]["observation"]["preview_times"] = [0.5, 1.0, 4.0]
    path.write_text(json.dumps(manifest))
    with pytest.raises(CheckpointError, match="observation layout it records differs"):
        LearnedController.from_checkpoint(td3_copy)


def test_the_trust_notice_is_one_line_for_outside_checkpoints_only(td3_copy, capsys, monkeypatch):
    monkeypatch.delenv(TRUST_ENV, raising=False)
    registry.make("td3")
    assert capsys.readouterr().err == ""
    registry.make("td3", checkpoint=td3_copy)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "checkpoints are code" in err and str(td3_copy) in err
    registry.make("td3", checkpoint=td3_copy, trust=True)
    assert capsys.readouterr().err == ""
    monkeypatch.setenv(TRUST_ENV, "1")
    LearnedController.from_checkpoint(td3_copy / "model.zip")
    assert capsys.readouterr().err == ""


def test_verify_cli_exits_one_with_a_line_per_bad_folder(td3_copy, capsys):
    assert main(["verify", str(AGENT_DIR / "td3")]) == 0
    (td3_copy / "config.yaml").write_text((td3_copy / "config.yaml").read_text() + "\n")
    assert main(["verify", str(td3_copy), str(AGENT_DIR / "sac")]) == 1
    captured = capsys.readouterr()
    assert captured.err.startswith("error: ") and captured.err.count("\n") == 1
    assert f"ok {AGENT_DIR / 'sac'}" in captured.out


def test_record_writes_the_hashes_of_the_files_now_there(td3_copy):
    (td3_copy / "config.yaml").write_text((td3_copy / "config.yaml").read_text() + "# mine\n")
    record(td3_copy)
    assert verify(td3_copy / "model.zip", td3_copy / "config.yaml")["agent"] == "td3"
    assert json.loads((td3_copy / "manifest.json").read_text())["integrity"] == (
        integrity_record(td3_copy / "model.zip", td3_copy / "config.yaml")
    )


def test_an_interrupted_atomic_write_leaves_the_old_file_whole(tmp_path, monkeypatch):
    target = tmp_path / "manifest.json"
    target.write_text("old")

    def interrupted(source, destination):
        raise KeyboardInterrupt

    monkeypatch.setattr("learning.deploy.integrity.os.replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_atomic(target, "new")
    assert target.read_text() == "old"
    monkeypatch.undo()
    write_atomic(target, "new")
    assert target.read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == [
        "manifest.json"
    ]


def test_verify_cli_checks_the_export_the_manifest_records(td3_copy, capsys):
    assert main(["verify", str(td3_copy)]) == 0
    shutil.copy(AGENT_DIR / "ddpg" / "policy.onnx", td3_copy / "policy.onnx")
    assert main(["verify", str(td3_copy)]) == 1
    err = capsys.readouterr().err
    assert "policy.onnx differs from the export manifest.json records" in err
    assert "python -m learning.export --agent td3 --checkpoint" in err and err.count("\n") == 1


def test_record_adds_the_export_hashes_when_there_is_an_export(td3_copy):
    manifest = json.loads((td3_copy / "manifest.json").read_text())
    del manifest["integrity"]
    (td3_copy / "manifest.json").write_text(json.dumps(manifest))
    record(td3_copy)
    hashes = json.loads((td3_copy / "manifest.json").read_text())["integrity"]["sha256"]
    assert set(hashes) == {"model.zip", "config.yaml", "policy.onnx", "policy.json"}
    assert (
        hashes["policy.onnx"] == hashlib.sha256((td3_copy / "policy.onnx").read_bytes()).hexdigest()
    )
