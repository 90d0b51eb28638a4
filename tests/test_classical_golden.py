"""Regression on metrics: the classical controllers' short seeded runs against golden values.

Tolerances are per quantity: the runs are deterministic, so on one machine they agree to
the last bit; across BLAS builds and CPUs the NMPC's iterates can differ in the last digits,
which the integral criteria accumulate. Regenerate with ``python -m tests.golden.regenerate``.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.golden.cases import CASES, run_case

GOLDEN = json.loads((Path(__file__).parent / "golden" / "classical.json").read_text())

#: relative tolerance per metric prefix; solver_failures must match exactly.
RTOL = {"pos": 1e-3, "psi": 1e-3, "v_": 2e-3, "tv": 2e-3}


def _rtol(metric: str) -> float:
    return next(tol for prefix, tol in RTOL.items() if metric.startswith(prefix))


def _largest_difference(actual: dict, expected: dict) -> tuple[str, float, float, float]:
    worst = ("", 0.0, 0.0, 0.0)
    for key, want in expected.items():
        if key == "solver_failures":
            continue
        rel = abs(actual[key] - want) / max(abs(want), 1e-12)
        if rel / _rtol(key) > worst[3]:
            worst = (key, actual[key], want, rel / _rtol(key))
    return worst


def test_golden_file_covers_every_case():
    assert sorted(GOLDEN) == sorted(CASES)


@pytest.mark.parametrize("name", sorted(CASES))
def test_metrics_match_golden(name):
    actual, expected = run_case(name), GOLDEN[name]
    assert actual["solver_failures"] == expected["solver_failures"]
    key, got, want, ratio = _largest_difference(actual, expected)
    assert ratio <= 1.0, (
        f"{name}: largest difference in {key}: got {got!r}, golden {want!r} "
        f"({ratio:.1f}x its tolerance rtol={_rtol(key)})"
    )
