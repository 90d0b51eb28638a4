"""The privileged (asymmetric) critic: actors never read the critic-only entries, critics do."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import torch
import yaml
from stable_baselines3.common.env_util import make_vec_env

from controllers.base import ControllerInput
from learning.algos.recurrent.history import to_torch
from learning.algos.table import AGENTS, get_spec
from learning.deploy.controller import LearnedController
from learning.env.observations import PRIVILEGED_SIZE, ObservationConfig, preview_grid
from learning.env.single import EnvConfig, SSMRTrackingEnv
from learning.training.train import main
from sim.references import Lemniscate, initial_state
from tests.conftest import write_tiny_config

#: every tail before the critic's entries, and a 10-point preview over 2 s
OBSERVATION = ObservationConfig(
    preview_times=preview_grid(10, 2.0),
    ekf_correction=True,
    error_integral=True,
    error_rate=True,
    privileged_critic=True,
)
ENV = EnvConfig(randomization="randomized", observation=OBSERVATION)
ACTOR = OBSERVATION.actor_size


def _tiny(name: str):
    spec = get_spec(name)
    fast = (
        {"n_steps": 16, "batch_size": 16}
        if name.startswith("ppo")
        else {"learning_starts": 10, "batch_size": 16, "buffer_size": 500}
    )
    return spec, dataclasses.replace(spec.config(), **fast)


@pytest.fixture(scope="module", params=list(AGENTS))
def trained(request):
    """Each agent, built with the privileged critic and trained for a few steps."""
    torch.manual_seed(0)
    spec, config = _tiny(request.param)
    env = make_vec_env(SSMRTrackingEnv, n_envs=1, seed=0, env_kwargs={"config": ENV})
    model = spec.build(env, config, 0, None, privileged_dim=OBSERVATION.privileged_size)
    model.learn(48)
    return request.param, model


def _observations(steps: int = 12) -> np.ndarray:
    env = SSMRTrackingEnv(ENV)
    rows = [env.reset(seed=3)[0]]
    rng = np.random.default_rng(0)
    for _ in range(steps - 1):
        rows.append(env.step(rng.uniform(-1, 1, 2).astype(np.float32))[0])
    return np.array(rows)


def _scramble(obs: np.ndarray, seed: int) -> np.ndarray:
    other = obs.copy()
    other[..., ACTOR:] = np.random.default_rng(seed).uniform(-1, 1, other[..., ACTOR:].shape)
    return other


def _actions(model, observations, deterministic: bool) -> np.ndarray:
    """Actions along one episode (memory carried), sampled from a fixed torch seed."""
    torch.manual_seed(5)
    state, start, out = None, np.ones(1, bool), []
    for obs in observations:
        action, state = model.predict(obs[None], state, start, deterministic=deterministic)
        start = np.zeros(1, bool)
        out.append(action)
    return np.array(out)


def test_actor_ignores_the_privileged_entries(trained):
    name, model = trained
    observations = _observations()
    modes = (True, False) if get_spec(name).stochastic else (True,)
    for deterministic in modes:
        reference = _actions(model, observations, deterministic)
        for seed in (1, 2):
            np.testing.assert_array_equal(
                _actions(model, _scramble(observations, seed), deterministic), reference
            )
        zeros = observations.copy()
        zeros[:, ACTOR:] = 0.0  # what a deployed agent feeds
        np.testing.assert_array_equal(_actions(model, zeros, deterministic), reference)
    assert np.any(observations[:, ACTOR:] != 0.0)


def _critic_values(name: str, model, observations: np.ndarray) -> np.ndarray:
    policy = model.policy
    obs = torch.as_tensor(observations, dtype=torch.float32)
    actions = torch.zeros(len(obs), 2)
    with torch.no_grad():
        if name == "ppo":
            return policy.predict_values(obs).numpy()
        if name == "ppo_lstm":
            hidden = policy.lstm_hidden_state_shape
            states = (torch.zeros(hidden[0], len(obs), hidden[2]),) * 2
            return policy.predict_values(obs, states, torch.ones(len(obs))).numpy()
        if get_spec(name).recurrent:
            history = to_torch(policy.observe(observations, None, None))
            return policy.critic(history, actions)[0].numpy()
        return policy.critic(obs, actions)[0].numpy()


def test_critic_reads_the_privileged_entries(trained):
    name, model = trained
    observations = _observations(6)
    before = _critic_values(name, model, observations)
    after = _critic_values(name, model, _scramble(observations, 1))
    assert np.all(np.abs(after - before) > 0), name


def test_saved_model_keeps_the_split(trained, tmp_path):
    name, model = trained
    model.save(tmp_path / "model.zip")
    loaded = get_spec(name).load(str(tmp_path / "model.zip"))
    observations = _observations(6)
    reference = _actions(model, observations, True)
    np.testing.assert_allclose(_actions(loaded, observations, True), reference, atol=1e-6)
    scrambled = _actions(loaded, _scramble(observations, 4), True)
    np.testing.assert_array_equal(scrambled, _actions(loaded, observations, True))


def test_the_privileged_tail_is_filled_in_training_and_zero_at_deployment():
    env = SSMRTrackingEnv(ENV)
    obs, _ = env.reset(seed=2)
    assert obs.shape == (OBSERVATION.actor_size + PRIVILEGED_SIZE,)
    tail = obs[ACTOR:]
    state, ref = env.plant_step.state, env._sample(env.reference_time)
    e_s = math.cos(state[2]) * (ref[0] - state[0]) + math.sin(state[2]) * (ref[1] - state[1])
    assert tail[0] == pytest.approx(np.clip(e_s, -1, 1), abs=1e-6)
    patch = env.plant_step.patch
    np.testing.assert_allclose(tail[5:7], [patch.slip_ratio, patch.yaw_slip], atol=1e-6)
    ratios = np.array(env.conditions.params.beta) / np.array(env._base_plant.params.beta) - 1
    np.testing.assert_allclose(tail[10:14], ratios[[0, 1, 3, 5]], atol=1e-6)
    assert tail[14] == pytest.approx(math.log2(env.conditions.sensor_noise_scale), abs=1e-6)

    class Recorder:
        observation_space = env.observation_space

        def __init__(self):
            self.seen = []

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            self.seen.append(obs[0].copy())
            return np.zeros((1, 2), np.float32), None

    model = Recorder()
    controller = LearnedController(model, OBSERVATION)
    reference = Lemniscate()
    controller.reset(0)
    controller.act(ControllerInput(0.0, initial_state(reference), np.zeros((5, 5)), reference))
    assert model.seen[0].shape == obs.shape and np.all(model.seen[0][ACTOR:] == 0.0)


# --- smoke training through the command line ------------------------------------------------

SMOKE = {
    "td3": {"buffer_size": 4000, "batch_size": 32, "learning_starts": 200, "train_freq": 4},
    "td3_lstm": {
        "buffer_size": 4000,
        "batch_size": 32,
        "learning_starts": 200,
        "train_freq": 4,
        "window": 16,
    },
}


@pytest.mark.parametrize(
    "agent",
    # the slow tier: about 7 s each; the fast tier trains every agent with the critic
    # (test_every_agent_trains_with_the_privileged_critic_and_every_tail)
    [pytest.param(a, marks=pytest.mark.slow) for a in ("td3", "td3_lstm")],  # SMOKE's keys
)
def test_two_thousand_steps_with_a_privileged_critic_on_randomized_ground(tmp_path, agent):
    data = {
        "agent": agent,
        "train": {
            "total_steps": 2000,
            "eval_freq": 1000,
            "lemniscate_duration": 12.0,
            "square_duration": 12.0,
            "final_seeds": [0],
            "check_duration": 12.0,
        },
        "env": {
            "episode_length": 20.0,
            "randomization": {"name": "randomized", "terrain": {"switch_time": [2, 18]}},
            "observation": {"ekf_correction": True, "privileged_critic": True},
        },
        "algorithm": SMOKE[agent],
    }
    config = tmp_path / "config.yaml"
    config.write_text(yaml.safe_dump(data))
    out = tmp_path / "out"
    argv = ["--agent", agent, "--config", str(config), "--out", str(out)]
    assert main([*argv, "--workdir", str(tmp_path / "work")]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "complete" and manifest["steps"] >= 2000
    assert manifest["config"]["env"]["randomization"]["name"] == "randomized"
    assert manifest["episodes"] >= 2000 * 0.1 / 20.0 - 1
    rows = (out / "evaluations.csv").read_text().splitlines()
    assert rows[0].split(",")[:4] == ["steps", "episodes", "wall_s", "mean_episode_reward"]
    assert len(rows) == 3
    controller = LearnedController.from_checkpoint(out, expect_agent=agent)
    reference = Lemniscate()
    controller.reset(0)
    u = controller.act(ControllerInput(0.0, initial_state(reference), np.zeros((5, 5)), reference))
    assert u.shape == (2,) and np.all(np.isfinite(u))


@pytest.mark.parametrize(
    "agent", [a if a == "ppo_lstm" else pytest.param(a, marks=pytest.mark.slow) for a in AGENTS]
)
def test_every_agent_trains_with_the_privileged_critic_and_every_tail(tmp_path, agent):
    """The tiny config (tests/conftest.py) with :data:`OBSERVATION`: training, evaluation,
    saving and loading run, and the loaded controller reads the 65-entry vector."""
    path = write_tiny_config(tmp_path, agent)
    data = yaml.safe_load(path.read_text())
    data["env"]["observation"] = json.loads(json.dumps(dataclasses.asdict(OBSERVATION)))
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "out"
    argv = ["--agent", agent, "--config", str(path), "--out", str(out)]
    assert main([*argv, "--workdir", str(tmp_path / "work")]) == 0
    controller = LearnedController.from_checkpoint(out, expect_agent=agent, trust=True)
    assert controller.observation == OBSERVATION
    assert controller.model.observation_space.shape == (OBSERVATION.size,) == (65,)
    reference = Lemniscate()
    controller.reset(0)
    u = controller.act(ControllerInput(0.0, initial_state(reference), np.zeros((5, 5)), reference))
    assert u.shape == (2,) and np.all(np.isfinite(u))
