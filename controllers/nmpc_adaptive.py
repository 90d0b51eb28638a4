"""Adaptive NMPC: the nominal NMPC predicting with the slip it estimates online.

Every period the controller runs its own slip-augmented EKF (:mod:`plant.slip_ekf`) on the
raw sensor samples of the period (``ControllerInput.measurements``) and the input it applied,
then solves the NMPC of :mod:`controllers.nmpc` with the same horizon, weights, input and
rate limits, but with the current estimate ``theta = (i, i_yaw, v_d, 0, d_v, d_omega)`` held
over the horizon in the plant's slip-aware model (``plant.dynamics.rhs_components``):

    s_k+1 = F(s_k, u_k; theta)                        (RK4 with slip, was F(s_k, u_k))
    speed term   q_v ((1 - i) v_k - v_r,k)^2          (the chassis' speed, was v_k)
    u_ss = (b4 v_t - b3 omega_t^2 + b1 (c_roll tanh(v_t / v_eps) - d_v),
            b6 omega_t + b5 v_t omega_t - b2 d_omega),
           v_t = v_r / (1 - i),  omega_t = omega_r / (1 - i_yaw)

(the traction speeds that hold the reference's ground speeds on that ground). With
``theta = 0`` this is exactly the nominal NMPC's NLP, so a comparison with ``nmpc`` isolates
the estimation; it is solved, as the nominal NMPC, by one real-time iteration per period
on the condensed QP by default (see ``scheme``: the converged SQP tracks the same here at
twice the cost). The robot state
handed to the NMPC is the slip EKF's own (unbiased on slipping ground, where the nominal
EKF lags); under the oracle ablation (zero covariance) the true state is used and only the
slip comes from the filter. The controller never sees the true slip.

Why an augmented EKF with slip states rather than a robust (scenario-tree) NMPC: under the
memory test the NMPC given the terrain's true mean slip tracks about 40 % better, and a
3-scenario tree over beta cost 6 times the solve time for no gain. The
estimator's disturbance model, one random walk per measured channel, is the offset-free
design of Pannocchia and Rawlings (2003); see :mod:`plant.slip_ekf`.
"""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np

from controllers.base import ControllerInput
from controllers.nmpc import NMPCController, NMPCWeights
from plant.dynamics import ROLLING_V_EPS, casadi_rk4, speed_input
from plant.params import ModelParams
from plant.sensors import SensorConfig
from plant.slip_ekf import SlipEKF, SlipEKFConfig


class AdaptiveNMPCController(NMPCController):
    """NMPC on the slip-aware model with slip estimated by a slip-augmented EKF.

    Parameters
    ----------
    params : ModelParams
        Nominal model (what the designer knows).
    horizon, dt, weights
        As for :class:`controllers.nmpc.NMPCController` (same defaults).
    estimator : SlipEKFConfig, optional
        Noise model of the slip EKF.
    sensors : SensorConfig, optional
        The sensors' noise (the designer's datasheet values; default: ``SensorConfig()``).
    scheme : {"rti", "sqp"}
        One real-time iteration per period (default), or the converged SQP of ``nmpc``.
        Measured over 5 seeds on the memory test and on nominal ground (lemniscate and
        square), the two give the same pos_rmse to three digits (0.0314 / 0.0315 m, 0.0405 /
        0.0405 m, 0.0184 / 0.0184 m, 0.0233 / 0.0233 m) and the same TVu, for about half the
        cost per step: with the estimator the converged SQP is over the 1-ms budget.
    **solver_options
        ``max_iter``, ``qpsol``, ``execution``, ``fallback_qpsol`` of the NMPC.

    Attributes
    ----------
    slip_history : list of arrays (6,)
        The slip estimate used at every period since the last reset (order of
        ``plant.dynamics.SLIP_NAMES``), for diagnostics.
    """

    n_model_parameters = 6

    def __init__(
        self,
        params: ModelParams,
        horizon: int = 20,
        dt: float = 0.1,
        weights: NMPCWeights | None = None,
        estimator: SlipEKFConfig | None = None,
        sensors: SensorConfig | None = None,
        scheme: str = "rti",
        **solver_options,
    ) -> None:
        self.estimator = SlipEKF(params, sensors, estimator, dt)
        self._theta = np.zeros(self.n_model_parameters)
        self._started = False
        self.slip_history: list[np.ndarray] = []
        super().__init__(params, horizon, dt, weights, scheme=scheme, **solver_options)
        self.name = "nmpc_adaptive"

    def reset(self, seed: int | None = None) -> None:
        """Clear the NMPC's warm start and the estimator (restarted at the next ``act``)."""
        super().reset(seed)
        self._theta = np.zeros(self.n_model_parameters)
        self._started = False
        self.slip_history = []

    def act(self, obs: ControllerInput) -> np.ndarray:
        """Update the slip EKF with the period's samples, then solve the NMPC with its slip."""
        if self._started:
            self.estimator.predict(self._u_last)
            self.estimator.update(list(obs.measurements))
        else:  # the first estimate already holds the first samples
            self.estimator.start(obs.estimate, obs.covariance)
            self._started = True
        self._theta = self.estimator.slip
        self.slip_history.append(self._theta)
        oracle = not np.any(obs.covariance)
        estimate = obs.estimate if oracle else self.estimator.state
        return super().act(replace(obs, estimate=estimate))

    # -- the NMPC's model hooks ---------------------------------------------------------------

    def _prediction_model(self):
        """``F(s_k, u_k, theta)``: RK4 of the slip-aware model with slip ``theta``."""
        step = casadi_rk4(self.params, dt=self.dt, with_slip=True)
        return lambda state, u, theta: step(state, u, theta)

    def _tracked_speed(self, states, theta):
        """The chassis' ground speed ``(1 - i) v``."""
        return (1.0 - theta[0]) * states[3, :]

    def _steady_state(self, v_r, omega_r, theta):
        """``u_ss`` holding the reference's ground speeds on ground ``theta`` (docstring)."""
        i_long, i_yaw, _, c_roll, d_v, d_omega = (theta[k] for k in range(6))
        v_t, omega_t = v_r / (1.0 - i_long), omega_r / (1.0 - i_yaw)
        u_v, u_omega = speed_input(self.params.beta, v_t, omega_t)
        b1, b2 = self.params.beta[:2]
        u_v = u_v + b1 * (c_roll * ca.tanh(v_t / ROLLING_V_EPS) - d_v)
        return ca.vertcat(u_v, u_omega - b2 * d_omega)

    def _model_parameters(self) -> np.ndarray:
        return self._theta
