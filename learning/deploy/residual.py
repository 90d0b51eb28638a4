"""A residual agent deployed: the NMPC plus the learned correction behind the controller contract.

A residual agent's checkpoint (``env.residual`` in its ``config.yaml``,
:mod:`learning.env.residual`) loads as a :class:`learning.deploy.controller.LearnedController`
with a :class:`ResidualBase`. Each ``act`` then runs, as the training env does:

1. the base NMPC on the controller input (the EKF estimate and the reference), giving
   ``u_nmpc`` (m/s, rad/s);
2. the observation, with ``u_nmpc`` as its ``nmpc_command`` tail;
3. the learned policy (torch or its ONNX export: only the correction is exported; the NMPC
   stays CasADi), giving the correction ``a`` in [-1, 1]^2;
4. ``u = clip(u_nmpc + bound * a * (v_max, omega_max), limits)``
   (:func:`learning.env.residual.applied_input`).

The base NMPC is built on the nominal model the agent was trained with (``ModelParams()``,
as the training env's), reset with the controller; its solver failures are the controller's.
"""

from __future__ import annotations

import numpy as np

from learning.env.residual import ResidualConfig, applied_input, base_controller
from plant.params import ModelParams


class ResidualBase:
    """The base controller of one deployed residual agent and the rule adding its correction.

    Parameters
    ----------
    config : ResidualConfig
        The checkpoint's ``env.residual``.
    """

    def __init__(self, config: ResidualConfig):
        self.config = config
        self.limits = ModelParams().limits
        self.controller = base_controller(config, ModelParams())

    @property
    def solver_failures(self) -> int:
        """The base NMPC's failed solves since the last reset."""
        return self.controller.solver_failures

    def reset(self, seed: int | None = None) -> None:
        """Reset the base controller (a new run)."""
        self.controller.reset(seed)

    def command(self, obs) -> np.ndarray:
        """The base controller's command ``u_nmpc`` (m/s, rad/s) for the controller input."""
        return np.asarray(self.controller.act(obs), dtype=float)

    def apply(self, command: np.ndarray, action: np.ndarray) -> np.ndarray:
        """The input (m/s, rad/s) of the correction ``action`` on ``command``."""
        return applied_input(command, action, self.config.bound, self.limits)


def sidecar_entry(config: ResidualConfig) -> dict:
    """The ``residual`` entry of an ONNX sidecar: what the exported correction acts on."""
    limits = ModelParams().limits
    return {
        "base": config.base,
        "bound": config.bound,
        "rule": "the graph gives the correction a; the robot applies u = clip(u_base + bound "
        "* a * scale, -scale, scale), u_base being the base controller's command this step "
        "(the observation's u_nmpc_v, u_nmpc_omega times scale), computed outside the graph",
        "base_controller": "controllers.nmpc.NMPCController(ModelParams(), scheme='rti')",
        "scale": [limits.v_max, limits.omega_max],
    }
