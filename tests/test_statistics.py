"""The rliable statistics: the IQM against a hand computation and our table's, the
probability of improvement in closed form and against a count over pairs, the stratified
bootstrap's reproducibility, the performance profile against a count over runs."""

import math

import numpy as np
import pytest

from analysis import statistics, tables
from analysis.plots import plot_performance_profiles
from analysis.statistics import (
    improvement_interval,
    iqm,
    iqm_interval,
    performance_profile,
    probability_of_improvement,
    score_matrix,
)

REPS = 300  # enough to test the plumbing and keep the fast tier fast


def iqm_by_hand(values) -> float:
    """Sort, drop floor(n / 4) values at each end, average the rest."""
    x = sorted(np.ravel(values))
    cut = len(x) // 4
    return sum(x[cut : len(x) - cut]) / (len(x) - 2 * cut)


@pytest.mark.parametrize("n", [4, 8, 13, 30])
def test_iqm_is_the_trimmed_mean_and_the_tables_agree(n):
    values = np.random.default_rng(n).lognormal(size=n)
    assert iqm(values) == pytest.approx(iqm_by_hand(values), rel=1e-12)
    assert tables.interquartile_mean(values) == iqm(values)


def test_iqm_of_a_matrix_pools_runs_and_tasks_and_is_nan_when_empty():
    scores = np.array([[1.0, 10.0], [2.0, 20.0], [3.0, 30.0], [4.0, 40.0]])
    assert iqm(scores) == pytest.approx(np.mean([3.0, 4.0, 10.0, 20.0]))  # middle 4 of 8
    assert math.isnan(iqm([])) and math.isnan(tables.interquartile_mean([]))


def improvement_by_pairs(x, y) -> float:
    """P(X < Y) + P(X = Y) / 2 per task by counting every pair, averaged over the tasks."""
    per_task = []
    for task in range(x.shape[1]):
        wins = sum(1.0 if a < b else 0.5 if a == b else 0.0 for a in x[:, task] for b in y[:, task])
        per_task.append(wins / (x.shape[0] * y.shape[0]))
    return float(np.mean(per_task))


def test_probability_of_improvement_in_closed_form():
    low = np.array([[0.1, 0.2], [0.15, 0.25], [0.12, 0.22]])
    high = low + 1.0  # every error of ``high`` above every one of ``low``
    assert probability_of_improvement(low, high) == 1.0  # errors: lower is better
    assert probability_of_improvement(high, low) == 0.0
    assert probability_of_improvement(low, high, lower_is_better=False) == 0.0
    assert probability_of_improvement(low, low) == 0.5


def test_probability_of_improvement_counts_pairs_with_ties_halved():
    rng = np.random.default_rng(3)
    x = rng.integers(0, 5, size=(6, 2)).astype(float)  # small integers: many ties
    y = rng.integers(0, 5, size=(9, 2)).astype(float)
    got = probability_of_improvement(x, y)
    assert got == pytest.approx(improvement_by_pairs(x, y), rel=1e-12)
    assert probability_of_improvement(y, x) == pytest.approx(1.0 - got, rel=1e-12)


def test_improvement_interval_of_disjoint_samples_is_one():
    rng = np.random.default_rng(4)
    x, y = rng.uniform(0, 1, (5, 2)), rng.uniform(2, 3, (7, 2))
    assert improvement_interval(x, y, reps=100) == statistics.Estimate(1.0, 1.0, 1.0)


def test_iqm_interval_is_seeded_reproducible_and_leaves_the_global_stream_alone():
    scores = np.random.default_rng(5).lognormal(size=(12, 2))
    np.random.seed(123)  # noqa: NPY002
    before = np.random.get_state()[1].copy()  # noqa: NPY002
    first = iqm_interval(scores, reps=REPS, seed=7)
    assert np.array_equal(np.random.get_state()[1], before)  # noqa: NPY002
    assert iqm_interval(scores, reps=REPS, seed=7) == first
    assert iqm_interval(scores, reps=REPS, seed=8) != first
    assert first.point == pytest.approx(iqm(scores))
    assert first.low < first.point < first.high


def test_the_bootstrap_is_stratified_by_task():
    """Each task's runs all score alike: resampling runs within a task changes nothing, so
    the interval is the point (2, the IQM of n ones and n threes); resampling across tasks
    would mix them."""
    scores = np.column_stack([np.ones(8), np.full(8, 3.0)])
    assert iqm_interval(scores, reps=REPS) == statistics.Estimate(2.0, 2.0, 2.0)


def test_performance_profile_counts_the_runs_below_each_threshold():
    scores = np.random.default_rng(6).uniform(0.0, 1.0, size=(10, 2))
    taus = np.linspace(0.0, 1.0, 11)
    profile, band = performance_profile(scores, taus, reps=REPS)
    by_count = [sum(e < tau for e in scores.ravel()) / scores.size for tau in taus]
    np.testing.assert_allclose(profile, by_count, rtol=0, atol=1e-12)
    assert band.shape == (2, taus.size)
    assert np.all(band[0] <= profile + 1e-12) and np.all(profile <= band[1] + 1e-12)
    again, band_again = performance_profile(scores, taus, reps=REPS)
    assert np.array_equal(band, band_again)


def test_score_matrix_keeps_the_runs_every_task_has():
    rows = [
        {"test": t, "training_seed": s, "seed": e, "pos_rmse": 10 * i + s + 0.1 * e}
        for i, t in enumerate(("lemniscate", "square"))
        for s in (0, 1)
        for e in (0, 1)
    ]
    rows.append({"test": "square", "training_seed": 2, "seed": 0, "pos_rmse": 99.0})
    rows.append({"test": "square", "training_seed": 0, "seed": 2, "pos_rmse": None})
    matrix, tasks = score_matrix(rows, ("test",), ("training_seed", "seed"), "pos_rmse")
    assert tasks == [("lemniscate",), ("square",)]
    np.testing.assert_allclose(matrix, [[0.0, 10.0], [0.1, 10.1], [1.0, 11.0], [1.1, 11.1]])
    empty, _ = score_matrix([], ("test",), ("seed",), "pos_rmse")
    assert empty.shape == (0, 0)


def test_plot_performance_profiles_writes_a_figure(tmp_path):
    taus = np.linspace(0.0, 1.0, 5)
    curves = {"pi": (taus, np.vstack([taus * 0.9, taus]))}
    path = plot_performance_profiles(curves, taus, tmp_path / "profile.png", "pos_rmse (m)")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("shape", [(5, 2), (15, 4), (7, 1)])
def test_our_iqm_and_improvement_are_rliable_s_own(shape):
    """The fast IQM and probability of improvement that the bootstraps call equal rliable's
    ``aggregate_iqm`` and ``probability_of_improvement`` (scipy's trim_mean and
    mannwhitneyu), ties included: the intervals are rliable's, only faster."""
    from rliable import metrics

    rng = np.random.default_rng(sum(shape))
    x = np.round(rng.normal(size=shape), 1)  # rounded: ties within and across samples
    y = np.round(rng.normal(0.3, 1.0, size=(shape[0] + 2, shape[1])), 1)
    assert statistics._iqm(x) == pytest.approx(float(metrics.aggregate_iqm(x)), abs=1e-15)
    want = float(metrics.probability_of_improvement(x, y))
    assert statistics._improvement(x, y) == pytest.approx(want, abs=1e-15)
    assert iqm_interval(x, reps=50) == iqm_interval(x, reps=50)
