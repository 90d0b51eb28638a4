"""Registry from controller name to a lazy ``"module:factory"`` entry point.

Nothing is imported until a controller is made, so ``make("pi")`` imports neither torch
nor CasADi. A factory takes the *nominal* model parameters (what the designer knows) and
returns an object satisfying :class:`controllers.base.Controller`.

Each name has a ``kind``: ``"classical"`` (a model-based law in :mod:`controllers`),
``"learned"`` (a trained agent, loaded by :mod:`learning.deploy.controller`) or ``"hybrid"``
(an agent built on the NMPC, :data:`controllers.agents.HYBRIDS`: a residual agent or a
distilled policy, loaded like a learned one from ``learning/agents/<name>/`` once a checkpoint
is shipped there); ``names(kind=...)`` is the one list of each. ``names()`` leaves the hybrids
out unless asked for (``kind="hybrid"`` or ``hybrids=True``): the suite runs ``names()``, the
paper's controllers. A learned agent also has *versions* (:data:`VERSIONS`), named
``<agent>_<version>``: ``td3_flat`` was trained on the paper's flat distribution, and
``td3_seed1``, ``td3_seed2`` are the randomized training's other seeds (``td3`` itself is
seed 0). The agents and versions are :mod:`controllers.agents`' (:data:`AGENTS`,
:data:`VERSIONS`), the table the agent builders read too. ``names()`` leaves versions out
unless ``versions=True``; ``agent_of(name)`` is the agent a version belongs to. A hybrid's
versions are its training seeds (``nmpc_distilled_seed1``, ``nmpc_distilled_seed2``). An entry
point is a string, not an import, so this module depends on nothing above :mod:`plant`.

Add your own controller in two lines::

    from controllers.registry import register
    register("my_ctrl", "my_package.my_module:MyController")

or name it on a command line without registering it: :func:`resolve` turns any
``--controller`` item (a registered name, ``module:attr``, ``path/to/file.py:attr`` or a
trained checkpoint folder) into a :class:`ControllerSpec`, and :func:`build` makes it.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import sys
from dataclasses import dataclass
from pathlib import Path

from controllers.agents import AGENTS, HYBRIDS, SEED_SUFFIXES, VERSIONS
from plant.params import ModelParams

KINDS = ("classical", "learned", "hybrid")
#: The kinds whose controllers load a trained checkpoint (and take a runtime and trust).
TRAINED_KINDS = ("learned", "hybrid")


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
    **{hybrid: Entry(f"learning.deploy.controller:{hybrid}", "hybrid") for hybrid in HYBRIDS},
    **{
        f"{hybrid}_{seed}": Entry(f"learning.deploy.controller:{hybrid}_{seed}", "hybrid", hybrid)
        for seed in SEED_SUFFIXES
        for hybrid in HYBRIDS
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


def names(kind: str | None = None, versions: bool = False, hybrids: bool = False) -> list[str]:
    """Registered controller names of ``kind`` (all kinds if None), in registration order;
    the versions of learned agents (``td3_flat``, ``td3_seed1``, ...) only if ``versions``,
    the hybrid agents only if ``hybrids`` or ``kind == "hybrid"``."""
    if kind is not None and kind not in KINDS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    hybrids = hybrids or kind == "hybrid"
    return [
        name
        for name, entry in _REGISTRY.items()
        if (kind is None or entry.kind == kind)
        and (versions or not entry.of)
        and (hybrids or entry.kind != "hybrid")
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
    """``"classical"``, ``"learned"`` or ``"hybrid"`` for a registered ``name``."""
    return _REGISTRY[check(name)].kind


def check(name: str) -> str:
    """Return ``name`` if registered, else raise with the list of registered names."""
    if name not in _REGISTRY:
        raise _unknown(name)
    return name


def _unknown(name: str) -> UnknownControllerError:
    return UnknownControllerError(
        f"unknown controller {name!r}; registered controllers: "
        f"{', '.join(names(hybrids=True))} (and the versions "
        f"{', '.join(f'<agent>_{v}' for v in VERSIONS)} of each learned agent)"
    )


def make(name: str, params: ModelParams | None = None, **kwargs):
    """Build the controller registered as ``name`` for nominal ``params``."""
    module_name, attr = _REGISTRY[check(name)].entry_point.split(":")
    factory = getattr(importlib.import_module(module_name), attr)
    return factory(params=params or ModelParams(), **kwargs)


# --- what a --controller item names -------------------------------------------------------
#
# Besides a registered name, a command line may name a controller of one's own, as
# ``module:attr`` (an importable module) or ``path/to/file.py:attr``, or a trained checkpoint
# folder (``path/to/run_folder``, holding model.zip and config.yaml). :func:`resolve` turns
# any of these into a :class:`ControllerSpec`; :func:`build` makes the controller.

#: The factory of a checkpoint folder: a lazy string, like the learned entries above, so this
#: module imports nothing of :mod:`learning` (a floor above it).
CHECKPOINT_ENTRY = "learning.deploy.controller:checkpoint_controller"
#: What a checkpoint folder holds (see :mod:`learning.deploy.controller`).
CHECKPOINT_FILES = ("model.zip", "config.yaml")
#: Where the shipped agents' checkpoints live (learning/agents/<name>/).
SHIPPED_AGENTS = Path(__file__).resolve().parents[1] / "learning" / "agents"


class ControllerSpecError(ValueError):
    """A ``--controller`` item that names no usable controller; the message says why."""


@dataclass(frozen=True)
class ControllerSpec:
    """A resolved ``--controller`` item.

    Attributes
    ----------
    name : str
        What tables, traces and file names call it: the registered name, the attr's name of
        ``module:attr``, or the checkpoint folder's name.
    spec : str
        The item as written; :func:`resolve` of it gives this spec again (in a worker
        process too).
    kind : str
        ``"classical"``, ``"learned"`` (a checkpoint folder is learned) or ``"hybrid"``.
    entry_point : str
        ``"module:attr"`` or ``"/absolute/path/to/file.py:attr"`` of the factory; like
        ``checkpoint``, it resolves to this spec from any working folder.
    checkpoint : str
        The checkpoint folder (absolute), or "" for a controller that is code only.
    """

    name: str
    spec: str
    kind: str
    entry_point: str
    checkpoint: str = ""


def resolve(spec: str) -> ControllerSpec:
    """The :class:`ControllerSpec` of a registered name, ``module:attr``,
    ``path/to/file.py:attr`` or a checkpoint folder.

    A registered name imports nothing (``resolve("pi")`` imports neither torch nor CasADi);
    ``module:attr`` and ``file.py:attr`` are imported here, so that a missing module, a
    missing attr, a file that fails to import and an attr that is not a controller class or
    factory are each refused (:class:`ControllerSpecError`, one line) before any run.
    """
    spec = spec.strip()
    if spec in _REGISTRY:
        entry = _REGISTRY[spec]
        return ControllerSpec(spec, spec, entry.kind, entry.entry_point)
    if ":" in spec:
        target, attr = spec.rsplit(":", 1)
        if not attr.replace(".", "_").isidentifier():
            raise ControllerSpecError(
                f"--controller {spec!r}: {attr!r} after ':' is not a Python name "
                "(write module:attr or path/to/file.py:attr)"
            )
        _controller_factory(target, attr, spec)
        if target.endswith(".py"):  # absolute, for workers in other working folders
            target = str(Path(target).expanduser().resolve())
        return _user_spec(attr.rsplit(".", 1)[-1], spec, "classical", f"{target}:{attr}")
    folder = Path(spec).expanduser()
    if folder.is_dir():
        missing = [f for f in CHECKPOINT_FILES if not (folder / f).is_file()]
        if missing:
            raise ControllerSpecError(
                f"--controller {spec!r}: the folder is not a checkpoint (missing "
                f"{', '.join(missing)}; a checkpoint folder is written by python -m "
                "learning.train)"
            )
        name = folder.resolve().name
        if folder.resolve() == SHIPPED_AGENTS / name and name in _REGISTRY:
            return resolve(name)  # a shipped agent's folder is that agent
        return _user_spec(name, spec, "learned", CHECKPOINT_ENTRY, str(folder.resolve()))
    if "/" in spec or spec.endswith(".py"):
        raise ControllerSpecError(
            f"--controller {spec!r}: no such checkpoint folder (for a controller in a file, "
            "write path/to/file.py:attr)"
        )
    raise _unknown(spec)


def _user_spec(name: str, spec: str, kind_: str, entry_point: str, checkpoint: str = ""):
    if name in _REGISTRY:
        raise ControllerSpecError(
            f"--controller {spec!r} would be called {name!r}, the name of a registered "
            "controller; rename the attr or the folder so that tables can tell them apart"
        )
    return ControllerSpec(name, spec, kind_, entry_point, checkpoint)


def build(spec: ControllerSpec, params: ModelParams | None = None, **kwargs):
    """Make the controller of a resolved ``spec`` for nominal ``params``, named
    ``spec.name``.

    A factory (or class) is called as ``factory(params=params, **kwargs)`` if it takes a
    ``params`` argument and as ``factory(**kwargs)`` otherwise; a checkpoint folder's
    factory gets ``checkpoint=`` too. The result must meet
    :class:`controllers.base.Controller` (``name``, ``solver_failures``, ``reset(seed)``,
    ``act(obs)``), else :class:`ControllerSpecError`.
    """
    if spec.name in _REGISTRY and spec.entry_point == _REGISTRY[spec.name].entry_point:
        return make(spec.name, params, **kwargs)
    target, attr = spec.entry_point.rsplit(":", 1)
    factory = _controller_factory(target, attr, spec.spec)
    if spec.checkpoint:
        kwargs = {**kwargs, "checkpoint": spec.checkpoint, "name": spec.name}
    if _takes_params(factory):
        kwargs = {"params": params or ModelParams(), **kwargs}
    try:
        controller = factory(**kwargs)
    except ValueError:
        raise  # the factory's own one-line refusal (a bad checkpoint: CheckpointError)
    except Exception as err:  # the user's factory: name it and the error, no traceback
        raise ControllerSpecError(
            f"--controller {spec.spec!r}: {attr}(...) failed ({type(err).__name__}: {err})"
        ) from None
    missing = [a for a in ("reset", "act") if not callable(getattr(controller, a, None))]
    if missing:
        raise ControllerSpecError(
            f"--controller {spec.spec!r}: {attr}(...) returned an object of type "
            f"{type(controller).__name__}, "
            f"not a controller (it lacks {', '.join(missing)}; see controllers.base.Controller)"
        )
    try:
        controller.name = spec.name
        if not hasattr(controller, "solver_failures"):
            controller.solver_failures = 0
    except AttributeError as err:
        raise ControllerSpecError(
            f"--controller {spec.spec!r}: cannot set its name or solver_failures ({err})"
        ) from None
    return controller


def _takes_params(factory) -> bool:
    try:
        parameters = inspect.signature(factory).parameters
    except (TypeError, ValueError):  # a builtin without a signature: the contract's call
        return True
    return "params" in parameters or any(
        p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values()
    )


def load_target(target: str, spec: str):
    """The module ``target`` names: an importable module, or a ``.py`` file (imported
    under a name of its own, so that its classes pickle by reference within one process)."""
    if target.endswith(".py"):
        path = Path(target).expanduser()
        if not path.is_file():
            raise ControllerSpecError(f"--controller {spec!r}: no file {path}")
        module_name = "ssmr_user_" + hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:12]
        if module_name in sys.modules:
            return sys.modules[module_name]
        loader_spec = importlib.util.spec_from_file_location(module_name, path)
        module = importlib.util.module_from_spec(loader_spec)
        sys.modules[module_name] = module
        try:
            loader_spec.loader.exec_module(module)
        except Exception as err:  # the user's file: name it and the error, no traceback
            del sys.modules[module_name]
            raise ControllerSpecError(
                f"--controller {spec!r}: {path} fails to import ({type(err).__name__}: {err})"
            ) from None
        return module
    try:
        return importlib.import_module(target)
    except ModuleNotFoundError as err:
        if err.name is not None and target.startswith(err.name):
            raise ControllerSpecError(
                f"--controller {spec!r}: no module named {target!r} (is it on PYTHONPATH, "
                "or did you mean path/to/file.py:attr?)"
            ) from None
        raise ControllerSpecError(
            f"--controller {spec!r}: module {target!r} fails to import (ModuleNotFoundError: {err})"
        ) from None
    except Exception as err:  # the user's module: name it and the error, no traceback
        raise ControllerSpecError(
            f"--controller {spec!r}: module {target!r} fails to import "
            f"({type(err).__name__}: {err})"
        ) from None


def _controller_factory(target: str, attr: str, spec: str):
    """The attr ``attr`` (dotted for a nested one) of ``target``, checked to be a
    controller class or factory."""
    obj = load_target(target, spec)
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ControllerSpecError(f"--controller {spec!r}: {target} has no attribute {part!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise ControllerSpecError(
            f"--controller {spec!r}: {attr} is an object of type {type(obj).__name__}, not a "
            "controller class or factory"
        )
    if isinstance(obj, type):
        missing = [a for a in ("reset", "act") if not callable(getattr(obj, a, None))]
        if missing:
            raise ControllerSpecError(
                f"--controller {spec!r}: class {attr} is not a controller (it lacks "
                f"{', '.join(missing)}; see controllers.base.Controller)"
            )
    return obj


def source_files(spec: ControllerSpec) -> tuple[list[Path], str]:
    """The source files that define ``spec``'s controller, and "" or why they cannot be
    known (code typed into ``__main__``, a C extension): the file of its module and the
    file of the class or function itself (they differ for a re-export).

    A registered entry's module is found without running it where it is already imported
    or is a plain module; a user's module was imported by :func:`resolve`.
    """
    target, attr = spec.entry_point.rsplit(":", 1)
    obj = _controller_factory(target, attr, spec.spec)
    module = load_target(target, spec.spec)
    defined = obj if inspect.isclass(obj) or inspect.isfunction(obj) else type(obj)
    defining = inspect.getmodule(defined)
    files = []
    for mod in dict.fromkeys(m for m in (module, defining) if m is not None):
        if mod.__name__ == "__main__" or getattr(mod, "__file__", None) is None:
            return [], f"{attr} is defined in {mod.__name__}, which has no source file"
        path = Path(mod.__file__)
        if path.suffix != ".py":
            return [], f"{attr} comes from {path.name}, not Python source"
        files.append(path.resolve())
    return files, ""
