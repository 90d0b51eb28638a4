"""The SSMRTracking-v0 contract: spaces, seeding, checkers, observations and reward terms."""

from __future__ import annotations

import math
import warnings
from dataclasses import replace

import gymnasium
import gymnasium.utils.env_checker
import numpy as np
import pytest

import learning
from controllers.base import ControllerInput
from learning.deploy.controller import LearnedController
from learning.env.episode import outcome
from learning.env.observations import ObservationConfig, build_observation
from learning.env.reward import TERMS, RewardConfig, reward_terms
from learning.env.single import EnvConfig, SSMRTrackingEnv, TrainingDistribution
from plant.angles import wrap_angle
from plant.params import Geometry, InputLimits
from plant.terrain import SlipPatch, wheel_slip

GAINS = RewardConfig()
GEOMETRY = Geometry()


def _rollout(env, seed, steps=30):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(123)
    rows = [obs]
    rewards = []
    for _ in range(steps):
        obs, reward, *_ = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        rows.append(obs)
        rewards.append(reward)
    return np.array(rows), np.array(rewards)


def test_make_registers_the_env_with_its_spaces():
    env = gymnasium.make(learning.ENV_ID)
    assert env.observation_space == gymnasium.spaces.Box(-1, 1, (18,), np.float32)
    assert env.action_space == gymnasium.spaces.Box(-1, 1, (2,), np.float32)
    obs, info = env.reset(seed=0)
    assert obs.shape == (18,) and obs.dtype == np.float32 and info == {}


def test_paper_layout_has_the_eleven_vector():
    config = EnvConfig(observation=ObservationConfig(layout="paper"))
    env = SSMRTrackingEnv(config)
    assert env.observation_space.shape == (11,)
    obs, _ = env.reset(seed=1)
    assert np.all(np.abs(obs) <= 1.0)


def test_same_seed_same_trajectory_and_other_seed_differs():
    a_obs, a_rew = _rollout(SSMRTrackingEnv(), seed=5)
    b_obs, b_rew = _rollout(SSMRTrackingEnv(), seed=5)
    np.testing.assert_array_equal(a_obs, b_obs)
    np.testing.assert_array_equal(a_rew, b_rew)
    c_obs, _ = _rollout(SSMRTrackingEnv(), seed=6)
    assert not np.allclose(a_obs, c_obs)


def test_reseeding_restarts_the_curriculum():
    env = SSMRTrackingEnv()
    first, _ = env.reset(seed=2)
    env.reset()
    again, _ = env.reset(seed=2)
    np.testing.assert_array_equal(first, again)


@pytest.mark.parametrize("layout", ["robot_preview", "paper"])
def test_both_env_checkers_pass_without_warnings(layout):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = SSMRTrackingEnv(EnvConfig(observation=ObservationConfig(layout=layout)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gymnasium.utils.env_checker.check_env(env, skip_render_check=True)
        sb3_check_env(env, warn=True)


def test_observation_comes_from_the_estimate_and_matches_the_adapter():
    """The adapter, fed the env's estimates, builds bit-identical observations."""

    class Recorder:
        def __init__(self):
            self.seen = []

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            self.seen.append(obs[0].copy())
            return np.array([[0.4, -0.2]], dtype=np.float32), None

    env = SSMRTrackingEnv(EnvConfig(distribution=TrainingDistribution(random_phase=False)))
    obs, _ = env.reset(seed=3)
    model = Recorder()
    controller = LearnedController(model, env.config.observation)
    env_obs = [obs]
    for _ in range(10):
        cov = np.zeros((5, 5))
        estimate = env.plant_step.estimate
        controller.act(ControllerInput(env.reference_time, estimate, cov, env.reference))
        obs, *_ = env.step(np.array([0.4, -0.2], dtype=np.float32))
        env_obs.append(obs)
    np.testing.assert_array_equal(np.array(model.seen), np.array(env_obs[:10]))
    from_truth = build_observation(
        env.config.observation,
        InputLimits(),
        env.reference_time,
        env.plant_step.state,
        env.reference.state_scalar,
        np.array([0.4, -0.2]),
    )
    assert not np.array_equal(from_truth, obs)


def test_robot_frame_errors_and_wrapped_heading():
    config = ObservationConfig(preview_times=(1.0,))

    def sample(t):
        return (1.0, 0.0, math.pi - 0.1, 0.5, 0.0)

    # robot at the origin heading +y: the reference 1 m along +x lies to its right
    obs = build_observation(config, InputLimits(), 0.0, [0, 0, math.pi / 2, 0, 0], sample, [0, 0])
    assert obs[0] == pytest.approx(0.0, abs=1e-7) and obs[1] == pytest.approx(-1.0)
    paper = build_observation(
        ObservationConfig(layout="paper"),
        InputLimits(),
        0.0,
        [0, 0, -math.pi + 0.1, 0, 0],
        sample,
        [0, 0],
    )
    assert paper[8] == pytest.approx(wrap_angle(-0.2) / math.pi)


def test_truncation_at_episode_length_and_termination_far_off_path():
    env = SSMRTrackingEnv(EnvConfig(episode_length=1.0))
    env.reset(seed=0)
    flags = [env.step(np.zeros(2, dtype=np.float32))[2:4] for _ in range(10)]
    assert flags[-1] == (False, True) and all(f == (False, False) for f in flags[:-1])
    env = SSMRTrackingEnv()
    env.reset(seed=0)
    for _ in range(200):  # drive away at full speed
        _, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0], np.float32))
        if terminated:
            break
    assert terminated and not truncated and info["distance"] > 2.0
    assert reward < info["reward"] - 0.99 * GAINS.termination_penalty


def test_heading_curriculum_grows_and_saturates():
    d = TrainingDistribution()
    assert d.heading_offset(0) == 0.0
    assert d.heading_offset(10) == pytest.approx(10 * math.pi / 3600)
    assert d.heading_offset(10**6) == pytest.approx(2 * math.pi / 3)


# --- reward terms on hand-made states -------------------------------------------------------

REF = (1.0, 2.0, 0.3, 0.4, 0.0)


FLAT = SlipPatch()


def _terms(state=REF, u=(0.4, 0.0), patch=FLAT, prev_potential=None):
    wheels = wheel_slip(state[3], state[4], patch, GEOMETRY, 0.15)
    if prev_potential is None:
        prev_potential = -GAINS.k_shape * math.hypot(REF[0] - state[0], REF[1] - state[1])
    return reward_terms(GAINS, state, REF, u, wheels, prev_potential)


def test_zero_error_gives_the_maximum_reward():
    terms = _terms()
    assert terms["reward"] == pytest.approx(3.0)
    assert set(TERMS) <= set(terms)


@pytest.mark.parametrize(("term", "index"), [("r_p", 0), ("r_p", 1), ("r_psi", 2), ("r_v", 3)])
def test_each_tracking_term_falls_with_its_error(term, index):
    values = []
    for error in (0.0, 0.05, 0.2, 0.8):
        state = list(REF)
        state[index] -= error
        values.append(_terms(tuple(state))[term])
    assert values[0] == pytest.approx(1.0)
    assert all(a > b for a, b in zip(values, values[1:]))


def test_heading_error_is_wrapped():
    state = list(REF)
    state[2] += 2 * math.pi + 0.1
    assert _terms(tuple(state))["r_psi"] == pytest.approx(math.exp(-0.05) - 0.05)


def test_turning_input_and_slip_penalties_grow():
    turns = [_terms(u=(0.4, w))["r_omega"] for w in (0.0, 0.5, 1.0)]
    assert turns[0] == 0.0 and turns[0] > turns[1] > turns[2]
    slips = [_terms(patch=SlipPatch(slip_ratio=i))["r_s"] for i in (0.0, 0.1, 0.3)]
    assert slips[0] == 0.0 and slips[0] > slips[1] > slips[2]
    turning = [_terms(state=(*REF[:4], w))["r_s"] for w in (0.0, 0.3, 0.6)]
    assert turning[0] > turning[1] > turning[2]  # the skid-steer's sideways skid


def test_shaping_is_the_potential_difference():
    state = (REF[0] - 0.3, REF[1], *REF[2:])
    closer = _terms(state, prev_potential=-GAINS.k_shape * 0.5)
    assert closer["r_shape"] == pytest.approx(GAINS.k_shape * (0.5 - 0.3))
    assert closer["potential"] == pytest.approx(-GAINS.k_shape * 0.3)


def test_step_info_holds_every_term_and_they_sum_to_the_reward():
    env = SSMRTrackingEnv()
    env.reset(seed=4)
    _, reward, terminated, _, info = env.step(np.array([0.3, 0.2], np.float32))
    assert not terminated
    assert reward == pytest.approx(sum(info[t] for t in TERMS))


def test_bad_configs_are_rejected():
    with pytest.raises(ValueError, match="layout"):
        ObservationConfig(layout="global")
    with pytest.raises(ValueError, match="k_psi"):
        RewardConfig(k_psi=-1.0)
    with pytest.raises(ValueError):
        replace(TrainingDistribution(), rectangle_fraction=2.0)


# --- the same code for one robot and for N ------------------------------------------------


def test_reward_terms_of_n_robots_at_once_are_each_robots_terms():
    rng = np.random.default_rng(2)
    n = 7
    state = rng.normal(0.0, 1.0, (n, 5))
    ref = state + rng.normal(0.0, 0.5, (n, 5))
    u = rng.uniform(-1.0, 1.0, (n, 2))
    wheels = [
        wheel_slip(s[3], s[4], SlipPatch(slip_ratio=i, lateral_drift=0.02), GEOMETRY, 0.15)
        for s, i in zip(state, rng.uniform(0.0, 0.3, n))
    ]
    by_wheel = type(wheels[0])(*(np.array(field).T for field in zip(*wheels)))
    prev = rng.normal(-1.0, 0.5, n)
    batch = reward_terms(GAINS, state.T, ref.T, u.T, by_wheel, prev)
    for k in range(n):
        one = reward_terms(GAINS, state[k].tolist(), ref[k].tolist(), u[k], wheels[k], prev[k])
        for key, value in one.items():
            assert batch[key][k] == pytest.approx(value, abs=1e-12)


def test_outcome_rules_on_hand_made_distances_and_times():
    config = EnvConfig(episode_length=2.0, max_distance=1.5)
    ref = np.zeros((5, 4))
    state = np.zeros((5, 4))
    state[0] = [1.5, 1.2, 1.0, 0.3]  # with y: distances 1.5 (not beyond), 2.0, 1.0 and 0.5
    state[1] = [0.0, 1.6, 0.0, 0.4]
    t = np.array([0.5, 2.0, 2.0, 1.9])
    reward = np.array([1.0, 1.0, 1.0, 1.0])
    distance, terminated, truncated, penalised = outcome(config, state, ref, t, reward)
    np.testing.assert_allclose(distance, [1.5, 2.0, 1.0, 0.5], rtol=1e-15)
    np.testing.assert_array_equal(terminated, [False, True, False, False])
    np.testing.assert_array_equal(truncated, [False, False, True, False])  # ended ones are not
    np.testing.assert_array_equal(penalised, [1.0, 1.0 - GAINS.termination_penalty, 1.0, 1.0])
    one = outcome(config, state[:, 1].tolist(), ref[:, 1].tolist(), 2.0, 1.0)
    assert one == (2.0, True, False, 1.0 - GAINS.termination_penalty)
