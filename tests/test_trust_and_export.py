"""ONNX exports are byte-identical across runs, and every command that loads checkpoints
spells the trust option the same."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from learning.deploy.integrity import AGENT_DIR, TRUST_NOTICE, TRUST_OPTION

pytest.importorskip("onnx")
pytest.importorskip("onnxscript")

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow  # ~12-16 s each
@pytest.mark.parametrize("agent", ["td3", "ppo_lstm"])
def test_two_exports_are_byte_identical_and_equal_the_shipped_file(agent, tmp_path):
    from learning.deploy.export import export_checkpoint

    here, _ = export_checkpoint(AGENT_DIR / agent, tmp_path / "here.onnx", expect_agent=agent)
    # the second from another process, working folder and entry point
    there = tmp_path / "there.onnx"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    command = [sys.executable, "-m", "learning.export", "--agent", agent, "--out", str(there)]
    result = subprocess.run(command, capture_output=True, text=True, env=env, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert here.read_bytes() == there.read_bytes()
    assert here.read_bytes() == (AGENT_DIR / agent / "policy.onnx").read_bytes()
    # the sidecars differ only in the file they name
    assert (tmp_path / "here.json").read_text().replace("here.onnx", "there.onnx") == (
        tmp_path / "there.json"
    ).read_text()


def test_an_export_names_no_path_module_or_version_of_where_it_ran(tmp_path):
    import onnx

    from learning.deploy.export import PRODUCER, export_checkpoint

    path, _ = export_checkpoint(AGENT_DIR / "sac", tmp_path / "p.onnx", expect_agent="sac")
    data = path.read_bytes()
    for leak in (str(ROOT).encode(), b"stack_trace", b"__main__", b"learning.deploy.export"):
        assert leak not in data, leak
    model = onnx.load(str(path))
    assert (model.producer_name, model.producer_version) == PRODUCER
    onnx.checker.check_model(model)


def _parsers():
    from learning.training import evaluation
    from scenarios import suite
    from scenarios.cli import build_parser

    checkpoint = str(AGENT_DIR / "td3")
    yield "scenario", lambda: build_parser("square", "", waypoints=True).parse_args([TRUST_OPTION])
    yield "suite", lambda: suite.parse_args([TRUST_OPTION])
    yield "evaluation", lambda: evaluation.parse_args([checkpoint, TRUST_OPTION])


@pytest.mark.parametrize("command, parse", [pytest.param(*p, id=p[0]) for p in _parsers()])
def test_every_command_that_loads_checkpoints_takes_the_trust_option(command, parse):
    assert parse().trust is True


def test_the_notice_names_the_option_that_silences_it():
    assert f"silence: {TRUST_OPTION} or" in TRUST_NOTICE


def test_export_takes_trust_and_says_the_notice_without_it(tmp_path, capsys, monkeypatch):
    from learning.deploy.export import main

    monkeypatch.delenv("SSMR_TRUST_CHECKPOINTS", raising=False)
    own = tmp_path / "my_td3"
    shutil.copytree(AGENT_DIR / "td3", own)
    argv = ["--agent", "td3", "--checkpoint", str(own), "--out", str(tmp_path / "p.onnx")]
    assert main(argv) == 0
    assert "notice: loading checkpoint" in capsys.readouterr().err
    assert main([*argv, TRUST_OPTION]) == 0
    assert "notice: loading checkpoint" not in capsys.readouterr().err
