"""Registry from controller name to a lazy ``"module:factory"`` entry point.

Nothing is imported until a controller is made, so ``make("pi")`` imports neither torch
nor CasADi. A factory takes the *nominal* model parameters (what the designer knows) and
returns an object satisfying :class:`controllers.base.Controller`.

Each name has a ``kind``: ``"classical"`` (a model-based law in :mod:`controllers`) or
``"learned"`` (a trained agent, loaded by :mod:`learning.controller`); ``names(kind=...)``
is the one list of either. An entry point is a string, not an import, so this module
depends on nothing above :mod:`plant`.

Add your own controller in two lines::

    from controllers.registry import register
    register("my_ctrl", "my_package.my_module:MyController")
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from plant.params import ModelParams

KINDS = ("classical", "learned")


@dataclass(frozen=True)
class Entry:
    """A registered controller: its ``"module:attr"`` factory and its kind."""

    entry_point: str
    kind: str


_REGISTRY: dict[str, Entry] = {
    "pi": Entry("controllers.pi:PIController", "classical"),
    "smc": Entry("controllers.smc:SlidingModeController", "classical"),
    "nmpc": Entry("controllers.nmpc:NMPCController", "classical"),
    "nmpc_adaptive": Entry("controllers.nmpc_adaptive:AdaptiveNMPCController", "classical"),
    **{
        agent: Entry(f"learning.controller:{agent}", "learned")
        for agent in ("ppo", "ddpg", "td3", "sac", "ppo_lstm", "ddpg_lstm", "td3_lstm", "sac_lstm")
    },
}


class UnknownControllerError(ValueError):
    """Raised for a controller name that is not registered; lists the registered names."""


def register(name: str, entry_point: str, kind: str = "classical", overwrite: bool = False) -> None:
    """Register ``name`` -> ``"module:attr"`` of ``kind``; refuses to replace a name unless
    ``overwrite``."""
    if ":" not in entry_point:
        raise ValueError(f"entry point must look like 'module:attr', got {entry_point!r}")
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(
            f"controller {name!r} is already registered as {_REGISTRY[name].entry_point!r}"
        )
    _REGISTRY[name] = Entry(entry_point, kind)


def names(kind: str | None = None) -> list[str]:
    """Registered controller names of ``kind`` (all kinds if None), in registration order."""
    if kind is not None and kind not in KINDS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    return [name for name, entry in _REGISTRY.items() if kind is None or entry.kind == kind]


def kind(name: str) -> str:
    """``"classical"`` or ``"learned"`` for a registered ``name``."""
    return _REGISTRY[check(name)].kind


def check(name: str) -> str:
    """Return ``name`` if registered, else raise with the list of registered names."""
    if name not in _REGISTRY:
        raise UnknownControllerError(
            f"unknown controller {name!r}; registered controllers: {', '.join(_REGISTRY)}"
        )
    return name


def make(name: str, params: ModelParams | None = None, **kwargs):
    """Build the controller registered as ``name`` for nominal ``params``."""
    module_name, attr = _REGISTRY[check(name)].entry_point.split(":")
    factory = getattr(importlib.import_module(module_name), attr)
    return factory(params=params or ModelParams(), **kwargs)
