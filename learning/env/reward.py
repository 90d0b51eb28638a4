"""The paper's tracking reward (Alcayaga et al. 2025, Sec. 6.2, minus signs restored).

With errors reference minus actual, ``e_x = x_r - x``, ``e_y = y_r - y`` (m, world frame),
``e_psi = wrap(psi_r - psi)`` (rad), ``e_v = v_r - v`` (m/s), the applied input
``u = (u_v, u_omega)`` and the per-wheel quantities of :class:`plant.terrain.WheelSlip`
(wheel surface speed ``v_w,i``, chassis speed at the contact ``v_c,i``, sideways skid
``v_lat,i``, i over the 4 wheels)::

    r_p     = exp(-k_x |e_x| - k_y |e_y|) - k_xy ||(e_x, e_y)||
    r_psi   = exp(-k_psi |e_psi|) - k_psi |e_psi|
    r_v     = exp(-k_v |e_v|) - k_v |e_v|
    r_omega = -k_omega |u_omega|
    r_s     = -k_s sum_i |v_w,i - v_c,i| / (max(|v_w,i|, |v_c,i|) + eps_s)
              -k_alpha sum_i |v_lat,i| / max(|v_w,i|, eps_alpha)
    r_shape = Phi_{t+1} - Phi_t,   Phi = -k_shape ||(e_x, e_y)||   (potential-based)
    r       = r_p + r_psi + r_v + r_omega + r_s + r_shape

Zero error, zero turning input and no slip give the maximum r = 3 (r_shape = 0). The reward
is computed by the simulator from the TRUE state (a training signal may be privileged; the
policy only ever sees the estimate). Leaving the path (see ``EnvConfig.max_distance``) ends
the episode with ``-termination_penalty`` (ours, not the paper's: without it a negative
per-step reward would make ending the episode early attractive).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from plant.angles import wrap_angle

TERMS = ("r_p", "r_psi", "r_v", "r_omega", "r_s", "r_shape")


@dataclass(frozen=True)
class RewardConfig:
    """Reward gains (ours: the paper publishes none).

    Attributes
    ----------
    k_x, k_y : float
        Position gains inside the exponential, 1/m.
    k_xy : float
        Linear position-error penalty, 1/m.
    k_psi : float
        Heading gain, 1/rad (kept below the position's: the ICR offset x_c makes the
        chassis heading differ from the path tangent by atan(x_c omega / v) on curves).
    k_v : float
        Speed gain, s/m.
    k_omega : float
        Turning-input penalty, s/rad.
    k_s : float
        Longitudinal slip penalty per wheel (dimensionless ratio).
    eps_s : float
        Regulariser of the slip ratio, m/s.
    k_alpha : float
        Sideways-skid penalty per wheel.
    eps_alpha : float
        Smallest wheel speed dividing the skid, m/s.
    k_shape : float
        Shaping potential gain, 1/m.
    termination_penalty : float
        Paid once when the robot leaves the path; about r_min / (1 - gamma) at gamma = 0.95,
        so leaving is never better than staying.
    """

    k_x: float = 4.0
    k_y: float = 4.0
    k_xy: float = 1.0
    k_psi: float = 0.5
    k_v: float = 1.0
    k_omega: float = 0.05
    k_s: float = 0.1
    eps_s: float = 0.05
    k_alpha: float = 0.05
    eps_alpha: float = 0.1
    k_shape: float = 5.0
    termination_penalty: float = 100.0

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"reward gain {name} must be a finite number >= 0, got {value}")
        if self.eps_s <= 0 or self.eps_alpha <= 0:
            raise ValueError("eps_s and eps_alpha must be > 0 m/s")


def potential(config: RewardConfig, e_x: float, e_y: float) -> float:
    """Shaping potential Phi = -k_shape ||(e_x, e_y)||."""
    return -config.k_shape * math.hypot(e_x, e_y)


def slip_penalty(config: RewardConfig, wheels) -> float:
    """r_s from per-wheel speeds (:class:`plant.terrain.WheelSlip`), summed over 4 wheels."""
    total = 0.0
    for v_w, v_c, v_lat in zip(wheels.wheel_speed, wheels.contact_vx, wheels.lateral_slip):
        total -= config.k_s * abs(v_w - v_c) / (max(abs(v_w), abs(v_c)) + config.eps_s)
        total -= config.k_alpha * abs(v_lat) / max(abs(v_w), config.eps_alpha)
    return total


def reward_terms(config: RewardConfig, state, ref, u, wheels, prev_potential: float) -> dict:
    """Every reward term for one transition.

    Parameters
    ----------
    state : sequence (5,)
        True state after the step [x, y, psi, v, omega].
    ref : sequence (5,)
        Reference [x_r, y_r, psi_r, v_r, omega_r] at the same time.
    u : sequence (2,)
        Applied input (u_v m/s, u_omega rad/s).
    wheels : WheelSlip
        Per-wheel slip after the step.
    prev_potential : float
        Phi at the previous step.

    Returns
    -------
    dict
        The six terms of :data:`TERMS`, ``"potential"`` (Phi now) and ``"reward"`` (their sum).
    """
    c = config
    e_x, e_y = ref[0] - state[0], ref[1] - state[1]
    e_psi, e_v = abs(wrap_angle(ref[2] - state[2])), abs(ref[3] - state[3])
    phi = potential(c, e_x, e_y)
    terms = {
        "r_p": math.exp(-c.k_x * abs(e_x) - c.k_y * abs(e_y)) - c.k_xy * math.hypot(e_x, e_y),
        "r_psi": math.exp(-c.k_psi * e_psi) - c.k_psi * e_psi,
        "r_v": math.exp(-c.k_v * e_v) - c.k_v * e_v,
        "r_omega": -c.k_omega * abs(u[1]),
        "r_s": slip_penalty(c, wheels),
        "r_shape": phi - prev_potential,
    }
    return {**terms, "potential": phi, "reward": sum(terms.values())}
