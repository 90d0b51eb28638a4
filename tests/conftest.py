"""Test-wide settings and the one tiny training config that the training tests share.

One torch thread per process: tests that train an agent are ~30x slower when torch spreads
tiny networks over cores that other processes (pytest-xdist workers, a training run)
already use.

The tiny config trains an agent in seconds: 256 steps, one evaluation halfway, 11-s
evaluation episodes on a single seed, small replay buffers and batches, learning from step
100 (off-policy) or one epoch over 64-step rollouts (PPO; 32 for PPO-LSTM), and 8-unit
LSTMs for the recurrent agents (off-policy: over a 3-step window, with 16-unit heads). It
exercises every stage of a run (training, evaluation, the final check, saving) without
learning anything worth measuring.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import yaml

torch.set_num_threads(1)

_OFF_POLICY = {"buffer_size": 2000, "batch_size": 32, "learning_starts": 100}
_LSTM = {"window": 3, "lstm_hidden": 8, "actor_net": [16], "critic_net": [16]}
#: The ``algorithm`` section of the tiny config, per agent.
TINY_ALGORITHM = {
    "ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1},
    "ppo_lstm": {"n_steps": 32, "batch_size": 32, "n_epochs": 1, "lstm_hidden": 8},
    **{name: _OFF_POLICY for name in ("ddpg", "td3", "sac")},
    **{f"{name}_lstm": {**_OFF_POLICY, **_LSTM} for name in ("ddpg", "td3", "sac")},
}
#: The ``train`` section of the tiny config (steps; durations in s).
TINY_TRAIN = {
    "total_steps": 256,
    "eval_freq": 128,
    "lemniscate_duration": 11.0,
    "square_duration": 11.0,
    "final_seeds": [0],
    "check_duration": 11.0,
}


def write_tiny_config(folder: Path, agent: str, **train) -> Path:
    """Write the tiny config of ``agent`` to ``folder/<agent>.yaml`` and return its path.

    ``train`` overrides entries of :data:`TINY_TRAIN` (e.g. ``total_steps=2000``). The file
    name is the one ``learning.sweep --configs folder`` looks for.
    """
    data = {
        "agent": agent,
        "train": {**TINY_TRAIN, **train},
        "env": {"episode_length": 10.0},
        "algorithm": TINY_ALGORITHM[agent],
    }
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{agent}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture
def tiny_config(tmp_path):
    """``tiny_config(agent, **train)``: :func:`write_tiny_config` into the test's tmp_path."""

    def write(agent: str, **train) -> Path:
        return write_tiny_config(tmp_path, agent, **train)

    return write
