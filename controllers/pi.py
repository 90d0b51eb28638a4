"""Cascade PI tracking controller: kinematic point tracker, then two PI speed loops.

Outer (kinematic) loop, after Martins et al. (Control Eng. Practice 16, 2008). The state's
position ``p = (x, y)`` is the point whose lateral body-frame speed is ``x_c omega``, so

    p' = A(psi) eta,   A(psi) = [[cos psi, -x_c sin psi],
                                 [sin psi,  x_c cos psi]],   eta = (v, omega),

and ``A`` is invertible for ``x_c != 0`` (det A = x_c). With the reference point velocity
``p_r' = v_r (cos psi_r, sin psi_r)`` as feedforward and the position error ``e = p_r - p``
(m), the desired speeds are

    w     = p_r' + L tanh(k e / L)          (componentwise; L in m/s, k in 1/s)
    eta_d = A(psi)^-1 w,

which gives ``e' = -L tanh(k e / L)`` once the speed loops follow. The heading is not an
output of this law: it is the stable zero dynamics of the forward-moving point, so steps in
the reference heading (square corners) need no wrapping and no special case.

Inner (dynamic) loops: inverse dynamics of the speed equations (Alcayaga et al. 2025,
Eq. 10) on the nominal beta, applied to the desired speeds, plus a PI on the speed error:

    u_v     = b1 v_d'     + b4 v_d     - b3 omega_d^2     + PI_v(v_d - v)
    u_omega = b2 omega_d' + b6 omega_d + b5 v_d omega_d   + PI_omega(omega_d - omega)

``eta_d'`` is differentiated analytically (no finite differences of the command). Each
speed-error loop then is the identified first-order model ``G(s) = (1/b1) / (s + b4/b1)``
(likewise ``(1/b2) / (s + b6/b2)``), and the PI gains come from pole placement on it
(:func:`design_speed_loop`). The integrators use back-calculation anti-windup.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from controllers.base import ControllerInput, configured
from controllers.kinematics import inverse_point_jacobian, point_velocity, reference_point_motion
from plant.dynamics import speed_input
from plant.params import ModelParams, require_positive


@dataclass(frozen=True)
class SpeedLoopDesign:
    """PI gains of one speed loop and the margins of the sampled loop they give.

    Attributes
    ----------
    kp : float
        Proportional gain (input units per speed unit: m/s per m/s, or rad/s per rad/s).
    ki : float
        Integral gain, the same per second.
    gain_margin_db : float
        Gain margin of ``C(z) G(z)`` (ZOH plant, forward-Euler PI), dB, including a phase
        crossing of -180 deg at the Nyquist frequency ``pi / dt``.
    phase_margin_deg : float
        Phase margin, deg.
    crossover : float
        Gain-crossover frequency, rad/s.
    delay_margin : float
        Extra pure delay the loop tolerates, ``phase_margin / crossover``, s.
    """

    kp: float
    ki: float
    gain_margin_db: float
    phase_margin_deg: float
    crossover: float
    delay_margin: float


@lru_cache(maxsize=32)
def design_speed_loop(
    inertia: float, damping: float, dt: float, bandwidth: float, zeta: float = 1.0
) -> SpeedLoopDesign:
    """Place the poles of a PI loop around ``G(s) = (1/inertia) / (s + damping/inertia)``.

    The closed loop of the error model with ``u = kp e + ki int e`` has the characteristic
    polynomial ``s^2 + (damping + kp)/inertia s + ki/inertia``; the gains put its roots at
    ``s^2 + 2 zeta bandwidth s + bandwidth^2`` (Ackermann's formula, python-control). The
    margins are those of the sampled loop actually run: the plant discretised with a
    zero-order hold at ``dt`` and ``C(z) = kp + ki dt / (z - 1)``.

    Parameters
    ----------
    inertia, damping : float
        b1 and b4 (or b2 and b6) of the speed equations (Alcayaga et al. 2025, Eq. 10);
        ``inertia`` in s, ``damping`` dimensionless.
    dt : float
        Control period, s.
    bandwidth : float
        Natural frequency of the closed speed loop, rad/s.
    zeta : float
        Its damping ratio.
    """
    import control as ct  # heavy (scipy.signal, matplotlib): only when a gain is designed

    pole = damping / inertia
    a_aug = np.array([[-pole, 0.0], [-1.0, 0.0]])  # state (speed, integral of -speed)
    b_aug = np.array([[1.0 / inertia], [0.0]])
    char_poly = [1.0, 2.0 * zeta * bandwidth, bandwidth**2]
    gains = np.asarray(ct.acker(a_aug, b_aug, np.roots(char_poly))).ravel()
    kp, ki = float(gains[0]), float(-gains[1])
    plant = ct.c2d(ct.tf([1.0 / inertia], [1.0, pole]), dt, "zoh")
    pi_z = ct.tf([kp, ki * dt - kp], [1.0, -1.0], dt)  # kp + ki dt / (z - 1)
    loop = pi_z * plant
    with warnings.catch_warnings():  # python-control divides by zero at z = 1
        warnings.simplefilter("ignore", RuntimeWarning)
        gm, pm, _, _, wc, _ = ct.stability_margins(loop)
    # stability_margins skips a phase crossing at the Nyquist frequency itself (z = -1),
    # where a real-coefficient loop is real: count it.
    at_nyquist = complex(loop(-1.0)).real
    if at_nyquist < 0.0:
        gm = min(gm, -1.0 / at_nyquist)
    return SpeedLoopDesign(
        kp=kp,
        ki=ki,
        gain_margin_db=float(20.0 * np.log10(gm)),
        phase_margin_deg=float(pm),
        crossover=float(wc),
        delay_margin=float(math.radians(pm) / wc),
    )


@dataclass(frozen=True)
class PIConfig:
    """Settings of :class:`PIController`; every one a positive finite number.

    Attributes
    ----------
    gain : float
        Small-error gain ``k`` of the kinematic law, 1/s.
    max_correction : float
        Saturation ``L`` of the kinematic correction velocity, m/s.
    bandwidth_v, bandwidth_omega : float
        Closed-loop natural frequencies of the speed loops, rad/s (critically damped);
        below the Nyquist frequency ``pi / dt``, the fastest a loop sampled at ``dt`` can be.
    dt : float
        Control period the loops are designed for, s.
    """

    gain: float = 1.0
    max_correction: float = 0.4
    bandwidth_v: float = 4.0
    bandwidth_omega: float = 4.0
    dt: float = 0.1

    def __post_init__(self) -> None:
        for name in ("gain", "max_correction", "bandwidth_v", "bandwidth_omega", "dt"):
            require_positive(f"PI {name}", getattr(self, name))
        nyquist = math.pi / self.dt
        for name in ("bandwidth_v", "bandwidth_omega"):
            if getattr(self, name) >= nyquist:
                raise ValueError(
                    f"PI {name} must be below the Nyquist frequency pi / dt = {nyquist:.3g} "
                    f"rad/s, got {getattr(self, name)!r}"
                )


class PIController:
    """Kinematic point tracker feeding two PI speed loops with dynamic compensation.

    Parameters
    ----------
    params : ModelParams
        Nominal model: beta for the inverse dynamics and the loop design, x_c, limits.
    config : PIConfig, optional
        Gains, saturation, bandwidths and period (default :class:`PIConfig`'s).
    **settings
        Fields of :class:`PIConfig` to change (``gain=2.0``), as an experiment passes them.
    """

    def __init__(self, params: ModelParams, config: PIConfig | None = None, **settings) -> None:
        if not isinstance(params, ModelParams):
            raise ValueError(f"params must be a ModelParams, got {params!r}")
        self.config = configured(PIConfig, config, settings)
        b1, b2, _, b4, _, b6 = params.beta
        self.name = "pi"
        self.solver_failures = 0
        self.params = params
        self.loop_v = design_speed_loop(b1, b4, self.config.dt, self.config.bandwidth_v)
        self.loop_omega = design_speed_loop(b2, b6, self.config.dt, self.config.bandwidth_omega)
        self.margins = {"v": self.loop_v, "omega": self.loop_omega}
        self._integral = np.zeros(2)

    def reset(self, seed: int | None = None) -> None:
        """Clear the integrators (``seed`` is unused: the controller is deterministic)."""
        self._integral = np.zeros(2)

    def act(self, obs: ControllerInput) -> np.ndarray:
        """Speed commands ``[u_v, u_omega]`` (m/s, rad/s) for one control period."""
        x, y, psi, v, omega = (float(c) for c in obs.estimate)
        eta_d, deta_d = self._desired_speeds(obs.reference, obs.t, x, y, psi, v, omega)
        feedforward = np.array(speed_input(self.params.beta, *eta_d, *deta_d))
        return self._pi_step(feedforward, eta_d - np.array([v, omega]), obs.dt)

    def _desired_speeds(self, reference, t, x, y, psi, v, omega):
        """``eta_d = A^-1 w`` and its time derivative, both (2,) arrays."""
        x_r, y_r, dx_r, dy_r, ddx_r, ddy_r = reference_point_motion(reference, t)
        x_c, k, lim = self.params.x_c, self.config.gain, self.config.max_correction
        c, s = math.cos(psi), math.sin(psi)
        sat = np.tanh(k * np.array([x_r - x, y_r - y]) / lim)
        w = np.array([dx_r, dy_r]) + lim * sat
        de = np.array([dx_r, dy_r]) - point_velocity(psi, v, omega, x_c)
        dw = np.array([ddx_r, ddy_r]) + k * (1.0 - sat**2) * de
        a_inv = inverse_point_jacobian(psi, x_c)
        da_inv = omega * np.array([[-s, c], [-c / x_c, -s / x_c]])
        return a_inv @ w, da_inv @ w + a_inv @ dw

    def _pi_step(self, feedforward, error, dt):
        """PI on the speed errors with back-calculation anti-windup; returns clipped u."""
        kp = np.array([self.loop_v.kp, self.loop_omega.kp])
        ki = np.array([self.loop_v.ki, self.loop_omega.ki])
        u_raw = feedforward + kp * error + self._integral
        u = self.params.limits.clip(u_raw)
        tracking_time = kp / ki  # Astrom's choice T_t = T_i for a PI
        self._integral = self._integral + dt * (ki * error + (u - u_raw) / tracking_time)
        return u


def design_report(controller: PIController | None = None) -> str:
    """The PI speed-loop gains and the margins of the sampled loops, as printable text."""
    controller = controller or PIController(ModelParams())
    lines = ["PI speed loops (ZOH plant at the control period, forward-Euler PI):"]
    for loop, d in controller.margins.items():
        lines.append(
            f"  {loop:5s}: kp = {d.kp:.4f}, ki = {d.ki:.4f} 1/s; gain margin "
            f"{d.gain_margin_db:.1f} dB, phase margin {d.phase_margin_deg:.1f} deg at "
            f"{d.crossover:.2f} rad/s, delay margin {d.delay_margin:.3f} s"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    print(design_report())
