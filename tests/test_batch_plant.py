"""Batched plant and EKF: robot k against the single-robot plant, kernels, streams, API."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from plant import dynamics, kernels
from plant.angles import wrap_angle
from plant.batch import MEASUREMENT_AXES, BatchPlant, TerrainTable
from plant.batch_sensors import SENSORS
from plant.ekf import EKFConfig
from plant.interface import Plant, PlantConfig
from plant.params import ModelParams
from plant.sensors import SensorConfig, SensorSpec
from plant.streams import DrawAhead, NormalStreams
from plant.terrain import Region, SlipPatch, Terrain, preset

needs_numba = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba (the 'fast' extra)")
KERNELS = ["numpy", pytest.param("numba", marks=needs_numba)]

#: One square lap: 5 m sides at 0.6 m/s; 333 s is ten laps.
SIDE, SPEED, SQUARE_STEPS = 5.0, 0.6, 3330


def square_feedback(t, estimate) -> np.ndarray:
    """A deterministic tracker of the 5-m square (0.6 m/s) on the estimate: steer toward the
    reference point, speed up with the along-track error. t (B,), estimate (B, 5) -> (B, 2)."""
    s = np.mod(SPEED * t, 4 * SIDE)
    edge = np.minimum(np.floor(s / SIDE), 3).astype(int)
    along = s - edge * SIDE
    corner = np.array([[0, 0], [SIDE, 0], [SIDE, SIDE], [0, SIDE]])[edge]
    direction = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]])[edge]
    error = corner + along[:, None] * direction - estimate[:, :2]
    heading = np.arctan2(error[:, 1], error[:, 0])
    forward = error[:, 0] * np.cos(estimate[:, 2]) + error[:, 1] * np.sin(estimate[:, 2])
    u_v = np.clip(SPEED + 0.8 * forward, 0.0, 1.0)
    u_omega = 2.0 * wrap_angle(heading - estimate[:, 2])
    return np.stack([u_v, u_omega], axis=1)


def cross_check_configs() -> list[PlantConfig]:
    """Four robots chosen to exercise every per-robot path of the plant.

    0: mud, frequent position outliers and a 30-s position dropout: gating and re-anchoring.
    1: heavier robot, terrain schedule and a region, heading dropout zone, 20-Hz gyro and
       5-Hz position (several and no samples per period), gating off for the encoders' sake.
    2: slippery uneven ground, biased gyro, encoder outliers, a tight EKF.
    3: the oracle estimator.
    """
    mud_fix = SensorSpec(
        10.0, 0.05, outlier_prob=0.05, outlier_std=1.0, dropout_windows=((100.0, 130.0),)
    )
    robot0 = PlantConfig(
        terrain=Terrain.from_preset("mud"),
        sensors=SensorConfig(position=mud_fix),
        ekf=EKFConfig(algebra="filterpy", max_rejections=5),
    )
    robot1 = PlantConfig(
        params=ModelParams().scaled(1.2),
        terrain=Terrain(
            base=preset("gravel"),
            schedule=((50.0, preset("loose_soil")), (200.0, preset("flat"))),
            regions=(Region(1.0, 4.0, 4.0, 6.0, preset("mud")),),
        ),
        sensors=SensorConfig(
            position=SensorSpec(5.0, 0.05, outlier_prob=0.02, outlier_std=1.0),
            gyro=SensorSpec(20.0, 0.02, bias=0.01),
            heading=SensorSpec(10.0, 0.03, dropout_zones=((4.0, 6.0, -1.0, 6.0),)),
        ),
        ekf=EKFConfig(algebra="filterpy"),
    )
    robot2 = PlantConfig(
        terrain=Terrain.from_preset("slippery_uneven"),
        sensors=SensorConfig(
            gyro=SensorSpec(10.0, 0.02, bias=0.03),
            encoders=SensorSpec(10.0, 0.02, outlier_prob=0.05, outlier_std=0.5),
        ),
        ekf=EKFConfig(algebra="filterpy", process_std=(0.01, 0.01, 0.005, 0.01, 0.02, 1e-4)),
    )
    robot3 = PlantConfig(terrain=Terrain.from_preset("loose_soil"), estimator="oracle")
    return [robot0, robot1, robot2, robot3]


SEED = 20


@pytest.fixture(scope="module")
def single_runs():
    """The single-robot plants (filterpy EKF) of the cross-check, seeds SEED + k, each
    closing the loop on its own estimate; their traces and what they triggered."""
    configs = cross_check_configs()
    traces, events = [], []
    for k, config in enumerate(configs):
        plant = Plant(config)
        out = plant.reset(SEED + k, np.zeros(5))
        trace = [(out.state, out.estimate, out.covariance)]
        count = {"re-anchored": 0, "position": 0, "several": 0}
        for _ in range(SQUARE_STEPS):
            before = dict(plant.estimator._streak) if plant.estimator else {}
            u = square_feedback(np.array([out.t]), out.estimate[None])[0]
            out = plant.step(u)
            trace.append((out.state, out.estimate, out.covariance))
            sensors = [m.sensor for m in out.measurements]
            count["position"] += sensors.count("position")
            count["several"] += sensors.count("gyro") > 1
            if plant.estimator:
                limit = config.ekf.max_rejections
                count["re-anchored"] += sum(
                    before[s] == limit and plant.estimator._streak[s] == 0 for s in before
                )
        events.append((count, plant.estimator.rejected if plant.estimator else 0))
        traces.append([np.array(x) for x in zip(*trace, strict=True)])
    return configs, traces, events


@pytest.mark.parametrize(
    "kernel",
    # Both in the slow tier (about 14 s for the default kernel): the fast tier runs the two
    # kernels against each other over 300 steps of one batch, and the vector env's robot k
    # against the single env (tests/test_vec_env.py).
    [
        pytest.param("numpy", marks=pytest.mark.slow),
        pytest.param("numba", marks=[needs_numba, pytest.mark.slow]),
    ],
)
def test_batch_robot_k_reproduces_the_single_plant_over_a_square_run(single_runs, kernel):
    configs, traces, events = single_runs
    plants = BatchPlant(configs, kernel=kernel)
    out = plants.reset(SEED, np.zeros(5))
    states, estimates, covariances = [out.state], [out.estimate], [out.covariance]
    for _ in range(SQUARE_STEPS):
        out = plants.step(square_feedback(out.t, out.estimate))
        states.append(out.state)
        estimates.append(out.estimate)
        covariances.append(out.covariance)
    for k, (state, estimate, covariance) in enumerate(traces):
        np.testing.assert_allclose(np.array(states)[:, k], state, rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.array(estimates)[:, k], estimate, rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.array(covariances)[:, k], covariance, rtol=0, atol=1e-9)
    assert out.rejected.tolist() == [rejected for _, rejected in events]
    # what the run had to exercise
    (robot0, rejected0), (robot1, rejected1), (robot2, rejected2), _ = events
    assert robot0["re-anchored"] >= 1 and rejected0 > 50
    assert robot0["position"] == SQUARE_STEPS - 300  # 10 Hz, but for the 30-s dropout
    assert robot1["several"] == SQUARE_STEPS and rejected1 > 0
    assert rejected2 > 0
    np.testing.assert_array_equal(out.estimate[3], out.state[3])  # the oracle robot


@pytest.mark.parametrize("kernel", KERNELS)
def test_measurements_and_innovations_match_the_single_plant(kernel):
    configs = cross_check_configs()[:3]
    plants = BatchPlant(configs, kernel=kernel)
    out = plants.reset(SEED, np.zeros(5))
    singles = [Plant(c) for c in configs]
    outs = [p.reset(SEED + k, np.zeros(5)) for k, p in enumerate(singles)]
    for step in range(60):
        u = np.array([[0.5, 0.3 * math.sin(0.1 * step)]] * 3)
        out = plants.step(u)
        outs = [p.step(u[k]) for k, p in enumerate(singles)]
        for k, single in enumerate(outs):
            counts = [sum(m.sensor == s for m in single.measurements) for s in SENSORS]
            assert out.delivered[k].tolist() == counts
            last = {m.sensor: m.z for m in single.measurements}
            for sensor, z in last.items():
                axes = [i for i, a in enumerate(MEASUREMENT_AXES) if a.startswith(sensor)]
                np.testing.assert_allclose(out.z[k, axes], z, rtol=0, atol=1e-12)
            nis = singles[k].estimator.last_nis
            if nis is None:
                assert np.isnan(out.nis[k]) and out.nis_dof[k] == 0
            else:
                assert out.nis[k] == pytest.approx(nis[0], rel=1e-9)
                assert out.nis_dof[k] == nis[1]
    delivered = ~np.isnan(out.z)
    assert np.all(np.isfinite(out.innovation[delivered]))


@needs_numba
def test_numba_and_numpy_kernels_give_the_same_batch():
    configs = cross_check_configs()
    runs = []
    for kernel in ("numpy", "numba"):
        plants = BatchPlant(configs, kernel=kernel)
        out = plants.reset(3, np.zeros(5))
        for _ in range(300):
            out = plants.step(square_feedback(out.t, out.estimate))
        runs.append(out)
    np.testing.assert_allclose(runs[0].state, runs[1].state, rtol=0, atol=1e-11)
    np.testing.assert_allclose(runs[0].covariance, runs[1].covariance, rtol=0, atol=1e-13)


# --- masks, configurations, errors ------------------------------------------------------


def test_masked_reset_and_active_step_leave_the_other_robots_alone():
    config = PlantConfig(terrain=Terrain.from_preset("gravel"))
    u = np.tile([0.5, 0.2], (3, 1))
    reference = BatchPlant(config, n_robots=3)
    plants = BatchPlant(config, n_robots=3)
    ref = reference.reset([5, 6, 7], np.zeros(5))
    plants.reset([5, 6, 7], np.zeros(5))
    for _ in range(20):
        ref = reference.step(u)
        out = plants.step(u)
    # robot 1 stands still for 10 periods, then catches up: its streams did not advance
    frozen = np.array([True, False, True])
    for _ in range(10):
        out = plants.step(u, active=frozen)
    held = out.state[1].copy()
    assert out.delivered[1].sum() == 0
    for _ in range(10):
        ref = reference.step(u)
    np.testing.assert_array_equal(out.state[[0, 2]], ref.state[[0, 2]])
    for _ in range(10):
        out = plants.step(u, active=~frozen)
    np.testing.assert_array_equal(out.state, ref.state)
    np.testing.assert_array_equal(out.estimate, ref.estimate)
    assert not np.allclose(held, out.state[1])
    # a masked reset with a new configuration restarts only robot 2
    mud = replace(config, terrain=Terrain.from_preset("mud"))
    out = plants.reset(
        40, np.ones(5), mask=np.array([False, False, True]), configs=[None, None, mud]
    )
    assert out.t.tolist() == pytest.approx([3.0, 3.0, 0.0])
    np.testing.assert_array_equal(out.state[:2], ref.state[:2])
    assert plants.configs[2] == mud and plants.configs[0] == config
    single = Plant(mud)
    expected = single.reset(42, np.ones(5))  # seed 40 + robot index 2
    np.testing.assert_allclose(out.estimate[2], expected.estimate, atol=1e-12)
    for _ in range(30):
        out = plants.step(u)
        expected = single.step(u[2])
    np.testing.assert_allclose(out.state[2], expected.state, atol=1e-12)


def test_oracle_robot_reports_the_truth_with_zero_covariance():
    plants = BatchPlant([PlantConfig(), PlantConfig(estimator="oracle")])
    plants.reset(0, np.zeros(5))
    out = plants.step(np.array([[0.5, 0.1], [0.5, 0.1]]))
    np.testing.assert_array_equal(out.estimate[1], out.state[1])
    assert not out.covariance[1].any() and out.covariance[0].any()


def test_bad_input_messages():
    with pytest.raises(ValueError, match="n_robots"):
        BatchPlant(PlantConfig())
    with pytest.raises(ValueError, match="same dt"):
        BatchPlant([PlantConfig(), PlantConfig(dt=0.05)])
    with pytest.raises(ValueError, match="kernel"):
        BatchPlant(PlantConfig(), n_robots=2, kernel="cuda")
    plants = BatchPlant(PlantConfig(), n_robots=2)
    with pytest.raises(RuntimeError, match="reset"):
        plants.step(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="seeds"):
        plants.reset([1, -2], np.zeros(5))
    with pytest.raises(ValueError, match="initial_states"):
        plants.reset(0, np.zeros(4))
    with pytest.raises(ValueError, match="mask"):
        plants.reset(0, np.zeros(5), mask=[1, 0])
    plants.reset(0, np.zeros(5))
    with pytest.raises(ValueError, match=r"shape \(2, 2\)"):
        plants.step(np.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        plants.step(np.array([[np.nan, 0.0], [0.0, 0.0]]))
    with pytest.raises(ValueError, match="configs needs 2"):
        plants.reset(0, np.zeros(5), configs=[PlantConfig()])


def test_terrain_table_matches_patch_at():
    terrains = [
        Terrain(
            base=preset("flat"),
            schedule=((2.0, preset("gravel")), (5.0, preset("mud"))),
            regions=(
                Region(0, 1, 0, 1, preset("loose_soil")),
                Region(0.5, 2, 0.5, 2, preset("mud")),
            ),
        ),
        Terrain.from_preset("slippery_uneven"),
        Terrain.transitions([3.0], ["mud"]),
    ]
    table = TerrainTable(terrains, 0.1)
    rng = np.random.default_rng(0)
    for _ in range(50):
        t, x, y = rng.uniform(0, 8, 3), rng.uniform(-0.5, 2.5, 3), rng.uniform(-0.5, 2.5, 3)
        patch = table.lookup(t, x, y)
        for k, terrain in enumerate(terrains):
            assert table.patches[patch[k]] == terrain.patch_at(t[k], x[k], y[k])


# --- random streams drawn ahead -------------------------------------------------------------


def test_draws_ahead_continue_the_generator_sequence():
    """Blocks and single draws give the same numbers, over enough draws that the ziggurat's
    rejection branch is taken."""
    direct = np.random.default_rng(9)
    expected = [direct.standard_normal(3) for _ in range(5000)]
    ahead = DrawAhead(np.random.default_rng(9), 3, block=64)
    np.testing.assert_array_equal([ahead.next() for _ in range(5000)], expected)
    streams = NormalStreams(2, 3, block=64)
    streams.seed(0, np.random.default_rng(9))
    streams.seed(1, np.random.default_rng(10))
    other = np.random.default_rng(10)
    mask = np.array([True, False])
    taken, second = [], []
    for k in range(5000):
        taken.append(streams.take(None if k % 2 else mask)[:, 0].copy())
        if k % 2:
            second.append(other.standard_normal(3))
    np.testing.assert_array_equal(taken, expected)
    streams.seed(1, np.random.default_rng(10))
    np.testing.assert_array_equal(
        [streams.take(~mask)[:, 1].copy() for _ in range(len(second))], second
    )


# --- dynamics in rows and the compiled kernels ------------------------------------------------


def _random_rows(n, rng, psi_scale=20.0):
    rows = rng.normal(size=(5, n)) * np.array([[5], [5], [psi_scale], [1.0], [2.0]])
    u = rng.normal(size=(2, n))
    params = [ModelParams().scaled(s) for s in rng.uniform(1.0, 1.3, n)]
    coefficients = np.array([dynamics.model_coefficients(p.beta) for p in params]).T
    slip = rng.random((6, n)) * np.array([[0.5], [0.5], [0.1], [0.3], [0.5], [0.5]])
    return rows, u, coefficients, rng.uniform(0.1, 0.2, n), slip, params


@pytest.mark.parametrize("kernel", KERNELS)
def test_rk4_rows_matches_the_single_robot_model(kernel):
    rows, u, coefficients, x_c, slip, params = _random_rows(64, np.random.default_rng(1))
    out = dynamics.rk4_step_rows(rows, u, coefficients, x_c, slip, 0.1, 4, kernel)
    for k in range(64):
        p = replace(params[k], x_c=float(x_c[k]))
        expected = dynamics.rk4_step(rows[:, k], u[:, k], p, slip[:, k], 0.1, 4)
        np.testing.assert_allclose(out[:, k], expected, rtol=1e-13, atol=1e-13)


@needs_numba
def test_numba_kernel_falls_back_beyond_its_heading_range():
    rows, u, coefficients, x_c, slip, _ = _random_rows(8, np.random.default_rng(2))
    rows[2, 3] = 10 * kernels.PSI_LIMIT
    numba = dynamics.rk4_step_rows(rows, u, coefficients, x_c, slip, kernel="numba")
    numpy = dynamics.rk4_step_rows(rows, u, coefficients, x_c, slip, kernel="numpy")
    np.testing.assert_array_equal(numba, numpy)
    with pytest.raises(ValueError, match="headings"):
        kernels.rk4_rows(rows, u, coefficients, x_c, slip, 0.1, 4)


@needs_numba
def test_vectorisable_sin_cos_tanh_are_close_to_libm():
    rng = np.random.default_rng(3)
    x = np.concatenate(
        [
            rng.uniform(-10, 10, 20000),
            rng.uniform(-kernels.PSI_LIMIT, kernels.PSI_LIMIT, 20000),
            np.arange(-64, 65) * math.pi / 4,
            [0.0, -0.0, 1e-300, 5e-324],
        ]
    )
    t = np.concatenate([rng.uniform(-30, 30, 20000), rng.uniform(-1e-3, 1e-3, 2000), [0.0, 50.0]])
    sin = np.array([kernels.sin(v) for v in x])
    cos = np.array([kernels.cos(v) for v in x])
    tanh = np.array([kernels.tanh(v) for v in t])
    assert np.abs(sin - np.array([math.sin(v) for v in x])).max() <= 2.3e-16
    assert np.abs(cos - np.array([math.cos(v) for v in x])).max() <= 2.3e-16
    ref = np.array([math.tanh(v) for v in t])
    assert (np.abs(tanh - ref) <= 3 * np.spacing(np.abs(ref))).all()


@needs_numba
def test_numba_scalar_kernel_is_bit_identical_to_the_float_path():
    rows, u, _, x_c, slip, params = _random_rows(200, np.random.default_rng(4))
    for k in range(200):
        p = replace(params[k], x_c=float(x_c[k]))
        args = (tuple(rows[:, k]), tuple(u[:, k]), p, tuple(slip[:, k]), 0.1, 4)
        assert dynamics.rk4_step_scalar(*args, kernel="numba") == dynamics.rk4_step_scalar(*args)


def test_batched_transition_matrices_match_the_dense_series():
    rows, _, coefficients, x_c, _, params = _random_rows(16, np.random.default_rng(5), 3.0)
    f = dynamics.transition_matrices(rows[2], rows[3], rows[4], coefficients, x_c, 0.1)
    for k in range(16):
        a, _ = dynamics.continuous_jacobians(rows[:, k], replace(params[k], x_c=float(x_c[k])))
        ad = 0.1 * a
        dense = np.eye(5) + ad + ad @ ad / 2 + ad @ ad @ ad / 6 + ad @ ad @ ad @ ad / 24
        np.testing.assert_allclose(f[k], dense, rtol=0, atol=1e-15)


def test_patch_with_unevenness_steps_like_the_single_plant():
    """Per-patch a, b of the unevenness filter, on a patch of its own bandwidth."""
    rough = SlipPatch("rough", unevenness=0.3, unevenness_bandwidth=3.0)
    config = PlantConfig(terrain=Terrain(base=rough), estimator="oracle")
    plants = BatchPlant([config, config])
    out = plants.reset(11, np.zeros(5))
    single = Plant(config)
    single.reset(12, np.zeros(5))
    for _ in range(100):
        out = plants.step(np.tile([0.4, 0.1], (2, 1)))
        expected = single.step([0.4, 0.1])
    np.testing.assert_allclose(out.state[1], expected.state, atol=1e-12)
    for field, batch_field in zip(expected.wheels, out.wheels, strict=True):
        assert field.shape == (4,) and batch_field.shape == (2, 4)
        np.testing.assert_allclose(batch_field[1], field, rtol=0, atol=1e-12)


_FIRST_CALL = """
from plant import kernels
state, u, coefficients, slip = (0.0, 0.0, 0.3, 0.2, 0.1), (0.5, 0.2), (1.0,) * 6, (0.0,) * 6
out = kernels.rk4_scalar(state, u, coefficients, 0.01, slip, 0.1, 4)
stats = kernels._rk4_scalar.stats
print(sum(stats.cache_hits.values()), sum(stats.cache_misses.values()), repr(out))
"""


@needs_numba
@pytest.mark.slow  # two fresh processes, about 5 s: how fast a kernel loads, not what it computes
def test_a_second_process_loads_the_compiled_kernel_from_the_disk_cache(tmp_path):
    """The first process compiles and writes the cache; a fresh one loads it (a hit, no
    miss: the cache key, the pickled closure of the kernel, is the same in every process)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}  # an empty cache of its own
    runs = []
    for _ in range(2):
        done = subprocess.run(
            [sys.executable, "-c", _FIRST_CALL], env=env, capture_output=True, text=True
        )
        assert done.returncode == 0, done.stderr[-2000:]
        hits, misses, out = done.stdout.split(maxsplit=2)
        runs.append((int(hits), int(misses), out))
    (hits_1, misses_1, out_1), (hits_2, misses_2, out_2) = runs
    assert (hits_1, misses_1) == (0, 1) and (hits_2, misses_2) == (1, 0)
    assert out_2 == out_1  # the cached code gives the compiled code's numbers
