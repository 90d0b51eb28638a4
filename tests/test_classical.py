"""Classical controllers (PI, SMC, NMPC) in short closed loops on the true nominal model."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from controllers import registry
from controllers.base import Controller, ControllerInput
from controllers.pi import PIConfig, design_report, design_speed_loop
from controllers.registry import make
from controllers.smc import SMCConfig
from plant.dynamics import rk4_step_scalar
from plant.interface import Plant, PlantConfig
from plant.params import ModelParams
from sim.references import Lemniscate, Square, initial_state

CLASSICAL = registry.names(kind="classical")
NOMINAL = ModelParams()
DT = 0.1


@pytest.fixture(scope="module")
def controllers():
    """One instance per controller for the module (the NMPC takes a while to build)."""
    return {name: make(name, NOMINAL) for name in CLASSICAL}


def closed_loop(controller, reference, duration, estimate=None):
    """Run ``duration`` s on the true nominal state; returns errors (m), inputs and times.

    ``estimate(k, state)`` may replace the true state the controller sees at step ``k``.
    """
    controller.reset(0)
    state = tuple(initial_state(reference))
    steps = int(round(duration / DT))
    errors, inputs = np.zeros(steps), np.zeros((steps, 2))
    for k in range(steps):
        t = k * DT
        seen = np.array(state) if estimate is None else estimate(k, state)
        u = controller.act(ControllerInput(t, seen, np.zeros((5, 5)), reference, DT))
        x_r, y_r = reference.state(t)[:2]
        errors[k] = math.hypot(state[0] - x_r, state[1] - y_r)
        inputs[k] = u
        state = rk4_step_scalar(state, (float(u[0]), float(u[1])), NOMINAL, dt=DT)
    return errors, inputs, DT * np.arange(steps)


@pytest.mark.parametrize("name", CLASSICAL)
def test_satisfies_the_contract(controllers, name):
    controller = controllers[name]
    assert isinstance(controller, Controller)
    assert controller.name == name
    assert controller.solver_failures == 0


@pytest.mark.parametrize("name", CLASSICAL)
def test_error_decays_from_the_initial_offset(controllers, name):
    errors, _, t = closed_loop(controllers[name], Lemniscate(), 25.0)
    assert errors[0] == pytest.approx(0.3, abs=1e-9)
    settled = errors[t >= 15.0]
    assert settled.max() < 0.01, f"{name}: max error {settled.max():.4f} m after 15 s"


@pytest.mark.parametrize("name", CLASSICAL)
def test_square_corners_keep_inputs_in_bounds(controllers, name):
    limits = NOMINAL.limits
    errors, inputs, t = closed_loop(controllers[name], Square(), 20.0)  # two corners
    assert np.all(np.abs(inputs[:, 0]) <= limits.v_max)
    assert np.all(np.abs(inputs[:, 1]) <= limits.omega_max)
    assert errors[t >= 5.0].max() < 0.5, "a corner must not throw the robot off the square"
    assert errors[-1] < 0.05


@pytest.mark.parametrize("name", CLASSICAL)
def test_reset_clears_the_internal_state(controllers, name):
    noise = np.random.default_rng(3).normal(0.0, [0.03, 0.03, 0.02, 0.02, 0.02], (60, 5))

    def noisy(k, state):
        return np.array(state) + noise[k]

    first = closed_loop(controllers[name], Square(), 6.0, noisy)[1]
    again = closed_loop(controllers[name], Square(), 6.0, noisy)[1]  # closed_loop resets
    np.testing.assert_array_equal(first, again)


def test_nmpc_respects_the_rate_limits(controllers):
    limits = NOMINAL.limits
    _, inputs, _ = closed_loop(controllers["nmpc"], Square(), 20.0)
    rates = np.abs(np.diff(np.vstack([np.zeros(2), inputs]), axis=0))
    assert np.all(rates[:, 0] <= limits.dv_max + 1e-6)
    assert np.all(rates[:, 1] <= limits.domega_max + 1e-6)


def test_nmpc_falls_back_and_counts_when_the_solver_fails():
    # one SQP iteration cannot converge cold (interpreted: no compile for this one-off problem)
    nmpc = make("nmpc", NOMINAL, max_iter=1, execution="interpreted", scheme="sqp")
    reference = Lemniscate()
    obs = ControllerInput(0.0, initial_state(reference), np.zeros((5, 5)), reference, DT)
    u = nmpc.act(obs)
    assert nmpc.solver_failures == 1
    v_r, omega_r = reference.state(0.0)[3:5]
    b3, b4 = NOMINAL.beta[2], NOMINAL.beta[3]
    assert u[0] == pytest.approx(b4 * v_r - b3 * omega_r**2)  # the cold-start plan's first input
    nmpc.reset()
    assert nmpc.solver_failures == 0 and nmpc.solve_times == []


def test_nmpc_nan_estimate_is_a_counted_failure_with_a_safe_input(controllers):
    nmpc = controllers["nmpc"]
    nmpc.reset()
    reference = Lemniscate()
    good = initial_state(reference)
    planned = [
        nmpc.act(ControllerInput(k * DT, good, np.zeros((5, 5)), reference, DT)) for k in range(3)
    ]
    bad = good.copy()
    bad[0] = np.nan
    u = nmpc.act(ControllerInput(3 * DT, bad, np.zeros((5, 5)), reference, DT))
    assert nmpc.solver_failures == 1
    assert np.all(np.isfinite(u))
    assert np.all(np.abs(u - planned[-1]) <= [NOMINAL.limits.dv_max, NOMINAL.limits.domega_max])
    assert len(nmpc.solve_times) == 4


def test_pi_speed_loops_have_margins(controllers):
    for loop, design in controllers["pi"].margins.items():
        assert design.gain_margin_db > 6.0, f"{loop}: gain margin {design.gain_margin_db} dB"
        assert design.phase_margin_deg > 45.0, f"{loop}: phase margin {design.phase_margin_deg}"
        assert design.delay_margin > DT, f"{loop}: tolerates less than one sample of delay"


def test_pi_gain_margin_is_where_the_sampled_loop_goes_unstable():
    b1, b4 = NOMINAL.beta[0], NOMINAL.beta[3]
    design = design_speed_loop(b1, b4, DT, 4.0)
    a = math.exp(-b4 / b1 * DT)  # ZOH plant v+ = a v + (1 - a)/b4 u, PI z+ = z + ki dt e

    def spectral_radius(scale):
        kp, ki, b = scale * design.kp, scale * design.ki, (1.0 - a) / b4
        closed = np.array([[a - b * kp, b], [-ki * DT, 1.0]])  # state (v, integral)
        return np.abs(np.linalg.eigvals(closed)).max()

    margin = 10.0 ** (design.gain_margin_db / 20.0)
    assert spectral_radius(0.99 * margin) < 1.0 < spectral_radius(1.01 * margin)


def test_pi_pole_placement_matches_the_closed_form():
    b1, b4 = NOMINAL.beta[0], NOMINAL.beta[3]
    bandwidth, zeta = 5.0, 0.8
    design = design_speed_loop(b1, b4, DT, bandwidth, zeta)
    # s^2 + (b4 + kp)/b1 s + ki/b1 = s^2 + 2 zeta w s + w^2
    assert design.kp == pytest.approx(2.0 * zeta * bandwidth * b1 - b4, rel=1e-9)
    assert design.ki == pytest.approx(bandwidth**2 * b1, rel=1e-9)


@pytest.mark.parametrize(
    ("config_class", "settings", "message"),
    [
        (PIConfig, {"gain": 0.0}, "PI gain must be a positive finite number, got 0.0"),
        (PIConfig, {"max_correction": -0.4}, "PI max_correction must be a positive"),
        (PIConfig, {"bandwidth_v": float("nan")}, "PI bandwidth_v"),
        (PIConfig, {"dt": 0.0}, "PI dt must be a positive"),
        (PIConfig, {"bandwidth_omega": 40.0}, r"below the Nyquist frequency pi / dt = 31.4"),
        (SMCConfig, {"surface_slope": 0.0}, "SMC surface_slope must be a positive"),
        (SMCConfig, {"reaching_rate": -1.0}, "SMC reaching_rate must be a positive"),
        (SMCConfig, {"switching_gain": float("inf")}, "SMC switching_gain"),
        (SMCConfig, {"boundary_layer": 0.0}, "SMC boundary_layer must be a positive"),
    ],
)
def test_pi_and_smc_configs_reject_bad_settings(config_class, settings, message):
    with pytest.raises(ValueError, match=message):
        config_class(**settings)


def test_pi_nyquist_bound_is_pi_over_dt():
    """A bandwidth just below pi / dt is accepted, pi / dt itself not (dt = 0.05 s: 62.8)."""
    assert PIConfig(dt=0.05, bandwidth_v=0.999 * math.pi / 0.05).bandwidth_v < 62.84
    with pytest.raises(ValueError, match="Nyquist"):
        PIConfig(dt=0.05, bandwidth_v=math.pi / 0.05)


@pytest.mark.parametrize(
    ("name", "config_class", "settings"),
    [
        ("pi", PIConfig, {"gain": 2.0, "bandwidth_v": 6.0}),
        ("smc", SMCConfig, {"surface_slope": 2.0}),
    ],
)
def test_keyword_settings_and_a_config_build_the_same_controller(name, config_class, settings):
    from_keywords = make(name, NOMINAL, **settings)
    from_config = make(name, NOMINAL, config=config_class(**settings))
    assert from_keywords.config == from_config.config == replace(config_class(), **settings)
    reference = Lemniscate()
    obs = ControllerInput(
        3.0, np.array([0.1, -0.2, 0.3, 0.2, 0.0]), np.zeros((5, 5)), reference, DT
    )
    np.testing.assert_array_equal(from_keywords.act(obs), from_config.act(obs))
    assert not np.array_equal(from_keywords.act(obs), make(name, NOMINAL).act(obs))


def test_unknown_or_misplaced_controller_settings_are_named():
    with pytest.raises(ValueError, match=r"unknown PIConfig setting\(s\) gian; settings: gain"):
        make("pi", NOMINAL, gian=2.0)
    with pytest.raises(ValueError, match="config must be a SMCConfig"):
        make("smc", NOMINAL, config=PIConfig())


def test_pi_design_report_names_gains_and_margins(controllers):
    report = design_report(controllers["pi"])
    assert "kp =" in report and "phase margin" in report and "omega" in report


#: Spec targets: position RMSE (m) after t >= 10 s, EKF in the loop, mean over 5 seeds.
TARGETS = {
    ("nmpc", "lemniscate"): 0.05,
    ("nmpc", "square"): 0.15,
    ("pi", "lemniscate"): 0.10,
    ("pi", "square"): 0.30,
    ("smc", "lemniscate"): 0.10,
    ("smc", "square"): 0.30,
}


def ekf_rmse(controller, reference, seed: int) -> float:
    """Position RMSE (m) after 10 s of one run through the plant interface with its EKF."""
    plant = Plant(PlantConfig(estimator="ekf"))
    out = plant.reset(seed=seed, initial_state=initial_state(reference))
    controller.reset(seed)
    squared = []
    while out.t < reference.duration - 1e-9:
        obs = ControllerInput(out.t, out.estimate, out.covariance, reference, DT)
        u = controller.act(obs)
        if out.t >= 10.0 - 1e-9:
            x_r, y_r = reference.state(out.t)[:2]
            squared.append((out.state[0] - x_r) ** 2 + (out.state[1] - y_r) ** 2)
        out = plant.step(u)
    return float(np.sqrt(np.mean(squared)))


@pytest.mark.slow
@pytest.mark.parametrize("name, reference_name", sorted(TARGETS))
def test_tracking_targets_with_the_ekf(controllers, name, reference_name):
    reference = {"lemniscate": Lemniscate(), "square": Square()}[reference_name]
    rmse = np.mean([ekf_rmse(controllers[name], reference, seed) for seed in range(5)])
    target = TARGETS[(name, reference_name)]
    assert rmse <= target, f"{name} on {reference_name}: RMSE {rmse:.4f} m > {target} m"
