"""The adaptive NMPC and its slip-augmented EKF.

Closed forms and cross-checks first (zero slip gives the nominal NLP; the slip-aware
steady-state input holds the reference's ground speeds in the plant; the filter's
prediction is the plant's RK4), then the estimator's convergence: open loop on noise-free
sensors (tight), and in closed loop on constant ground, after a terrain switch and on flat
ground, over seeds (tolerances from measured runs, quoted at each test).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from analysis.metrics import compute_metrics
from controllers import registry
from controllers.base import ControllerInput
from controllers.nmpc import NMPCController
from controllers.nmpc_adaptive import AdaptiveNMPCController
from plant import kernels
from plant.dynamics import casadi_rhs, rk4_step_scalar
from plant.interface import Plant, PlantConfig
from plant.params import ModelParams
from plant.sensors import SensorConfig, SensorSpec
from plant.slip_ekf import SlipEKF, SlipEKFConfig, continuous_jacobian
from plant.terrain import SlipPatch, Terrain, preset
from sim.references import Lemniscate, Square, initial_state
from sim.runner import run_episode

NOMINAL = ModelParams()
#: Slip ratio, yaw slip and lateral drift (m/s): the estimates checked against the truth.
KINEMATIC = slice(0, 3)


def _truth(patch: SlipPatch) -> np.ndarray:
    return np.array([patch.slip_ratio, patch.yaw_slip, patch.lateral_drift])


@pytest.fixture(scope="module")
def adaptive():
    return registry.make("nmpc_adaptive", NOMINAL)


def _nlp_function(controller) -> ca.Function:
    nlp, _ = controller._build_nlp()
    return ca.Function("fg", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]])


def test_with_zero_slip_the_adaptive_nlp_is_the_nominal_one():
    nominal = _nlp_function(NMPCController(NOMINAL, execution="interpreted"))
    adaptive = _nlp_function(AdaptiveNMPCController(NOMINAL, execution="interpreted"))
    rng = np.random.default_rng(0)
    for _ in range(5):
        w = rng.normal(size=nominal.size1_in(0))
        p = rng.normal(size=nominal.size1_in(1))
        f_nom, g_nom = nominal(w, p)
        f_ad, g_ad = adaptive(w, np.concatenate([p, np.zeros(6)]))
        assert float(f_ad) == pytest.approx(float(f_nom), rel=1e-13)
        np.testing.assert_allclose(np.asarray(g_ad), np.asarray(g_nom), rtol=1e-13, atol=1e-13)


def test_slip_aware_steady_state_input_holds_the_ground_speeds_in_the_plant():
    """Hold u_ss for 30 s in the plant's own model on that ground: the chassis' ground
    speeds settle at the reference's, (1 - i) v = v_r and (1 - i_yaw) omega = omega_r."""
    controller = AdaptiveNMPCController(NOMINAL, execution="interpreted")
    slip = np.array([0.2, 0.25, 0.03, 0.1, 0.05, -0.1])
    v_r, omega_r = 0.4, 0.3
    u = np.asarray(controller._steady_state(v_r, omega_r, ca.DM(slip))).ravel()
    state = (0.0, 0.0, 0.0, 0.0, 0.0)
    for _ in range(300):
        state = rk4_step_scalar(state, tuple(u), NOMINAL, tuple(slip), dt=0.1)
    assert (1.0 - slip[0]) * state[3] == pytest.approx(v_r, abs=1e-9)
    assert (1.0 - slip[1]) * state[4] == pytest.approx(omega_r, abs=1e-9)


def test_slip_ekf_prediction_is_the_plants_rk4_with_the_estimated_slip():
    ekf = SlipEKF(NOMINAL)
    ekf.start([1.0, -2.0, 0.4, 0.3, 0.5], np.eye(5) * 1e-4)
    ekf.z[5:] = [0.01, 0.2, 0.25, 0.03, -0.1, 0.05]
    slip = tuple(ekf.slip)
    expected = rk4_step_scalar(ekf.state, (0.5, 0.6), NOMINAL, slip, dt=0.1, substeps=2)
    ekf.predict([0.5, 0.6])
    np.testing.assert_allclose(ekf.state, expected, rtol=1e-13, atol=1e-13)
    assert np.all(np.linalg.eigvalsh(ekf.covariance) > 0)


def test_slip_ekf_jacobian_matches_casadi_differentiation_of_the_model():
    """The hand-written A = df/dz against CasADi's derivative of ``rhs_components``."""
    z, u = ca.SX.sym("z", 11), ca.SX.sym("u", 2)
    slip = ca.vertcat(z[6], z[7], z[8], 0.0, z[9], z[10])
    f = ca.vertcat(casadi_rhs(NOMINAL, with_slip=True)(z[:5], u, slip), ca.SX.zeros(6))
    jac = ca.Function("model_jacobian", [z, u], [ca.jacobian(f, z)])
    rng = np.random.default_rng(1)
    for _ in range(5):
        point = rng.normal(size=11) * 0.3
        expected = np.asarray(jac(point, rng.normal(size=2)))
        np.testing.assert_allclose(continuous_jacobian(point, NOMINAL), expected, atol=1e-14)


def test_slip_ekf_recovers_constant_slip_from_nearly_noise_free_sensors():
    """Open loop (varying v and omega), sensor noise 1e-3, no unevenness: after 30 s the
    slip ratios are within 0.01 and the drift within 0.005 m/s of the truth (measured:
    0.004, 0.001 and 0.001 m/s), and the bias within 0.001 rad/s."""
    patch = SlipPatch("test", slip_ratio=0.2, yaw_slip=0.25, lateral_drift=0.03)
    quiet = SensorConfig(
        position=SensorSpec(10.0, 1e-3),
        gyro=SensorSpec(10.0, 1e-3, bias=0.01),
        heading=SensorSpec(10.0, 1e-3),
        encoders=SensorSpec(10.0, 1e-3),
    )
    plant = Plant(PlantConfig(terrain=Terrain(base=patch), sensors=quiet))
    ekf = SlipEKF(NOMINAL, quiet)
    out = plant.reset(0, [0.0, 0.0, 0.0, 0.0, 0.0])
    ekf.start(out.estimate, out.covariance)
    for k in range(300):
        u = np.array([0.4 + 0.1 * np.sin(0.05 * k), 0.6 * np.sin(0.02 * k)])
        out = plant.step(u)
        ekf.predict(u)
        ekf.update(out.measurements)
    error = np.abs(ekf.slip[KINEMATIC] - _truth(patch))
    assert np.all(error <= [0.01, 0.01, 0.005]), error
    assert ekf.z[5] == pytest.approx(0.01, abs=1e-3)
    np.testing.assert_allclose(ekf.state, out.state, atol=0.01)


def _estimator_history(kernel: str, seed: int) -> tuple[np.ndarray, np.ndarray, int]:
    """States, covariances and the rejection count of nmpc_adaptive's slip EKF run by
    ``kernel`` over 30 s of the square on mud (true beta +25 %)."""
    controller = registry.make("nmpc_adaptive", NOMINAL)
    controller.estimator = SlipEKF(NOMINAL, kernel=kernel)
    states, covariances = [], []
    update = controller.estimator.update

    def recording_update(measurements):
        accepted = update(measurements)
        states.append(controller.estimator.z.copy())
        covariances.append(controller.estimator.p.copy())
        return accepted

    controller.estimator.update = recording_update
    config = PlantConfig(params=NOMINAL.scaled(1.25), terrain=Terrain(base=preset("mud")))
    run_episode(controller, Square(), config, seed, 30.0)
    return np.array(states), np.array(covariances), controller.estimator.rejected


@pytest.mark.skipif(not kernels.AVAILABLE, reason="numba (the 'fast' extra)")
def test_the_compiled_slip_ekf_is_the_interpreted_one_to_rounding():
    """The same functions run by numba and by Python: over a closed loop with gated
    samples (the NMPC acts on the estimate, so a difference would feed back), the states
    and covariances agree to 1e-10 (measured: 1.1e-16 per period on recorded samples; the
    loop's feedback leaves them within a few 1e-15) and the same samples are rejected."""
    z_numpy, p_numpy, rejected_numpy = _estimator_history("numpy", 0)
    z_numba, p_numba, rejected_numba = _estimator_history("numba", 0)
    assert rejected_numpy == rejected_numba > 0
    np.testing.assert_allclose(z_numba, z_numpy, rtol=0, atol=1e-10)
    np.testing.assert_allclose(p_numba, p_numpy, rtol=0, atol=1e-10)


def test_slip_ekf_config_rejects_bad_values():
    with pytest.raises(ValueError, match="process_std needs 11"):
        SlipEKFConfig(process_std=(0.1,) * 6)
    with pytest.raises(ValueError, match="slip_ratio_bounds"):
        SlipEKFConfig(slip_ratio_bounds=(0.0, 1.0))


def test_without_measurements_the_controller_only_predicts(adaptive):
    reference = Lemniscate()
    state = initial_state(reference)
    adaptive.reset(0)
    for k in range(5):
        u = adaptive.act(ControllerInput(k * 0.1, state, np.eye(5) * 1e-3, reference))
        assert np.all(np.isfinite(u))
    np.testing.assert_array_equal(adaptive.slip_history[-1], np.zeros(6))  # no data, no slip
    adaptive.reset()
    assert adaptive.slip_history == [] and adaptive.solver_failures == 0


def _closed_loop_slip(adaptive, terrain: Terrain, seed: int, duration: float) -> np.ndarray:
    """(steps, 6) slip estimates of nmpc_adaptive on the lemniscate, EKF, true beta +25 %."""
    config = PlantConfig(params=NOMINAL.scaled(1.25), terrain=terrain)
    run_episode(adaptive, Lemniscate(), config, seed, duration)
    return np.array(adaptive.slip_history)


#: Tolerances of the closed-loop estimates: slip ratio, yaw slip, lateral drift (m/s).
SLIP_TOLERANCE = np.array([0.08, 0.08, 0.015])


@pytest.mark.parametrize("name", ["slippery_uneven", "mud"])
def test_slip_estimates_converge_on_constant_ground(adaptive, name):
    """Closed loop, the preset's sensor noise and unevenness, 3 seeds: from t = 10 s to
    40 s the estimates stay within SLIP_TOLERANCE of the truth (measured over 5 seeds, the
    largest error: 0.036, 0.060, 0.008 m/s on slippery_uneven; 0.027, 0.055, 0.008 m/s
    on mud)."""
    patch = preset(name)
    for seed in range(3):
        history = _closed_loop_slip(adaptive, Terrain(base=patch), seed, 40.0)
        error = np.abs(history[100:, KINEMATIC] - _truth(patch)).max(axis=0)
        assert np.all(error <= SLIP_TOLERANCE), f"seed {seed}: {error}"


def test_slip_estimates_reconverge_after_a_terrain_switch(adaptive):
    """loose_soil -> mud at t = 30 s (slip ratio 0.15 -> 0.30): within SLIP_TOLERANCE of
    loose soil's slip over 20-30 s, and of mud's from 10 s after the switch (measured over
    5 seeds, the largest error: 0.025, 0.041, 0.008 before; 0.047, 0.056, 0.011 after)."""
    terrain = Terrain.transitions([30.0], ["mud"], base="loose_soil")
    for seed in range(3):
        history = _closed_loop_slip(adaptive, terrain, seed, 60.0)
        before = np.abs(history[200:300, KINEMATIC] - _truth(preset("loose_soil"))).max(axis=0)
        after = np.abs(history[400:, KINEMATIC] - _truth(preset("mud"))).max(axis=0)
        assert np.all(before <= SLIP_TOLERANCE), f"seed {seed} before: {before}"
        assert np.all(after <= SLIP_TOLERANCE), f"seed {seed} after: {after}"


@pytest.mark.parametrize(
    "reference",
    [pytest.param(Lemniscate(), marks=pytest.mark.slow), Square()],
    ids=lambda r: r.name,
)
def test_on_flat_ground_slip_stays_near_zero_and_tracking_matches_nmpc(adaptive, reference):
    """Nominal ground and parameters, 60 s, 2 seeds: after 10 s the slip ratios stay within
    0.06 of zero and the drift within 0.012 m/s (measured on the lemniscate over 5 seeds,
    10-40 s: at most 0.032, 0.033, 0.008 m/s); pos_rmse within 10 % of nmpc's."""
    nmpc = registry.make("nmpc", NOMINAL)
    rmse = {"nmpc": [], "nmpc_adaptive": []}
    for seed in range(2):
        for controller in (nmpc, adaptive):
            trace = run_episode(controller, reference, PlantConfig(), seed, 60.0)
            rmse[controller.name].append(compute_metrics(trace)["pos_rmse"])
        history = np.array(adaptive.slip_history)[100:, KINEMATIC]
        assert np.all(np.abs(history).max(axis=0) <= [0.06, 0.06, 0.012]), history.max(axis=0)
    assert np.mean(rmse["nmpc_adaptive"]) <= 1.10 * np.mean(rmse["nmpc"]), rmse


@pytest.mark.slow
@pytest.mark.parametrize(
    "reference, target", [(Lemniscate(), 0.055), (Square(), 0.085)], ids=["lemniscate", "square"]
)
def test_memory_test_targets(adaptive, reference, target):
    """The suite's memory test (slippery uneven ground from t = 0, true b1, b2 +25 %, EKF,
    full runs, 5 seeds): mean pos_rmse under the target and below nmpc's."""
    config = PlantConfig(
        params=NOMINAL.scaled(1.25), terrain=Terrain.from_preset("slippery_uneven")
    )
    nmpc = registry.make("nmpc", NOMINAL)
    rmse = {"nmpc": [], "nmpc_adaptive": []}
    for seed in range(5):
        for controller in (nmpc, adaptive):
            trace = run_episode(controller, reference, config, seed)
            rmse[controller.name].append(compute_metrics(trace)["pos_rmse"])
    assert np.mean(rmse["nmpc_adaptive"]) <= target, rmse
    assert np.mean(rmse["nmpc_adaptive"]) < np.mean(rmse["nmpc"]), rmse
