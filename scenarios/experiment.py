"""Run a set of registered controllers under identical conditions and collect their metrics.

Every controller gets the same seeds, hence the same sensor noise, outliers and dropouts,
the same random unevenness of the terrain, the same draw of the EKF's initial estimate error
(see :mod:`plant.interface`) and the same ``reset(seed)`` of its own random stream (the
stochastic agents' sampling). The seed does not move the start: every run starts from the
paper's pose, 0.3 m sideways and 0.2 rad off the reference's start, at rest
(:func:`sim.references.initial_state`). Each controller is built once on the *nominal*
model parameters; the plant runs the true (possibly scaled) ones.
"""

from __future__ import annotations

import hashlib
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

from analysis.metrics import compute_metrics
from analysis.trace import Trace
from controllers import registry
from harness.commands import ROOT
from plant.interface import PlantConfig
from plant.params import ModelParams
from sim.runner import Robot, can_batch, run_batch, run_episode


@dataclass(frozen=True)
class Experiment:
    """One scenario: a reference, the true plant, the seeds and how to score a run.

    Attributes
    ----------
    name : str
        Scenario name for tables and file names.
    reference : ReferenceLike
    plant : PlantConfig
        The true plant (parameters, terrain, sensors, estimator).
    seeds : sequence of int
    duration : float or None
        Run length, s (None: the reference's).
    settle_time : float
        Start of the pos_rmse / pos_max window, s.
    paper_units : bool
        Integral criteria in the paper's units instead of SI.
    extra_metrics : callable, optional
        ``extra_metrics(trace) -> dict`` of further metrics (e.g. tunnel clearance).
    labels : dict
        Constant columns added to every metric row (e.g. terrain, beta_scale).
    """

    name: str
    reference: object
    plant: PlantConfig
    seeds: Sequence[int] = (0,)
    duration: float | None = None
    settle_time: float = 10.0
    paper_units: bool = False
    extra_metrics: Callable[[Trace], dict] | None = None
    labels: dict = field(default_factory=dict)


def build_controllers(
    names: Sequence[str], nominal: ModelParams | None = None, options: dict[str, dict] | None = None
) -> dict:
    """Build each controller once on the nominal parameters (all resolved first); ``names``
    are ``--controller`` items (:func:`controllers.registry.resolve`: registered names,
    ``module:attr``, ``file.py:attr``, checkpoint folders) and the result is keyed by each
    one's table name; ``options[name]``, if given, holds keyword arguments for that
    controller's factory."""
    specs = [registry.resolve(name) for name in names]
    options = options or {}
    return {
        spec.name: registry.build(spec, nominal or ModelParams(), **options.get(spec.name, {}))
        for spec in specs
    }


def run_one(
    controller, experiment: Experiment, seed: int, progress: Callable | None = None
) -> tuple[dict, Trace]:
    """One run of one controller: its metric row and trace (``progress`` as in
    :func:`sim.runner.run_episode`)."""
    trace = run_episode(
        controller,
        experiment.reference,
        experiment.plant,
        seed,
        duration=experiment.duration,
        scenario=experiment.name,
        progress=progress,
    )
    return score_run(trace, experiment), trace


def run_together(runs) -> list[tuple[dict, Trace]]:
    """:func:`run_one` of each ``(controller, experiment, seed)`` of ``runs``, in order:
    the runs whose controller can drive a batch under its experiment's plant as one batched
    episode (:func:`sim.runner.run_batch`, the same rows to rounding), the others one after
    another. The experiments must share one reference and duration (ValueError otherwise).
    """
    runs = list(runs)
    first = runs[0][1]
    for _, experiment, _ in runs:
        same = (experiment.reference.name, experiment.duration)
        if same != (first.reference.name, first.duration):
            raise ValueError(
                f"runs together need one reference and duration, got {experiment.name} "
                f"beside {first.name}"
            )
    results: list = [None] * len(runs)
    batched = [k for k, (c, experiment, _) in enumerate(runs) if can_batch(c, experiment.plant)]
    if len(batched) > 1:
        robots = [Robot(runs[k][0], runs[k][1].plant, runs[k][2], runs[k][1].name) for k in batched]
        traces = run_batch(robots, first.reference, first.duration)
        for k, trace in zip(batched, traces, strict=True):
            results[k] = (score_run(trace, runs[k][1]), trace)
    for k, (controller, experiment, seed) in enumerate(runs):
        if results[k] is None:
            results[k] = run_one(controller, experiment, seed)
    return results


def score_run(trace: Trace, experiment: Experiment) -> dict:
    """The metric row of one run's ``trace`` under ``experiment`` (its labels, its extra
    metrics and its settle time)."""
    extra = dict(experiment.labels)
    if experiment.extra_metrics is not None:
        extra.update(experiment.extra_metrics(trace))
    limits = experiment.plant.params.limits
    return compute_metrics(trace, experiment.settle_time, experiment.paper_units, extra, limits)


#: Sources that determine every run (the plant, the classical laws, the loop, the metrics,
#: the scenario definitions and the mine map), relative to the repository root.
RUN_SOURCES = (
    "plant",
    "controllers",
    "sim",
    "analysis/metrics.py",
    "analysis/trace.py",
    "scenarios/experiment.py",
    "scenarios/suite_plan.py",
    "scenarios/mine_map.py",
    "scenarios/data",
)
#: What a learned controller's runs depend on beyond :data:`RUN_SOURCES`: the modules a
#: shipped agent loads and acts through (its algorithm's classes, the run config's parser,
#: the deploy package, the observation builders) and the shipped agents' folders (a run
#: hashes its own only). The training side (``learning/training``, the commands, the
#: configs, the tuner) is left out, so a change there keeps the suite's cached runs; a
#: test runs each kind of agent and checks that every ``learning`` module it imported is
#: listed here.
LEARNED_SOURCES = (
    "learning/__init__.py",
    "learning/config.py",
    "learning/algos",
    "learning/deploy",
    "learning/env",
    "learning/agents",
)
#: Suffixes of the files hashed under the sources and in a checkpoint folder.
HASHED_SUFFIXES = (".py", ".json", ".yaml", ".zip", ".onnx")
#: The project's own packages: an entry point in one of them is covered by the sources.
PROJECT_PACKAGES = ("harness", "plant", "analysis", "controllers", "sim", "learning", "scenarios")
#: Prefix of the fingerprint of code that cannot be fingerprinted: never equal to another.
UNFINGERPRINTED = "unfingerprinted-"


def code_fingerprint(controller: str | registry.ControllerSpec) -> str:
    """sha256 (hex, 16 characters) of every file that determines a run of ``controller``
    (a ``--controller`` item or its :class:`controllers.registry.ControllerSpec`).

    Hashed: the relative path and bytes of each ``*.py``, ``*.json``, ``*.yaml`` and
    ``*.zip`` file under :data:`RUN_SOURCES`, plus, for a learned controller, the learning
    package's deploy-time sources (:data:`LEARNED_SOURCES`) and its shipped agent files
    (``learning/agents/<name>/``;
    other agents' folders and the ablation checkpoints are left out, so retraining one
    agent keeps the others' results); for a checkpoint folder, the bytes of each file in
    it (model, config, manifest, ONNX export); for a controller of one's own
    (``module:attr``, ``file.py:attr``, or a registered entry outside the project), the
    bytes of the file of its module and of the file defining the class or factory (the
    modules those import are not followed). A learned controller's fingerprint also says
    whether onnxruntime is installed, which decides the runtime it is built on
    (:func:`learning.deploy.controller.resolve_runtime`).

    Code without a source file (typed into ``__main__``, a C extension) gets a fingerprint
    starting with :data:`UNFINGERPRINTED` that equals no other, so its earlier results are
    never reused; :func:`fingerprint_note` says why.
    """
    spec = registry.resolve(controller) if isinstance(controller, str) else controller
    return _fingerprint(spec)[0]


def fingerprint_note(controller: str | registry.ControllerSpec) -> str:
    """Why ``controller``'s code cannot be fingerprinted, or "" if it can."""
    spec = registry.resolve(controller) if isinstance(controller, str) else controller
    return _fingerprint(spec)[1]


@lru_cache(maxsize=64)
def _fingerprint(spec: registry.ControllerSpec) -> tuple[str, str]:
    folders = list(RUN_SOURCES)
    digest = hashlib.sha256()
    if spec.kind in registry.TRAINED_KINDS:
        from learning.deploy.controller import onnx_installed

        folders += LEARNED_SOURCES
        # the runtime="auto" a learned controller is built with runs onnxruntime where installed
        digest.update(b"runtime/onnxruntime\0" if onnx_installed() else b"runtime/torch\0")
    for path in _source_files(folders, spec.name):
        digest.update(path.relative_to(ROOT).as_posix().encode() + b"\0")
        digest.update(path.read_bytes())
    if spec.checkpoint:
        for path in sorted(Path(spec.checkpoint).iterdir()):
            if path.is_file() and path.suffix in HASHED_SUFFIXES:
                digest.update(b"checkpoint/" + path.name.encode() + b"\0")
                digest.update(path.read_bytes())
    if spec.entry_point.split(":")[0].split(".")[0] not in PROJECT_PACKAGES:
        files, problem = registry.source_files(spec)
        if problem:
            return UNFINGERPRINTED + uuid.uuid4().hex[:16], problem
        for path in files:
            digest.update(b"source/" + path.name.encode() + b"\0")
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16], ""


def _source_files(folders, controller: str) -> list[Path]:
    agents = ROOT / "learning" / "agents"
    ablations = ROOT / "learning" / "ablations"
    files = []
    for name in folders:
        path = ROOT / name
        found = [path] if path.is_file() else sorted(path.rglob("*"))
        files += [
            f
            for f in found
            if f.suffix in (".py", ".json", ".yaml", ".zip")
            and "__pycache__" not in f.parts
            and (agents not in f.parents or f.relative_to(agents).parts[0] == controller)
            and ablations not in f.parents
        ]
    return files
