"""Registry from controller name to a lazy ``"module:factory"`` entry point.

Nothing is imported until a controller is made, so ``make("pi")`` imports neither torch
nor CasADi. A factory takes the *nominal* model parameters (what the designer knows) and
returns an object satisfying :class:`controllers.base.Controller`.

Add your own controller in two lines::

    from controllers.registry import register
    register("my_ctrl", "my_package.my_module:MyController")
"""

from __future__ import annotations

import importlib

from plant.params import ModelParams

_REGISTRY: dict[str, str] = {
    "pi": "controllers.pi:PIController",
    "smc": "controllers.smc:SlidingModeController",
    "nmpc": "controllers.nmpc:NMPCController",
    "nmpc_adaptive": "controllers.nmpc_adaptive:AdaptiveNMPCController",
    "ppo": "controllers.learned:ppo",
    "ddpg": "controllers.learned:ddpg",
    "td3": "controllers.learned:td3",
    "sac": "controllers.learned:sac",
    "ppo_lstm": "controllers.learned:ppo_lstm",
    "ddpg_lstm": "controllers.learned:ddpg_lstm",
    "td3_lstm": "controllers.learned:td3_lstm",
    "sac_lstm": "controllers.learned:sac_lstm",
}


class UnknownControllerError(ValueError):
    """Raised for a controller name that is not registered; lists the registered names."""


def register(name: str, entry_point: str, overwrite: bool = False) -> None:
    """Register ``name`` -> ``"module:attr"``; refuses to replace a name unless ``overwrite``."""
    if ":" not in entry_point:
        raise ValueError(f"entry point must look like 'module:attr', got {entry_point!r}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"controller {name!r} is already registered as {_REGISTRY[name]!r}")
    _REGISTRY[name] = entry_point


def names() -> list[str]:
    """Registered controller names, in registration order."""
    return list(_REGISTRY)


def check(name: str) -> str:
    """Return ``name`` if registered, else raise with the list of registered names."""
    if name not in _REGISTRY:
        raise UnknownControllerError(
            f"unknown controller {name!r}; registered controllers: {', '.join(_REGISTRY)}"
        )
    return name


def make(name: str, params: ModelParams | None = None, **kwargs):
    """Build the controller registered as ``name`` for nominal ``params``."""
    module_name, attr = _REGISTRY[check(name)].split(":")
    factory = getattr(importlib.import_module(module_name), attr)
    return factory(params=params or ModelParams(), **kwargs)
