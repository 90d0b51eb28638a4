"""Statistics over few runs with rliable (Agarwal et al. 2021, "Deep Reinforcement Learning
at the Edge of the Statistical Precipice", NeurIPS).

Scores are arranged as rliable arranges them: a matrix (runs x tasks) per controller, a run
being one (training seed, evaluation seed) pair and a task one scenario (the lemniscate
and the square, say). Three estimates are built on rliable's:

* the interquartile mean (IQM, the mean of the middle 50 % of all runs and tasks) with a
  percentile confidence interval from the *stratified bootstrap*: runs are resampled with
  replacement within each task, so every resample keeps the tasks;
* the probability of improvement P(X better than Y): for each task the chance that a run of
  X beats a run of Y (the Mann-Whitney U statistic over n_x n_y, ties counting one half),
  averaged over the tasks, with a stratified bootstrap interval that resamples X and Y
  independently;
* the performance profile: the fraction of runs whose score beats a threshold tau, over a
  range of tau, with pointwise bootstrap bands.

rliable takes scores as higher-is-better. Our scores are errors (m), lower is better: the
IQM of errors needs no change (it is an average), but "better" must read "lower", so the
probability of improvement and the profile are computed on the negated errors:
P(-X > -Y) = P(X < Y), and the fraction of runs with -e > -tau is that with e < tau.

rliable draws its bootstrap indices from NumPy's global random stream whatever
``random_state`` it is given, so every estimate here seeds that stream for its own draws
(:func:`seeded`) and puts it back afterwards: an estimate depends on its seed alone, not on
what ran before it or which other controllers are estimated beside it.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
from rliable import library

BOOTSTRAP_REPS = 2000
"""Bootstrap resamples per interval: rliable's default for performance profiles, and
above the 1000 that Efron and Tibshirani (1993) ask for percentile intervals; more cost a
report seconds per controller."""
CONFIDENCE = 0.95
"""Coverage of the bootstrap intervals."""
SEED = 0
"""Seed of every bootstrap unless one is given."""


@dataclass(frozen=True)
class Estimate:
    """A point estimate with its bootstrap interval [low, high], in the scores' unit."""

    point: float
    low: float
    high: float


@contextmanager
def seeded(seed: int) -> Iterator[None]:
    """Seed NumPy's global random stream (which rliable's bootstrap draws from) for the
    duration of the block, then restore the stream as it was."""
    # the legacy global stream is the one rliable draws from; a Generator cannot seed it
    state = np.random.get_state()  # noqa: NPY002
    np.random.seed(seed)  # noqa: NPY002
    try:
        yield
    finally:
        np.random.set_state(state)  # noqa: NPY002


def iqm(scores) -> float:
    """Interquartile mean of all ``scores`` (any shape), rliable's ``aggregate_iqm``: the
    mean of the sorted values with floor(n / 4) trimmed from each end; NaN if empty."""
    scores = np.asarray(scores, dtype=float)
    return _iqm(scores) if scores.size else math.nan


def _iqm(scores: np.ndarray) -> float:
    """rliable's ``aggregate_iqm`` (``scipy.stats.trim_mean(scores, 0.25, axis=None)``) by
    the same partition and mean, without scipy's per-call argument handling: it runs once per
    bootstrap resample, 2,000 times an interval, where that handling cost half a millisecond
    a call (most of a report's time)."""
    flat = scores.ravel()
    cut = int(0.25 * flat.size)
    kept = np.partition(flat, (cut, flat.size - cut - 1))[cut : flat.size - cut]
    return float(np.mean(kept))


def _improvement(x: np.ndarray, y: np.ndarray) -> float:
    """rliable's ``probability_of_improvement`` of two (runs x tasks) matrices, higher
    better: per task the Mann-Whitney U of X against Y over n_x n_y, ``mean([x > y] +
    [x = y] / 2)`` over every pair of runs, averaged over the tasks; counted directly rather
    than through scipy's ``mannwhitneyu`` (the same numbers, a hundred times faster per
    bootstrap resample)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    greater = (x[:, None, :] > y[None, :, :]).mean(axis=(0, 1))
    ties = (x[:, None, :] == y[None, :, :]).mean(axis=(0, 1))
    return float(np.mean(greater + ties / 2))


def score_matrix(
    rows: Sequence[dict], task: Sequence[str], run: Sequence[str], metric: str
) -> tuple[np.ndarray, list[tuple]]:
    """One controller's ``metric`` as a (runs x tasks) matrix and the task keys (columns).

    A row's task is its values of the columns ``task`` (e.g. ``("test", "variant")``), its
    run its values of ``run`` (e.g. ``("training_seed", "seed")``). Only runs present in
    every task are kept, so the matrix is whole (rliable's bootstrap needs one); rows
    without the metric (None) are left out. Shape (0, tasks) if no run is in every task.
    """
    cells: dict[tuple, dict[tuple, float]] = {}
    for row in rows:
        if row.get(metric) is not None:
            key = tuple(row[c] for c in task)
            cells.setdefault(key, {})[tuple(row[c] for c in run)] = float(row[metric])
    tasks = list(cells)
    shared = set.intersection(*(set(runs) for runs in cells.values())) if cells else set()
    matrix = np.array([[cells[t][r] for t in tasks] for r in sorted(shared)], dtype=float)
    return matrix.reshape(len(shared), len(tasks)), tasks


def iqm_interval(
    scores: np.ndarray,
    reps: int = BOOTSTRAP_REPS,
    confidence: float = CONFIDENCE,
    seed: int = SEED,
) -> Estimate:
    """IQM of a (runs x tasks) matrix with its stratified-bootstrap percentile interval
    (rliable's ``get_interval_estimates`` with ``aggregate_iqm``), in the scores' unit."""
    with seeded(seed):
        point, interval = library.get_interval_estimates(
            {"scores": scores},
            lambda s: np.array([_iqm(s)]),
            reps=reps,
            confidence_interval_size=confidence,
        )
    return Estimate(float(point["scores"][0]), *map(float, interval["scores"][:, 0]))


def _oriented(scores: np.ndarray, lower_is_better: bool) -> np.ndarray:
    """The scores as rliable reads them, higher better: errors negated."""
    scores = np.asarray(scores, dtype=float)
    return -scores if lower_is_better else scores


def probability_of_improvement(x: np.ndarray, y: np.ndarray, lower_is_better: bool = True):
    """P(X better than Y) of two (runs x tasks) matrices over the same tasks, averaged over
    the tasks (rliable's ``probability_of_improvement``): P(X < Y) + P(X = Y) / 2 per task
    for errors (``lower_is_better``), P(X > Y) + P(X = Y) / 2 otherwise."""
    return _improvement(_oriented(x, lower_is_better), _oriented(y, lower_is_better))


def improvement_interval(
    x: np.ndarray,
    y: np.ndarray,
    lower_is_better: bool = True,
    reps: int = BOOTSTRAP_REPS,
    confidence: float = CONFIDENCE,
    seed: int = SEED,
) -> Estimate:
    """:func:`probability_of_improvement` with its bootstrap interval, X's and Y's runs
    resampled independently within each task."""
    pair = [_oriented(x, lower_is_better), _oriented(y, lower_is_better)]
    with seeded(seed):
        point, interval = library.get_interval_estimates(
            {"pair": pair},
            lambda a, b: np.array([_improvement(a, b)]),
            reps=reps,
            confidence_interval_size=confidence,
        )
    return Estimate(float(point["pair"][0]), *map(float, interval["pair"][:, 0]))


def performance_profile(
    scores: np.ndarray,
    taus: np.ndarray,
    lower_is_better: bool = True,
    reps: int = BOOTSTRAP_REPS,
    confidence: float = CONFIDENCE,
    seed: int = SEED,
) -> tuple[np.ndarray, np.ndarray]:
    """rliable's ``create_performance_profile`` of a (runs x tasks) matrix: per threshold
    tau the fraction of all runs better than tau (score < tau for errors), and its pointwise
    bootstrap band, shape (2, len(taus)) (low, high)."""
    taus = np.asarray(taus, dtype=float)
    with seeded(seed):
        profiles, bands = library.create_performance_profile(
            {"scores": _oriented(scores, lower_is_better)},
            -taus if lower_is_better else taus,
            reps=reps,
            confidence_interval_size=confidence,
        )
    return np.asarray(profiles["scores"], dtype=float), np.asarray(bands["scores"], dtype=float)
