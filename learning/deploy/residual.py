"""A residual agent deployed: the NMPC plus the learned correction behind the controller contract.

A residual agent's checkpoint (``env.residual`` in its ``config.yaml``,
:mod:`learning.env.residual`) loads as a :class:`learning.deploy.controller.LearnedController`
with a :class:`ResidualBase`. Each ``act`` then runs, as the training env does:

1. the base NMPC on the controller input (the EKF estimate and the reference), giving
   ``u_nmpc`` (m/s, rad/s);
2. the observation, with ``u_nmpc`` as its ``nmpc_command`` tail;
3. the learned policy (torch or its ONNX export: only the correction is exported; the NMPC
   stays CasADi), giving the action ``a`` in [-1, 1]^2;
4. the correction ``c = a`` (direct mode) or ``c = clip(c_prev + rate * a, -1, 1)``
   (integrated mode, ``c_prev`` the observation's ``held_correction`` tail, zero after a
   reset; :func:`learning.env.residual.correction`);
5. ``u = clip(u_nmpc + bound * c * (v_max, omega_max), limits)``
   (:func:`learning.env.residual.applied_input`).

The base NMPC is built on the nominal model the agent was trained with (``ModelParams()``,
as the training env's), reset with the controller; its solver failures are the controller's.
"""

from __future__ import annotations

import numpy as np

from learning.env.residual import ResidualConfig, applied_input, base_controller, correction
from plant.params import ModelParams


class ResidualBase:
    """The base controller of one deployed residual agent and the rule adding its correction.

    Parameters
    ----------
    config : ResidualConfig
        The checkpoint's ``env.residual``.

    Attributes
    ----------
    held : ndarray (2,)
        The correction applied at the latest step, in [-1, 1]^2 (zero after a reset).
    """

    def __init__(self, config: ResidualConfig):
        self.config = config
        self.limits = ModelParams().limits
        self.controller = base_controller(config, ModelParams())
        self.held = np.zeros(2)

    @property
    def solver_failures(self) -> int:
        """The base NMPC's failed solves since the last reset."""
        return self.controller.solver_failures

    def reset(self, seed: int | None = None) -> None:
        """Reset the base controller and the held correction (a new run)."""
        self.controller.reset(seed)
        self.held = np.zeros(2)

    def command(self, obs) -> np.ndarray:
        """The base controller's command ``u_nmpc`` (m/s, rad/s) for the controller input."""
        return np.asarray(self.controller.act(obs), dtype=float)

    def apply(self, command: np.ndarray, action: np.ndarray) -> np.ndarray:
        """The input (m/s, rad/s) of the ``action`` on ``command``: the correction of the
        action (kept in :attr:`held`) added by :func:`applied_input`."""
        self.held = correction(self.config, self.held, action)
        return applied_input(command, self.held, self.config.bound, self.limits)


def sidecar_entry(config: ResidualConfig) -> dict:
    """The ``residual`` entry of an ONNX sidecar: what the exported correction acts on."""
    limits = ModelParams().limits
    if config.integrated:
        held = (
            "c = clip(c_prev + rate * a, -1, 1), c_prev being the correction of the previous "
            "step (the observation's c_held_v, c_held_omega; zero at a run's start)"
        )
    else:
        held = "c = a"
    return {
        "base": config.base,
        "bound": config.bound,
        "mode": config.mode,
        "rate": config.rate,
        "rule": f"the graph gives the action a; the correction is {held}; the robot applies "
        "u = clip(u_base + bound * c * scale, -scale, scale), u_base being the base "
        "controller's command this step (the observation's u_nmpc_v, u_nmpc_omega times "
        "scale), computed outside the graph",
        "base_controller": "controllers.nmpc.NMPCController(ModelParams(), scheme='rti')",
        "scale": [limits.v_max, limits.omega_max],
    }
