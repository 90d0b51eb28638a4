"""Registry from controller name to a lazy ``"module:factory"`` entry point.

Nothing is imported until a controller is made, so ``make("pi")`` imports neither torch
nor CasADi. A factory takes the *nominal* model parameters (what the designer knows) and
returns an object satisfying :class:`controllers.base.Controller`.

Each name has a ``kind``: ``"classical"`` (a model-based law in :mod:`controllers`) or
``"learned"`` (a trained agent, loaded by :mod:`learning.deploy.controller`); ``names(kind=...)``
is the one list of either. A learned agent also has *versions* (:data:`VERSIONS`), named
``<agent>_<version>``: ``td3_flat`` was trained on the paper's flat distribution, and
``td3_seed1``, ``td3_seed2`` are the randomized training's other seeds (``td3`` itself is
seed 0). The agents and versions are :mod:`controllers.agents`' (:data:`AGENTS`,
:data:`VERSIONS`), the table the agent builders read too. ``names()`` leaves versions out
unless ``versions=True``; ``agent_of(name)`` is the agent a version belongs to. An entry
point is a string, not an import, so this module depends on nothing above :mod:`plant`.

Add your own controller in two lines::

    from controllers.registry import register
    register("my_ctrl", "my_package.my_module:MyController")
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from controllers.agents import AGENTS, VERSIONS
from plant.params import ModelParams

KINDS = ("classical", "learned")


@dataclass(frozen=True)
class Entry:
    """A registered controller: its ``"module:attr"`` factory, its kind and, for a version
    of a learned agent, the agent (``of``)."""

    entry_point: str
    kind: str
    of: str = ""


_REGISTRY: dict[str, Entry] = {
    "pi": Entry("controllers.pi:PIController", "classical"),
    "smc": Entry("controllers.smc:SlidingModeController", "classical"),
    "nmpc": Entry("controllers.nmpc:NMPCController", "classical"),
    "nmpc_adaptive": Entry("controllers.nmpc_adaptive:AdaptiveNMPCController", "classical"),
    **{agent: Entry(f"learning.deploy.controller:{agent}", "learned") for agent in AGENTS},
    **{
        f"{agent}_{version}": Entry(
            f"learning.deploy.controller:{agent}_{version}", "learned", agent
        )
        for version in VERSIONS
        for agent in AGENTS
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


def names(kind: str | None = None, versions: bool = False) -> list[str]:
    """Registered controller names of ``kind`` (all kinds if None), in registration order;
    the versions of learned agents (``td3_flat``, ``td3_seed1``, ...) only if ``versions``."""
    if kind is not None and kind not in KINDS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    return [
        name
        for name, entry in _REGISTRY.items()
        if (kind is None or entry.kind == kind) and (versions or not entry.of)
    ]


def agent_of(name: str) -> str:
    """The learned agent that ``name`` is a version of (``td3_seed1`` -> ``td3``), else
    ``name`` itself."""
    return _REGISTRY[check(name)].of or name


def version(name: str, tag: str) -> str:
    """The registered name of ``tag`` (one of :data:`VERSIONS`) of the learned ``name``."""
    if tag not in VERSIONS:
        raise ValueError(f"version must be one of {', '.join(VERSIONS)}, got {tag!r}")
    full = f"{agent_of(name)}_{tag}"
    return check(full)


def kind(name: str) -> str:
    """``"classical"`` or ``"learned"`` for a registered ``name``."""
    return _REGISTRY[check(name)].kind


def check(name: str) -> str:
    """Return ``name`` if registered, else raise with the list of registered names."""
    if name not in _REGISTRY:
        raise UnknownControllerError(
            f"unknown controller {name!r}; registered controllers: {', '.join(names())} "
            f"(and the versions {', '.join(f'<agent>_{v}' for v in VERSIONS)} of each learned "
            "agent)"
        )
    return name


def make(name: str, params: ModelParams | None = None, **kwargs):
    """Build the controller registered as ``name`` for nominal ``params``."""
    module_name, attr = _REGISTRY[check(name)].entry_point.split(":")
    factory = getattr(importlib.import_module(module_name), attr)
    return factory(params=params or ModelParams(), **kwargs)
