"""Observation builders shared by the training environment and the learned-controller adapter.

Both :class:`learning.env.SSMRTrackingEnv` and :class:`controllers.learned.LearnedController`
call :func:`build_observation`, so a policy sees exactly the same vector in training and in
the closed-loop runs of ``scenarios.runner``. Every entry is built from the EKF *estimate*
``[x, y, psi, v, omega]`` (never the true state), scaled by a stated maximum and clipped to
[-1, 1]. Errors are reference minus actual; heading errors are wrapped to (-pi, pi].

Layouts (:data:`LAYOUTS`):

``"paper"`` (11, paper 6.1)
    ``[x/P, y/P, sin psi, cos psi, v/V, omega/W, e_x/E, e_y/E, e_psi/pi, e_v/V, e_omega/W]``
    with world-frame errors ``e_x = x_r - x``, ``e_y = y_r - y``; P = ``position_scale``,
    E = ``error_scale``, V = v_max, W = omega_max (the input limits).

``"robot_preview"`` (18, the default)
    ``[e_s/E, e_n/E, e_psi/pi, v/V, omega/W, v_r/V, omega_r/W,
    (d_s,k/D, d_n,k/D, d_psi,k/pi) for each preview time tau_k, a_v, a_omega]``.
    ``(e_s, e_n)`` is the position error rotated into the robot frame (along, left of the
    heading): ``e_s = cos psi e_x + sin psi e_y``, ``e_n = -sin psi e_x + cos psi e_y``;
    ``(d_s,k, d_n,k)`` the same for the reference point ``tau_k`` seconds ahead and
    ``d_psi,k = wrap(psi_r(t + tau_k) - psi)``; D = ``preview_scale``. ``(v_r, omega_r)``
    is the reference feed-forward and ``a`` the previous action in [-1, 1]^2. Nothing in it
    depends on where the path lies or how it is rotated, so a policy trained on lemniscates
    meets the square's corners as known quantities (a large ``d_psi,k`` in the preview).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plant.params import InputLimits

LAYOUTS: dict[str, str] = {
    "paper": "paper 6.1: world pose, speeds and world-frame errors (11)",
    "robot_preview": "robot-frame errors, feed-forward, reference preview, previous action",
}


@dataclass(frozen=True)
class ObservationConfig:
    """How observations are built.

    Attributes
    ----------
    layout : str
        A key of :data:`LAYOUTS`.
    position_scale : float
        P, m: the largest |x|, |y| of the workspace ("paper" layout).
    error_scale : float
        E, m: position-error scale (errors beyond it are clipped; the sign stays).
    preview_times : tuple of float
        tau_k, s: how far ahead the reference is previewed ("robot_preview").
    preview_scale : float
        D, m: scale of the previewed offsets.
    """

    layout: str = "robot_preview"
    position_scale: float = 10.0
    error_scale: float = 1.0
    preview_times: tuple[float, ...] = (0.5, 1.0, 2.0)
    preview_scale: float = 2.0

    def __post_init__(self) -> None:
        if self.layout not in LAYOUTS:
            raise ValueError(
                f"unknown observation layout {self.layout!r}; layouts: {', '.join(LAYOUTS)}"
            )
        for name in ("position_scale", "error_scale", "preview_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"observation {name} must be > 0, got {getattr(self, name)}")
        if any(not tau > 0 for tau in self.preview_times):
            raise ValueError(f"preview_times must be > 0 s, got {self.preview_times}")

    @property
    def size(self) -> int:
        """Length of the observation vector."""
        return 11 if self.layout == "paper" else 9 + 3 * len(self.preview_times)


def wrap(angle: float) -> float:
    """Wrap an angle (rad) into (-pi, pi]."""
    return angle - 2.0 * math.pi * math.ceil((angle - math.pi) / (2.0 * math.pi))


def reference_sampler(reference):
    """A fast ``t -> (x_r, y_r, psi_r, v_r, omega_r)`` for ``reference``: its
    ``state_scalar`` where it has one, else ``state``."""
    return getattr(reference, "state_scalar", None) or (lambda t: tuple(reference.state(t)))


def observation_entries(config: ObservationConfig, limits: InputLimits) -> list[dict]:
    """Name, scale and unit of each entry of the observation :func:`build_observation` makes.

    Entry i of the observation is ``clip(q_i / scale_i, -1, 1)`` for the quantity named
    ``name`` (in ``unit``); the order is the layout's (see the module docstring). A preview
    entry's name carries its time, e.g. ``d_s@0.5s``.

    Returns
    -------
    list of dict
        ``{"name": str, "scale": float, "unit": str}``, ``config.size`` of them.
    """
    e, vm, wm = config.error_scale, limits.v_max, limits.omega_max
    if config.layout == "paper":
        p = config.position_scale
        rows = [
            ("x", p, "m"), ("y", p, "m"), ("sin_psi", 1.0, "1"), ("cos_psi", 1.0, "1"),
            ("v", vm, "m/s"), ("omega", wm, "rad/s"), ("e_x", e, "m"), ("e_y", e, "m"),
            ("e_psi", math.pi, "rad"), ("e_v", vm, "m/s"), ("e_omega", wm, "rad/s"),
        ]  # fmt: skip
    else:
        d = config.preview_scale
        rows = [
            ("e_s", e, "m"), ("e_n", e, "m"), ("e_psi", math.pi, "rad"), ("v", vm, "m/s"),
            ("omega", wm, "rad/s"), ("v_r", vm, "m/s"), ("omega_r", wm, "rad/s"),
        ]  # fmt: skip
        for tau in config.preview_times:
            rows += [(f"d_s@{tau:g}s", d, "m"), (f"d_n@{tau:g}s", d, "m"),
                     (f"d_psi@{tau:g}s", math.pi, "rad")]  # fmt: skip
        rows += [("a_v_prev", 1.0, "1"), ("a_omega_prev", 1.0, "1")]
    return [{"name": name, "scale": float(scale), "unit": unit} for name, scale, unit in rows]


def build_observation(
    config: ObservationConfig,
    limits: InputLimits,
    t: float,
    estimate,
    sample,
    prev_action,
) -> np.ndarray:
    """The observation at time ``t`` (s) for ``estimate`` [x, y, psi, v, omega].

    Parameters
    ----------
    config, limits : ObservationConfig, InputLimits
        Layout, scales and the input limits (V, W).
    t : float
        Reference time, s.
    estimate : sequence of 5 floats
        The EKF estimate (m, m, rad, m/s, rad/s).
    sample : callable
        ``t -> (x_r, y_r, psi_r, v_r, omega_r)`` (see :func:`reference_sampler`).
    prev_action : sequence of 2 floats
        The previous normalised action in [-1, 1]^2 (zeros after a reset).

    Returns
    -------
    ndarray (config.size,), float32, in [-1, 1].
    """
    x, y, psi, v, omega = (float(s) for s in estimate[:5])
    ref = sample(t)
    if config.layout == "paper":
        values = _paper(config, limits, (x, y, psi, v, omega), ref)
    else:
        values = _robot_preview(config, limits, (x, y, psi, v, omega), ref, t, sample)
        values += [float(prev_action[0]), float(prev_action[1])]
    return np.clip(np.array(values, dtype=np.float32), -1.0, 1.0)


def _paper(config, limits, s, ref) -> list[float]:
    x, y, psi, v, omega = s
    p, e, vm, wm = config.position_scale, config.error_scale, limits.v_max, limits.omega_max
    return [
        x / p, y / p, math.sin(psi), math.cos(psi), v / vm, omega / wm,
        (ref[0] - x) / e, (ref[1] - y) / e, wrap(ref[2] - psi) / math.pi,
        (ref[3] - v) / vm, (ref[4] - omega) / wm,
    ]  # fmt: skip


def _robot_preview(config, limits, s, ref, t, sample) -> list[float]:
    x, y, psi, v, omega = s
    c, sn = math.cos(psi), math.sin(psi)
    e, d, vm, wm = config.error_scale, config.preview_scale, limits.v_max, limits.omega_max
    ex, ey = ref[0] - x, ref[1] - y
    values = [
        (c * ex + sn * ey) / e, (-sn * ex + c * ey) / e, wrap(ref[2] - psi) / math.pi,
        v / vm, omega / wm, ref[3] / vm, ref[4] / wm,
    ]  # fmt: skip
    for tau in config.preview_times:
        xr, yr, psir = sample(t + tau)[:3]
        dx, dy = xr - x, yr - y
        values += [(c * dx + sn * dy) / d, (-sn * dx + c * dy) / d, wrap(psir - psi) / math.pi]
    return values
