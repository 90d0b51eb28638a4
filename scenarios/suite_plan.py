"""The experiment suite's tests as plain, picklable run specifications.

A :class:`Variant` fixes everything but the controller and the seed: reference, terrain,
true parameter scale, estimator and duration. A test is a list of variants:

- ``lemniscate``, ``square``, ``mine``: nominal tracking (Alcayaga et al. 2025, Sec. 7.4-7.6,
  Tables 4-6);
- ``unseen``: nominal tracking of a waypoint path no training draws (:data:`UNSEEN_PATH`,
  an open zigzag with turns of 60-150 deg at 0.3 m/s, as the mine route runs);
- ``terrain``: flat ground turning into low-friction uneven ground and then mud at
  t = 100.6 s and 680.4 s on the lemniscate, 12.6 s and 12.8 s on the square
  (Alcayaga et al. 2025, Sec. 7.7);
- ``params``: the true b1 and b2 at 0.5, 1, 1.25 and 2 times nominal, and b4
  and b6 (the speed loops' gains) at -30 % and +30 %, each change alone. The paper (7.8)
  raises b1, b2 from +0 % to +25 % in 5 % steps, which barely moves any controller; its
  end points are kept, its steps between are not;
- ``oracle``: lemniscate and square with the true state instead of the EKF estimate, to
  measure what partial observability costs each controller;
- ``memory``: the study's question, MLP against LSTM agents where memory should help:
  lemniscate and square on slippery uneven ground with b1 and b2 at +25 %;
- ``randomization``: the memory and terrain variants again with the flat-trained version
  of each learned agent (``td3_flat``), to set against the randomized agents' runs of the
  ``memory`` and ``terrain`` tests;
- ``robustness``: the lemniscate under one mid level of each disturbance a real robot
  meets (:data:`SUITE_LEVELS`; :mod:`plant.disturbances`, docs/robustness.md);
  ``python -m scenarios.robustness`` sweeps their levels (:data:`SWEEP_LEVELS`).

A learned agent in the tests of :data:`TRAINING_SEED_TESTS` runs as each of its training
seeds (``td3``, ``td3_seed1``, ``td3_seed2``), so their tables can be read over training
seeds as well as over evaluation seeds (:func:`controllers_for`).

``--quick`` keeps every test but shortens the runs (and moves the transitions into them)
so that the whole suite fits in CI.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from controllers import registry
from controllers.agents import line_seeds, training_line
from plant.disturbances import Disturbances, slip_step_terrain
from plant.files import terrain_from_mapping
from plant.interface import PlantConfig
from plant.params import ModelParams
from plant.terrain import Terrain
from scenarios.experiment import Experiment
from scenarios.mine_map import clearance_scorer, shipped_map
from sim.references import Lemniscate, Square, WaypointPath

#: The ``unseen`` test's waypoints (x, y in m) and their speed (m/s).
UNSEEN_PATH = Path(__file__).parent / "data" / "unseen_zigzag.csv"
UNSEEN_SPEED = 0.3

#: The params test's factors on the true b1, b2 and (with b1, b2 nominal) on b4, b6.
BETA_SCALES = (0.5, 1.0, 1.25, 2.0)
B46_SCALES = (0.7, 1.3)
QUICK_BETA_SCALES = (1.0, 1.25, 2.0)
QUICK_B46_SCALES = (0.7,)
#: Tests whose learned agents run as every training seed (registry versions seed1, seed2).
TRAINING_SEED_TESTS = ("lemniscate", "square", "terrain", "memory")
#: The two ground types the robot meets in the terrain test, in order.
TRANSITION_PRESETS = ("slippery_uneven", "mud")
#: When the fix outage and the slip step of the robustness runs start, s: at the settle
#: time, where pos_rmse starts counting.
DISTURBANCE_START = 10.0
#: Each disturbance's swept levels, the nominal plant first (:func:`disturbance_levels`).
#: latency s; track_gain (left track); input_noise sigma_v m/s (sigma_omega = 2 sigma_v
#: rad/s, the input limits' ratio); fix_outage length s; sensor_scale; slip_step level
#: (slip ratio of a step from flat ground); input_bias v m/s (omega bias = v bias rad/s);
#: heading_drift rad/s.
SWEEP_LEVELS: dict[str, tuple[float, ...]] = {
    "latency": (0.0, 0.1, 0.2, 0.3, 0.5),
    "track_gain": (1.0, 0.9, 0.8, 0.65, 0.5),
    "input_noise": (0.0, 0.05, 0.1, 0.2, 0.3),
    "fix_outage": (0.0, 5.0, 10.0, 20.0, 30.0),
    "sensor_scale": (1.0, 1.5, 2.0, 3.0, 4.0),
    "slip_step": (0.0, 0.1, 0.2, 0.35, 0.5),
}
#: The suite's robustness test: one mid level of each disturbance.
SUITE_LEVELS: dict[str, float] = {
    "latency": 0.2,
    "track_gain": 0.75,
    "input_bias": 0.05,
    "input_noise": 0.1,
    "fix_outage": 10.0,
    "heading_drift": 0.005,
    "sensor_scale": 2.0,
    "slip_step": 0.2,
}


@dataclass(frozen=True)
class Variant:
    """One scenario variant of a test (all fields plain values, so it pickles and hashes).

    reference : "lemniscate" | "square" | "mine" | "unseen"
    duration : run length, s
    transitions : ((t_s, preset), ...) terrain changes from flat ground
    beta_scale : factor on the true b1 and b2
    b46_scale : factor on the true b4 and b6
    estimator : "ekf" | "oracle"
    ground : JSON text of a terrain file's content (see :mod:`plant.files`) for the
        ground without transitions, or "" for flat ground
    disturbances : ((field, value), ...) of :class:`plant.disturbances.Disturbances`
    slip_step : (t_s, slip level or preset) a switch of the ground, or ()
    """

    test: str
    name: str
    reference: str
    duration: float
    transitions: tuple = ()
    beta_scale: float = 1.0
    estimator: str = "ekf"
    ground: str = ""
    b46_scale: float = 1.0
    disturbances: tuple = ()
    slip_step: tuple = ()

    def labels(self) -> dict:
        """Constant columns for this variant's metric rows."""
        return {
            "test": self.test,
            "variant": self.name,
            "beta_scale": self.beta_scale,
            "b46_scale": self.b46_scale,
            "estimator": self.estimator,
        }

    def make_reference(self):
        if self.reference == "lemniscate":
            return Lemniscate(duration=self.duration)
        if self.reference == "square":
            return Square()
        if self.reference == "unseen":
            return unseen_reference()
        return shipped_map().mine_reference()

    def make_plant(self) -> PlantConfig:
        if self.transitions:
            times, names = zip(*self.transitions, strict=True)
            terrain = Terrain.transitions(times, names)
        elif self.ground:
            terrain = terrain_from_mapping(json.loads(self.ground))
        else:
            terrain = Terrain.from_preset("flat")
        if self.slip_step:
            terrain = slip_step_terrain(terrain, *self.slip_step)
        params = ModelParams().scaled(self.beta_scale)
        if self.b46_scale != 1.0:
            params = params.scaled_b46(self.b46_scale)
        return PlantConfig(
            params=params,
            terrain=terrain,
            estimator=self.estimator,
            disturbances=Disturbances(**dict(self.disturbances)),
        )

    def experiment(self, seed: int) -> Experiment:
        """This variant as the :class:`~scenarios.experiment.Experiment` of one seed's run,
        named ``test/variant``; mine runs are scored for tunnel clearance too."""
        mine = self.reference == "mine"
        return Experiment(
            name=f"{self.test}/{self.name}",
            reference=self.make_reference(),
            plant=self.make_plant(),
            seeds=(seed,),
            duration=self.duration,
            extra_metrics=clearance_scorer(shipped_map()) if mine else None,
            labels=self.labels(),
        )

    def as_dict(self) -> dict:
        return asdict(self)


def unseen_reference() -> WaypointPath:
    """The ``unseen`` test's reference: :data:`UNSEEN_PATH` at :data:`UNSEEN_SPEED`."""
    return WaypointPath.from_csv(UNSEEN_PATH, speed=UNSEEN_SPEED, name="unseen")


def _durations(quick: bool) -> dict:
    if quick:
        return {
            "lemniscate": 30.0,
            "square": 30.0,
            "mine": 40.0,
            "unseen": 40.0,
            "terrain_lemniscate": 30.0,
            "terrain_square": 30.0,
        }
    square = Square().duration
    return {
        "lemniscate": Lemniscate().duration,
        "square": square,
        "mine": shipped_map().mine_reference().duration,
        "unseen": unseen_reference().duration,
        "terrain_lemniscate": 800.0,
        "terrain_square": square,
    }


#: The tests on default (flat) ground, which ``--terrain FILE`` replaces.
DEFAULT_GROUND_TESTS = ("lemniscate", "square", "mine", "unseen", "params", "oracle")


def build_tests(quick: bool = False, ground: str = "") -> dict[str, list[Variant]]:
    """Every test of the suite, by name, as lists of variants; ``ground`` (a terrain file's
    content as JSON text) replaces the flat ground of :data:`DEFAULT_GROUND_TESTS`."""
    tests = _tests(quick)
    if ground:
        for name in DEFAULT_GROUND_TESTS:
            tests[name] = [replace(v, ground=ground) for v in tests[name]]
    return tests


def _tests(quick: bool) -> dict[str, list[Variant]]:
    d = _durations(quick)
    lem_times = (12.6, 20.0) if quick else (100.6, 680.4)
    sq_times = (12.6, 12.8)
    terrain = [
        Variant(
            "terrain",
            "lemniscate",
            "lemniscate",
            d["terrain_lemniscate"],
            tuple(zip(lem_times, TRANSITION_PRESETS, strict=True)),
        ),
        Variant(
            "terrain",
            "square",
            "square",
            d["terrain_square"],
            tuple(zip(sq_times, TRANSITION_PRESETS, strict=True)),
        ),
    ]
    return {
        "lemniscate": [Variant("lemniscate", "nominal", "lemniscate", d["lemniscate"])],
        "square": [Variant("square", "nominal", "square", d["square"])],
        "mine": [Variant("mine", "nominal", "mine", d["mine"])],
        "unseen": [Variant("unseen", "nominal", "unseen", d["unseen"])],
        "terrain": terrain,
        "params": _params(d, quick),
        "oracle": [
            Variant("oracle", ref, ref, d[ref], estimator="oracle")
            for ref in ("lemniscate", "square")
        ],
        "memory": _memory(d),
        "randomization": [
            replace(v, test="randomization", name=f"{v.test}_{v.name}")
            for v in (*_memory(d), *terrain)
        ],
        "robustness": [
            disturbed_variant("robustness", "lemniscate", d["lemniscate"], name, level)
            for name, level in SUITE_LEVELS.items()
        ],
    }


def disturbance_levels(disturbance: str, level: float) -> tuple[tuple, tuple]:
    """The ``(disturbances, slip_step)`` fields of a :class:`Variant` for one level of one
    disturbance (:data:`SWEEP_LEVELS` gives their meaning); the nominal level gives
    ``((), ())``."""
    level = float(level)
    pairs = {
        "latency": ("latency", level),
        "track_gain": ("track_gain", level),
        "input_bias": ("input_bias", (level, level)),
        "input_noise": ("input_noise", (level, 2.0 * level)),
        "fix_outage": ("fix_outage", (DISTURBANCE_START, level)),
        "heading_drift": ("heading_drift", level),
        "sensor_scale": ("sensor_scale", level),
    }
    if disturbance == "slip_step":
        return (), ((DISTURBANCE_START, level) if level else ())
    if disturbance not in pairs:
        raise ValueError(
            f"unknown disturbance {disturbance!r}; disturbances: {', '.join(SUITE_LEVELS)}"
        )
    field, value = pairs[disturbance]
    return ((field, value),) if Disturbances(**{field: value}).active else (), ()


def disturbed_variant(test: str, reference: str, duration: float, disturbance: str, level):
    """The variant ``<reference>_<disturbance><level>`` of ``test``."""
    disturbances, slip_step = disturbance_levels(disturbance, level)
    name = f"{reference}_{disturbance}{float(level):g}"
    return Variant(test, name, reference, duration, disturbances=disturbances, slip_step=slip_step)


def _memory(d: dict) -> list[Variant]:
    return [
        Variant("memory", ref, ref, d[ref], ((0.0, TRANSITION_PRESETS[0]),), 1.25)
        for ref in ("lemniscate", "square")
    ]


def _params(d: dict, quick: bool) -> list[Variant]:
    b12, b46 = (QUICK_BETA_SCALES, QUICK_B46_SCALES) if quick else (BETA_SCALES, B46_SCALES)
    refs = ("lemniscate", "square")
    return [
        *(Variant("params", f"{r}_b{s:.2f}", r, d[r], beta_scale=s) for r in refs for s in b12),
        *(Variant("params", f"{r}_b46x{s:.2f}", r, d[r], b46_scale=s) for r in refs for s in b46),
    ]


def controllers_for(test: str, names: list[str]) -> list[str]:
    """The controllers that run ``test`` for the suite's ``names``: in
    :data:`TRAINING_SEED_TESTS` the head of each training line (a study agent ``td3``, a
    fair-fight agent ``td3_paths``) with its other training seeds after it
    (:func:`controllers.agents.line_seeds`); in ``randomization`` only the study agents'
    flat-trained versions; else ``names``."""
    out = []
    for name in names:
        if test == "randomization":
            out += [registry.version(name, "flat")] if name in registry.AGENTS else []
        elif test in TRAINING_SEED_TESTS and training_line(name) == (name, 0):
            out += line_seeds(name)
        else:
            out.append(name)
    return list(dict.fromkeys(out))
