"""Disturbances of the scenario plant (plant.disturbances): each one against what it must do
(closed forms, statistics, the sensors' streams), and zero levels equal to the nominal
plant to the bit for every controller family."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers import registry
from plant.batch import BatchPlant
from plant.disturbances import Disturbances, faulty_track, slip_patch, slip_step_terrain
from plant.dynamics import scalar_stepper
from plant.interface import Plant, PlantConfig
from plant.params import ModelParams
from plant.terrain import Terrain
from sim.references import Lemniscate
from sim.runner import run_episode

START = [0.0, 0.0, 0.0, 0.0, 0.0]
HALF_TRACK = ModelParams().geometry.half_track


def plant(estimator="oracle", **levels) -> Plant:
    return Plant(PlantConfig(estimator=estimator, disturbances=Disturbances(**levels)))


def drive(p: Plant, commands, seed=0):
    """Reset, then one step per command; the PlantStep of the reset and of every step."""
    out = [p.reset(seed, START)]
    return out + [p.step(u) for u in commands]


def test_latency_delays_a_step_command_by_exactly_the_latency():
    commands = [(0.0, 0.0)] * 5 + [(0.5, 0.3)] * 10
    steps = drive(plant(latency=0.3), commands)[1:]
    applied = np.array([s.u for s in steps])
    issued = np.array([s.command for s in steps])
    np.testing.assert_array_equal(issued, commands)
    first = int(np.flatnonzero(applied[:, 0])[0])
    assert first == 5 + 3  # issued at step 5, applied 0.3 s = 3 periods later
    np.testing.assert_array_equal(applied[first:], issued[5 : 5 + len(applied) - first])


def test_a_latency_between_periods_switches_the_input_on_its_sub_step():
    """0.15 s = one period and two of its four sub-steps: the state equals an integration
    sub-step by sub-step with the input issued 0.15 s before each sub-step's start."""
    rng = np.random.default_rng(3)
    commands = [tuple(c) for c in rng.uniform([-0.5, -1.0], [0.8, 1.5], (20, 2))]
    steps = drive(plant(latency=0.15), commands)
    config = PlantConfig()
    h = config.dt / config.substeps
    rk4 = scalar_stepper(config.params)
    state = tuple(START)
    for k in range(len(commands)):
        for j in range(config.substeps):
            issued = math.floor(round((k * config.dt + j * h - 0.15) / config.dt, 9))
            u = commands[issued] if issued >= 0 else (0.0, 0.0)
            state = rk4(state, u, (0.0,) * 6, h, 1)
        np.testing.assert_allclose(steps[k + 1].state, state, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("track", ["left", "right"])
def test_a_weak_track_changes_v_and_omega_as_its_closed_form(track):
    g, v, w = 0.6, 0.5, 0.8
    applied = drive(plant(track_gain=g, fault_track=track), [(v, w)])[1].u
    left, right = v - HALF_TRACK * w, v + HALF_TRACK * w
    sign = 1.0 if track == "left" else -1.0
    lost = (1.0 - g) * (left if track == "left" else right)
    # v' = v - (1 - g) v_f / 2, omega' = omega +- (1 - g) v_f / (2 c), v_f the faulty track
    np.testing.assert_allclose(applied, [v - lost / 2, w + sign * lost / (2 * HALF_TRACK)])
    got_left, got_right = applied[0] - HALF_TRACK * applied[1], applied[0] + HALF_TRACK * applied[1]
    want = (g * left, right) if track == "left" else (left, g * right)
    np.testing.assert_allclose((got_left, got_right), want)


def test_faulty_track_of_gain_one_is_the_identity():
    assert faulty_track(0.3, -1.1, 1.0, "left", HALF_TRACK) == (0.3, -1.1)


def test_input_bias_and_noise_have_their_mean_and_std():
    bias, std, n = (0.05, -0.1), (0.1, 0.2), 4000
    command = (0.3, 0.2)
    steps = drive(plant(input_bias=bias, input_noise=std), [command] * n)[1:]
    error = np.array([s.u for s in steps]) - command
    # mean within 4 standard errors, std within 5 % (chi-square: 4000 samples give 1.1 %)
    np.testing.assert_array_less(np.abs(error.mean(axis=0) - bias), 4 * np.array(std) / n**0.5)
    np.testing.assert_allclose(error.std(axis=0), std, rtol=0.05)
    assert abs(np.corrcoef(error[:-1, 0], error[1:, 0])[0, 1]) < 0.06  # white


def test_input_noise_is_seeded_and_leaves_the_other_streams_alone():
    noisy = Disturbances(input_noise=(0.1, 0.1))
    runs = [
        drive(Plant(PlantConfig(disturbances=d)), [(0.3, 0.2)] * 30, seed)
        for d, seed in ((noisy, 1), (noisy, 1), (noisy, 2), (Disturbances(), 1))
    ]
    first, again, other, nominal = ([s.u for s in r[1:]] for r in runs)
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)
    # the EKF's initial draw and the first sensor samples come from their own streams
    np.testing.assert_array_equal(runs[0][0].estimate, runs[3][0].estimate)
    np.testing.assert_array_equal(nominal, [(0.3, 0.2)] * 30)


def test_a_fix_outage_leaves_the_ekf_predicting_its_position():
    steps = drive(plant("ekf", fix_outage=(5.0, 10.0)), [(0.3, 0.1)] * 200)
    fixes = [m.t for s in steps for m in s.measurements if m.sensor == "position"]
    assert not [t for t in fixes if 5.0 - 1e-9 <= t < 15.0 - 1e-9]
    assert any(t < 5.0 for t in fixes) and any(t >= 15.0 for t in fixes)
    var_x = {round(s.t, 1): s.covariance[0, 0] for s in steps}
    inside = [var_x[round(5.0 + 0.1 * k, 1)] for k in range(100)]
    assert all(b > a for a, b in zip(inside, inside[1:]))  # grows all through the outage
    assert inside[-1] > 10 * var_x[4.9]
    assert var_x[15.0] < 0.5 * inside[-1]  # the first fix after it pulls it down


def test_heading_drift_adds_drift_times_time_to_the_heading_only():
    drift, commands = 0.01, [(0.3, 0.2)] * 50
    nominal = drive(plant(), commands)
    drifting = drive(plant(heading_drift=drift), commands)
    for a, b in zip(nominal, drifting):
        np.testing.assert_array_equal(a.state, b.state)  # oracle estimator: same motion
        for m, n in zip(a.measurements, b.measurements, strict=True):
            want = m.z + (drift * m.t if m.sensor == "heading" else 0.0)
            np.testing.assert_allclose(n.z, want, rtol=0, atol=1e-15)


def test_sensor_scale_multiplies_every_sensors_noise():
    scale, commands = 3.0, [(0.3, 0.2)] * 30
    nominal = drive(plant(), commands)
    scaled = drive(plant(sensor_scale=scale), commands)
    config = PlantConfig().sensors
    for a, b in zip(nominal, scaled):
        _, _, psi, v, omega = a.state
        truth = {  # flat ground: no yaw slip; the position fix's outliers are not scaled
            "heading": psi,
            "gyro": omega,
            "encoders": np.array([v - HALF_TRACK * omega, v + HALF_TRACK * omega]),
        }
        for m, n in zip(a.measurements, b.measurements, strict=True):
            if m.sensor not in truth:
                continue
            bias = config.specs()[m.sensor].bias
            np.testing.assert_allclose(
                n.z - truth[m.sensor] - bias, scale * (m.z - truth[m.sensor] - bias), atol=1e-12
            )


def test_the_ekf_keeps_its_nominal_noise_model_under_sensor_scale():
    scaled = Plant(PlantConfig(disturbances=Disturbances(sensor_scale=4.0)))
    nominal = Plant(PlantConfig())
    np.testing.assert_array_equal(scaled.estimator._r["position"], nominal.estimator._r["position"])


def test_a_slip_step_switches_the_ground_at_its_time():
    terrain = slip_step_terrain(Terrain(), 12.0, 0.3)
    assert terrain.patch_at(11.9, 0, 0).slip_ratio == 0.0
    assert terrain.patch_at(12.0, 0, 0).slip_ratio == 0.3
    assert terrain.patch_at(12.0, 0, 0).yaw_slip == 0.3
    assert slip_step_terrain(Terrain(), 1.0, "mud").patch_at(2.0, 0, 0).name == "mud"
    with pytest.raises(ValueError, match="slip level in"):
        slip_patch("ice")


#: Every level zero, stated explicitly (a slip step to flat-like ground at 5 s included).
ZERO = Disturbances(
    latency=0.0,
    track_gain=1.0,
    fault_track="right",
    input_bias=(0.0, 0.0),
    input_noise=(0.0, 0.0),
    fix_outage=(8.0, 0.0),
    heading_drift=0.0,
    sensor_scale=1.0,
)


@pytest.mark.parametrize(
    "name",
    [
        "pi",
        "smc",
        pytest.param("nmpc", marks=pytest.mark.slow),  # 35 s of the fast tier's 316
        pytest.param("td3", marks=pytest.mark.slow),  # torch: 15 s
    ],
)
def test_zero_levels_are_the_nominal_plant_to_the_bit(name):
    controller = registry.make(name)
    nominal = run_episode(controller, Lemniscate(), PlantConfig(), 4, duration=8.0)
    zero = PlantConfig(disturbances=ZERO, terrain=slip_step_terrain(Terrain(), 5.0, 0.0))
    disturbed = run_episode(controller, Lemniscate(), zero, 4, duration=8.0)
    for column in ("x", "y", "psi", "v", "omega", "x_hat", "y_hat", "psi_hat", "u_v", "u_omega"):
        np.testing.assert_array_equal(getattr(disturbed, column), getattr(nominal, column))
    assert not ZERO.active and ZERO.describe() == "none"


@pytest.mark.parametrize(
    ("levels", "message"),
    [
        ({"latency": 0.6}, r"latency must be in \[0, 0.5\] s"),
        ({"latency": -0.1}, r"latency must be in"),
        ({"track_gain": 0.4}, r"track_gain must be in \[0.5, 1\]"),
        ({"fault_track": "middle"}, "fault_track must be left or right"),
        ({"input_bias": (0.1,)}, "input_bias needs two numbers"),
        ({"input_bias": (0.0, 3.0)}, r"input_bias must be within \+-2 rad/s"),
        ({"input_noise": (-0.1, 0.0)}, r"input_noise std must be in \[0, 1\] m/s"),
        ({"fix_outage": (5.0, 2.0)}, r"fix_outage length must be 0 \(none\) or in \[5, 30\] s"),
        ({"fix_outage": (-1.0, 10.0)}, "fix_outage start must be >= 0 s"),
        ({"heading_drift": float("nan")}, "heading_drift must be finite"),
        ({"sensor_scale": 20.0}, r"sensor_scale must be in \[0.1, 10\]"),
    ],
)
def test_bad_levels_are_refused_naming_the_field(levels, message):
    with pytest.raises(ValueError, match=message):
        Disturbances(**levels)


def test_a_latency_off_the_sub_step_grid_is_refused():
    with pytest.raises(ValueError, match="multiple of the plant's sub-step 0.025 s"):
        PlantConfig(disturbances=Disturbances(latency=0.01))
    PlantConfig(disturbances=Disturbances(latency=0.075))  # three sub-steps


def test_the_batched_plant_refuses_disturbances():
    with pytest.raises(ValueError, match="batched plant does not model disturbances"):
        BatchPlant(PlantConfig(disturbances=Disturbances(latency=0.1)), n_robots=2)
