"""The one controller contract shared by classical and learned controllers.

Lifecycle (as in do-mpc): build once, ``reset(seed)`` before every run (clears all internal
state: integrators, warm starts, recurrent memory), then ``act(obs)`` once per 0.1-s
control period. A controller sees only the estimate and the raw sensor samples behind it,
never the true state.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


class ReferenceLike(Protocol):
    """What a controller needs of a reference: its state at any times.

    ``state(t)`` takes a float or an array of times (s) and returns ``[x_r, y_r, psi_r, v_r,
    omega_r]`` with shape ``(..., 5)``. ``psi_r`` is continuous (unwrapped); wrap errors.
    """

    def state(self, t) -> np.ndarray: ...


@dataclass(frozen=True)
class ControllerInput:
    """What a controller receives each control period.

    Attributes
    ----------
    t : float
        Time since the start of the run, s.
    estimate : array (5,)
        Estimated state [x, y, psi, v, omega] (m, m, rad, m/s, rad/s).
    covariance : array (5, 5)
        Estimate covariance (zeros under the oracle estimator).
    reference : ReferenceLike
        The reference; sample ``reference.state(t + k * dt)`` for a preview.
    dt : float
        Control period, s.
    measurements : tuple of plant.sensors.Measurement
        The raw sensor samples delivered over the last period (those the estimate was
        updated with), for a controller that runs its own estimator; empty where the caller
        has none (the controller then only predicts).
    """

    t: float
    estimate: np.ndarray
    covariance: np.ndarray
    reference: ReferenceLike
    dt: float = 0.1
    measurements: tuple = ()

    def __post_init__(self) -> None:
        # Shapes only: a NaN estimate (a diverged EKF) is a run-time event controllers handle.
        for name, shape in (("estimate", (5,)), ("covariance", (5, 5))):
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(
                    f"ControllerInput.{name} must have shape {shape}, "
                    f"got shape {np.shape(getattr(self, name))}"
                )


@runtime_checkable
class Controller(Protocol):
    """A tracking controller: ``reset`` then ``act`` each period.

    ``act`` returns ``u = [u_v, u_omega]`` (m/s, rad/s) as a float array of shape (2,),
    inside the plant's input limits. ``solver_failures`` counts fallbacks (0 for
    controllers without a solver).
    """

    name: str
    solver_failures: int

    def reset(self, seed: int | None = None) -> None: ...

    def act(self, obs: ControllerInput) -> np.ndarray: ...


def configured(config_class: type, config, settings: dict):
    """``config`` (an instance of the dataclass ``config_class``, default its defaults) with
    the fields in ``settings`` replaced: how a controller takes either a config or keyword
    settings (an experiment's per-controller options). An unknown key is a ValueError
    naming the known ones; the dataclass' ``__post_init__`` checks the values."""
    if config is not None and not isinstance(config, config_class):
        raise ValueError(f"config must be a {config_class.__name__}, got {config!r}")
    known = [f.name for f in dataclasses.fields(config_class)]
    unknown = sorted(set(settings) - set(known))
    if unknown:
        raise ValueError(
            f"unknown {config_class.__name__} setting(s) {', '.join(unknown)}; "
            f"settings: {', '.join(known)}"
        )
    return dataclasses.replace(config or config_class(), **settings)
