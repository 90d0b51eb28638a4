"""Observation builders shared by the training environment and the learned-controller adapter.

Both :class:`learning.env.single.SSMRTrackingEnv` and
:class:`learning.deploy.controller.LearnedController` call :func:`build_observation`, so a
policy sees exactly the same vector in training and in the closed-loop runs of
``sim.runner``. Every entry is built from the EKF *estimate*
``[x, y, psi, v, omega]`` (never the true state), scaled by a stated maximum and clipped to
[-1, 1]. Errors are reference minus actual; heading errors are wrapped to (-pi, pi].

Layouts (:data:`LAYOUTS`):

``"paper"`` (11 entries, Alcayaga et al. 2025, Sec. 6.1)
    ``[x/P, y/P, sin psi, cos psi, v/V, omega/W, e_x/E, e_y/E, e_psi/pi, e_v/V, e_omega/W]``
    with world-frame errors ``e_x = x_r - x``, ``e_y = y_r - y``; P = ``position_scale``,
    E = ``error_scale``, V = v_max, W = omega_max (the input limits).

``"robot_preview"`` (18, the default)
    ``[e_s/E, e_n/E, e_psi/pi, v/V, omega/W, v_r/V, omega_r/W,
    (d_s,k/D, d_n,k/D, d_psi,k/pi) for each preview time tau_k, a_v, a_omega]``.
    ``(e_s, e_n)`` is the position error rotated into the robot frame (along, left of the
    heading): ``e_s = cos psi e_x + sin psi e_y``, ``e_n = -sin psi e_x + cos psi e_y``;
    ``(d_s,k, d_n,k)`` the same for the reference point ``tau_k`` seconds ahead and
    ``d_psi,k = wrap_angle(psi_r(t + tau_k) - psi)``; D = ``preview_scale``. ``(v_r, omega_r)``
    is the reference feed-forward and ``a`` the previous action in [-1, 1]^2. Nothing in it
    depends on where the path lies or how it is rotated, so a policy trained on lemniscates
    meets the square's corners as known quantities (a large ``d_psi,k`` in the preview).

Optional tails, appended in this order to either layout (both off by default, so the
shipped agents keep their sizes):

``ekf_correction`` (5, slip-revealing, for every agent alike)
    What the EKF's last update moved its estimate by, in the robot frame:
    ``x_hat_k - f(x_hat_{k-1}, u_{k-1})`` with ``f`` the nominal model over one period (the
    EKF's own prediction: RK4, its ``predict_substeps``) and ``u_{k-1}`` the input applied,
    i.e. the filter's ``K y`` (gain times innovation) when its model is the true one. Entries
    ``[c_s/C_s, c_n/C_n, c_psi/C_psi, c_v/C_v, c_omega/C_omega]``, ``(c_s, c_n)`` the position
    correction rotated by the predicted heading, C = ``correction_scale``. On slippery ground
    the position fixes keep pulling the estimate back against the nominal prediction, so
    the mean of ``c_s`` (and of ``c_n``, ``c_psi`` under drift and yaw slip) is a bias that
    a memory can average out of the noise; one sample alone is mostly noise. It needs the
    previous estimate, so it is built by :class:`ObservationBuilder` (zeros at an episode's
    first step). It is computed from what any controller receives (estimates and its own
    inputs), so a deployed agent builds it exactly as in training.

``privileged_critic`` (:data:`PRIVILEGED_SIZE`, for an asymmetric critic only)
    Slots that the environment fills with what only a simulator knows
    (:func:`privileged_terms`: true errors, the slip of the ground, the true model and the
    sensor noise) and that every agent's actor is masked from; :func:`build_observation`
    leaves them zero, which is what a deployed agent feeds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plant.angles import wrap_angle
from plant.dynamics import rk4_step_scalar
from plant.ekf import EKFConfig
from plant.params import InputLimits, ModelParams
from plant.terrain import SlipPatch

CORRECTION_SIZE = 5
CORRECTION_SCALE = (0.05, 0.05, 0.03, 0.07, 0.1)
"""Default C of the EKF-correction terms (m, m, rad, m/s, rad/s per 0.1-s period): about
the 99th percentile of |c| measured under the PI controller on the lemniscate (3 seeds x
60 s). Measured there, mean / std of (c_s, c_n, c_psi, c_v, c_omega): flat ground
(0.0002, -0.0001, -0.0001, 0.0001, 0.0003) / (0.018, 0.017, 0.009, 0.011, 0.015);
slippery_uneven with true b1, b2 +25 % (-0.0093, 0.0032, 0.0015, -0.0055, 0.0041) /
(0.019, 0.017, 0.014, 0.024, 0.046): the slip is a bias of half a noise std per step."""

PRIVILEGED_SIZE = 15
DRIFT_SCALE, ROLLING_SCALE, UNEVENNESS_SCALE = 0.1, 0.5, 0.5
"""Scales of the privileged slip entries: m/s, m/s^2, m/s^2 (beyond the randomized ranges)."""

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
    ekf_correction : bool
        Append the 5 EKF-correction terms (module docstring).
    correction_scale : tuple of 5 floats
        C: scales of the correction per control period (m, m, rad, m/s, rad/s).
    privileged_critic : bool
        Append the :data:`PRIVILEGED_SIZE` critic-only slots (module docstring).
    """

    layout: str = "robot_preview"
    position_scale: float = 10.0
    error_scale: float = 1.0
    preview_times: tuple[float, ...] = (0.5, 1.0, 2.0)
    preview_scale: float = 2.0
    ekf_correction: bool = False
    correction_scale: tuple[float, float, float, float, float] = CORRECTION_SCALE
    privileged_critic: bool = False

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
        if any(not scale > 0 for scale in self.correction_scale):
            raise ValueError(f"correction_scale must be > 0, got {self.correction_scale}")

    @property
    def actor_size(self) -> int:
        """Entries an actor reads: the layout and the EKF correction."""
        layout = 11 if self.layout == "paper" else 9 + 3 * len(self.preview_times)
        return layout + (CORRECTION_SIZE if self.ekf_correction else 0)

    @property
    def privileged_size(self) -> int:
        """Critic-only entries at the end of the vector (0 without a privileged critic)."""
        return PRIVILEGED_SIZE if self.privileged_critic else 0

    @property
    def size(self) -> int:
        """Length of the observation vector."""
        return self.actor_size + self.privileged_size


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
        ``{"name": str, "scale": float, "unit": str}``, ``config.size`` of them: the
        EKF-correction terms (``c_s`` ... ``c_omega``) and the critic-only slots (zero in a
        deployed agent's input) included where the config has them.
    """
    e, vm, wm = config.error_scale, limits.v_max, limits.omega_max
    if config.layout == "paper":
        p = config.position_scale
        rows = [
            ("x", p, "m"),
            ("y", p, "m"),
            ("sin_psi", 1.0, "1"),
            ("cos_psi", 1.0, "1"),
            ("v", vm, "m/s"),
            ("omega", wm, "rad/s"),
            ("e_x", e, "m"),
            ("e_y", e, "m"),
            ("e_psi", math.pi, "rad"),
            ("e_v", vm, "m/s"),
            ("e_omega", wm, "rad/s"),
        ]
    else:
        d = config.preview_scale
        rows = [
            ("e_s", e, "m"),
            ("e_n", e, "m"),
            ("e_psi", math.pi, "rad"),
            ("v", vm, "m/s"),
            ("omega", wm, "rad/s"),
            ("v_r", vm, "m/s"),
            ("omega_r", wm, "rad/s"),
        ]
        for tau in config.preview_times:
            rows += [
                (f"d_s@{tau:g}s", d, "m"),
                (f"d_n@{tau:g}s", d, "m"),
                (f"d_psi@{tau:g}s", math.pi, "rad"),
            ]
        rows += [("a_v_prev", 1.0, "1"), ("a_omega_prev", 1.0, "1")]
    if config.ekf_correction:
        names = ("c_s", "c_n", "c_psi", "c_v", "c_omega")
        units = ("m", "m", "rad", "m/s", "rad/s")
        rows += list(zip(names, config.correction_scale, units, strict=True))
    rows += [(f"privileged_{k}", 1.0, "1") for k in range(config.privileged_size)]
    return [{"name": name, "scale": float(scale), "unit": unit} for name, scale, unit in rows]


def build_observation(
    config: ObservationConfig,
    limits: InputLimits,
    t: float,
    estimate,
    sample,
    prev_action,
    correction=None,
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
    correction : sequence of 5 floats, optional
        The EKF correction (m, m, rad, m/s, rad/s, see :func:`ekf_correction`); required
        when ``config.ekf_correction`` (:class:`ObservationBuilder` computes it).

    Returns
    -------
    ndarray (config.size,), float32, in [-1, 1]; the privileged slots, if any, are zero.
    """
    x, y, psi, v, omega = (float(s) for s in estimate[:5])
    ref = sample(t)
    if config.layout == "paper":
        values = _paper(config, limits, (x, y, psi, v, omega), ref)
    else:
        values = _robot_preview(config, limits, (x, y, psi, v, omega), ref, t, sample)
        values += [float(prev_action[0]), float(prev_action[1])]
    if config.ekf_correction:
        if correction is None:
            raise ValueError(
                "this observation has ekf_correction terms, which need the previous estimate: "
                "build it with learning.env.observations.ObservationBuilder"
            )
        values += [float(c) / scale for c, scale in zip(correction, config.correction_scale)]
    values += [0.0] * config.privileged_size
    return np.clip(np.array(values, dtype=np.float32), -1.0, 1.0)


def ekf_correction(previous, estimate, u, dt: float, params: ModelParams, substeps: int):
    """How far the estimate moved from the nominal one-period prediction, robot frame.

    ``p = RK4(previous, u; params, dt, substeps)`` (no slip) and ``d = estimate - p``;
    returns ``(cos p_psi d_x + sin p_psi d_y, -sin p_psi d_x + cos p_psi d_y,
    wrap_angle(d_psi), d_v, d_omega)`` in m, m, rad, m/s, rad/s.
    """
    p = rk4_step_scalar(
        tuple(previous[:5]), (float(u[0]), float(u[1])), params, dt=dt, substeps=substeps
    )
    dx, dy = float(estimate[0]) - p[0], float(estimate[1]) - p[1]
    c, s = math.cos(p[2]), math.sin(p[2])
    return (
        c * dx + s * dy,
        -s * dx + c * dy,
        wrap_angle(float(estimate[2]) - p[2]),
        float(estimate[3]) - p[3],
        float(estimate[4]) - p[4],
    )


class ObservationBuilder:
    """:func:`build_observation` with the memory the ``ekf_correction`` terms need.

    One per episode stream: ``reset()`` at the episode start, then one call per control
    step with the newest estimate and the action applied since the previous call.

    Parameters
    ----------
    config : ObservationConfig
    limits : InputLimits, optional
        The input limits (default: nominal); actions are scaled by them into inputs.
    nominal : ModelParams, optional
        The model of the correction's prediction (default: nominal, as the controllers').
    predict_substeps : int, optional
        RK4 sub-steps of that prediction (default: the EKF's).
    """

    def __init__(
        self,
        config: ObservationConfig,
        limits: InputLimits | None = None,
        nominal: ModelParams | None = None,
        predict_substeps: int | None = None,
    ):
        self.config = config
        self.limits = limits or InputLimits()
        self.nominal = nominal or ModelParams()
        self.predict_substeps = predict_substeps or EKFConfig().predict_substeps
        self._u_scale = (self.limits.v_max, self.limits.omega_max)
        self._previous: tuple[float, tuple] | None = None

    def reset(self) -> None:
        """Forget the previous estimate (a new episode starts)."""
        self._previous = None

    def __call__(self, t: float, estimate, sample, prev_action) -> np.ndarray:
        """The observation at ``t`` (s); ``prev_action`` is the action applied since the
        previous call (zeros after a reset). Arguments as :func:`build_observation`."""
        correction = None
        if self.config.ekf_correction:
            correction = (0.0,) * CORRECTION_SIZE
            if self._previous is not None:
                t_prev, previous = self._previous
                u = (
                    float(prev_action[0]) * self._u_scale[0],
                    float(prev_action[1]) * self._u_scale[1],
                )
                correction = ekf_correction(
                    previous, estimate, u, t - t_prev, self.nominal, self.predict_substeps
                )
            self._previous = (t, tuple(float(e) for e in estimate[:5]))
        return build_observation(
            self.config, self.limits, t, estimate, sample, prev_action, correction
        )


def privileged_terms(
    config: ObservationConfig,
    limits: InputLimits,
    t: float,
    state,
    sample,
    patch: SlipPatch,
    params: ModelParams,
    sensor_noise_scale: float,
    nominal: ModelParams | None = None,
) -> np.ndarray:
    """The critic-only entries: what the simulator knows and the robot does not.

    ``[e_s/E, e_n/E, e_psi/pi, (v_r - v)/V, (omega_r - omega)/W]`` of the TRUE state
    (robot frame, as the robot_preview layout; E = ``error_scale``), the ground under the
    robot ``[i, i_yaw, drift/0.1 m/s, c_roll/0.5 m/s^2, unevenness/0.5 m/s^2]``, the true
    model ``[b1/b1n - 1, b2/b2n - 1, b4/b4n - 1, b6/b6n - 1]`` against ``nominal`` and
    ``log2(sensor_noise_scale)``; ndarray (:data:`PRIVILEGED_SIZE`,) float32 in [-1, 1].
    """
    nominal = nominal or ModelParams()
    x, y, psi, v, omega = (float(s) for s in state[:5])
    ref = sample(t)
    c, sn = math.cos(psi), math.sin(psi)
    ex, ey, e = ref[0] - x, ref[1] - y, config.error_scale
    beta, beta_n = params.beta, nominal.beta
    values = [
        (c * ex + sn * ey) / e,
        (-sn * ex + c * ey) / e,
        wrap_angle(ref[2] - psi) / math.pi,
        (ref[3] - v) / limits.v_max,
        (ref[4] - omega) / limits.omega_max,
        patch.slip_ratio,
        patch.yaw_slip,
        patch.lateral_drift / DRIFT_SCALE,
        patch.rolling_resistance / ROLLING_SCALE,
        patch.unevenness / UNEVENNESS_SCALE,
        *(beta[i] / beta_n[i] - 1.0 for i in (0, 1, 3, 5)),
        math.log2(sensor_noise_scale),
    ]
    return np.clip(np.array(values, dtype=np.float32), -1.0, 1.0)


def _paper(config, limits, s, ref) -> list[float]:
    x, y, psi, v, omega = s
    p, e, vm, wm = config.position_scale, config.error_scale, limits.v_max, limits.omega_max
    return [
        x / p,
        y / p,
        math.sin(psi),
        math.cos(psi),
        v / vm,
        omega / wm,
        (ref[0] - x) / e,
        (ref[1] - y) / e,
        wrap_angle(ref[2] - psi) / math.pi,
        (ref[3] - v) / vm,
        (ref[4] - omega) / wm,
    ]


def _robot_preview(config, limits, s, ref, t, sample) -> list[float]:
    x, y, psi, v, omega = s
    c, sn = math.cos(psi), math.sin(psi)
    e, d, vm, wm = config.error_scale, config.preview_scale, limits.v_max, limits.omega_max
    ex, ey = ref[0] - x, ref[1] - y
    values = [
        (c * ex + sn * ey) / e,
        (-sn * ex + c * ey) / e,
        wrap_angle(ref[2] - psi) / math.pi,
        v / vm,
        omega / wm,
        ref[3] / vm,
        ref[4] / wm,
    ]
    for tau in config.preview_times:
        xr, yr, psir = sample(t + tau)[:3]
        dx, dy = xr - x, yr - y
        heading = wrap_angle(psir - psi) / math.pi
        values += [(c * dx + sn * dy) / d, (-sn * dx + c * dy) / d, heading]
    return values
