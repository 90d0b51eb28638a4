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
from learning.env.episode import ReferenceTable
from learning.env.observations import ObservationConfig
from learning.env.randomization import resolve
from learning.env.sb3_vec import BatchedVecEnv
from learning.env.single import EnvConfig, SSMRTrackingEnv
from learning.env.vector import SSMRTrackingVectorEnv
from learning.training.train import main
from sim.references import Lemniscate, Square, WaypointPath
from tests.conftest import TINY_ALGORITHM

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


@pytest.mark.parametrize("shape", [(2, 3), (3,), (6,), (3, 2, 1), (1, 2)])
def test_actions_not_of_shape_n_by_2_are_refused_with_both_shapes(shape):
    """(2, N) used to be regrouped into (N, 2), handing robots each other's commands."""
    envs = SSMRTrackingVectorEnv(3, CONFIG)
    envs.reset(seed=0)
    with pytest.raises(ValueError) as error:
        envs.step(np.zeros(shape))
    message = str(error.value)
    assert "shape (3, 2)" in message and f"got shape {shape}" in message
    assert envs.plant_step.t.tolist() == [0.0, 0.0, 0.0]  # nothing was stepped


def _assert_env_k_is_the_single_env(config, n: int, steps: int, seed: int) -> int:
    """Step a vector env and n single envs (reset(seed + k), then reset() after each
    episode) with the same actions; returns the number of episodes that ended."""
    envs = SSMRTrackingVectorEnv(n, config)
    singles = [SSMRTrackingEnv(config) for _ in range(n)]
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
    return ends


def test_env_k_reproduces_the_single_env_seeded_alike_across_autoresets():
    """Env k with reset(seed=s) is the single env with reset(seed=s + k), then reset() after
    each episode: the same references, conditions, curriculum and numbers to rounding
    (the batched plant's vectorised cos/sin differ from libm's in the last bits)."""
    n = 3  # 100-step episodes: two autoresets per env at least
    assert _assert_env_k_is_the_single_env(CONFIG, n, steps=230, seed=7) >= 2 * n


def test_env_k_reproduces_the_single_env_on_squares_with_the_paper_layout():
    """Half the episodes on squares (the reference table's other formula), world-frame
    observations and the EKF correction."""
    config = dataclasses.replace(
        CONFIG,
        distribution=dataclasses.replace(CONFIG.distribution, rectangle_fraction=0.5),
        observation=ObservationConfig(layout="paper", ekf_correction=True),
    )
    envs = SSMRTrackingVectorEnv(4, config)
    envs.reset(seed=1)
    assert {type(r).__name__ for r in envs.references} == {"Square", "Lemniscate"}
    assert _assert_env_k_is_the_single_env(config, 4, steps=120, seed=1) >= 4


def test_a_step_runs_the_observation_and_reward_code_once_for_all_robots(monkeypatch):
    """No per-robot Python loop on the step path: one Frame and one reward_terms call per
    step at N = 2 and at N = 64 alike; episode draws only for the robots whose episode ended."""
    import learning.env.vector as vector

    calls = {"Frame": 0, "reward_terms": 0, "draw_episode": 0}

    def counted(name, function):
        def wrapper(*args, **kwargs):
            calls[name] += 1
            return function(*args, **kwargs)

        return wrapper

    for name in calls:
        monkeypatch.setattr(vector, name, counted(name, getattr(vector, name)))
    for n in (2, 64):
        envs = SSMRTrackingVectorEnv(n, CONFIG)
        envs.reset(seed=0)
        assert calls["draw_episode"] == n
        for key in calls:
            calls[key] = 0
        for _ in range(20):  # standing still: nothing ends within 2 s
            _, _, terminated, truncated, _ = envs.step(np.zeros((n, 2)))
            assert not (terminated | truncated).any()
        assert calls == {"Frame": 20, "reward_terms": 20, "draw_episode": 0}


def test_the_reference_table_is_each_robots_own_reference():
    """Lemniscates and squares side by side, at times before the start, along the way and
    after the end, against each reference's own scalar formula."""
    rng = np.random.default_rng(0)
    references = [
        Lemniscate.randomised(rng, duration=60.0) if k % 2 else Square(4.0, 0.5, 1, (1.0, -1.0))
        for k in range(6)
    ]
    table = ReferenceTable(6)
    for k, reference in enumerate(references):
        table.assign(k, reference)
    t = rng.uniform(-5.0, 70.0, (6, 9))
    expected = [[ref.state_scalar(float(tk)) for tk in row] for ref, row in zip(references, t)]
    np.testing.assert_allclose(table.state(t), expected, rtol=0, atol=1e-12)
    rows = np.array([4, 1])
    np.testing.assert_allclose(table.state(t[rows, 0], rows), np.array(expected)[rows, 0])
    with pytest.raises(ValueError, match="Lemniscate or a Square"):
        table.assign(0, WaypointPath([[0, 0], [1, 0]], speed=0.5))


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
    starts = {tuple(np.round(envs.references[k].state_scalar(0.0)[:2], 9)) for k in range(8)}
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


#: One off-policy LSTM agent runs in the fast tier; PPO-LSTM (about 8 s) and the MLP agents
#: train on batched envs in the slow tier (the fast tier trains each MLP agent in
#: tests/test_training_command.py).
_DEFAULT = ("td3_lstm",)


@pytest.mark.parametrize(
    "agent",
    [
        a if a in _DEFAULT else pytest.param(a, marks=pytest.mark.slow)
        for a in sorted(TINY_ALGORITHM)
    ],
)
def test_training_smoke_run_on_four_batched_envs(tmp_path, tiny_config, agent):
    config = tiny_config(agent, total_steps=2000, eval_freq=1000)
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
