"""Tracking evaluation of agents, during training and after it.

Every number comes from :func:`sim.runner.run_episode` (the loop of all metrics) with
the agent behind :class:`learning.deploy.controller.LearnedController`, on the nominal lemniscate
(A = 4 m, 168 s) and the nominal square (5 m, 0.6 m/s, 333.3 s), nominal plant, flat ground,
the EKF in the loop; a run config's ``train.eval_conditions`` adds the ``memory`` ground to
the periodic evaluations (:func:`condition_plant`). The metric is the position RMSE
after the 10-s settle time (``pos_rmse`` of :func:`analysis.metrics.compute_metrics`, m);
:func:`evaluate_metrics` returns any of that function's metrics (e.g. ``tvu``, the inputs'
total variation).

Action modes: every agent is evaluated on its mean action (``deterministic=True``); a
stochastic agent (``AgentSpec.stochastic``: PPO, SAC and their LSTM versions) also on
actions sampled from its policy, as it acts while training (:func:`evaluate_action_modes`).

:class:`TrackingEvalCallback` is an SB3 ``BaseCallback`` that uses only
``model.num_timesteps``, ``model.predict``, ``model.save``, the ``infos`` of the step (the
Monitor's episode returns) and the ``logger`` SB3 hands every callback, so it serves any
agent of :mod:`learning.algos.table`, recurrent or not.

Command line: ``python -m learning.evaluation CHECKPOINT [--seeds 0 1 2 3 4]
[--duration S] [--trust]`` prints pos_rmse and TVu per scenario in each action mode of the
agent (``--trust`` silences the notice for a checkpoint outside the shipped agents).
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from tqdm import tqdm

from analysis.metrics import compute_metrics
from learning.algos.table import get_spec
from learning.config import TrainSettings
from learning.deploy.controller import CheckpointError, LearnedController
from learning.deploy.integrity import TRUST_HELP, TRUST_OPTION
from plant.interface import PlantConfig
from plant.params import ModelParams
from plant.terrain import Terrain
from sim.references import Lemniscate, Square
from sim.runner import run_episode

SCENARIOS = ("lemniscate", "square")


def condition_plant(condition: str) -> PlantConfig:
    """The plant of an evaluation ground (:data:`learning.config.EVAL_CONDITIONS`):
    ``nominal``, the default :class:`PlantConfig`; ``memory``, the suite's memory test,
    slippery uneven ground from t = 0 with the true b1, b2 at 1.25 times the nominal (the
    EKF and the controllers keep the nominal model)."""
    if condition == "nominal":
        return PlantConfig()
    if condition == "memory":
        terrain = Terrain.transitions((0.0,), ("slippery_uneven",))
        return PlantConfig(params=ModelParams().scaled(1.25), terrain=terrain)
    raise ValueError(f"unknown evaluation condition {condition!r}")


def nominal_references() -> dict:
    """The nominal evaluation references by scenario name."""
    return {"lemniscate": Lemniscate(), "square": Square()}


def evaluate_metrics(
    controller,
    seeds,
    durations: dict[str, float],
    plant_config: PlantConfig | None = None,
    metrics=("pos_rmse",),
    progress: str = "",
) -> dict[str, dict[str, list[float]]]:
    """Metrics of :func:`analysis.metrics.compute_metrics` per seed on each nominal scenario.

    Parameters
    ----------
    controller : Controller
    seeds : iterable of int
    durations : dict
        Run length (s) per scenario name of :data:`SCENARIOS`.
    plant_config : PlantConfig, optional
        Default: nominal plant, flat ground, EKF.
    metrics : sequence of str
        Keys of ``compute_metrics`` (``pos_rmse`` in m, ``tvu`` in the inputs' units, ...).
    progress : str
        If given, a progress bar (tqdm, on stderr) of the runs with this label.

    Returns
    -------
    dict
        ``{scenario: {metric: [value for each seed]}}``.
    """
    plant_config = plant_config or PlantConfig()
    references = nominal_references()
    seeds = [int(seed) for seed in seeds]
    bar = tqdm(total=len(SCENARIOS) * len(seeds), desc=progress, unit="run", disable=not progress)
    results = {}
    with bar:
        for name in SCENARIOS:
            rows = []
            for seed in seeds:
                bar.set_postfix_str(f"{name} seed {seed}")
                trace = run_episode(
                    controller, references[name], plant_config, seed, durations[name]
                )
                rows.append(compute_metrics(trace))
                bar.update()
            results[name] = {metric: [float(row[metric]) for row in rows] for metric in metrics}
    return results


def evaluate(
    controller, seeds, durations: dict[str, float], plant_config: PlantConfig | None = None
) -> dict[str, list[float]]:
    """Position RMSE (m, after 10 s) per seed on each nominal scenario:
    ``{scenario: [pos_rmse for each seed]}`` (see :func:`evaluate_metrics`)."""
    results = evaluate_metrics(controller, seeds, durations, plant_config)
    return {name: values["pos_rmse"] for name, values in results.items()}


def action_modes(agent: str) -> dict[str, bool]:
    """``{mode: deterministic}``: "mean" for every agent, "sampled" for stochastic ones."""
    return {"mean": True, "sampled": False} if get_spec(agent).stochastic else {"mean": True}


def evaluate_action_modes(
    checkpoint,
    seeds,
    durations: dict[str, float],
    metrics=("pos_rmse", "tvu"),
    trust=False,
    progress: str = "",
) -> dict[str, dict[str, dict[str, list[float]]]]:
    """:func:`evaluate_metrics` of a checkpoint in each of its :func:`action_modes`:
    ``{mode: {scenario: {metric: [value for each seed]}}}``; ``trust`` as in
    :meth:`LearnedController.from_checkpoint`; ``progress``, if given, labels a progress
    bar per mode (``"<progress>, <mode> action"``)."""
    controller = LearnedController.from_checkpoint(checkpoint, trust=trust)
    results = {}
    for mode, deterministic in action_modes(controller.agent).items():
        controller.deterministic = deterministic
        label = f"{progress}, {mode} action" if progress else ""
        results[mode] = evaluate_metrics(
            controller, seeds, durations, metrics=metrics, progress=label
        )
    return results


def mean_score(scores: dict[str, float]) -> float:
    """The checkpoint score over evaluation grounds: the mean of each ground's
    :func:`score`, ``{condition: score}``; inf if any is."""
    value = sum(scores.values()) / len(scores)
    return value if math.isfinite(value) else math.inf


def score(results: dict[str, list[float]], settings: TrainSettings) -> float:
    """The tracking score that picks the best checkpoint (``score`` and ``best_score`` in
    ``evaluations.csv``, ``best_score`` in ``manifest.json``), dimensionless::

        score = max( max_seeds pos_rmse_lemniscate / target_lemniscate,
                     max_seeds pos_rmse_square / target_square )

    with pos_rmse in m (after the 10-s settle time) and the targets of ``settings`` in m
    (0.15 and 0.30 by default): <= 1 meets every target, 2 is twice the target somewhere.
    Lower is better; inf if a run diverged. The tuner (:mod:`learning.training.tune`)
    minimises the worst pos_rmse itself, in m, not this ratio."""
    worst_l = max(results["lemniscate"]) / settings.target_lemniscate
    worst_s = max(results["square"]) / settings.target_square
    value = max(worst_l, worst_s)
    return value if math.isfinite(value) else math.inf


def durations(settings: TrainSettings) -> dict[str, float]:
    """The evaluation run lengths of ``settings`` by scenario."""
    return {"lemniscate": settings.lemniscate_duration, "square": settings.square_duration}


class TrackingEvalCallback(BaseCallback):
    """Evaluate tracking every ``settings.eval_freq`` steps, keep the best checkpoint.

    Each evaluation runs ``settings.eval_seeds`` on both scenarios (mean action) on each
    ground of ``settings.eval_conditions``, logs ``eval/<scenario>_pos_rmse`` (worst seed;
    ``eval/memory_<scenario>_pos_rmse`` on the memory ground) and ``eval/score`` (the
    :func:`mean_score` of the grounds' :func:`score`), appends a
    row to ``history_csv``, saves the model to ``last_path`` and, when the score improves,
    to ``best_path``. A row holds the environment steps, the training ``episodes``
    completed so far (counted from the Monitor's episode ends), the training wall time, the
    ``mean_episode_reward`` of the episodes completed since the previous row (nan if none:
    the learning curve of the paper's Fig. 7) and the evaluation. ``on_checkpoint(callback)``
    is called after each save (the trainer records resumable state there). A final
    evaluation runs when training ends.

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
    episodes : int
        Training episodes completed before this callback started (resumed runs).
    residual : ResidualConfig, optional
        A residual agent's base and bound (``env.residual``): evaluated with its base NMPC.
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
        episodes: int = 0,
        residual=None,
    ):
        super().__init__(verbose=0)
        self.residual = residual
        self.observation, self.settings, self.name = observation, settings, name
        self.best_path, self.last_path = Path(best_path), Path(last_path)
        self.history_csv = Path(history_csv)
        self.best_score, self.on_checkpoint = best_score, on_checkpoint
        self._last_eval = None
        self.last_row: dict | None = None
        self.wall_offset = wall_offset
        self.episodes = episodes
        self._returns: list[float] = []

    def _on_training_start(self) -> None:
        self._last_eval = self.model.num_timesteps
        self._tic = time.perf_counter()

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", ()):
            if "episode" in info:  # the Monitor wrapper's summary of a finished episode
                self.episodes += 1
                self._returns.append(float(info["episode"]["r"]))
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
        controller = LearnedController(
            self.model, self.observation, name=self.name, residual=self.residual
        )
        scores, results = {}, {}
        for condition in self.settings.eval_conditions:
            plant = condition_plant(condition)
            results[condition] = evaluate(
                controller, self.settings.eval_seeds, durations(self.settings), plant
            )
            scores[condition] = score(results[condition], self.settings)
        value = mean_score(scores)
        mean_return = float(np.mean(self._returns)) if self._returns else math.nan
        self._returns = []
        row = {
            "steps": self.model.num_timesteps,
            "episodes": self.episodes,
            "wall_s": wall,
            "mean_episode_reward": mean_return,
            "score": value,
        }
        for condition, by_reference in results.items():
            prefix = "" if condition == "nominal" else f"{condition}_"
            row.update({f"{prefix}{k}_pos_rmse": max(v) for k, v in by_reference.items()})
        for key, val in row.items():
            if key not in ("steps", "episodes", "wall_s", "mean_episode_reward"):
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
        """Append ``row``; a file with other columns (an older run resumed) is rewritten
        with the union of the columns, old rows left empty in the new ones."""
        row = {k: f"{v:.6g}" if isinstance(v, float) else v for k, v in row.items()}
        fields, rows = list(row), []
        if self.history_csv.exists():
            with self.history_csv.open(newline="") as file:
                reader = csv.DictReader(file)
                old, rows = list(reader.fieldnames or []), list(reader)
            fields = old + [k for k in fields if k not in old]
            if fields == old:
                with self.history_csv.open("a", newline="") as file:
                    csv.DictWriter(file, fieldnames=fields).writerow(row)
                return
        with self.history_csv.open("w", newline="") as file:
            writer = csv.DictWriter(file, fieldnames=fields, restval="")
            writer.writeheader()
            writer.writerows([*rows, row])


def parse_args(argv=None) -> argparse.Namespace:
    """Command line of ``python -m learning.evaluation`` (module docstring)."""
    parser = argparse.ArgumentParser(
        prog="python -m learning.evaluation",
        description="Evaluate a checkpoint on the nominal scenarios in each action mode.",
    )
    parser.add_argument("checkpoint", help="a folder with model.zip and config.yaml")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--duration", type=float, help="run length, s (default: nominal)")
    parser.add_argument(TRUST_OPTION, action="store_true", help=TRUST_HELP)
    args = parser.parse_args(argv)
    if args.duration is not None and not args.duration > 10.0:
        parser.error("--duration must exceed the 10-s settle time")
    return args


def main(argv=None) -> int:
    """Print a markdown table of pos_rmse (m) and TVu per scenario and action mode."""
    args = parse_args(argv)
    settings = TrainSettings()
    lengths = durations(settings)
    if args.duration is not None:
        lengths = dict.fromkeys(SCENARIOS, args.duration)
    try:
        results = evaluate_action_modes(
            args.checkpoint, args.seeds, lengths, trust=args.trust, progress="evaluation"
        )
    except CheckpointError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"{args.checkpoint}: seeds {args.seeds}, mean +- std over seeds")
    print("| actions | scenario | pos_rmse (m) | tvu |")
    print("|---|---|---|---|")
    for mode, by_scenario in results.items():
        for scenario, values in by_scenario.items():
            rmse, tvu = np.array(values["pos_rmse"]), np.array(values["tvu"])
            print(
                f"| {mode} | {scenario} | {rmse.mean():.4f} +- {rmse.std():.4f} "
                f"| {tvu.mean():.2f} +- {tvu.std():.2f} |"
            )
    return 0
