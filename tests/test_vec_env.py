"""Vector environment: contract, env k against the single env, autoreset, statistics, SB3."""

from __future__ import annotations

import dataclasses
import json

import gymnasium
import numpy as np
import pytest
import yaml
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor

import learning  # noqa: F401  (registers SSMRTracking-v0)
from learning.env.observations import ObservationConfig
from learning.env.randomization import resolve
from learning.env.sb3_vec import BatchedVecEnv
from learning.env.single import EnvConfig, SSMRTrackingEnv
from learning.env.vector import SSMRTrackingVectorEnv
from learning.training.train import main

#: 10-s episodes (100 steps), randomized conditions (the ground switching within the
#: episode), both observation options.
_RANDOMIZED = resolve("randomized")
CONFIG = EnvConfig(
    episode_length=10.0,
    randomization=dataclasses.replace(
        _RANDOMIZED,
        terrain=dataclasses.replace(_RANDOMIZED.terrain, switch_time=(2.0, 8.0)),
    ),
    observation=ObservationConfig(ekf_correction=True, privileged_critic=True),
)


def _actions(steps: int, n: int, seed: int = 0) -> np.ndarray:
    """Smooth random actions (steps, n, 2) in [-1, 1], so that some episodes terminate."""
    rng = np.random.default_rng(seed)
    return np.clip(np.cumsum(rng.normal(0.0, 0.3, (steps, n, 2)), axis=0), -1.0, 1.0)


def _rollout(envs, actions, seed):
    obs, _ = envs.reset(seed=seed)
    trace = [obs]
    for a in actions:
        obs, reward, terminated, truncated, _ = envs.step(a)
        trace.append(np.concatenate([obs, reward[:, None], terminated[:, None]], axis=1))
    return trace


def test_make_vec_returns_the_batched_vector_env_with_batched_spaces():
    envs = gymnasium.make_vec(
        "SSMRTracking-v0", num_envs=4, vectorization_mode="vector_entry_point", config=CONFIG
    )
    single = SSMRTrackingEnv(CONFIG)
    assert isinstance(envs, gymnasium.vector.VectorEnv)
    assert isinstance(envs.unwrapped, SSMRTrackingVectorEnv)
    assert envs.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP
    assert envs.single_observation_space == single.observation_space
    assert envs.single_action_space == single.action_space
    assert envs.observation_space.shape == (4, single.observation_space.shape[0])
    obs, _ = envs.reset(seed=0)
    assert obs.dtype == np.float32 and envs.observation_space.contains(obs)
    obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
    assert envs.observation_space.contains(obs)
    assert reward.shape == terminated.shape == truncated.shape == (4,)
    assert info["distance"].shape == (4,)


def test_bad_num_envs_is_refused():
    with pytest.raises(ValueError, match="num_envs"):
        SSMRTrackingVectorEnv(0)


def test_env_k_reproduces_the_single_env_seeded_alike_across_autoresets():
    """Env k with reset(seed=s) is the single env with reset(seed=s + k), then reset() after
    each episode: the same references, conditions, curriculum and numbers to rounding
    (the batched plant's vectorised cos/sin differ from libm's in the last bits)."""
    n, steps, seed = 3, 230, 7  # 100-step episodes: two autoresets per env at least
    envs = SSMRTrackingVectorEnv(n, CONFIG)
    singles = [SSMRTrackingEnv(CONFIG) for _ in range(n)]
    obs, _ = envs.reset(seed=seed)
    single_obs = [env.reset(seed=seed + k)[0] for k, env in enumerate(singles)]
    np.testing.assert_allclose(obs, single_obs, rtol=0, atol=1e-6)
    ends = 0
    for a in _actions(steps, n).astype(np.float32):
        obs, reward, terminated, truncated, info = envs.step(a)
        for k, env in enumerate(singles):
            o, r, te, tr, i = env.step(a[k])
            assert (te, tr) == (terminated[k], truncated[k])
            assert reward[k] == pytest.approx(r, abs=1e-9)
            assert info["r_s"][k] == pytest.approx(i["r_s"], abs=1e-9)
            if te or tr:
                ends += 1
                np.testing.assert_allclose(info["final_obs"][k], o, rtol=0, atol=1e-6)
                o, _ = env.reset()
                assert env.episode_index == envs.episode_index[k]
            np.testing.assert_allclose(obs[k], o, rtol=0, atol=1e-6)
    assert ends >= 2 * n


def test_same_seed_same_rollout_and_other_seed_another():
    actions = _actions(120, 3)
    first = _rollout(SSMRTrackingVectorEnv(3, CONFIG), actions, seed=11)
    again = _rollout(SSMRTrackingVectorEnv(3, CONFIG), actions, seed=11)
    other = _rollout(SSMRTrackingVectorEnv(3, CONFIG), actions, seed=12)
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.allclose(first[0], other[0])


def test_autoreset_same_step_and_episode_statistics():
    n = 4
    envs = SSMRTrackingVectorEnv(n, CONFIG)
    envs.reset(seed=3)
    returns, lengths, seen = np.zeros(n), np.zeros(n, dtype=int), 0
    for a in _actions(250, n, seed=1):
        obs, reward, terminated, truncated, info = envs.step(a)
        returns += reward
        lengths += 1
        done = terminated | truncated
        assert ("episode" in info) == done.any()
        if not done.any():
            continue
        np.testing.assert_array_equal(info["_episode"], done)
        np.testing.assert_array_equal(info["_final_obs"], done)
        np.testing.assert_allclose(info["episode"]["r"][done], returns[done], rtol=1e-12)
        np.testing.assert_array_equal(info["episode"]["l"][done], lengths[done])
        assert np.all(lengths[truncated] == 100) and np.all(lengths[terminated] <= 100)
        assert np.all(envs.plant_step.t[done] == 0.0)  # already in the next episode
        assert not np.array_equal(info["final_obs"][np.flatnonzero(done)[0]], obs[done][0])
        returns[done], lengths[done] = 0.0, 0
        seen += int(done.sum())
    assert seen >= n


def test_each_env_draws_its_own_episode_conditions_and_reference():
    envs = SSMRTrackingVectorEnv(8, CONFIG)
    envs.reset(seed=0)
    params = {c.params for c in envs.conditions}
    noise = {c.sensor_noise_scale for c in envs.conditions}
    starts = {tuple(np.round(envs._samplers[k](0.0)[:2], 9)) for k in range(8)}
    assert len(params) == len(noise) == len(starts) == 8
    assert len({cfg.params for cfg in envs._plants.configs}) == 8


def test_sb3_adapter_matches_dummy_vec_env_of_monitored_single_envs():
    """BatchedVecEnv against SB3's own make_vec_env (DummyVecEnv + Monitor), seeded alike."""
    n, seed = 3, 5
    batched = BatchedVecEnv(n, CONFIG, seed=seed)
    dummy = make_vec_env(SSMRTrackingEnv, n_envs=n, seed=seed, env_kwargs={"config": CONFIG})
    np.testing.assert_allclose(batched.reset(), dummy.reset(), rtol=0, atol=1e-6)
    ends = 0
    for a in _actions(210, n, seed=2).astype(np.float32):
        batched.step_async(a)
        dummy.step_async(a)
        b_obs, b_rew, b_done, b_infos = batched.step_wait()
        d_obs, d_rew, d_done, d_infos = dummy.step_wait()
        np.testing.assert_allclose(b_obs, d_obs, rtol=0, atol=1e-6)
        np.testing.assert_allclose(b_rew, d_rew, rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(b_done, d_done)
        for bi, di in zip(b_infos, d_infos, strict=True):
            if "terminal_observation" not in di:
                continue
            ends += 1
            np.testing.assert_allclose(
                bi["terminal_observation"], di["terminal_observation"], atol=1e-6
            )
            assert bi["TimeLimit.truncated"] == di["TimeLimit.truncated"]
            assert bi["episode"]["l"] == di["episode"]["l"]
            assert bi["episode"]["r"] == pytest.approx(di["episode"]["r"], abs=1e-4)
    assert ends >= n
    assert batched.env_is_wrapped(Monitor) == [True] * n
    assert batched.get_attr("episode_index") == dummy.get_attr("episode_index")
    assert batched.get_attr("episode_index", indices=[2]) == dummy.get_attr("episode_index", [2])


_OFF_POLICY = {"buffer_size": 2000, "batch_size": 16, "learning_starts": 200}
_LSTM = {"window": 3, "lstm_hidden": 8, "actor_net": [16], "critic_net": [16]}
TINY = {
    "ppo": {"n_steps": 64, "batch_size": 64, "n_epochs": 1},
    "ppo_lstm": {"n_steps": 32, "batch_size": 32, "n_epochs": 1, "lstm_hidden": 8},
    **{name: _OFF_POLICY for name in ("ddpg", "td3", "sac")},
    **{f"{name}_lstm": {**_OFF_POLICY, **_LSTM} for name in ("ddpg", "td3", "sac")},
}
#: One MLP agent, one off-policy LSTM agent and PPO-LSTM run by default; the rest are slow.
_DEFAULT = ("ppo", "td3_lstm", "ppo_lstm")


@pytest.mark.parametrize(
    "agent",
    [a if a in _DEFAULT else pytest.param(a, marks=pytest.mark.slow) for a in sorted(TINY)],
)
def test_training_smoke_run_on_four_batched_envs(tmp_path, agent):
    data = {
        "agent": agent,
        "train": {
            "total_steps": 2000,
            "eval_freq": 1000,
            "lemniscate_duration": 11.0,
            "square_duration": 11.0,
            "final_seeds": [0],
            "check_duration": 11.0,
        },
        "env": {"episode_length": 10.0},
        "algorithm": TINY[agent],
    }
    config = tmp_path / f"{agent}.yaml"
    config.write_text(yaml.safe_dump(data))
    out = tmp_path / "out"
    args = ["--agent", agent, "--config", str(config), "--out", str(out)]
    args += ["--workdir", str(tmp_path / "work"), "--n-envs", "4", "--vec-backend", "batched"]
    assert main(args) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "complete" and manifest["steps"] >= 2000
    saved = yaml.safe_load((out / "config.yaml").read_text())
    assert saved["train"]["n_envs"] == 4 and saved["train"]["vec_env"] == "batched"


def test_bad_vec_backend_and_n_envs_are_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--agent", "ppo", "--n-envs", "0"])
    assert exit_info.value.code == 2 and "--n-envs" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--agent", "ppo", "--vec-backend", "gpu"])
