"""Sliding-mode tracking controller on the full (kinematic + speed) nominal model.

The tracked output is the point ``p = (x, y)`` of the state, with ``p' = A(psi) eta``,
``eta = (v, omega)`` and ``A`` as in :mod:`controllers.kinematics`. The speeds obey
``eta' = f(eta) + B u`` (Alcayaga et al. 2025, Eq. 10) with

    f(eta) = ((b3/b1) omega^2 - (b4/b1) v,  -(b5/b2) v omega - (b6/b2) omega),
    B      = diag(1/b1, 1/b2),

so ``p`` has relative degree two in ``u``. With the position error ``e = p_r - p`` (m) and
its rate ``e' = p_r' - A eta`` (m/s):

Sliding surfaces (two, one per world axis), m/s:

    sigma = e' + lambda e

On ``sigma = 0`` the error decays as ``e(t) = e(0) exp(-lambda t)``.

Reaching law (exponential reaching with a boundary layer, Gao and Hung 1993), m/s^2:

    sigma' = -q sigma - kappa sat(sigma / phi)

``sat`` (unit saturation) replaces ``sign`` inside the layer ``|sigma| < phi``, so the
control is continuous and does not chatter; outside it the switching term ``kappa`` keeps a
finite-time reach despite bounded model error. Solving ``sigma' = p_r'' - A' eta - A eta' +
lambda e'`` for ``u`` on the nominal model gives the control law

    eta'_cmd = A^-1 (p_r'' - A' eta + lambda e' + q sigma + kappa sat(sigma / phi))
    u        = B^-1 (eta'_cmd - f(eta)),

clipped to the input limits. ``A' eta = omega (-v sin psi - x_c omega cos psi,
v cos psi - x_c omega sin psi)``. Like the PI's kinematic law, it never forms a heading
error: steps in the reference heading need no wrapping.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from controllers.base import ControllerInput, configured
from controllers.kinematics import inverse_point_jacobian, point_velocity, reference_point_motion
from plant.dynamics import speed_input
from plant.params import ModelParams, require_positive


@dataclass(frozen=True)
class SMCConfig:
    """Settings of :class:`SlidingModeController`; every one a positive finite number.

    Attributes
    ----------
    surface_slope : float
        ``lambda``, the error decay rate on the sliding surface, 1/s.
    reaching_rate : float
        ``q``, the proportional rate of the reaching law, 1/s.
    switching_gain : float
        ``kappa``, the switching gain of the reaching law, m/s^2.
    boundary_layer : float
        ``phi``, the half-width of the boundary layer, m/s.
    """

    surface_slope: float = 1.5
    reaching_rate: float = 2.5
    switching_gain: float = 0.15
    boundary_layer: float = 0.1

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            require_positive(f"SMC {field.name}", getattr(self, field.name))


class SlidingModeController:
    """Boundary-layer sliding-mode controller for the reference point.

    Parameters
    ----------
    params : ModelParams
        Nominal model: beta, x_c and the input limits.
    config : SMCConfig, optional
        Surface slope, reaching law and boundary layer (default :class:`SMCConfig`'s).
    **settings
        Fields of :class:`SMCConfig` to change (``surface_slope=2.0``), as an experiment
        passes them.
    """

    def __init__(self, params: ModelParams, config: SMCConfig | None = None, **settings) -> None:
        if not isinstance(params, ModelParams):
            raise ValueError(f"params must be a ModelParams, got {params!r}")
        self.config = configured(SMCConfig, config, settings)
        self.name = "smc"
        self.solver_failures = 0
        self.params = params

    def reset(self, seed: int | None = None) -> None:
        """Nothing to clear: the law is static (``seed`` is unused, it is deterministic)."""

    def act(self, obs: ControllerInput) -> np.ndarray:
        """Speed commands ``[u_v, u_omega]`` (m/s, rad/s) for one control period."""
        x, y, psi, v, omega = (float(c) for c in obs.estimate)
        x_r, y_r, dx_r, dy_r, ddx_r, ddy_r = reference_point_motion(obs.reference, obs.t)
        x_c = self.params.x_c
        c, s = math.cos(psi), math.sin(psi)
        e = np.array([x_r - x, y_r - y])
        de = np.array([dx_r, dy_r]) - point_velocity(psi, v, omega, x_c)
        lam, q, kappa, phi = (
            self.config.surface_slope,
            self.config.reaching_rate,
            self.config.switching_gain,
            self.config.boundary_layer,
        )
        sigma = de + lam * e
        reach = q * sigma + kappa * np.clip(sigma / phi, -1.0, 1.0)
        da_eta = omega * np.array([-v * s - x_c * omega * c, v * c - x_c * omega * s])
        rhs = np.array([ddx_r, ddy_r]) - da_eta + lam * de + reach
        a_inv = inverse_point_jacobian(psi, x_c)
        return self._inverse_dynamics(a_inv @ rhs, v, omega)

    def _inverse_dynamics(self, deta_cmd: np.ndarray, v: float, omega: float) -> np.ndarray:
        """``u = B^-1 (eta'_cmd - f(eta))`` on the nominal beta, clipped to the limits."""
        return self.params.limits.clip(speed_input(self.params.beta, v, omega, *deta_cmd))
