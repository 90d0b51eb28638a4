"""The residual agents' environment: the NMPC's command plus a bounded learned correction.

With ``EnvConfig.residual`` set (a :class:`ResidualConfig`), the input applied over step k is

    u_k = clip(u_base,k + bound * c_k * u_scale, -u_scale, u_scale)        (m/s, rad/s)

with ``u_base`` the base controller's command, ``c_k`` in [-1, 1]^2 the correction,
``u_scale = (v_max, omega_max)`` the nominal input limits and ``bound`` a fraction of them:
before the limit clip, ``|u_v - u_base,v| <= bound * v_max`` and
``|u_omega - u_base,omega| <= bound * omega_max`` (:func:`applied_input`). The correction
comes from the agent's action ``a_k`` in [-1, 1]^2 in one of two modes (:func:`correction`):

- ``direct``: ``c_k = a_k``, the action is the correction of this period;
- ``integrated``: ``c_k = clip(c_{k-1} + rate * a_k, -1, 1)`` with ``c_0 = 0`` at an
  episode's start, the action is the correction's change, and the observation carries
  ``c_{k-1}`` (the ``held_correction`` tail, :mod:`learning.env.observations`). A correction
  then lasts until the agent moves it, so one action's effect on the return is that of a
  correction held for many periods instead of one: the direct mode's one-period effect was
  below what its critic resolves (docs/hybrids.md).

Either way a zero action keeps the correction at zero and applies the base command exactly,
so a residual agent whose actor starts at zero starts as the NMPC. The reward adds a penalty
on the correction (:func:`with_correction_penalty`),

    r_correction = -penalty * (c_v^2 + c_omega^2),

so that a correction the critic cannot tell from noise is not worth making: without it the
second residual run's actor went to a = (+1, ~0), 0.2 m/s faster than the NMPC asks, where
its critic's Q differed from the zero correction's by 0.03 in 41 (its learned noise), and
the tracking error doubled (docs/hybrids.md).

The base controller (:data:`BASES`) is the nominal NMPC (:class:`controllers.nmpc.NMPCController`
on the env's nominal model, one real-time iteration per period, compiled C), one instance per
robot, reset with each episode and run every step on the same EKF estimate and reference the
observation is built from (:class:`BaseCommands`). Its command is the observation's
``nmpc_command`` tail (:mod:`learning.env.observations`), set by the env config. The NMPC
keeps its own previous command for its rate terms, as when it runs alone, not the corrected
input that was applied.

Cost: an NMPC solve per robot and step (about 0.8 ms each on one core), in a loop over the
robots; building one NMPC takes about 3 s (its C code is generated and hashed, then loaded from
the compile cache).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controllers.base import ControllerInput
from plant.params import InputLimits, ModelParams

#: The base controllers a residual agent can correct.
BASES = {"nmpc": "the nominal NMPC (controllers.nmpc), one real-time iteration a period"}

#: How an action becomes the correction (module docstring).
MODES = ("direct", "integrated")


@dataclass(frozen=True)
class ResidualConfig:
    """A residual agent's base controller and the bound of its correction.

    Attributes
    ----------
    base : str
        A key of :data:`BASES`.
    bound : float
        The correction's bound as a fraction of each input's limit, in (0, 1]: 0.2 lets the
        agent move u_v by up to 0.2 v_max and u_omega by up to 0.2 omega_max.
    penalty : float
        Reward penalty per step on the squared correction, >= 0 (module docstring): at 0.05
        a full correction on both inputs costs 0.1 per step, a thirtieth of the reward's
        maximum of 3, and one of a tenth of the bound 0.001.
    mode : str
        A key of :data:`MODES`: ``direct`` (the action is the correction) or ``integrated``
        (the action moves a held correction by ``rate`` per step).
    rate : float
        The integrated mode's largest change of the correction per step, in (0, 1] (a
        fraction of the bound): at 0.1 a full correction builds up in 10 steps (1 s).
    """

    base: str = "nmpc"
    bound: float = 0.2
    penalty: float = 0.05
    mode: str = "direct"
    rate: float = 0.1

    def __post_init__(self) -> None:
        if self.base not in BASES:
            raise ValueError(f"residual base must be one of {', '.join(BASES)}, got {self.base!r}")
        _check_fraction("bound", self.bound, "a fraction of each input's limit")
        penalty = self.penalty
        if isinstance(penalty, bool) or not isinstance(penalty, (int, float)):
            raise ValueError(f"residual penalty must be a number >= 0, got {penalty!r}")
        if not (math.isfinite(penalty) and penalty >= 0.0):
            raise ValueError(f"residual penalty must be a finite number >= 0, got {penalty}")
        if self.mode not in MODES:
            raise ValueError(f"residual mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        _check_fraction("rate", self.rate, "a fraction of the bound per step")

    @property
    def integrated(self) -> bool:
        """Whether the action moves a held correction (the observation then carries it)."""
        return self.mode == "integrated"


def _check_fraction(name: str, value, meaning: str) -> None:
    """Raise ValueError unless the residual setting ``name`` is a number in (0, 1]."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"residual {name} must be a number in (0, 1], got {value!r}")
    if not (math.isfinite(value) and 0.0 < value <= 1.0):
        raise ValueError(f"residual {name} must be in (0, 1] ({meaning}), got {value}")


def base_controller(config: ResidualConfig, params: ModelParams):
    """The base controller of ``config`` on the nominal model ``params``."""
    from controllers.nmpc import NMPCController  # CasADi only where a residual runs

    return NMPCController(params, scheme="rti")


def applied_input(u_base, action, bound: float, limits: InputLimits) -> np.ndarray:
    """``clip(u_base + bound * a * u_scale, -u_scale, u_scale)`` (module docstring), for
    ``u_base`` (m/s, rad/s) and the action ``a`` of shape (2,) or (N, 2)."""
    scale = np.array([limits.v_max, limits.omega_max])
    return np.clip(np.asarray(u_base) + bound * np.asarray(action) * scale, -scale, scale)


def correction(config: ResidualConfig, held, action) -> np.ndarray:
    """The correction ``c_k`` in [-1, 1]^2 of the action ``a_k`` (2,) or (N, 2) on the held
    correction ``c_{k-1}`` of the same shape (module docstring): ``a_k`` in the direct mode,
    ``clip(c_{k-1} + rate * a_k, -1, 1)`` in the integrated one."""
    action = np.asarray(action, dtype=float)
    if not config.integrated:
        return action.copy()
    return np.clip(np.asarray(held, dtype=float) + config.rate * action, -1.0, 1.0)


def with_correction_penalty(terms: dict, config: ResidualConfig, correction) -> dict:
    """``terms`` (:func:`learning.env.reward.reward_terms` of one robot, or of N) with the
    term ``r_correction = -penalty * |c|^2`` of the correction ``c`` (2,) or (N, 2) added,
    and to ``"reward"``."""
    correction = np.asarray(correction, dtype=float)
    penalty = -config.penalty * np.sum(correction * correction, axis=-1)
    if penalty.ndim == 0:
        penalty = float(penalty)
    return {**terms, "r_correction": penalty, "reward": terms["reward"] + penalty}


class BaseCommands:
    """The base controllers of N robots and their latest commands.

    Parameters
    ----------
    config : ResidualConfig
    n : int
        Robots.
    params : ModelParams
        The nominal model the base controllers are built on.
    dt : float
        Control period, s.

    Attributes
    ----------
    command : ndarray (N, 2)
        Each robot's latest base command ``u_base`` (m/s, rad/s), from :meth:`solve`.
    held : ndarray (N, 2)
        Each robot's latest correction ``c`` in [-1, 1]^2 (:func:`correction`), zero after a
        reset.
    """

    def __init__(self, config: ResidualConfig, n: int, params: ModelParams, dt: float = 0.1):
        self.config, self.limits, self.dt = config, params.limits, dt
        self.controllers = [base_controller(config, params) for _ in range(n)]
        self.command = np.zeros((n, 2))
        self.held = np.zeros((n, 2))

    def reset(self, rows) -> None:
        """A new episode for the robots ``rows`` (indices): their base controllers forget,
        their corrections return to zero."""
        for k in rows:
            self.controllers[k].reset()
            self.command[k] = 0.0
            self.held[k] = 0.0

    def solve(self, rows, t, estimate, covariance, references) -> np.ndarray:
        """The base commands (len(rows), 2) of the robots ``rows`` at their reference times
        ``t`` (s) from their ``estimate`` (M, 5) and ``covariance`` (M, 5, 5), on their
        ``references`` (indexed by robot); kept in :attr:`command`."""
        for j, k in enumerate(rows):
            obs = ControllerInput(float(t[j]), estimate[j], covariance[j], references[k], self.dt)
            self.command[k] = self.controllers[k].act(obs)
        return self.command[rows]

    def applied(self, actions) -> np.ndarray:
        """The inputs (N, 2) of the actions (N, 2) on the latest commands: the corrections
        (:func:`correction`, kept in :attr:`held`) added by :func:`applied_input`."""
        self.held = correction(self.config, self.held, actions)
        return applied_input(self.command, self.held, self.config.bound, self.limits)
