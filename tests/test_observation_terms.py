"""The slip-revealing EKF-correction terms: what the EKF's update did, built alike everywhere."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from controllers import registry
from controllers.base import ControllerInput
from learning.deploy.controller import LearnedController
from learning.env.observations import (
    CORRECTION_SIZE,
    Frame,
    ObservationBuilder,
    ObservationConfig,
    Truth,
    build_observation,
    ekf_correction,
    layout,
    observation_entries,
    preview_grid,
    reference_sampler,
)
from learning.env.single import EnvConfig, SSMRTrackingEnv, TrainingDistribution
from plant.interface import Plant, PlantConfig
from plant.params import InputLimits, ModelParams
from plant.terrain import Terrain
from sim.references import Lemniscate, initial_state
from sim.runner import run_episode

NOMINAL = ModelParams()


def test_the_correction_is_the_ekf_gain_times_its_innovation():
    """On the nominal plant the EKF predicts with the nominal model, so the estimate's move
    away from that prediction is exactly the filter's K y (rotated into the robot frame)."""
    plant = Plant(PlantConfig())
    reference = Lemniscate()
    out = plant.reset(4, initial_state(reference))
    rng = np.random.default_rng(1)
    checked = 0
    for _ in range(150):
        previous = out.estimate
        out = plant.step(rng.uniform([-0.2, -1.0], [1.0, 1.0]))
        got = ekf_correction(previous, out.estimate, out.u, 0.1, NOMINAL, 2)
        if plant.estimator.last_nis is None:  # nothing fused: the estimate is the prediction
            np.testing.assert_allclose(got, 0.0, atol=1e-12)
            continue
        ky = (plant.estimator.filter.K @ plant.estimator.filter.y)[:5, 0]
        psi_prior = out.estimate[2] - ky[2]
        c, s = math.cos(psi_prior), math.sin(psi_prior)
        expected = [c * ky[0] + s * ky[1], -s * ky[0] + c * ky[1], *ky[2:]]
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9)
        checked += 1
    assert checked > 100


def _mean_correction(terrain: str, beta_scale: float) -> np.ndarray:
    config = PlantConfig(params=NOMINAL.scaled(beta_scale), terrain=Terrain.from_preset(terrain))
    trace = run_episode(registry.make("pi"), Lemniscate(), config, 0, duration=60.0)
    est = np.column_stack([trace.x_hat, trace.y_hat, trace.psi_hat, trace.v_hat, trace.omega_hat])
    u = np.column_stack([trace.u_v, trace.u_omega])
    rows = [ekf_correction(est[k - 1], est[k], u[k - 1], 0.1, NOMINAL, 2) for k in range(1, 600)]
    return np.mean(rows[100:], axis=0)


def test_slip_shows_as_a_bias_of_the_along_track_correction():
    """Position fixes keep pulling the estimate back when the ground slips (std of one
    sample ~0.019 m, so 500 samples resolve the mean to ~1 mm)."""
    flat = _mean_correction("flat", 1.0)
    slippery = _mean_correction("slippery_uneven", 1.25)
    assert abs(flat[0]) < 0.003
    assert slippery[0] < -0.005


def test_builder_starts_at_zero_and_needs_no_memory_without_the_terms():
    config = ObservationConfig(ekf_correction=True)
    builder = ObservationBuilder(config)
    sample = reference_sampler(Lemniscate())
    first = builder(0.0, [0.1, 0.0, 0.2, 0.0, 0.0], sample, [0.0, 0.0])
    n = config.actor_size
    np.testing.assert_array_equal(first[n - CORRECTION_SIZE : n], 0.0)
    # at rest with zero input the nominal prediction stays put: a 2-cm jump along +x is
    # the whole correction, rotated into the frame of the heading 0.2 rad
    moved = builder(0.1, [0.12, 0.0, 0.2, 0.0, 0.0], sample, [0.0, 0.0])
    c_s, c_n = moved[n - CORRECTION_SIZE : n - CORRECTION_SIZE + 2]
    assert c_s == pytest.approx(math.cos(0.2) * 0.02 / 0.05, rel=1e-5)
    assert c_n == pytest.approx(-math.sin(0.2) * 0.02 / 0.05, rel=1e-5)
    builder.reset()
    again = builder(0.0, [0.1, 0.0, 0.2, 0.0, 0.0], sample, [0.0, 0.0])
    np.testing.assert_array_equal(again, first)
    plain = ObservationConfig()
    args = (0.3, [0.1, 0.0, 0.2, 0.0, 0.0], sample, [0.5, 0.1])
    np.testing.assert_array_equal(
        ObservationBuilder(plain)(*args), build_observation(plain, InputLimits(), *args)
    )
    with pytest.raises(ValueError, match="ObservationBuilder"):
        build_observation(config, InputLimits(), *args)


@pytest.mark.parametrize("layout", ["robot_preview", "paper"])
@pytest.mark.parametrize("error_tails", [False, True])
def test_adapter_builds_the_env_observation_bit_for_bit(layout, error_tails):
    """With the EKF correction on, randomized ground and the privileged slots (zero in the
    adapter, so compared on the actor's part); with the error tails, also a 10-point
    preview over 2 s."""

    class Recorder:
        def __init__(self):
            self.seen = []

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            self.seen.append(obs[0].copy())
            return np.array([[0.4, -0.2]], dtype=np.float32), None

    observation = ObservationConfig(layout=layout, ekf_correction=True, privileged_critic=True)
    if error_tails:
        observation = dataclasses.replace(
            observation, preview_times=preview_grid(10, 2.0), error_integral=True, error_rate=True
        )
    env = SSMRTrackingEnv(
        EnvConfig(
            observation=observation,
            randomization="randomized",
            distribution=TrainingDistribution(random_phase=False),
        )
    )
    model = Recorder()
    controller = LearnedController(model, observation)
    for episode in range(2):
        obs, _ = env.reset(seed=3 + episode)
        controller.reset(episode)
        env_obs = [obs]
        for _ in range(15):
            estimate = env.plant_step.estimate
            cov = np.zeros((5, 5))
            controller.act(ControllerInput(env.reference_time, estimate, cov, env.reference))
            obs, *_ = env.step(np.array([0.4, -0.2], dtype=np.float32))
            env_obs.append(obs)
        seen = np.array(model.seen[-15:])[:, : observation.actor_size]
        np.testing.assert_array_equal(seen, np.array(env_obs[:15])[:, : observation.actor_size])
        tails = observation.actor_size - (6 if error_tails else 0)
        assert np.any(seen[1:, tails - CORRECTION_SIZE : tails] != 0.0)
        assert np.all(seen[1:, tails:] != 0.0)  # the error tails, where on


# --- one table, one robot or N ----------------------------------------------------------------


def _random_frames(config: ObservationConfig, n: int, seed: int = 0):
    """N robots' quantities as arrays (N,), and robot k's the same as floats."""
    rng = np.random.default_rng(seed)
    estimate = rng.normal(0.0, 1.0, (n, 5)) * [3, 3, 4, 0.5, 1]
    ref = estimate + rng.normal(0.0, 0.8, (n, 5))
    preview = ref[:, None, :3] + rng.normal(0.0, 1.5, (n, len(config.preview_times), 3))
    action = rng.uniform(-1, 1, (n, 2))
    correction = rng.normal(0.0, 0.05, (n, 5))
    truth = Truth(
        tuple(estimate.T + rng.normal(0.0, 0.3, (5, n))),
        tuple(rng.uniform(0.0, 0.3, (5, n))),
        tuple(rng.uniform(-0.2, 0.2, (4, n))),
        rng.uniform(-1.0, 1.0, n),
    )
    arrays = Frame(
        estimate.T,
        ref.T,
        [p.T for p in np.moveaxis(preview, 1, 0)],
        action.T,
        correction.T,
        truth,
    )
    floats = [
        Frame(
            estimate[k].tolist(),
            ref[k].tolist(),
            [p.tolist() for p in preview[k]],
            action[k].tolist(),
            correction[k].tolist(),
            Truth(*(tuple(float(c[k]) for c in field) for field in truth[:3]), truth[3][k]),
        )
        for k in range(n)
    ]
    return arrays, floats


@pytest.mark.parametrize("layout_name", ["robot_preview", "paper"])
def test_the_table_gives_n_robots_at_once_what_it_gives_each_robot(layout_name):
    """The array path (vector env) against the float path (single env, deployed agent)."""
    config = ObservationConfig(layout=layout_name, ekf_correction=True, privileged_critic=True)
    table = layout(config, InputLimits())
    arrays, floats = _random_frames(config, 9)
    batch = table.values(arrays)
    assert batch.shape == (9, config.size) and batch.dtype == np.float32
    assert batch.flags["C_CONTIGUOUS"]
    np.testing.assert_allclose(batch, [table.values(f) for f in floats], rtol=0, atol=1e-6)
    assert np.any(np.abs(batch) == 1.0) and np.any(np.abs(batch) < 1.0)  # clipping happens


def test_each_entry_is_its_named_quantity_over_its_scale_tails_included():
    """Closed form for the correction and privileged tails: the true robot at the estimate
    heading along +x, so the true robot-frame errors are world-frame ones."""
    config = ObservationConfig(preview_times=(1.0,), ekf_correction=True, privileged_critic=True)
    limits = InputLimits()
    ref = (0.3, -0.2, 0.4, 0.5, -0.6)
    correction = (0.01, -0.02, 0.005, 0.03, -0.04)
    truth = Truth(
        (0.0, 0.0, 0.0, 0.2, 0.1), (0.1, 0.2, 0.03, 0.4, 0.25), (0.1, -0.2, 0.05, 0.0), 0.5
    )
    obs = build_observation(
        config, limits, 0.0, [0, 0, 0, 0.2, 0.1], lambda t: ref, [0.1, 0.2], correction, truth
    )
    quantity = {
        "c_s": 0.01, "c_n": -0.02, "c_psi": 0.005, "c_v": 0.03, "c_omega": -0.04,
        "privileged_true_e_s": 0.3, "privileged_true_e_n": -0.2, "privileged_true_e_psi": 0.4,
        "privileged_true_e_v": 0.3, "privileged_true_e_omega": -0.7,
        "privileged_slip_ratio": 0.1, "privileged_yaw_slip": 0.2,
        "privileged_lateral_drift": 0.03, "privileged_rolling_resistance": 0.4,
        "privileged_unevenness": 0.25, "privileged_b1_ratio": 0.1, "privileged_b2_ratio": -0.2,
        "privileged_b4_ratio": 0.05, "privileged_b6_ratio": 0.0, "privileged_noise_octaves": 0.5,
    }  # fmt: skip
    entries = observation_entries(config, limits)
    tail = entries[config.actor_size - CORRECTION_SIZE :]
    assert [e["name"] for e in tail] == list(quantity)
    expected = [np.clip(quantity[e["name"]] / e["scale"], -1, 1) for e in tail]
    np.testing.assert_allclose(obs[config.actor_size - CORRECTION_SIZE :], expected, atol=1e-7)
    deployed = build_observation(
        config, limits, 0.0, [0, 0, 0, 0.2, 0.1], lambda t: ref, [0.1, 0.2], correction
    )
    np.testing.assert_array_equal(deployed[config.actor_size :], 0.0)
    np.testing.assert_array_equal(deployed[: config.actor_size], obs[: config.actor_size])
