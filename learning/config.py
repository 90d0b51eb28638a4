"""Run configuration: frozen dataclasses read from YAML, unknown keys rejected.

A run config file has five top-level keys::

    agent: td3                  # a name of learning.algos.table.AGENTS
    seed: 0
    train: {...}                # TrainSettings
    env: {...}                  # learning.env.single.EnvConfig (observation, reward, distribution)
    algorithm: {...}            # the agent's own config dataclass, AgentSpec.config

``learning/configs/<agent>.yaml`` is the file each shipped agent was trained from (the
default of ``python -m learning.train``), ``learning/configs/flat/<agent>.yaml`` its
``<agent>_flat`` version's, and ``learning/configs/ablation/`` holds the ablations'.

Every section may set only the fields its dataclass declares (anything else is a
:class:`ConfigError` naming the key and the known ones; a renamed key,
:data:`RENAMED_KEYS`, is read under its old name too); omitted fields keep their defaults.
Values are checked against the field's annotation (``float`` accepts integers, ``int``
rejects fractions and booleans, ``tuple[...]`` accepts YAML lists, ``str | Config`` takes a
name or a mapping of ``Config`` fields, ``Config | None`` a mapping or null) and
then by the dataclass' own ``__post_init__``. :func:`to_dict` writes a config back in the
same form, so ``load_run_config(save_run_config(cfg))`` round-trips. The agent's section is
parsed with the dataclass its :class:`learning.algos.table.AgentSpec` names, so a recurrent
agent's config works here unchanged.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from analysis.metrics import DEFAULT_SETTLE_TIME
from controllers.agents import RESIDUAL_AGENTS
from harness.userfiles import CLIP, clip, read_yaml, shorten
from learning.env.single import EnvConfig
from sim.references import Lemniscate, Square

#: The ``learning/`` package folder, and the folders it ships: the run configs (the shipped
#: agents' at the top, ``flat/``, ``ablation/``, ``search/``), the trained agents (loaded
#: without the trust notice) and the ablation checkpoints.
PACKAGE_DIR = Path(__file__).resolve().parent
CONFIG_DIR = PACKAGE_DIR / "configs"
AGENT_DIR = PACKAGE_DIR / "agents"
ABLATION_DIR = PACKAGE_DIR / "ablations"


class ConfigError(ValueError):
    """A config file or value that cannot be used; the message says where and why."""


#: How the training copies are stepped (TrainSettings.vec_env).
VEC_ENVS = ("dummy", "batched")
#: Keys renamed since run configs were first written, by section: old name -> new name. A
#: file may use either (the shipped agents' ``config.yaml`` files and older runs have the
#: old one), not both.
RENAMED_KEYS = {"train": {"vec_backend": "vec_env"}}

#: The grounds of the periodic evaluations (``TrainSettings.eval_conditions``): ``nominal``,
#: the nominal plant on flat ground; ``memory``, the suite's memory test (slippery uneven
#: ground, true b1 and b2 at 1.25 times the nominal; :mod:`learning.training.evaluation`).
EVAL_CONDITIONS = ("nominal", "memory")


@dataclass(frozen=True)
class TrainSettings:
    """How long to train and how to evaluate.

    Attributes
    ----------
    total_steps : int
        Environment steps (0.1 s each, summed over environment copies).
    n_envs : int
        Environment copies stepped together.
    vec_env : {"dummy", "batched"}
        How they are stepped: "dummy", SB3's ``DummyVecEnv`` of ``Monitor``-wrapped single
        envs (the default: the ``_flat`` versions were trained on it, and their runs
        reproduce bit for bit only there), or "batched", one batched plant (the shipped
        agents')
        (:class:`learning.env.sb3_vec.BatchedVecEnv`; the same episodes to rounding, faster at
        many copies).
    eval_freq : int
        Environment steps between tracking evaluations.
    eval_seeds : tuple of int
        Seeds of each periodic evaluation (lemniscate and square, EKF in the loop).
    eval_conditions : tuple of str
        The grounds of each periodic evaluation, names of :data:`EVAL_CONDITIONS`
        (default: nominal only); the best checkpoint minimises the mean of their scores
        (:func:`learning.training.evaluation.score`).
    final_seeds : tuple of int
        Seeds of the final evaluation of the best checkpoint (the manifest's table).
    lemniscate_duration, square_duration : float
        Evaluation run lengths, s (default: the nominal references' own, 168 s and 333.3 s,
        the latter rounded to the 0.1-s control period as the shipped configs record it).
    target_lemniscate, target_square : float
        Position-RMSE targets after 10 s, m; the best checkpoint minimises
        max(rmse_lemniscate / target_lemniscate, rmse_square / target_square).
    check_seeds : tuple of int
        Seeds of the short reproduction check stored in the manifest (tests replay it).
    check_duration : float
        Length of each reproduction run, s.
    """

    total_steps: int = 150_000
    n_envs: int = 1
    vec_env: str = "dummy"
    eval_freq: int = 10_000
    eval_seeds: tuple[int, ...] = (0,)
    eval_conditions: tuple[str, ...] = ("nominal",)
    final_seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    lemniscate_duration: float = Lemniscate().duration
    square_duration: float = round(Square().duration, 1)  # one control period: 3333 steps
    target_lemniscate: float = 0.15
    target_square: float = 0.30
    check_seeds: tuple[int, ...] = (0,)
    check_duration: float = 40.0

    def __post_init__(self) -> None:
        for name in ("total_steps", "n_envs", "eval_freq"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.vec_env not in VEC_ENVS:
            raise ValueError(f"vec_env must be one of {VEC_ENVS}, got {self.vec_env!r}")
        if not self.eval_seeds or not self.final_seeds or not self.check_seeds:
            raise ValueError("eval_seeds, final_seeds and check_seeds must not be empty")
        unknown = [c for c in self.eval_conditions if c not in EVAL_CONDITIONS]
        if (
            unknown
            or not self.eval_conditions
            or len(set(self.eval_conditions)) < len(self.eval_conditions)
        ):
            raise ValueError(
                f"eval_conditions must be distinct names of {', '.join(EVAL_CONDITIONS)}, "
                f"got {list(self.eval_conditions)}"
            )
        # every evaluation scores the position error after the settle time: a shorter run
        # would train to the end and then fail with no samples to score
        for name in ("lemniscate_duration", "square_duration", "check_duration"):
            if not getattr(self, name) > DEFAULT_SETTLE_TIME:
                raise ValueError(
                    f"{name} must exceed the {DEFAULT_SETTLE_TIME:g}-s settle time of the "
                    f"tracking metrics, got {getattr(self, name)}"
                )


@dataclass(frozen=True)
class RunConfig:
    """One training run: the agent, its seed, training settings, environment, algorithm."""

    agent: str
    seed: int = 0
    train: TrainSettings = field(default_factory=TrainSettings)
    env: EnvConfig = field(default_factory=EnvConfig)
    algorithm: Any = None


def from_dict(cls, data, where: str = "config"):
    """Build dataclass ``cls`` from a mapping, rejecting unknown keys and bad values."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping of {cls.__name__} fields, got {clip(data)}")
    hints = typing.get_type_hints(cls)
    known = [f.name for f in dataclasses.fields(cls) if f.init]
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ConfigError(
            f"{where}: unknown key(s) {clip(unknown)}; known keys: {', '.join(known)}"
        )
    values = {key: _convert(hints[key], value, f"{where}.{key}") for key, value in data.items()}
    try:
        return cls(**values)
    except (TypeError, ValueError) as error:  # __post_init__ may quote a long value
        raise ConfigError(f"{where}: {shorten(str(error), 4 * CLIP)}") from None


def _convert(hint, value, where: str):
    """Check/convert one YAML value against a field annotation."""
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        return from_dict(hint, value, where)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {clip(value)}")
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(_convert(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if origin is typing.Union or origin is types.UnionType:
        return _union(typing.get_args(hint), value, where)
    if hint is Any:
        return value
    return _scalar(hint, value, where)


def _union(args: tuple, value, where: str):
    """A value for ``A | B | ...``: None, a string, or a mapping for a dataclass member."""
    if value is None and type(None) in args:
        return None
    if isinstance(value, str) and str in args:
        return value
    classes = [a for a in args if dataclasses.is_dataclass(a)]
    if isinstance(value, dict) and classes:
        return from_dict(classes[0], value, where)
    allowed = ["null" if a is type(None) else a.__name__ for a in args]
    raise ConfigError(f"{where}: expected one of {', '.join(allowed)}, got {clip(value)}")


def _scalar(hint, value, where: str):
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {clip(value)}")
        return value
    if hint is int:
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or not math.isfinite(value)
            or value != int(value)
        ):
            raise ConfigError(f"{where}: expected an integer, got {clip(value)}")
        return int(value)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {clip(value)}")
        if not math.isfinite(value):
            raise ConfigError(f"{where}: expected a finite number, got {clip(value)}")
        return float(value)
    if hint is str and not isinstance(value, str):
        raise ConfigError(f"{where}: expected a string, got {clip(value)}")
    return value


def to_dict(config) -> dict:
    """A dataclass as plain YAML-ready data (tuples become lists)."""
    return _plain(dataclasses.asdict(config))


def _plain(value):
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _with_new_keys(data: dict, where: str) -> dict:
    """``data`` with the old names of :data:`RENAMED_KEYS` replaced by the new ones."""
    data = dict(data)
    for section, renames in RENAMED_KEYS.items():
        values = data.get(section)
        if not isinstance(values, dict):
            continue
        for old, new in renames.items():
            if old in values and new in values:
                raise ConfigError(
                    f"{where}.{section}: {old!r} is the old name of {new!r}; give one"
                )
        data[section] = {renames.get(key, key): value for key, value in values.items()}
    return data


def parse_run_config(data, where: str = "config") -> RunConfig:
    """A :class:`RunConfig` from parsed YAML; the agent's section uses its spec's dataclass."""
    from learning.algos.table import UnknownAgentError, get_spec

    if not isinstance(data, dict) or "agent" not in data:
        raise ConfigError(f"{where}: needs a top-level 'agent' key")
    if not isinstance(data["agent"], str):
        raise ConfigError(f"{where}.agent: expected an agent's name, got {clip(data['agent'])}")
    try:
        spec = get_spec(data["agent"])
    except UnknownAgentError as error:
        raise ConfigError(f"{where}: {error}") from None
    sections = {k: v for k, v in _with_new_keys(data, where).items() if k != "algorithm"}
    base = from_dict(RunConfig, sections, where)
    if spec.residual and base.env.residual is None:
        raise ConfigError(
            f"{where}: {spec.name} corrects the NMPC's command; its env needs a residual "
            "section (env.residual: {base: nmpc, bound: 0.2})"
        )
    if base.env.residual is not None and not spec.residual:
        raise ConfigError(
            f"{where}.env.residual: only the residual agents ({', '.join(RESIDUAL_AGENTS)}) "
            f"correct the NMPC's command; {spec.name} sets the inputs itself"
        )
    algorithm = from_dict(spec.config, data.get("algorithm") or {}, f"{where}.algorithm")
    return dataclasses.replace(base, algorithm=algorithm)


def _read_yaml(path) -> dict:
    """A run config file's content: a mapping, read by :func:`harness.userfiles.read_yaml`."""
    data = read_yaml(path, error=ConfigError)
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: needs a mapping of keys at the top, got {clip(data)}")
    return data


def load_run_config(path) -> RunConfig:
    """Read a run config YAML file (see the module docstring)."""
    return parse_run_config(_read_yaml(path), str(path))


def load_env_config(path) -> EnvConfig:
    """Only the ``env:`` section of a run config file, without importing the agent's module
    (so no torch): what a deployed policy needs to build its observations."""
    data = _read_yaml(path)
    return from_dict(EnvConfig, data.get("env") or {}, f"{path}.env")


def save_run_config(config: RunConfig, path) -> Path:
    """Write ``config`` as YAML to ``path``; returns the path."""
    path = Path(path)
    path.write_text(yaml.safe_dump(to_dict(config), sort_keys=False))
    return path
