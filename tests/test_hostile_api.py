"""Hostile calls: wrong shapes, types and non-finite values into the plant, the model
parameters, the terrain, the controller contract and an exported policy. Each is a
ValueError (or RuntimeError for a call out of order) whose one-line message names the
argument, never a numpy broadcasting error or a silent NaN.
"""

from __future__ import annotations

import importlib.util
import math

import numpy as np
import pytest

from controllers.base import ControllerInput
from plant.interface import Plant, PlantConfig
from plant.params import Geometry, InputLimits, ModelParams
from plant.terrain import Region, SlipPatch, Terrain
from sim.references import Lemniscate
from sim.runner import run_episode


@pytest.fixture
def plant() -> Plant:
    plant = Plant(PlantConfig())
    plant.reset(0, [0.0, 0.0, 0.0, 0.0, 0.0])
    return plant


BAD_INPUTS = [
    ("ab", "control input u must be 2 real numbers, got 'ab'"),
    (("a", 1.0), r"control input u must be 2 real numbers, got \(.a., 1.0\)"),
    ([1j, 0.0], "control input u must be 2 real numbers"),
    ({"v": 1.0}, "control input u must be 2 real numbers"),
    ([[1.0, 2.0]], r"control input u must have shape \(2,\), got shape \(1, 2\)"),
    (np.zeros(3), r"control input u must have shape \(2,\), got shape \(3,\)"),
    (None, r"control input u must have shape \(2,\), got shape \(\)"),
    ([math.nan, 0.0], r"control input u must be finite, got \[nan, 0.0\]"),
    (np.array([0.0, -math.inf]), r"control input u must be finite, got \[0.0, -inf\]"),
]


@pytest.mark.parametrize("u, message", BAD_INPUTS, ids=range(len(BAD_INPUTS)))
def test_a_bad_control_input_is_refused_and_the_plant_does_not_move(plant, u, message):
    before = plant.t
    with pytest.raises(ValueError, match=message):
        plant.step(u)
    assert plant.t == before
    assert plant.step([0.1, 0.0]).t == pytest.approx(before + 0.1)  # still usable


def test_stepping_before_reset_says_what_to_call():
    with pytest.raises(RuntimeError, match=r"call reset\(seed, initial_state\) before step"):
        Plant(PlantConfig()).step([0.0, 0.0])


@pytest.mark.parametrize(
    "seed, state, message",
    [
        (-1, [0.0] * 5, "seed must be a non-negative integer, got -1"),
        (True, [0.0] * 5, "seed must be a non-negative integer, got True"),
        (1.5, [0.0] * 5, "seed must be a non-negative integer, got 1.5"),
        ("0", [0.0] * 5, "seed must be a non-negative integer, got '0'"),
        (0, [0.0] * 4, r"initial_state must have shape \(5,\), got shape \(4,\)"),
        (0, [0.0, 0.0, math.nan, 0.0, 0.0], "initial_state must be finite"),
        (0, "start", "initial_state must be 5 real numbers, got 'start'"),
    ],
)
def test_a_bad_reset_is_refused(seed, state, message):
    with pytest.raises(ValueError, match=message):
        Plant(PlantConfig()).reset(seed, state)


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: ModelParams(beta=(0.3,) * 5), r"beta needs 6 values \(b1..b6\), got 5"),
        (lambda: ModelParams(beta="abcdef"), "beta must be a sequence of 6 numbers"),
        (lambda: ModelParams(beta=(True, 0.25, 0, 1, 0, 1)), "b1 must be a number, got True"),
        (lambda: ModelParams(beta=(-0.2, 0.25, 0, 1, 0, 1)), "b1 and b2 .* must be > 0"),
        (lambda: ModelParams(beta=(0.2, 0.25, 0, 0, 0, 1)), "b4 and b6 must be > 0"),
        (lambda: ModelParams(x_c=0.0), r"x_c must satisfy 0.01 <= \|x_c\| <= 1.0 m"),
        (lambda: ModelParams(x_c=math.nan), "x_c must be finite"),
        (lambda: ModelParams(geometry="wide"), "geometry must be a Geometry"),
        (lambda: ModelParams().scaled(0.0), "beta scale must be a positive number, got 0.0"),
        (lambda: ModelParams().scaled(math.inf), "beta scale must be finite"),
        (lambda: InputLimits(v_max=-1.0), "v_max must be a positive finite number, got -1.0"),
        (lambda: Geometry(half_track=math.nan), "half_track must be finite, got nan"),
        (lambda: PlantConfig(estimator="kalman"), "unknown estimator 'kalman'"),
        (lambda: PlantConfig(dt=-0.1), r"control period dt must be in \(0, 1\] s, got -0.1"),
    ],
)
def test_bad_model_parameters_name_the_field(build, message):
    with pytest.raises(ValueError, match=message):
        build()


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: SlipPatch(name=5), "terrain name must be a string, got 5"),
        (lambda: SlipPatch(slip_ratio=1.0), r"slip_ratio of terrain 'flat' must be in \[0, 1\)"),
        (lambda: SlipPatch(lateral_drift=math.nan), "lateral_drift of terrain 'flat' must be fin"),
        (lambda: SlipPatch(unevenness_bandwidth=0.0), "unevenness_bandwidth .* must be > 0 Hz"),
        (
            lambda: Terrain(schedule=((5.0, SlipPatch()), (1.0, SlipPatch()))),
            r"schedule start times must be >= 0 and increasing, got \[5.0, 1.0\]",
        ),
        (lambda: Terrain(schedule=((-1.0, SlipPatch()),)), "must be >= 0 and increasing"),
        (lambda: Terrain(base="mud"), "terrain base must be a SlipPatch, got 'mud'"),
        (lambda: Region(1.0, 0.0, 0.0, 1.0, SlipPatch()), "region needs x_min < x_max"),
        (lambda: Terrain.transitions([10.0], ["mud", "gravel"]), "1 transition times but 2"),
        (lambda: Terrain.from_preset("lava"), "unknown terrain preset 'lava'; presets: flat"),
    ],
)
def test_bad_terrain_objects_name_the_field(build, message):
    with pytest.raises(ValueError, match=message):
        build()


@pytest.mark.parametrize(
    "estimate, covariance, message",
    [
        (np.zeros(4), np.zeros((5, 5)), r"ControllerInput.estimate must have shape \(5,\)"),
        (np.zeros((1, 5)), np.zeros((5, 5)), r"estimate must have shape \(5,\), got shape \(1, 5"),
        (np.zeros(5), np.zeros(5), r"ControllerInput.covariance must have shape \(5, 5\)"),
    ],
)
def test_a_controller_input_of_the_wrong_shape_is_refused(estimate, covariance, message):
    with pytest.raises(ValueError, match=message):
        ControllerInput(0.0, estimate, covariance, Lemniscate())


def test_a_nan_estimate_is_allowed_through_the_contract():
    """A diverged EKF is a run-time event (the NMPC counts it as a failure), not misuse."""
    estimate = np.array([math.nan, 0.0, 0.0, 0.0, 0.0])
    assert np.isnan(ControllerInput(0.0, estimate, np.zeros((5, 5)), Lemniscate()).estimate[0])


class _NanController:
    """A controller that answers NaN from its third step on."""

    name, solver_failures = "nan", 0

    def reset(self, seed=None):
        self.k = 0

    def act(self, obs):
        self.k += 1
        return np.array([0.2, 0.0]) if self.k < 3 else np.array([math.nan, 0.0])


def test_a_nan_action_stops_the_run_with_the_input_named():
    with pytest.raises(ValueError, match=r"control input u must be finite, got \[nan, 0.0\]"):
        run_episode(_NanController(), Lemniscate(), PlantConfig(), seed=0, duration=1.0)


@pytest.mark.parametrize("duration", [0.0, -5.0, math.nan, math.inf])
def test_a_run_of_no_positive_finite_duration_is_refused(duration):
    with pytest.raises(ValueError, match="duration must be a positive number of seconds"):
        run_episode(_NanController(), Lemniscate(), PlantConfig(), seed=0, duration=duration)


@pytest.mark.skipif(importlib.util.find_spec("onnxruntime") is None, reason="needs [deploy]")
def test_an_exported_policy_refuses_observations_it_cannot_read():
    from learning.deploy.controller import AGENT_DIR
    from learning.deploy.onnx_runtime import OnnxPolicy

    policy = OnnxPolicy(AGENT_DIR / "td3" / "policy.onnx")
    n = policy.obs_dim
    with pytest.raises(ValueError, match=rf"observation must have shape \({n},\) or \(1, {n}\)"):
        policy.predict(np.zeros(5, np.float32))
    with pytest.raises(ValueError, match="acts for one robot, got 3 observations"):
        policy.predict(np.zeros((3, n), np.float32))
    bad = np.zeros(n, np.float32)
    bad[2] = np.nan
    with pytest.raises(ValueError, match="observation must be finite"):
        policy.predict(bad)
    action, _ = policy.predict(np.zeros(n, np.float32))
    assert action.shape == (2,) and np.all(np.abs(action) <= 1.0)
