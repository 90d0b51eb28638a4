"""Terrain and true-robot parameters from YAML files (``--terrain FILE.yaml``, ``--params``).

Terrain file::

    base: slippery_uneven            # a preset name, or a mapping of SlipPatch fields
    schedule:                        # optional: from time t (s) on, this patch
      - {t: 30.0, patch: mud}
      - {t: 90.0, patch: {slip_ratio: 0.1, yaw_slip: 0.05, lateral_drift: 0.0,
                          rolling_resistance: 0.05, unevenness: 0.2}}
    regions:                         # optional: this patch inside an axis-aligned box (m)
      - {x: [2.0, 4.0], y: [-1.0, 1.0], patch: gravel}

A patch mapping needs the five slip fields (``slip_ratio``, ``yaw_slip``, ``lateral_drift``,
``rolling_resistance``, ``unevenness``) and may add ``name`` (one line of at most
:data:`NAME_LIMIT` printable characters; a date stays its text) and
``unevenness_bandwidth``; each value must lie in :data:`plant.terrain.PATCH_BOUNDS`.

Parameters file (exactly one of ``set`` and ``beta``)::

    set: pioneer3dx                  # a published set (plant.params.PARAMETER_SETS), or
    beta: [0.26, 0.25, -0.0005, 0.99, 0.0026, 1.08]
    x_c: 0.15                        # optional, m
    beta_scale: 1.25                 # optional: b1 and b2 multiplied by this

Files are read by :func:`harness.userfiles.read_text` and parsed by
:func:`harness.userfiles.parse_yaml` (regular files only, size and depth bounded, no YAML
aliases). Every problem raises :class:`ConditionFileError` naming the file, the key, the
expected type and the value (clipped to :data:`harness.userfiles.CLIP` characters).
"""

from __future__ import annotations

from pathlib import Path

from harness.userfiles import clip, parse_yaml, read_text
from plant.params import PARAMETER_SETS, ModelParams, parameter_set, require_real
from plant.terrain import PATCH_BOUNDS, PRESETS, Region, SlipPatch, Terrain

#: The SlipPatch fields a patch mapping must give, and those it may add.
PATCH_REQUIRED = ("slip_ratio", "yaw_slip", "lateral_drift", "rolling_resistance", "unevenness")
PATCH_OPTIONAL = ("name", "unevenness_bandwidth")
#: Beta scales a parameters file may ask for (the inertia-like b1, b2 from a quarter to
#: four times the identified ones; the paper's robustness test spans 1.0 to 1.25).
BETA_SCALE_RANGE = (0.25, 4.0)
#: Longest patch name, characters (names label tables and trace files).
NAME_LIMIT = 64


class ConditionFileError(ValueError):
    """A terrain or parameters file that cannot be used; the message names key and value."""


def read_mapping(path: Path) -> tuple[dict, str]:
    """The top-level mapping of a YAML file and its text; ConditionFileError otherwise."""
    text = read_text(path, error=ConditionFileError)
    content = parse_yaml(text, str(path), ConditionFileError)
    if not isinstance(content, dict):
        raise ConditionFileError(f"{path}: needs a mapping of keys at the top, got {clip(content)}")
    return content, text


def load_terrain(path) -> tuple[Terrain, str]:
    """The :class:`~plant.terrain.Terrain` of a terrain file, and the file's text."""
    content, text = read_mapping(path)
    try:
        return terrain_from_mapping(content), text
    except ConditionFileError as err:
        raise ConditionFileError(f"{path}: {err}") from None


def terrain_from_mapping(content: dict) -> Terrain:
    """A Terrain from a terrain file's parsed content (see the module docstring)."""
    _check_keys(content, "", required=("base",), optional=("schedule", "regions"))
    base = _patch(content["base"], "base")
    schedule = tuple(
        _schedule_entry(entry, f"schedule[{k}]")
        for k, entry in enumerate(_list(content.get("schedule", []), "schedule"))
    )
    starts = [t for t, _ in schedule]
    if starts != sorted(starts):
        raise ConditionFileError(f"schedule: start times t must increase, got {clip(starts)}")
    regions = tuple(
        _region(entry, f"regions[{k}]")
        for k, entry in enumerate(_list(content.get("regions", []), "regions"))
    )
    return Terrain(base=base, schedule=schedule, regions=regions)


def load_params(path) -> tuple[ModelParams, float, str]:
    """The true :class:`~plant.params.ModelParams` of a parameters file (named after the
    file), its ``beta_scale`` (1.0 if absent) and the file's text. The scale is returned,
    not applied, so that the caller can refuse a second scale from the command line."""
    content, text = read_mapping(path)
    try:
        params, scale = params_from_mapping(content, Path(path).stem)
    except ConditionFileError as err:
        raise ConditionFileError(f"{path}: {err}") from None
    return params, scale, text


def params_from_mapping(content: dict, name: str) -> tuple[ModelParams, float]:
    """ModelParams and beta scale from a parameters file's parsed content."""
    _check_keys(content, "", required=(), optional=("set", "beta", "x_c", "beta_scale"))
    if ("set" in content) == ("beta" in content):
        raise ConditionFileError(
            "give exactly one of 'set' (a published set: "
            f"{', '.join(PARAMETER_SETS)}) and 'beta' (six numbers b1..b6)"
        )
    overrides = {}
    if "x_c" in content:
        overrides["x_c"] = _number(content["x_c"], "x_c")
    try:
        if "set" in content:
            if not isinstance(content["set"], str):
                raise ConditionFileError(
                    f"set: expected the name of a parameter set (text), got {clip(content['set'])}"
                )
            if content["set"] not in PARAMETER_SETS:
                raise ConditionFileError(
                    f"set: unknown parameter set {clip(content['set'])}; "
                    f"known sets: {', '.join(PARAMETER_SETS)}"
                )
            params = parameter_set(content["set"], **overrides)
        else:
            beta = content["beta"]
            if not isinstance(beta, list) or len(beta) != 6:
                raise ConditionFileError(
                    f"beta: expected a list of 6 numbers (b1..b6), got {clip(beta)}"
                )
            beta = tuple(_number(b, f"beta[{k}] (b{k + 1})") for k, b in enumerate(beta))
            params = ModelParams(beta=beta, name=name, **overrides)
    except ConditionFileError:
        raise
    except ValueError as err:
        raise ConditionFileError(str(err)) from None
    scale = _number(content.get("beta_scale", 1.0), "beta_scale")
    low, high = BETA_SCALE_RANGE
    if not low <= scale <= high:
        raise ConditionFileError(f"beta_scale: must be in [{low:g}, {high:g}], got {scale}")
    return params, scale


def _patch(value, key: str) -> SlipPatch:
    if isinstance(value, str):
        if value not in PRESETS:
            raise ConditionFileError(
                f"{key}: unknown terrain preset {clip(value)}; presets: {', '.join(PRESETS)}"
            )
        return PRESETS[value]
    if not isinstance(value, dict):
        raise ConditionFileError(
            f"{key}: expected a preset name or a mapping of {', '.join(PATCH_REQUIRED)}, "
            f"got {clip(value)}"
        )
    _check_keys(value, key, required=PATCH_REQUIRED, optional=PATCH_OPTIONAL)
    fields = {f: _number(value[f], f"{key}.{f}") for f in value if f != "name"}
    for field, number in fields.items():
        low, high, unit = PATCH_BOUNDS[field]
        if not low <= number <= high:
            raise ConditionFileError(
                f"{key}.{field}: must be in [{low:g}, {high:g}]{unit}, got {number}"
            )
    name = value.get("name", key)
    if not isinstance(name, str) or not 0 < len(name) <= NAME_LIMIT or not name.isprintable():
        raise ConditionFileError(
            f"{key}.name: expected one line of 1 to {NAME_LIMIT} printable characters, "
            f"got {clip(name)}"
        )
    try:
        return SlipPatch(name=name, **fields)
    except ValueError as err:
        raise ConditionFileError(f"{key}: {err}") from None


def _schedule_entry(entry, key: str) -> tuple[float, SlipPatch]:
    if not isinstance(entry, dict):
        raise ConditionFileError(
            f"{key}: expected a mapping {{t: ..., patch: ...}}, got {clip(entry)}"
        )
    _check_keys(entry, key, required=("t", "patch"), optional=())
    t = _number(entry["t"], f"{key}.t")
    if t < 0:
        raise ConditionFileError(f"{key}.t: must be >= 0 s, got {t}")
    return t, _patch(entry["patch"], f"{key}.patch")


def _region(entry, key: str) -> Region:
    if not isinstance(entry, dict):
        raise ConditionFileError(
            f"{key}: expected a mapping {{x: [min, max], y: [min, max], patch: ...}}, "
            f"got {clip(entry)}"
        )
    _check_keys(entry, key, required=("x", "y", "patch"), optional=())
    bounds = []
    for axis in ("x", "y"):
        pair = entry[axis]
        if not isinstance(pair, list) or len(pair) != 2:
            raise ConditionFileError(f"{key}.{axis}: expected [min, max] in m, got {clip(pair)}")
        low, high = (_number(v, f"{key}.{axis}") for v in pair)
        if not low < high:
            raise ConditionFileError(f"{key}.{axis}: needs min < max, got {clip(pair)}")
        bounds += [low, high]
    return Region(*bounds, patch=_patch(entry["patch"], f"{key}.patch"))


def _check_keys(mapping: dict, key: str, required, optional) -> None:
    where = f"{key}: " if key else ""
    unknown = [k for k in mapping if k not in (*required, *optional)]
    if unknown:
        allowed = ", ".join((*required, *optional))
        raise ConditionFileError(f"{where}unknown key(s) {clip(unknown)}; allowed: {allowed}")
    missing = [k for k in required if k not in mapping]
    if missing:
        raise ConditionFileError(f"{where}missing key(s) {missing}")


def _list(value, key: str) -> list:
    if not isinstance(value, list):
        raise ConditionFileError(f"{key}: expected a list, got {clip(value)}")
    return value


def _number(value, key: str) -> float:
    """``value`` as a finite float. YAML 1.1 (PyYAML) reads ``1e6`` (no dot) as text, so
    text that Python reads as a number is taken as that number."""
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            pass
    try:
        require_real(key, value)
    except ValueError:
        raise ConditionFileError(f"{key}: must be a finite number, got {clip(value)}") from None
    return float(value)
