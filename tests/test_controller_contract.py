"""The controller contract, checked over every registered controller (classical and learned).

Each controller is driven through the same short closed loop; we check the action's shape,
finiteness and bounds, that ``reset`` clears all internal state (the same inputs after a
reset give the same actions), and that a fresh instance with the same seed acts the same.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from controllers import registry
from controllers.base import ControllerInput
from plant.interface import Plant
from plant.params import ModelParams
from sim.references import Lemniscate, initial_state

LIMITS = ModelParams().limits
STEPS = 40


def _inputs_from_a_rollout() -> list[ControllerInput]:
    """Estimates from a plant driven open loop: the same inputs for every controller."""
    reference = Lemniscate()
    plant = Plant()
    out = plant.reset(0, initial_state(reference))
    inputs = []
    for k in range(STEPS):
        inputs.append(ControllerInput(k * 0.1, out.estimate, out.covariance, reference))
        out = plant.step([0.3, 0.1 * np.sin(0.3 * k)])
    return inputs


INPUTS = _inputs_from_a_rollout()


def _actions(controller, seed=0) -> np.ndarray:
    controller.reset(seed)
    return np.array([np.asarray(controller.act(obs), dtype=float) for obs in INPUTS])


@pytest.fixture(scope="module", params=registry.names())
def name(request):
    return request.param


def test_actions_have_shape_and_stay_in_bounds(name):
    actions = _actions(registry.make(name))
    assert actions.shape == (STEPS, 2)
    assert np.all(np.isfinite(actions))
    assert np.all(np.abs(actions[:, 0]) <= LIMITS.v_max + 1e-9)
    assert np.all(np.abs(actions[:, 1]) <= LIMITS.omega_max + 1e-9)


def test_reset_clears_state_and_seed_fixes_actions(name):
    controller = registry.make(name)
    first = _actions(controller, seed=3)
    again = _actions(controller, seed=3)  # same instance, after reset
    np.testing.assert_array_equal(first, again)
    fresh = _actions(registry.make(name), seed=3)
    np.testing.assert_array_equal(first, fresh)


def test_controller_has_contract_attributes(name):
    controller = registry.make(name)
    assert controller.name == name
    assert controller.solver_failures == 0


def test_unknown_name_lists_the_registered_ones():
    with pytest.raises(registry.UnknownControllerError, match="registered controllers: pi"):
        registry.make("mpc9000")


def test_register_refuses_to_replace_silently():
    with pytest.raises(ValueError, match="already registered"):
        registry.register("pi", "controllers.smc:SlidingModeController")


def test_names_by_kind_split_the_registry():
    classical, learned = registry.names(kind="classical"), registry.names(kind="learned")
    assert classical == ["pi", "smc", "nmpc", "nmpc_adaptive"]
    assert registry.names() == classical + learned and len(learned) == 8
    assert {registry.kind(n) for n in learned} == {"learned"}
    with pytest.raises(ValueError, match="kind must be one of"):
        registry.names(kind="neural")
    with pytest.raises(ValueError, match="kind must be one of"):
        registry.register("probe", "controllers.pi:PIController", kind="neural")


def test_versions_of_learned_agents_are_registered_apart_from_the_agents():
    versions = [n for n in registry.names(versions=True) if n not in registry.names()]
    assert len(versions) == 8 * len(registry.VERSIONS)
    assert registry.agent_of("td3_seed2") == "td3" and registry.agent_of("ppo_lstm_flat") == (
        "ppo_lstm"
    )
    assert registry.agent_of("nmpc") == "nmpc" and registry.agent_of("td3") == "td3"
    assert registry.version("td3_seed1", "flat") == "td3_flat"
    assert {registry.kind(n) for n in versions} == {"learned"}
    with pytest.raises(ValueError, match="version must be one of"):
        registry.version("td3", "seed9")
    with pytest.raises(registry.UnknownControllerError, match="<agent>_seed1"):
        registry.check("td3_seed9")


def test_classical_controllers_import_neither_torch_nor_casadi_for_pi():
    code = (
        "import sys; from controllers import registry; registry.make('pi'); registry.make('smc');"
        "print('torch' in sys.modules, 'casadi' in sys.modules)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.stdout.split() == ["False", "False"], result.stderr
