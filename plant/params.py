"""Model parameters of the skid-steer robot, as frozen dataclasses with their sources.

The dynamic model is the velocity-input model of Martins et al. (Control Eng. Practice 16,
2008), used by Alcayaga et al. (Robotics 2025) as their Eq. 10. ``beta`` are its six
identified parameters; ``x_c`` is the longitudinal offset of the instantaneous centre of
rotation (ICR) from the reference point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

#: Nominal beta, identified on a Pioneer 3-DX (Martins et al. 2008).
PIONEER_3DX = (0.2604, 0.2509, -0.000499, 0.9965, 0.00263, 1.0768)
#: Pioneer 3-DX without its laser (Martins et al. 2008).
PIONEER_3DX_NO_LASER = (0.5338, 0.2168, -0.0134, 0.9560, -0.0843, 1.0590)
#: Pioneer 2 (Martins et al. 2008).
PIONEER_2 = (0.3037, 0.2768, -0.0004018, 0.9835, 0.003818, 1.0725)
#: Bounds on |x_c|, m: the kinematic laws divide by x_c (det A = x_c), and an ICR offset
#: beyond 1 m is not a robot of this size.
X_C_MIN, X_C_MAX = 0.01, 1.0


@dataclass(frozen=True)
class Geometry:
    """Chassis geometry used for per-wheel quantities (4 wheels).

    Pioneer 3-AT-like values from a public skid-steer model.

    Attributes
    ----------
    axle_offset : float
        Front/rear axle distance from the centre of mass, m.
    half_track : float
        Half the distance between the left and right wheels, m.
    wheel_radius : float
        Wheel radius, m.
    mass : float
        Robot mass, kg (documentation only; the velocity model absorbs it into beta).
    yaw_inertia : float
        Yaw inertia, kg m^2 (documentation only).
    """

    axle_offset: float = 0.135
    half_track: float = 0.2
    wheel_radius: float = 0.098
    mass: float = 26.8
    yaw_inertia: float = 0.58

    def __post_init__(self) -> None:
        for name in ("axle_offset", "half_track", "wheel_radius", "mass", "yaw_inertia"):
            require_positive(name, getattr(self, name))


@dataclass(frozen=True)
class InputLimits:
    """Saturation of the commanded speeds (ours; the robot family publishes 0.75 m/s, 1.745 rad/s).

    Attributes
    ----------
    v_max : float
        Bound on |u_v|, m/s.
    omega_max : float
        Bound on |u_omega|, rad/s.
    dv_max : float
        Bound on |u_v[k] - u_v[k-1]| per control period, m/s (used by the NMPC rate limit).
    domega_max : float
        Bound on |u_omega[k] - u_omega[k-1]| per control period, rad/s.
    """

    v_max: float = 1.0
    omega_max: float = 2.0
    dv_max: float = 0.5
    domega_max: float = 1.0

    def __post_init__(self) -> None:
        for name in ("v_max", "omega_max", "dv_max", "domega_max"):
            require_positive(name, getattr(self, name))

    def clip(self, u) -> np.ndarray:
        """``u`` saturated to ``|u_v| <= v_max``, ``|u_omega| <= omega_max``.

        ``u`` has shape (..., 2) (m/s, rad/s); a new float array of that shape is returned.
        """
        bound = np.array([self.v_max, self.omega_max])
        return np.minimum(np.maximum(u, -bound), bound)


@dataclass(frozen=True)
class ModelParams:
    """Parameters of Eq. 10 of Alcayaga et al. 2025.

    Attributes
    ----------
    beta : tuple of 6 floats
        (b1, b2, b3, b4, b5, b6); b1, b2 in s, b3 in s/rad^2 * m, b4, b6 dimensionless,
        b5 in s/m. b1/b4 and b2/b6 are the speed-loop time constants (about 0.25 s).
    x_c : float
        ICR longitudinal offset, m, with ``X_C_MIN <= |x_c| <= X_C_MAX`` (the kinematic
        laws divide by it). The paper's value is not recoverable; 0.15-0.2 m is what this
        model family publishes; we take 0.15 m.
    geometry : Geometry
    limits : InputLimits
    name : str
        The published set this came from, for tables and manifests.
    """

    beta: tuple[float, float, float, float, float, float] = PIONEER_3DX
    x_c: float = 0.15
    geometry: Geometry = field(default_factory=Geometry)
    limits: InputLimits = field(default_factory=InputLimits)
    name: str = "pioneer3dx"

    def __post_init__(self) -> None:
        if isinstance(self.beta, (str, bytes)) or not hasattr(self.beta, "__len__"):
            raise ValueError(f"beta must be a sequence of 6 numbers (b1..b6), got {self.beta!r}")
        if len(self.beta) != 6:
            raise ValueError(f"beta needs 6 values (b1..b6), got {len(self.beta)}: {self.beta!r}")
        for k, b in enumerate(self.beta, start=1):
            require_real(f"b{k}", b)
        beta = tuple(float(b) for b in self.beta)
        object.__setattr__(self, "beta", beta)
        b1, b2, _, b4, _, b6 = beta
        if b1 <= 0 or b2 <= 0:
            raise ValueError(
                f"b1 and b2 are inertia-like time scales and must be > 0, got b1={b1}, b2={b2}"
            )
        if b4 <= 0 or b6 <= 0:
            raise ValueError(
                "b4 and b6 must be > 0 or the speed loops are unstable "
                f"(v' = -(b4/b1) v + ...), got b4={b4}, b6={b6}"
            )
        require_real("x_c", self.x_c)
        if not X_C_MIN <= abs(self.x_c) <= X_C_MAX:
            raise ValueError(
                f"x_c must satisfy {X_C_MIN} <= |x_c| <= {X_C_MAX} m (the kinematic laws "
                f"divide by it), got {self.x_c}"
            )
        for name, kind in (("geometry", Geometry), ("limits", InputLimits)):
            if not isinstance(getattr(self, name), kind):
                raise ValueError(f"{name} must be a {kind.__name__}, got {getattr(self, name)!r}")

    @property
    def time_constants(self) -> tuple[float, float]:
        """Open-loop speed-loop time constants (b1/b4, b2/b6), s."""
        b1, b2, _, b4, _, b6 = self.beta
        return b1 / b4, b2 / b6

    def scaled(self, beta_scale: float) -> ModelParams:
        """Return a copy with b1 and b2 multiplied by ``beta_scale`` (Alcayaga et al. 2025,
        Sec. 7.8, tests 1.0 to 1.25)."""
        return self._scale_pair((0, 1), beta_scale, "beta scale", "b12")

    def scaled_b46(self, scale: float) -> ModelParams:
        """Return a copy with b4 and b6 multiplied by ``scale``: the speed loops' gains and
        with them the inverse time constants b4/b1, b6/b2 change by ``scale``."""
        return self._scale_pair((3, 5), scale, "b4, b6 scale", "b46")

    def _scale_pair(self, indices, scale: float, what: str, tag: str) -> ModelParams:
        """A copy with the two coefficients at ``indices`` times ``scale`` (> 0), named
        ``<name>*<tag>x<scale>``."""
        require_real(what, scale)
        if not math.isfinite(scale) or scale <= 0:
            raise ValueError(f"{what} must be a positive number, got {scale}")
        b = list(self.beta)
        for k in indices:
            b[k] *= scale
        return replace(self, beta=tuple(b), name=f"{self.name}*{tag}x{scale:g}")


PARAMETER_SETS: dict[str, tuple[float, ...]] = {
    "pioneer3dx": PIONEER_3DX,
    "pioneer3dx_no_laser": PIONEER_3DX_NO_LASER,
    "pioneer2": PIONEER_2,
}


def parameter_set(name: str = "pioneer3dx", **overrides) -> ModelParams:
    """Return a published parameter set by name, with optional field overrides."""
    if name not in PARAMETER_SETS:
        raise ValueError(
            f"unknown parameter set {name!r}; known sets: {', '.join(sorted(PARAMETER_SETS))}"
        )
    return ModelParams(beta=PARAMETER_SETS[name], name=name, **overrides)


def require_real(name: str, value) -> None:
    """Raise ValueError naming ``name`` unless ``value`` is a finite real number (not a bool)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")


def require_positive(name: str, value) -> None:
    """Raise ValueError naming ``name`` unless ``value`` is a finite number > 0."""
    require_real(name, value)
    if not value > 0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
