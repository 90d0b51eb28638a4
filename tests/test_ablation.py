"""python -m scenarios.ablation: its arms are the checkpoints it names, and bad input."""

from __future__ import annotations

from dataclasses import replace

import pytest

from learning.config import load_run_config
from learning.integrity import AGENT_DIR
from scenarios import ablation


def _config(folder: str):
    return load_run_config(AGENT_DIR.parent.parent / folder / "config.yaml")


def test_every_arm_is_a_shipped_checkpoint_of_the_agent_its_label_names():
    for arms in ablation.ABLATIONS.values():
        for arm in arms:
            assert _config(arm.folder).agent == arm.label.split(",")[0]


def test_the_privileged_arm_differs_from_the_shipped_td3_in_its_critic_only():
    shipped, privileged = (_config(a.folder) for a in ablation.ABLATIONS["privileged_critic"])
    assert not shipped.env.observation.privileged_critic
    assert privileged.env.observation.privileged_critic
    assert replace(privileged.env.observation, privileged_critic=False) == shipped.env.observation


@pytest.mark.parametrize(
    "args, message",
    [
        (["--ablations", "nonsense"], "unknown ablation"),
        (["--seeds", "0"], "--seeds must be in 1..100"),
    ],
)
def test_bad_input_is_refused_with_a_clear_error(args, message, capsys):
    assert ablation.main(args) == 2
    assert message in capsys.readouterr().err


def test_a_file_it_did_not_write_is_kept(tmp_path, capsys):
    mine = tmp_path / "notes.md"
    mine.write_text("my own notes\n")
    assert ablation.main(["--out", str(mine)]) == 2
    assert "was not written by this tool" in capsys.readouterr().err
    assert mine.read_text() == "my own notes\n"
