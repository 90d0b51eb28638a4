"""The error tails (leaky error integral, error rate) and the dense preview: closed forms,
resets, clipping, sizes, names, and the vector env building what the single env builds."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from learning.config import ConfigError, from_dict
from learning.env.observations import (
    ERROR_TAIL_SIZE,
    INTEGRAL_SCALE,
    ErrorMemory,
    Frame,
    ObservationBuilder,
    ObservationConfig,
    build_observation,
    layout,
    observation_entries,
    preview_grid,
)
from plant.params import InputLimits
from tests.test_vec_env import CONFIG, _assert_env_k_is_the_single_env

LIMITS = InputLimits()
DENSE = preview_grid(10, 2.0)
TAILS = ObservationConfig(preview_times=DENSE, error_integral=True, error_rate=True)
#: where the tails sit in TAILS's vector: after the 9 + 3 K layout entries
INTEGRAL = slice(9 + 3 * len(DENSE), 9 + 3 * len(DENSE) + ERROR_TAIL_SIZE)
RATE = slice(INTEGRAL.stop, INTEGRAL.stop + ERROR_TAIL_SIZE)


def _still(pose=(0.0, 0.0, 0.0)):
    """A reference standing still at ``pose`` (x_r, y_r, psi_r)."""
    return lambda t: (*pose, 0.0, 0.0)


def test_the_dense_preview_is_ten_points_over_two_seconds():
    assert DENSE == (0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0)
    names = [e["name"] for e in observation_entries(TAILS, LIMITS)]
    assert [n for n in names if n.startswith("d_s@")] == [f"d_s@{tau:g}s" for tau in DENSE]
    for bad in ((0, 2.0), (10, 0.0), (True, 2.0)):
        with pytest.raises(ValueError, match="preview"):
            preview_grid(*bad)


@pytest.mark.parametrize(
    "options, actor, size",
    [
        ({}, 18, 18),
        ({"error_integral": True}, 21, 21),
        ({"error_rate": True}, 21, 21),
        ({"preview_times": DENSE, "error_integral": True, "error_rate": True}, 45, 45),
        (
            {
                "preview_times": DENSE,
                "ekf_correction": True,
                "error_integral": True,
                "error_rate": True,
                "privileged_critic": True,
            },
            50,
            65,
        ),
        ({"layout": "paper", "error_integral": True, "error_rate": True}, 17, 17),
    ],
)
def test_sizes_follow_the_documented_formula(options, actor, size):
    config = ObservationConfig(**options)
    assert (config.actor_size, config.size) == (actor, size)
    assert len(layout(config, LIMITS).entries) == size


def test_sidecar_names_units_and_scales_of_the_tails_in_order():
    config = dataclasses.replace(TAILS, ekf_correction=True, privileged_critic=True)
    entries = observation_entries(config, LIMITS)
    names = [e["name"] for e in entries]
    start = names.index("int_e_s")
    assert names[start - 1] == "c_omega"  # after the EKF correction, before the critic's
    assert names[start : start + 7] == [
        "int_e_s",
        "int_e_n",
        "int_e_psi",
        "rate_e_s",
        "rate_e_n",
        "rate_e_psi",
        "privileged_true_e_s",
    ]
    tails = entries[start : start + 6]
    assert [e["unit"] for e in tails] == ["m s", "m s", "rad s", "m/s", "m/s", "rad/s"]
    scales = [e["scale"] for e in tails]
    assert scales == [*INTEGRAL_SCALE, LIMITS.v_max, LIMITS.v_max, LIMITS.omega_max]


def test_the_tails_round_trip_through_a_config_mapping():
    """As the sidecar stores them (asdict, JSON lists) and the deployed builder reads them."""
    config = dataclasses.replace(TAILS, integral_time=3.0, integral_scale=(0.5, 0.4, 0.3))
    data = json.loads(json.dumps(dataclasses.asdict(config)))  # tuples become lists
    assert from_dict(ObservationConfig, data) == config
    with pytest.raises(ConfigError, match="integral_time must be > 0"):
        from_dict(ObservationConfig, {**data, "integral_time": 0.0})
    with pytest.raises(ConfigError, match="integral_scale must be > 0"):
        from_dict(ObservationConfig, {**data, "integral_scale": [1.0, -1.0, 1.0]})


def test_a_constant_error_integrates_to_the_geometric_sum():
    """Robot still at the origin, heading 0, the reference still at (0.1, -0.05, 0.02):
    e = (0.1, -0.05, 0.02) every step, so I_k = e dt (1 - lambda^k) / (1 - lambda)."""
    dt, big_t = 0.1, 2.0
    scale = (2.0, 2.0, 2.0)  # wide enough that nothing clips over 40 steps
    config = dataclasses.replace(TAILS, integral_time=big_t, integral_scale=scale)
    builder = ObservationBuilder(config)
    e = np.array([0.1, -0.05, 0.02])
    lam = math.exp(-dt / big_t)
    for k in range(40):
        obs = builder(k * dt, [0.0, 0.0, 0.0, 0.0, 0.0], _still(e), [0.0, 0.0])
        expected = e * dt * (1 - lam**k) / (1 - lam) / np.array(scale)
        np.testing.assert_allclose(obs[INTEGRAL], expected, rtol=1e-6, atol=1e-8)
        np.testing.assert_array_equal(obs[RATE], 0.0)  # a constant error does not change
    # the steady state is e T (1 - ...) to first order in dt / T: within 2.5 % here
    steady = e * dt / (1 - lam)
    np.testing.assert_allclose(steady, e * big_t, rtol=0.03)


def _wandering(k: int) -> list[float]:
    """An estimate moving on a smooth path, step k (0.1 s)."""
    t = 0.1 * k
    return [0.3 * math.sin(t), 0.2 * math.cos(0.7 * t), 0.5 * math.sin(0.3 * t), 0.2, 0.1]


def test_the_rate_is_the_finite_difference_of_the_errors():
    """Against the errors computed independently from each step's geometry."""
    config = dataclasses.replace(TAILS, error_integral=False)
    rate = slice(INTEGRAL.start, INTEGRAL.start + ERROR_TAIL_SIZE)
    builder = ObservationBuilder(config)
    pose = (0.25, -0.1, 0.4)

    def errors(est):
        c, s = math.cos(est[2]), math.sin(est[2])
        dx, dy = pose[0] - est[0], pose[1] - est[1]
        return np.array([c * dx + s * dy, -s * dx + c * dy, pose[2] - est[2]])

    previous = None
    for k in range(20):
        est = _wandering(k)
        obs = builder(0.1 * k, est, _still(pose), [0.0, 0.0])
        if previous is None:
            np.testing.assert_array_equal(obs[rate], 0.0)
        else:
            difference = (errors(est) - previous) / 0.1
            expected = difference / np.array([LIMITS.v_max, LIMITS.v_max, LIMITS.omega_max])
            np.testing.assert_allclose(obs[rate], expected, atol=1e-6)
        previous = errors(est)


def test_the_heading_rate_is_wrapped_across_pi():
    """psi_r - psi goes from +3.1 rad to -3.1 rad wrapped: a change of 2 pi - 6.2 rad."""
    builder = ObservationBuilder(dataclasses.replace(TAILS, error_integral=False))
    rate_psi = INTEGRAL.start + 2
    builder(0.0, [0.0, 0.0, -3.1, 0.0, 0.0], _still(), [0.0, 0.0])
    obs = builder(0.1, [0.0, 0.0, 3.1, 0.0, 0.0], _still(), [0.0, 0.0])
    expected = (2 * math.pi - 6.2) / 0.1 / LIMITS.omega_max
    assert obs[rate_psi] == pytest.approx(expected, rel=1e-5)


def test_reset_starts_the_tails_again_from_zero():
    builder = ObservationBuilder(TAILS)
    first = [builder(0.1 * k, _wandering(k), _still((0.3, 0.1, 0.2)), [0.0, 0.0]) for k in range(8)]
    assert np.all(first[-1][INTEGRAL] != 0.0) and np.all(first[-1][RATE] != 0.0)
    builder.reset()
    again = [builder(0.1 * k, _wandering(k), _still((0.3, 0.1, 0.2)), [0.0, 0.0]) for k in range(8)]
    np.testing.assert_array_equal(again, first)
    np.testing.assert_array_equal(first[0][INTEGRAL.start : RATE.stop], 0.0)


def test_the_tails_clip_to_plus_minus_one_keeping_the_sign():
    """A 2-m error (twice E) held for 5 s integrates to about 6.3 m s, six times J."""
    builder = ObservationBuilder(TAILS)
    for k in range(50):
        obs = builder(0.1 * k, [0.0, 0.0, 0.0, 0.0, 0.0], _still((-2.0, 2.0, 0.0)), [0.0, 0.0])
    np.testing.assert_array_equal(obs[INTEGRAL][:2], [-1.0, 1.0])
    jump = builder(5.0, [3.0, -3.0, 0.0, 0.0, 0.0], _still((-2.0, 2.0, 0.0)), [0.0, 0.0])
    np.testing.assert_array_equal(jump[RATE][:2], [-1.0, 1.0])  # a 30-m/s jump
    assert np.all(np.abs(jump) <= 1.0)


def test_the_stateless_builder_refuses_the_tails():
    with pytest.raises(ValueError, match="ObservationBuilder"):
        build_observation(TAILS, LIMITS, 0.0, [0.0] * 5, _still(), [0.0, 0.0])


def test_the_memory_of_n_robots_is_each_robots_own():
    """N robots at once, two reset mid-way, against one ErrorMemory per robot."""
    n, config = 4, TAILS
    table = layout(config, LIMITS)
    rng = np.random.default_rng(1)
    together = ErrorMemory(config.integral_time, n)
    alone = [ObservationBuilder(config) for _ in range(n)]
    pose = (0.2, -0.3, 1.0)
    for k in range(12):
        if k == 6:
            together.reset(np.array([True, False, True, False]))
            alone[0].reset(), alone[2].reset()
        estimates = rng.normal(0.0, 0.3, (n, 5))
        t = 0.1 * k
        frame = Frame(
            estimates.T,
            np.tile(np.array([*pose, 0.0, 0.0])[:, None], n),
            [tuple(np.full(n, v) for v in pose)] * len(config.preview_times),
            np.zeros((2, n)),
        )
        together.observe(frame, np.full(n, t), np.arange(n))
        rows = table.values(frame)
        for j, builder in enumerate(alone):
            np.testing.assert_allclose(
                rows[j], builder(t, estimates[j], _still(pose), [0.0, 0.0]), atol=1e-6
            )


def test_env_k_reproduces_the_single_env_with_the_tails_and_a_dense_preview():
    """As tests/test_vec_env.py's equality, with every tail on, across autoresets."""
    observation = dataclasses.replace(
        TAILS, ekf_correction=True, privileged_critic=True, integral_time=1.0
    )
    config = dataclasses.replace(CONFIG, observation=observation)
    assert _assert_env_k_is_the_single_env(config, 3, steps=230, seed=7) >= 6
