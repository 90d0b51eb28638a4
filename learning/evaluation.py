"""Tracking evaluation of agents, during training and after it.

Every number comes from :func:`sim.runner.run_episode` (the loop of all metrics) with
the agent behind :class:`learning.controller.LearnedController`, on the nominal lemniscate
(A = 4 m, 168 s) and the nominal square (5 m, 0.6 m/s, 333.3 s), nominal plant, flat ground,
the EKF in the loop. The metric is the position RMSE after the 10-s settle time
(``pos_rmse`` of :func:`analysis.metrics.compute_metrics`, m).

:class:`TrackingEvalCallback` is an SB3 ``BaseCallback`` that uses only
``model.num_timesteps``, ``model.predict``, ``model.save`` (and the ``logger`` SB3 hands
every callback), so it serves any agent of :mod:`learning.algorithms`, recurrent or not.
"""

from __future__ import annotations

import csv
import math
import time
from pathlib import Path

from stable_baselines3.common.callbacks import BaseCallback

from analysis.metrics import compute_metrics
from learning.config import TrainSettings
from learning.controller import LearnedController
from plant.interface import PlantConfig
from sim.references import Lemniscate, Square
from sim.runner import run_episode

SCENARIOS = ("lemniscate", "square")


def nominal_references() -> dict:
    """The nominal evaluation references by scenario name."""
    return {"lemniscate": Lemniscate(), "square": Square()}


def evaluate(
    controller, seeds, durations: dict[str, float], plant_config: PlantConfig | None = None
) -> dict[str, list[float]]:
    """Position RMSE (m, after 10 s) per seed on each nominal scenario.

    Parameters
    ----------
    controller : Controller
    seeds : iterable of int
    durations : dict
        Run length (s) per scenario name of :data:`SCENARIOS`.
    plant_config : PlantConfig, optional
        Default: nominal plant, flat ground, EKF.

    Returns
    -------
    dict
        ``{scenario: [pos_rmse for each seed]}``.
    """
    plant_config = plant_config or PlantConfig()
    references = nominal_references()

    def pos_rmse(name: str, seed) -> float:
        trace = run_episode(controller, references[name], plant_config, int(seed), durations[name])
        return float(compute_metrics(trace)["pos_rmse"])

    return {name: [pos_rmse(name, seed) for seed in seeds] for name in SCENARIOS}


def score(results: dict[str, list[float]], settings: TrainSettings) -> float:
    """max over seeds and scenarios of pos_rmse / target (<= 1 meets every target)."""
    worst_l = max(results["lemniscate"]) / settings.target_lemniscate
    worst_s = max(results["square"]) / settings.target_square
    value = max(worst_l, worst_s)
    return value if math.isfinite(value) else math.inf


def durations(settings: TrainSettings) -> dict[str, float]:
    """The evaluation run lengths of ``settings`` by scenario."""
    return {"lemniscate": settings.lemniscate_duration, "square": settings.square_duration}


class TrackingEvalCallback(BaseCallback):
    """Evaluate tracking every ``settings.eval_freq`` steps, keep the best checkpoint.

    Each evaluation runs ``settings.eval_seeds`` on both scenarios, logs
    ``eval/<scenario>_pos_rmse`` (worst seed) and ``eval/score`` (:func:`score`), appends a
    row to ``history_csv``, saves the model to ``last_path`` and, when the score improves,
    to ``best_path``. ``on_checkpoint(callback)`` is called after each save (the trainer
    records resumable state there). A final evaluation runs when training ends.

    Parameters
    ----------
    observation : ObservationConfig
        The layout the agent is trained on.
    settings : TrainSettings
    best_path, last_path, history_csv : path-like
    name : str
        Controller name in the traces.
    best_score : float
        Score to beat (``inf`` for a new run; the saved best when resuming).
    on_checkpoint : callable, optional
    wall_offset : float
        Training wall time (s) before this callback started (resumed runs); each row's
        ``wall_s`` is that plus the time since training started.
    """

    def __init__(
        self,
        observation,
        settings: TrainSettings,
        best_path,
        last_path,
        history_csv,
        name: str = "agent",
        best_score: float = math.inf,
        on_checkpoint=None,
        wall_offset: float = 0.0,
    ):
        super().__init__(verbose=0)
        self.observation, self.settings, self.name = observation, settings, name
        self.best_path, self.last_path = Path(best_path), Path(last_path)
        self.history_csv = Path(history_csv)
        self.best_score, self.on_checkpoint = best_score, on_checkpoint
        self._last_eval = None
        self.last_row: dict | None = None
        self.wall_offset = wall_offset

    def _on_training_start(self) -> None:
        self._last_eval = self.model.num_timesteps
        self._tic = time.perf_counter()

    def _on_step(self) -> bool:
        if self.model.num_timesteps - self._last_eval >= self.settings.eval_freq:
            self.run_evaluation()
        return True

    def _on_training_end(self) -> None:
        if self.model.num_timesteps != self._last_eval:
            self.run_evaluation()

    def run_evaluation(self) -> dict:
        """Evaluate now, log, save last/best; returns the history row."""
        self._last_eval = self.model.num_timesteps
        wall = self.wall_offset + time.perf_counter() - self._tic
        controller = LearnedController(self.model, self.observation, name=self.name)
        results = evaluate(controller, self.settings.eval_seeds, durations(self.settings))
        value = score(results, self.settings)
        row = {"steps": self.model.num_timesteps, "wall_s": wall, "score": value}
        row.update({f"{k}_pos_rmse": max(v) for k, v in results.items()})
        for key, val in row.items():
            if key not in ("steps", "wall_s"):
                self.logger.record(f"eval/{key}", val)
        self.model.save(str(self.last_path))
        if value < self.best_score:
            self.best_score = value
            self.model.save(str(self.best_path))
        row["best_score"] = self.best_score
        self.last_row = row
        self._append(row)
        if self.on_checkpoint is not None:
            self.on_checkpoint(self)
        return row

    def _append(self, row: dict) -> None:
        new = not self.history_csv.exists()
        with self.history_csv.open("a", newline="") as file:
            writer = csv.DictWriter(file, fieldnames=list(row))
            if new:
                writer.writeheader()
            writer.writerow({k: f"{v:.6g}" if isinstance(v, float) else v for k, v in row.items()})
