"""The regression cases: short, seeded runs of the classical controllers, and how to run one.

``python -m tests.golden.regenerate`` rewrites ``classical.json`` from these cases; the
test ``tests/test_classical_golden.py`` recomputes them and compares with per-quantity tolerances.
"""

from __future__ import annotations

from analysis.metrics import TRACKING_METRICS, compute_metrics
from controllers import registry
from plant.interface import PlantConfig
from plant.params import ModelParams
from plant.terrain import Terrain
from sim.references import Lemniscate, Square
from sim.runner import run_episode

#: name -> (controller, reference, terrain preset, beta scale, duration s, seed)
CASES = {
    f"{ctrl}_{ref}_{terrain}": (ctrl, ref, terrain, scale, 40.0, 3)
    for ctrl in ("pi", "smc", "nmpc")
    for ref, terrain, scale in (
        ("lemniscate", "flat", 1.0),
        ("square", "flat", 1.0),
        ("lemniscate", "mud", 1.25),
    )
}

#: Metrics under regression (timings are machine-dependent and excluded).
CHECKED = (*TRACKING_METRICS, "solver_failures")

REFERENCES = {"lemniscate": Lemniscate, "square": Square}


def run_case(name: str) -> dict:
    """Metrics of one case, restricted to :data:`CHECKED`."""
    ctrl, ref, terrain, scale, duration, seed = CASES[name]
    config = PlantConfig(params=ModelParams().scaled(scale), terrain=Terrain.from_preset(terrain))
    trace = run_episode(registry.make(ctrl), REFERENCES[ref](), config, seed, duration)
    row = compute_metrics(trace)
    return {key: row[key] for key in CHECKED}
