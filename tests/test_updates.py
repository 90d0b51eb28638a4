"""The off-policy agents' fast update loop computes SB3's updates.

From one state (weights, Adam moments, entropy coefficient, numpy and torch generators) and
one replay content, our ``train`` and SB3's own (``build_off_policy(..., stock=True)``) must
end at the same parameters: the batches and the random draws are the same, and only the
kernels differ (fused Adam, ``_foreach`` Polyak), so the tolerance is float32 round-off
grown over a few Adam steps, 1e-5 of each tensor's largest entry.
"""

from __future__ import annotations

import copy
import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.logger import Logger

from learning.algos.sb3_agents import (
    OFF_POLICY_AGENTS,
    TensorReplayBuffer,
    build_off_policy,
    fuse_adam,
    polyak,
)
from learning.env.observations import ObservationConfig
from learning.env.sb3_vec import BatchedVecEnv
from learning.env.single import EnvConfig

RTOL = 1e-5
N_ENVS = 2
ROWS = 400  # replay rows per env, with an episode end every 37 and a truncation every 74


def _env(privileged: bool) -> BatchedVecEnv:
    config = EnvConfig(observation=ObservationConfig(privileged_critic=privileged))
    return BatchedVecEnv(N_ENVS, config, seed=0)


def _config(agent: str):
    """Small nets and batches: the agent's config class with the shipped defaults otherwise."""
    sizes = dict(batch_size=64, buffer_size=1000, learning_starts=0, gradient_steps=3)
    sizes.update(actor_net=(16, 16), critic_net=(32, 32))
    config_class = OFF_POLICY_AGENTS[agent].config
    if "window" in {field.name for field in dataclasses.fields(config_class)}:
        sizes.update(window=4, lstm_hidden=8)
    return config_class(**sizes)


def _fill(buffer, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    obs_dim, act_dim = buffer.obs_shape[0], buffer.action_dim
    for row in range(ROWS):
        done = np.full(N_ENVS, row % 37 == 36)
        truncated = row % 74 == 73
        buffer.add(
            rng.standard_normal((N_ENVS, obs_dim)).astype(np.float32),
            rng.standard_normal((N_ENVS, obs_dim)).astype(np.float32),
            rng.uniform(-1, 1, (N_ENVS, act_dim)).astype(np.float32),
            rng.standard_normal(N_ENVS).astype(np.float32),
            done,
            [{"TimeLimit.truncated": truncated}] * N_ENVS,
        )


def _pair(agent: str, privileged: bool = False):
    """(stock, ours): one agent built twice from seed 0, on identical replay contents."""
    from controllers.agents import algorithm_and_backbone

    algorithm, backbone = algorithm_and_backbone(agent)
    env = _env(privileged)
    privileged_dim = ObservationConfig(privileged_critic=privileged).privileged_size
    models = [
        build_off_policy(
            algorithm, backbone, env, _config(agent), 0, privileged_dim=privileged_dim, stock=s
        )
        for s in (True, False)
    ]
    for model in models:
        _fill(model.replay_buffer)
        model.set_logger(Logger(folder=None, output_formats=[]))
    return models


def _optimizers(model) -> list:
    found = [model.actor.optimizer, model.critic.optimizer]
    return found + (
        [model.ent_coef_optimizer] if getattr(model, "ent_coef_optimizer", None) else []
    )


def _copy_state(source, target) -> None:
    """Weights, targets, Adam moments and SAC's entropy coefficient of ``source`` to ``target``."""
    target.policy.load_state_dict(source.policy.state_dict())
    for theirs, ours in zip(_optimizers(source), _optimizers(target), strict=True):
        # a deep copy: load_state_dict keeps the given moment tensors, which SB3 updates in place
        ours.load_state_dict(copy.deepcopy(theirs.state_dict()))  # SB3's unfused flags, too
    if getattr(source, "log_ent_coef", None) is not None:
        target.log_ent_coef.data.copy_(source.log_ent_coef.data)
    target._n_updates = source._n_updates


def _train_from(model, seed: int, gradient_steps: int = 3, calls: int = 2) -> None:
    np.random.seed(seed)  # noqa: NPY002 (SB3 samples with numpy's global generator)
    th.manual_seed(seed)
    for _ in range(calls):
        model.train(gradient_steps=gradient_steps, batch_size=64)


def _state(model) -> dict[str, th.Tensor]:
    state = {k: v.clone() for k, v in model.policy.state_dict().items()}
    if getattr(model, "log_ent_coef", None) is not None:
        state["log_ent_coef"] = model.log_ent_coef.detach().clone()
    return state


@pytest.mark.parametrize(
    ("agent", "privileged"),
    [("td3", False), ("ddpg", False), ("sac", False), ("td3", True), ("td3_lstm", False)],
)
def test_our_train_ends_at_sb3s_parameters(agent, privileged):
    stock, ours = _pair(agent, privileged)
    _train_from(stock, seed=1, calls=1)  # non-zero Adam moments and a moved target
    _copy_state(stock, ours)
    start = _state(stock)
    _train_from(stock, seed=2)
    _train_from(ours, seed=2)
    want, got = _state(stock), _state(ours)
    assert want.keys() == got.keys()
    moved = max(float((want[k] - start[k]).abs().max()) for k in want)
    assert moved > 100 * RTOL  # the updates moved the weights far beyond the tolerance
    for key in want:
        scale = float(want[key].abs().max()) or 1.0
        th.testing.assert_close(got[key], want[key], rtol=0, atol=RTOL * scale, msg=key)
    assert stock._n_updates == ours._n_updates == 1 * 3 + 2 * 3
    stock_log, our_log = stock.logger.name_to_value, ours.logger.name_to_value
    assert stock_log.keys() == our_log.keys()
    for key, value in stock_log.items():
        assert our_log[key] == pytest.approx(float(value), rel=1e-5, abs=1e-6), key


def test_tensor_replay_draws_sb3s_batches():
    """Same seed, same rows: every field equal bit for bit, truncations not terminal."""
    box = gym.spaces.Box(-10, 10, (3,), np.float32)
    actions = gym.spaces.Box(-1, 1, (2,), np.float32)
    buffers = [
        cls(500, box, actions, "cpu", n_envs=N_ENVS) for cls in (ReplayBuffer, TensorReplayBuffer)
    ]
    batches = []
    for buffer in buffers:
        _fill(buffer)
        np.random.seed(5)  # noqa: NPY002
        batches.append(buffer.sample(256))
    for field in ("observations", "actions", "next_observations", "dones", "rewards"):
        want, got = getattr(batches[0], field), getattr(batches[1], field)
        assert got.dtype == want.dtype and got.shape == want.shape, field
        assert th.equal(got, want), field
    assert 0 < float(batches[1].dones.sum()) < 256


def test_polyak_matches_the_closed_form_and_skips_empty_lists():
    params = [th.tensor([1.0, 2.0]), th.tensor([[4.0]])]
    targets = [th.tensor([3.0, 0.0]), th.tensor([[0.0]])]
    polyak(params, targets, tau=0.25)
    th.testing.assert_close(targets[0], th.tensor([0.75 * 3 + 0.25 * 1, 0.25 * 2]))
    th.testing.assert_close(targets[1], th.tensor([[1.0]]))
    polyak([], [], tau=0.5)  # SB3's batch-norm statistics lists are empty for these nets


def test_a_loaded_checkpoint_trains_fused_and_keeps_its_step_count(tmp_path):
    _, ours = _pair("sac")
    ours.learn(total_timesteps=40)  # one collection + train cycle per step, a real learn loop
    assert ours.num_timesteps == 40 and ours._n_updates > 0
    ours.save(tmp_path / "model.zip")
    loaded = type(ours).load(tmp_path / "model.zip", env=_env(False), device="cpu")
    assert loaded.num_timesteps == 40
    loaded.set_logger(Logger(folder=None, output_formats=[]))
    _fill(loaded.replay_buffer)
    loaded.train(gradient_steps=2, batch_size=64)
    assert all(group["fused"] for opt in _optimizers(loaded) for group in opt.param_groups)
    assert isinstance(loaded.replay_buffer, TensorReplayBuffer)


def test_fuse_adam_leaves_other_optimizers_alone():
    sgd = th.optim.SGD([th.zeros(1, requires_grad=True)], lr=0.1)
    fuse_adam(sgd)
    assert "fused" not in sgd.param_groups[0] or not sgd.param_groups[0]["fused"]


@pytest.mark.parametrize("agent", ["td3", "ddpg"])
def test_the_actor_waits_for_actor_start_while_the_critic_learns(agent, tmp_path):
    """Before ``actor_start`` env steps the actor keeps its weights (and its target with
    it) while the critic moves; from then on both move. The setting survives save/load."""
    config = dataclasses.replace(_config(agent), actor_start=100)
    from controllers.agents import algorithm_and_backbone

    model = build_off_policy(*algorithm_and_backbone(agent), _env(False), config, 0)
    _fill(model.replay_buffer)
    model.set_logger(Logger(folder=None, output_formats=[]))

    def moved(before, prefix):
        after = model.policy.state_dict()
        return max(
            float((after[k] - before[k]).abs().max()) for k in before if k.startswith(prefix)
        )

    model.num_timesteps = 99
    before = _state(model)
    _train_from(model, seed=3)
    assert moved(before, "actor.") == 0.0
    assert moved(before, "actor_target.") < 1e-6  # Polyak towards equal weights: round-off
    assert moved(before, "critic.") > 1e-4
    model.num_timesteps = 100
    before = _state(model)
    _train_from(model, seed=3)
    assert moved(before, "actor.") > 1e-4
    model.save(tmp_path / "model.zip")
    assert type(model).load(tmp_path / "model.zip", device="cpu").actor_start == 100


@pytest.mark.parametrize("value", [-1, 2.5, True])
def test_actor_start_must_be_a_whole_number_of_steps(value):
    with pytest.raises(ValueError, match="actor_start"):
        dataclasses.replace(_config("td3"), actor_start=value)
