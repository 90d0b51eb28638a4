"""Run a set of registered controllers under identical conditions and collect their metrics.

Every controller gets the same seeds, hence the same initial state, sensor noise, outliers,
dropouts and terrain realisation (see :mod:`plant.interface`). Each controller is built
once on the *nominal* model parameters; the plant runs the true (possibly scaled) ones.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from analysis.metrics import compute_metrics
from analysis.trace import Trace
from controllers import registry
from plant.interface import PlantConfig
from plant.params import ModelParams
from sim.runner import run_episode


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
    """Build each named controller once on the nominal parameters (names checked first);
    ``options[name]``, if given, holds keyword arguments for that controller's factory."""
    for name in names:
        registry.check(name)
    options = options or {}
    return {
        name: registry.make(name, nominal or ModelParams(), **options.get(name, {}))
        for name in names
    }


def run_one(controller, experiment: Experiment, seed: int) -> tuple[dict, Trace]:
    """One run of one controller: its metric row and trace."""
    trace = run_episode(
        controller,
        experiment.reference,
        experiment.plant,
        seed,
        duration=experiment.duration,
        scenario=experiment.name,
    )
    extra = dict(experiment.labels)
    if experiment.extra_metrics is not None:
        extra.update(experiment.extra_metrics(trace))
    row = compute_metrics(trace, experiment.settle_time, experiment.paper_units, extra)
    return row, trace


def run_experiment(controllers: dict, experiment: Experiment, progress=None):
    """Run every controller on every seed; returns (metric rows, traces), controller-major.

    ``progress(controller_name, seed)`` is called before each run if given.
    """
    rows, traces = [], []
    for name, controller in controllers.items():
        for seed in experiment.seeds:
            if progress is not None:
                progress(name, seed)
            row, trace = run_one(controller, experiment, seed)
            rows.append(row)
            traces.append(trace)
    return rows, traces
