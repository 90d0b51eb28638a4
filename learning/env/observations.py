"""Observation builders shared by the training environment and the learned-controller adapter.

The layout is one table (:func:`layout`): each entry a name, a scale, a unit and how its
quantity is computed from a :class:`Frame` (the quantities of N robots at one step, as
arrays). The observation values (:meth:`Layout.values`) and the ONNX sidecar's names and
scales (:func:`observation_entries`) are both read from it. The single env, the vector env
and :class:`learning.deploy.controller.LearnedController` build their observations through
it, so a policy sees exactly the same vector in training and in the closed-loop runs of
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

Optional tails, appended in this order to either layout (all off by default, so the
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

``error_integral`` (3, a steady offset the current error alone hides)
    The leaky integral of the tracking errors ``e_k = (e_s, e_n, e_psi)`` (the robot-frame
    errors above, for either layout): ``I_k = lambda I_{k-1} + dt e_k`` with ``lambda =
    exp(-dt / T)``, T = ``integral_time`` (s) and dt the period since the previous step, so
    ``I_k`` is about T times an exponentially weighted mean of the errors over the last T
    seconds (a steady error e settles at ``e dt / (1 - lambda) ~ e T``); ``I_0 = 0`` at an
    episode's first step. Entries ``[I_s/J_s, I_n/J_n, I_psi/J_psi]``, J =
    ``integral_scale`` (m s, m s, rad s).

``error_rate`` (3, which way the error is heading, e.g. into a corner)
    ``r_k = (e_k - e_{k-1}) / dt`` of the same errors (the heading difference wrapped),
    zero at an episode's first step. Entries ``[r_s/V, r_n/V, r_psi/W]`` (m/s, m/s, rad/s).

    Both are stateful (:func:`error_tails`, its memory kept by :class:`ObservationBuilder`
    and, per robot, by the vector env's :class:`ErrorMemory`) and computed from the EKF
    estimate and the reference only, so a deployed agent builds them exactly as in training.

``nmpc_command`` (2, the residual agents', :mod:`learning.env.residual`)
    The base NMPC's command this step, ``[u_nmpc,v / v_max, u_nmpc,omega / omega_max]``:
    the input a zero action applies. Set by ``EnvConfig.residual``; the env and the deployed
    residual agent pass the command they run (:class:`Frame`'s ``nmpc_command``).

``held_correction`` (2, the integrated residual agents', :mod:`learning.env.residual`)
    The correction held since the previous step, ``[c_v, c_omega]`` in [-1, 1] (fractions
    of the bound): the state an integrated residual's action moves. Set by
    ``EnvConfig.residual`` in the integrated mode; the env and the deployed agent pass the
    correction they hold (:class:`Frame`'s ``held``).

``privileged_critic`` (:data:`PRIVILEGED_SIZE`, for an asymmetric critic only)
    Entries that the environment fills with what only a simulator knows (a :class:`Truth`,
    :func:`privileged_terms`: true errors, the slip of the ground, the true model and the
    sensor noise) and that every agent's actor is masked from; without a truth (a deployed
    agent, :func:`build_observation`) they are zero.

Sizes: the actor reads ``actor_size = L + 5 [ekf_correction] + 3 [error_integral] + 3
[error_rate]`` entries, L = 11 ("paper") or ``9 + 3 K`` ("robot_preview", K =
``len(preview_times)``); the whole vector is ``size = actor_size + 15 [privileged_critic]``.
A dense preview of 10 points over 2 s (:func:`preview_grid`) with every tail: 39 + 11 = 50
actor entries, 65 in all.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from learning.env.ops import ops_of
from plant import kernels
from plant.angles import wrap_angle
from plant.dynamics import NO_SLIP, model_coefficients, rk4_step_rows, rk4_step_scalar
from plant.ekf import EKFConfig
from plant.params import InputLimits, ModelParams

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

ERROR_TAIL_SIZE = 3
INTEGRAL_TIME = 5.0
INTEGRAL_SCALE = (1.0, 1.0, 0.5)
"""Default T (s) and J (m s, m s, rad s) of the error integral, chosen (not measured): a
steady error e settles at I = e T, so it reads e T / J, full scale for 0.2 m (0.1 rad) and
0.05-0.25 for offsets of 0.01-0.05 m. Scale J with T when changing T."""

LAYOUTS: dict[str, str] = {
    "paper": "Alcayaga et al. 2025, Sec. 6.1: world pose, speeds and world-frame errors (11)",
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
    error_integral : bool
        Append the leaky integral of (e_s, e_n, e_psi) (3 entries, module docstring).
    integral_time : float
        T, s: the integral's time constant (``lambda = exp(-dt / T)``).
    integral_scale : tuple of 3 floats
        J: scales of the integral (m s, m s, rad s).
    error_rate : bool
        Append the change of (e_s, e_n, e_psi) per second over one period (3 entries).
    nmpc_command : bool
        Append the base NMPC's command (2; module docstring): a residual env's, set by
        ``EnvConfig.residual``.
    held_correction : bool
        Append the held correction (2; module docstring): an integrated residual env's, set
        by ``EnvConfig.residual``.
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
    error_integral: bool = False
    integral_time: float = INTEGRAL_TIME
    integral_scale: tuple[float, float, float] = INTEGRAL_SCALE
    error_rate: bool = False
    nmpc_command: bool = False
    held_correction: bool = False
    privileged_critic: bool = False

    def __post_init__(self) -> None:
        if self.layout not in LAYOUTS:
            raise ValueError(
                f"unknown observation layout {self.layout!r}; layouts: {', '.join(LAYOUTS)}"
            )
        for name in ("position_scale", "error_scale", "preview_scale", "integral_time"):
            if not getattr(self, name) > 0:
                raise ValueError(f"observation {name} must be > 0, got {getattr(self, name)}")
        if any(not tau > 0 for tau in self.preview_times):
            raise ValueError(f"preview_times must be > 0 s, got {self.preview_times}")
        for name in ("correction_scale", "integral_scale"):
            if any(not scale > 0 for scale in getattr(self, name)):
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")

    @property
    def error_memory(self) -> bool:
        """Whether the observation has a tail built from the previous step's errors."""
        return self.error_integral or self.error_rate

    @property
    def actor_size(self) -> int:
        """Entries an actor reads: the layout, the EKF-correction and error tails, the
        NMPC command and the held correction."""
        layout = 11 if self.layout == "paper" else 9 + 3 * len(self.preview_times)
        tails = (
            (CORRECTION_SIZE, self.ekf_correction),
            (ERROR_TAIL_SIZE, self.error_integral),
            (ERROR_TAIL_SIZE, self.error_rate),
            (2, self.nmpc_command),
            (2, self.held_correction),
        )
        return layout + sum(size for size, on in tails if on)

    @property
    def privileged_size(self) -> int:
        """Critic-only entries at the end of the vector (0 without a privileged critic)."""
        return PRIVILEGED_SIZE if self.privileged_critic else 0

    @property
    def size(self) -> int:
        """Length of the observation vector."""
        return self.actor_size + self.privileged_size


def preview_grid(points: int, horizon: float) -> tuple[float, ...]:
    """``points`` evenly spaced preview times ending at ``horizon`` (s), for
    ``ObservationConfig.preview_times``: ``tau_k = k horizon / points``, k = 1..points, e.g.
    ``preview_grid(10, 2.0) = (0.2, 0.4, ..., 2.0)`` (rounded to 1e-9 s, so the entry names
    read ``d_s@0.6s``)."""
    if isinstance(points, bool) or not isinstance(points, int) or points < 1:
        raise ValueError(f"preview points must be a positive integer, got {points!r}")
    if not horizon > 0:
        raise ValueError(f"preview horizon must be > 0 s, got {horizon}")
    return tuple(round(k * horizon / points, 9) for k in range(1, points + 1))


def reference_sampler(reference):
    """A fast ``t -> (x_r, y_r, psi_r, v_r, omega_r)`` for ``reference``: its
    ``state_scalar`` where it has one, else ``state``."""
    return getattr(reference, "state_scalar", None) or (lambda t: tuple(reference.state(t)))


class Truth(NamedTuple):
    """What only the simulator knows, for the privileged critic's entries; each field holds
    components (floats for one robot, arrays (N,) for N robots).

    state : 5, the TRUE [x, y, psi, v, omega]. ground : 5, the patch under the robot, fields
    of :data:`learning.env.randomization.PATCH_FIELDS` (slip ratio, yaw slip, drift m/s,
    rolling resistance m/s^2, unevenness m/s^2). beta_ratio : 4, the true b1, b2, b4, b6
    over the nominal ones, minus 1. noise_octaves : log2(sensor_noise_scale).
    """

    state: tuple
    ground: tuple
    beta_ratio: tuple
    noise_octaves: object


class Frame:
    """The quantities of one robot (floats) or of N robots (arrays (N,)) at one step; its
    methods are the *sources* the table's entries read (each returns a sequence).

    Parameters
    ----------
    estimate : 5 components
        The EKF estimate [x, y, psi, v, omega] (m, m, rad, m/s, rad/s).
    ref : 5 components
        The reference [x_r, y_r, psi_r, v_r, omega_r] at the step's time.
    preview : K triples of components, or None
        ``(x_r, y_r, psi_r)`` at each preview time ``t + tau_k`` (robot_preview layout).
    prev_action : 2 components
        The previous normalised action (zeros after a reset).
    correction : 5 components, optional
        The EKF correction (:func:`correction_terms`), when the layout has it.
    truth : Truth, optional
        The privileged critic's inputs; None (a deployed agent) leaves those entries zero.
    nmpc_command : 2 components, optional
        The base NMPC's command (m/s, rad/s), when the layout has it.

    ``integral`` and ``rate`` (3 components each, :func:`error_tails`) are set by the
    builder or :meth:`ErrorMemory.observe` when the layout has those tails; ``held`` (2
    components, the held correction) by the builder or the env when it has that tail.
    """

    def __init__(
        self, estimate, ref, preview, prev_action, correction=None, truth=None, nmpc_command=None
    ):
        self.estimate, self.ref, self.preview = estimate, ref, preview
        self.prev_action, self.correction, self.truth = prev_action, correction, truth
        self.integral = self.rate = self.held = None
        self.command = nmpc_command
        self.ops = ops_of(estimate[2])
        self._heading = None

    def state(self) -> tuple:
        """[x, y, psi, v, omega] of the estimate."""
        return self.estimate

    def reference(self) -> tuple:
        """[x_r, y_r, psi_r, v_r, omega_r] at the step's time."""
        return self.ref

    def action(self) -> tuple:
        """The previous normalised action (a_v, a_omega)."""
        return self.prev_action

    def ekf_correction(self) -> tuple:
        """The EKF correction (c_s, c_n, c_psi, c_v, c_omega)."""
        return self.correction

    def error_integral(self) -> tuple:
        """The leaky error integral (I_s, I_n, I_psi), m s, m s, rad s."""
        return self.integral

    def error_rate(self) -> tuple:
        """The error rate (r_s, r_n, r_psi), m/s, m/s, rad/s."""
        return self.rate

    def tracking_error(self) -> tuple:
        """(e_s, e_n, e_psi): :meth:`robot_error` and the wrapped heading error."""
        return (*self.robot_error(), wrap_angle(self.ref[2] - self.estimate[2]))

    def nmpc_command(self) -> tuple:
        """The base NMPC's command (u_v, u_omega), m/s and rad/s."""
        return self.command

    def held_correction(self) -> tuple:
        """The correction held since the previous step (c_v, c_omega), fractions of the bound."""
        return self.held

    def heading(self) -> tuple:
        """(cos psi, sin psi) of the estimate (computed once)."""
        if self._heading is None:
            psi = self.estimate[2]
            self._heading = (self.ops.cos(psi), self.ops.sin(psi))
        return self._heading

    def world_error(self) -> list:
        """Reference minus estimate, [e_x, e_y, e_psi, e_v, e_omega] (e_psi wrapped)."""
        ref, est = self.ref, self.estimate
        errors = [r - e for r, e in zip(ref, est)]
        errors[2] = wrap_angle(ref[2] - est[2])
        return errors

    def robot_error(self) -> tuple:
        """(e_s, e_n), m: ``(x_r - x, y_r - y)`` rotated into the estimate's frame."""
        c, s = self.heading()
        ex, ey = self.ref[0] - self.estimate[0], self.ref[1] - self.estimate[1]
        return c * ex + s * ey, -s * ex + c * ey

    def preview_offsets(self) -> list:
        """(d_s, d_n, d_psi) of each preview time in turn, flat (3 K): the previewed point
        in the estimate's frame (m) and ``wrap_angle(psi_r(t + tau_k) - psi)`` (rad)."""
        c, s = self.heading()
        x, y, psi = self.estimate[:3]
        offsets = []
        for xr, yr, psir in self.preview:
            dx, dy = xr - x, yr - y
            offsets += [c * dx + s * dy, -s * dx + c * dy, wrap_angle(psir - psi)]
        return offsets

    def privileged(self) -> list:
        """:func:`privileged_terms` of ``ref`` and ``truth``; zeros without ``truth``."""
        if self.truth is None:
            return [0.0 * self.estimate[0]] * PRIVILEGED_SIZE  # zeros shaped like x
        return privileged_terms(self.ref, self.truth)


def privileged_terms(ref, truth: Truth) -> list:
    """The :data:`PRIVILEGED_SIZE` critic-only quantities, unscaled (components).

    ``[e_s, e_n, e_psi, v_r - v, omega_r - omega]`` of the TRUE state against ``ref``
    (robot frame, as the robot_preview layout: m, m, rad, m/s, rad/s), the ground under the
    robot (slip ratio, yaw slip, drift m/s, c_roll m/s^2, unevenness m/s^2), the true model
    ``[b1/b1n - 1, b2/b2n - 1, b4/b4n - 1, b6/b6n - 1]`` and ``log2(sensor_noise_scale)``;
    :func:`layout` scales them.
    """
    x, y, psi, v, omega = truth.state
    ops = ops_of(psi)
    c, s = ops.cos(psi), ops.sin(psi)
    ex, ey = ref[0] - x, ref[1] - y
    errors = [
        c * ex + s * ey,
        -s * ex + c * ey,
        wrap_angle(ref[2] - psi),
        ref[3] - v,
        ref[4] - omega,
    ]
    return [*errors, *truth.ground, *truth.beta_ratio, truth.noise_octaves]


class Entry(NamedTuple):
    """One observation entry: ``clip(source(frame)[index] / scale, -1, 1)``.

    name : str. scale : float, in ``unit``. unit : str. source : a :class:`Frame` method
    (``Frame.robot_error``, ...) whose item ``index`` is the quantity, in ``unit``.
    """

    name: str
    scale: float
    unit: str
    source: Callable[[Frame], Sequence]
    index: int


class Layout:
    """The table of :class:`Entry` of one :class:`ObservationConfig`; see :func:`layout`.

    Consecutive entries of one source are read from one call of it.
    """

    def __init__(self, entries: list[Entry]):
        self.entries = tuple(entries)
        self.scales = np.array([entry.scale for entry in self.entries])
        self._reads: list[tuple[Callable, list[int]]] = []
        for entry in self.entries:
            if self._reads and self._reads[-1][0] is entry.source:
                self._reads[-1][1].append(entry.index)
            else:
                self._reads.append((entry.source, [entry.index]))

    def values(self, frame: Frame) -> np.ndarray:
        """The observation, float32 in [-1, 1], entry i = clip(q_i / scale_i, -1, 1):
        (size,) for one robot, (N, size) for N."""
        q = []
        for source, indices in self._reads:
            quantities = source(frame)
            q += [quantities[i] for i in indices]
        # one NumPy pass for one robot too: for the 11 to 69 entries of a layout it takes
        # about a sixth of a per-entry Python clip (16 against 116 us for 69, loaded machine)
        scaled = (np.array(q).T / self.scales).astype(np.float32, order="C")
        return np.minimum(np.maximum(scaled, -1.0, out=scaled), 1.0, out=scaled)

    def sidecar(self) -> list[dict]:
        """``{"name", "scale", "unit"}`` of each entry, in order (the ONNX sidecar's)."""
        return [{"name": e.name, "scale": float(e.scale), "unit": e.unit} for e in self.entries]


AXES = ("s", "n", "psi")
"""The tracking errors of the error tails, in order: along, left of the heading, heading."""


@functools.lru_cache(maxsize=64)
def layout(config: ObservationConfig, limits: InputLimits) -> Layout:
    """The observation table of ``config`` under the input limits ``limits`` (V, W).

    The order is the module docstring's; a preview entry's name carries its time, e.g.
    ``d_s@0.5s``; the error tails' ``int_e_s`` ... and ``rate_e_s`` ...; the privileged
    critic's entries are named ``privileged_<quantity>``.
    """
    e, vm, wm = config.error_scale, limits.v_max, limits.omega_max
    if config.layout == "paper":
        p = config.position_scale
        entries = [
            Entry("x", p, "m", Frame.state, 0),
            Entry("y", p, "m", Frame.state, 1),
            Entry("sin_psi", 1.0, "1", Frame.heading, 1),
            Entry("cos_psi", 1.0, "1", Frame.heading, 0),
            Entry("v", vm, "m/s", Frame.state, 3),
            Entry("omega", wm, "rad/s", Frame.state, 4),
            Entry("e_x", e, "m", Frame.world_error, 0),
            Entry("e_y", e, "m", Frame.world_error, 1),
            Entry("e_psi", math.pi, "rad", Frame.world_error, 2),
            Entry("e_v", vm, "m/s", Frame.world_error, 3),
            Entry("e_omega", wm, "rad/s", Frame.world_error, 4),
        ]
    else:
        d = config.preview_scale
        entries = [
            Entry("e_s", e, "m", Frame.robot_error, 0),
            Entry("e_n", e, "m", Frame.robot_error, 1),
            Entry("e_psi", math.pi, "rad", Frame.world_error, 2),
            Entry("v", vm, "m/s", Frame.state, 3),
            Entry("omega", wm, "rad/s", Frame.state, 4),
            Entry("v_r", vm, "m/s", Frame.reference, 3),
            Entry("omega_r", wm, "rad/s", Frame.reference, 4),
        ]
        for k, tau in enumerate(config.preview_times):
            entries += [
                Entry(f"d_s@{tau:g}s", d, "m", Frame.preview_offsets, 3 * k),
                Entry(f"d_n@{tau:g}s", d, "m", Frame.preview_offsets, 3 * k + 1),
                Entry(f"d_psi@{tau:g}s", math.pi, "rad", Frame.preview_offsets, 3 * k + 2),
            ]
        entries += [
            Entry("a_v_prev", 1.0, "1", Frame.action, 0),
            Entry("a_omega_prev", 1.0, "1", Frame.action, 1),
        ]
    if config.ekf_correction:
        names = ("c_s", "c_n", "c_psi", "c_v", "c_omega")
        units = ("m", "m", "rad", "m/s", "rad/s")
        entries += [
            Entry(name, scale, unit, Frame.ekf_correction, j)
            for j, (name, scale, unit) in enumerate(zip(names, config.correction_scale, units))
        ]
    if config.error_integral:
        units = ("m s", "m s", "rad s")
        entries += [
            Entry(f"int_e_{axis}", scale, unit, Frame.error_integral, j)
            for j, (axis, scale, unit) in enumerate(zip(AXES, config.integral_scale, units))
        ]
    if config.error_rate:
        rows = zip(AXES, (vm, vm, wm), ("m/s", "m/s", "rad/s"))
        entries += [
            Entry(f"rate_e_{axis}", scale, unit, Frame.error_rate, j)
            for j, (axis, scale, unit) in enumerate(rows)
        ]
    if config.nmpc_command:
        entries += [
            Entry("u_nmpc_v", vm, "m/s", Frame.nmpc_command, 0),
            Entry("u_nmpc_omega", wm, "rad/s", Frame.nmpc_command, 1),
        ]
    if config.held_correction:
        entries += [
            Entry("c_held_v", 1.0, "1", Frame.held_correction, 0),
            Entry("c_held_omega", 1.0, "1", Frame.held_correction, 1),
        ]
    if config.privileged_critic:
        entries += [
            Entry(f"privileged_{name}", scale, unit, Frame.privileged, j)
            for j, (name, scale, unit) in enumerate(_privileged_rows(config, limits))
        ]
    return Layout(entries)


def _privileged_rows(config: ObservationConfig, limits: InputLimits) -> list[tuple]:
    """(name, scale, unit) of the :data:`PRIVILEGED_SIZE` critic-only entries."""
    return [
        ("true_e_s", config.error_scale, "m"),
        ("true_e_n", config.error_scale, "m"),
        ("true_e_psi", math.pi, "rad"),
        ("true_e_v", limits.v_max, "m/s"),
        ("true_e_omega", limits.omega_max, "rad/s"),
        ("slip_ratio", 1.0, "1"),
        ("yaw_slip", 1.0, "1"),
        ("lateral_drift", DRIFT_SCALE, "m/s"),
        ("rolling_resistance", ROLLING_SCALE, "m/s^2"),
        ("unevenness", UNEVENNESS_SCALE, "m/s^2"),
        ("b1_ratio", 1.0, "1"),
        ("b2_ratio", 1.0, "1"),
        ("b4_ratio", 1.0, "1"),
        ("b6_ratio", 1.0, "1"),
        ("noise_octaves", 1.0, "1"),
    ]


def observation_entries(config: ObservationConfig, limits: InputLimits) -> list[dict]:
    """Name, scale and unit of each entry of the observation, from :func:`layout`.

    Entry i of the observation is ``clip(q_i / scale_i, -1, 1)`` for the quantity named
    ``name`` (in ``unit``); ``config.size`` of them, the EKF-correction terms (``c_s`` ...
    ``c_omega``), the error tails (``int_e_*``, ``rate_e_*``), the NMPC command (``u_nmpc_v``,
    ``u_nmpc_omega``), the held correction (``c_held_v``, ``c_held_omega``) and the
    critic-only entries (``privileged_*``, zero in a deployed agent's input) included where
    the config has them.
    """
    return layout(config, limits).sidecar()


def build_observation(
    config: ObservationConfig,
    limits: InputLimits,
    t: float,
    estimate,
    sample,
    prev_action,
    correction=None,
    truth: Truth | None = None,
    nmpc_command=None,
) -> np.ndarray:
    """The observation at time ``t`` (s) of one robot with ``estimate`` [x, y, psi, v, omega].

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
    truth : Truth, optional
        The simulator's truth for the privileged entries (zero without it).
    nmpc_command : sequence of 2 floats, optional
        The base NMPC's command (m/s, rad/s); required when ``config.nmpc_command``.

    Returns
    -------
    ndarray (config.size,), float32, in [-1, 1].
    """
    stateful = config.error_memory or config.held_correction
    if (config.ekf_correction and correction is None) or stateful:
        raise ValueError(
            "this observation has ekf_correction, error_integral, error_rate or "
            "held_correction terms, which need the previous step: build it with "
            "learning.env.observations.ObservationBuilder"
        )
    return layout(config, limits).values(
        _one_robot(config, t, estimate, sample, prev_action, correction, truth, nmpc_command)
    )


def _one_robot(
    config: ObservationConfig, t, estimate, sample, prev_action, correction, truth, nmpc_command
):
    """The :class:`Frame` of one robot (floats); arguments as :func:`build_observation`."""
    if config.nmpc_command and nmpc_command is None:
        raise ValueError(
            "this observation has the nmpc_command tail: pass the base NMPC's command "
            "(a residual agent runs it, learning.env.residual)"
        )
    preview = None
    if config.layout == "robot_preview":
        preview = [sample(t + tau)[:3] for tau in config.preview_times]
    return Frame(
        np.asarray(estimate[:5], dtype=float).tolist(),
        sample(t),
        preview,
        (float(prev_action[0]), float(prev_action[1])),
        None if correction is None else tuple(map(float, correction)),
        truth,
        None if nmpc_command is None else (float(nmpc_command[0]), float(nmpc_command[1])),
    )


def correction_terms(predicted, estimate) -> list:
    """The EKF correction (5 components): ``d = estimate - predicted`` with the position part
    rotated by the predicted heading, ``(cos p_psi d_x + sin p_psi d_y, -sin p_psi d_x +
    cos p_psi d_y, wrap_angle(d_psi), d_v, d_omega)`` (m, m, rad, m/s, rad/s); ``predicted``
    and ``estimate`` 5 components each."""
    dx, dy = estimate[0] - predicted[0], estimate[1] - predicted[1]
    ops = ops_of(predicted[2])
    c, s = ops.cos(predicted[2]), ops.sin(predicted[2])
    return [
        c * dx + s * dy,
        -s * dx + c * dy,
        wrap_angle(estimate[2] - predicted[2]),
        estimate[3] - predicted[3],
        estimate[4] - predicted[4],
    ]


#: The RK4 of :func:`ekf_correction`: numba's where installed (the same numbers bit for bit).
RK4_KERNEL = kernels.resolve("auto")


def ekf_correction(previous, estimate, u, dt: float, params: ModelParams, substeps: int):
    """How far the estimate moved from the nominal one-period prediction, robot frame.

    ``p = RK4(previous, u; params, dt, substeps)`` (no slip); returns
    :func:`correction_terms` of ``p`` and ``estimate``: 5 floats, m, m, rad, m/s, rad/s.
    """
    previous, u = tuple(previous[:5]), (float(u[0]), float(u[1]))
    p = rk4_step_scalar(previous, u, params, dt=dt, substeps=substeps, kernel=RK4_KERNEL)
    return tuple(correction_terms(p, tuple(map(float, estimate[:5]))))


class CorrectionMemory:
    """The ``ekf_correction`` terms of N robots (arrays): :func:`ekf_correction` per robot,
    zeros at a robot's first step after :meth:`reset`; :class:`ObservationBuilder` keeps
    the same memory for one robot.

    The prediction is ``p = RK4(previous, u; nominal, dt, substeps)`` for all robots in one
    batched call (:func:`plant.dynamics.rk4_step_rows`), ``previous`` each robot's estimate
    at its previous step and ``u`` the input applied since.

    Parameters
    ----------
    n : int
        Robots.
    dt : float
        The control period, s (every robot's).
    kernel : str
        The RK4 implementation (:func:`plant.kernels.resolve`'s result).
    nominal : ModelParams, optional
        The predicting model (default: nominal, as the controllers').
    predict_substeps : int, optional
        RK4 sub-steps (default: the EKF's).
    """

    def __init__(
        self,
        n: int,
        dt: float,
        kernel: str,
        nominal: ModelParams | None = None,
        predict_substeps: int | None = None,
    ):
        nominal = nominal or ModelParams()
        self.dt, self.kernel = dt, kernel
        self.substeps = predict_substeps or EKFConfig().predict_substeps
        self._coefficients = np.tile(np.array(model_coefficients(nominal.beta))[:, None], n)
        self._x_c = np.full(n, nominal.x_c)
        self._no_slip = np.tile(np.array(NO_SLIP, dtype=float)[:, None], n)
        self._previous = np.zeros((n, 5))
        self._started = np.zeros(n, dtype=bool)

    def reset(self, rows) -> None:
        """Start new episodes for the robots ``rows`` (indices or a mask)."""
        self._started[rows] = False

    def observe(self, rows: np.ndarray, estimate: np.ndarray, u: np.ndarray) -> list:
        """The correction (5 components, each (M,): m, m, rad, m/s, rad/s) of the robots
        ``rows`` (indices) with estimates ``estimate`` (5, M) after the inputs ``u`` (2, M;
        m/s, rad/s); remembers the estimates."""
        m = len(rows)
        predicted = rk4_step_rows(
            self._previous[rows].T.copy(),
            np.ascontiguousarray(u),
            np.ascontiguousarray(self._coefficients[:, :m]),
            self._x_c[:m],
            np.ascontiguousarray(self._no_slip[:, :m]),
            self.dt,
            self.substeps,
            self.kernel,
        )
        started = self._started[rows]
        correction = [np.where(started, c, 0.0) for c in correction_terms(predicted, estimate)]
        self._previous[rows] = estimate.T
        self._started[rows] = True
        return correction


def error_tails(error, previous, integral, dt, time_constant: float) -> tuple[list, list]:
    """One step of the ``error_integral`` and ``error_rate`` tails, over components.

    ``I_k = lambda I_{k-1} + dt e_k`` with ``lambda = exp(-dt / T)``, and ``r_k = (e_k -
    e_{k-1}) / dt`` with the heading difference wrapped, for the tracking errors ``error``
    = e_k (:meth:`Frame.tracking_error`: m, m, rad), ``previous`` = e_{k-1}, ``integral`` =
    I_{k-1} (m s, m s, rad s), ``dt`` = t_k - t_{k-1} (s) and ``time_constant`` = T (s).
    For a constant error e from ``I_0 = 0``: ``I_k = e dt (1 - lambda^k) / (1 - lambda)``.
    Returns ``(I_k, r_k)``, 3 components each (floats for one robot, arrays for N).
    """
    decay = ops_of(dt).exp(-dt / time_constant)
    integral = [decay * i + dt * e for i, e in zip(integral, error)]
    change = [e - p for e, p in zip(error, previous)]
    change[2] = wrap_angle(change[2])
    return integral, [c / dt for c in change]


class ErrorMemory:
    """The memory of the ``error_integral`` and ``error_rate`` tails of N robots (arrays),
    :func:`error_tails` per robot, both tails zero at a robot's first step after
    :meth:`reset`; :class:`ObservationBuilder` keeps the same memory for one robot.

    Parameters
    ----------
    time_constant : float
        T, s.
    n : int
        Robots.
    """

    def __init__(self, time_constant: float, n: int):
        self.time_constant = time_constant
        self._integral = np.zeros((ERROR_TAIL_SIZE, n))
        self._error = np.zeros((ERROR_TAIL_SIZE, n))
        self._time = np.zeros(n)
        self._started = np.zeros(n, dtype=bool)

    def reset(self, rows) -> None:
        """Start new episodes for the robots ``rows`` (indices or a mask)."""
        self._started[rows] = False

    def observe(self, frame: Frame, t: np.ndarray, rows: np.ndarray) -> None:
        """Set ``frame.integral`` and ``frame.rate`` of the robots ``rows`` (indices, the
        frame's robots in order) at their times ``t`` (s, (M,)); remember their errors."""
        error = [np.asarray(e, dtype=float) for e in frame.tracking_error()]
        started = self._started[rows]
        # a robot's first step has no period before it: dt = 1 only keeps the arithmetic finite
        dt = np.where(started, t - self._time[rows], 1.0)
        integral, rate = error_tails(
            error, self._error[:, rows], self._integral[:, rows], dt, self.time_constant
        )
        frame.integral = [np.where(started, i, 0.0) for i in integral]
        frame.rate = [np.where(started, r, 0.0) for r in rate]
        self._integral[:, rows], self._error[:, rows] = frame.integral, error
        self._time[rows], self._started[rows] = t, True


class ObservationBuilder:
    """:func:`build_observation` with the memory the ``ekf_correction``, ``error_integral``
    and ``error_rate`` terms need.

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
        self._layout = layout(config, self.limits)
        self._u_scale = (self.limits.v_max, self.limits.omega_max)
        self._previous: tuple[float, tuple] | None = None
        self._previous_errors: tuple[float, tuple, list] | None = None  # t, e, I

    def reset(self) -> None:
        """Forget the previous estimate and errors (a new episode starts)."""
        self._previous = self._previous_errors = None

    def __call__(
        self,
        t: float,
        estimate,
        sample,
        prev_action,
        truth=None,
        nmpc_command=None,
        applied=None,
        held=None,
    ) -> np.ndarray:
        """The observation at ``t`` (s); ``prev_action`` is the action applied since the
        previous call (zeros after a reset); ``truth`` fills the privileged entries,
        ``nmpc_command`` the NMPC's. ``applied`` is the input (m/s, rad/s) applied since the
        previous call where it is not ``prev_action`` times the limits (a residual agent's:
        the NMPC's command plus the correction); the EKF correction predicts with it.
        ``held`` is the correction an integrated residual agent holds (2 floats), required
        by the ``held_correction`` tail. Other arguments as :func:`build_observation`."""
        if self.config.held_correction and held is None:
            raise ValueError(
                "this observation has the held_correction tail: pass the correction the "
                "integrated residual agent holds (learning.env.residual)"
            )
        correction = None
        if self.config.ekf_correction:
            correction = (0.0,) * CORRECTION_SIZE
            if self._previous is not None:
                t_prev, previous = self._previous
                u = (
                    (
                        float(prev_action[0]) * self._u_scale[0],
                        float(prev_action[1]) * self._u_scale[1],
                    )
                    if applied is None
                    else (float(applied[0]), float(applied[1]))
                )
                correction = ekf_correction(
                    previous, estimate, u, t - t_prev, self.nominal, self.predict_substeps
                )
            self._previous = (t, tuple(float(e) for e in estimate[:5]))
        frame = _one_robot(
            self.config, t, estimate, sample, prev_action, correction, truth, nmpc_command
        )
        if self.config.held_correction:
            frame.held = (float(held[0]), float(held[1]))
        if self.config.error_memory:
            self._error_tails(frame, float(t))
        return self._layout.values(frame)

    def _error_tails(self, frame: Frame, t: float) -> None:
        """Set ``frame.integral`` and ``frame.rate`` (:func:`error_tails`, zeros at an
        episode's first step) and remember this step's errors."""
        error = frame.tracking_error()
        if self._previous_errors is None:
            integral, rate = [0.0] * ERROR_TAIL_SIZE, [0.0] * ERROR_TAIL_SIZE
        else:
            t_prev, previous, last = self._previous_errors
            integral, rate = error_tails(
                error, previous, last, t - t_prev, self.config.integral_time
            )
        self._previous_errors = (t, error, integral)
        frame.integral, frame.rate = integral, rate
