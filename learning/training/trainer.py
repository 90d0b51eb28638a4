"""The training loop behind ``python -m learning.train``: build or resume, learn, evaluate.

:class:`Trainer` drives any :class:`learning.algos.table.AgentSpec` through the SB3 model
protocol only (``learn``, ``save``, ``num_timesteps``, ``predict`` via the evaluation, and
``save_replay_buffer``/``load_replay_buffer`` where the model has them), so the eight
agents share it unchanged. See :mod:`learning.train` for the files it writes.

Publication. The evaluation callback saves a new best model to
:data:`learning.training.run_folder.STAGED_MODEL`; once that file is complete the trainer renames it
to ``model.zip`` (``os.replace``, so the previous agent is never missing), writes the config
beside it the same way, then ``manifest.json`` with the sha256 of both and of the working
folder's pickles (:meth:`Trainer._publish`, :meth:`Trainer._write_manifest`). Until the first
publication nothing in ``out`` is changed, so an interrupt before it leaves the previous run
as it was.

Resuming. At every evaluation the working folder gets the last checkpoint (``last.zip``)
and, for an off-policy agent, its replay buffer (``replay_buffer.pkl``), and the manifest
their sha256; so a run killed at any point (even by ``kill -9``) continues from its last
evaluation with the transitions it had collected. Each resume is recorded in the manifest's
``resumes`` (the step count it continued from and the replay buffer's size then).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import time
from datetime import datetime, timezone
from pathlib import Path

from harness.commands import git_commit
from harness.store import atomic_path, write_atomic
from learning.algos.table import get_spec
from learning.config import RunConfig, save_run_config, to_dict
from learning.deploy.integrity import integrity_record
from learning.env.single import SSMRTrackingEnv
from learning.training.evaluation import TrackingEvalCallback, durations, evaluate_action_modes
from learning.training.run_folder import (
    STAGED_MODEL,
    hold_output,
    relative_workdir,
    release_output,
    resume_hashes,
)


class Trainer:
    """One training run (new or resumed) writing to ``out`` and ``workdir``.

    Parameters
    ----------
    config : RunConfig
    out, workdir : Path
        Shipped files and bulky files (see :mod:`learning.train`).
    manifest : dict
        The run's manifest so far (for a new run only its ``run_id``).
    resumed : bool
        Continue from the working folder's last checkpoint.
    on_evaluation : callable, optional
        ``on_evaluation(row)`` after each periodic evaluation, with its ``evaluations.csv``
        row; an exception it raises ends the run there (the tuner prunes a trial this way).
    """

    def __init__(
        self,
        config: RunConfig,
        out: Path,
        workdir: Path,
        manifest: dict,
        resumed: bool = False,
        on_evaluation=None,
    ):
        self.config, self.out, self.workdir = config, Path(out), Path(workdir)
        self.manifest = dict(manifest)
        self.on_evaluation = on_evaluation
        self.spec = get_spec(config.agent)
        self.resumed = resumed
        self._published = resumed  # out holds this run's files
        self._staged_complete = False
        self._resume_hashes = dict(manifest.get("resume_files") or {})
        self._wall_before = float(manifest.get("wall_time_s", 0.0))
        self._cpu_before = float(manifest.get("cpu_time_s", 0.0))
        self._wall_frozen: float | None = None
        self._cpu_frozen: float | None = None
        self._commit = git_commit()  # the code this process trains with, read at its start

    def run(self, command: str) -> int:
        """Train to ``train.total_steps``, then evaluate the best checkpoint; exit status.
        The output folder is held (:func:`~learning.training.run_folder.hold_output`)
        until the run ends."""
        hold_output(self.out)
        try:
            return self._run(command)
        finally:
            release_output(self.out)

    def _run(self, command: str) -> int:
        import torch

        torch.set_num_threads(1)
        self.workdir.mkdir(parents=True, exist_ok=True)
        (self.out / STAGED_MODEL).unlink(missing_ok=True)  # half-written by a killed run
        self.manifest.setdefault("commands", []).append(command)
        model = self._model()
        callback = TrackingEvalCallback(
            self.config.env.observation,
            self.config.train,
            best_path=self.out / STAGED_MODEL,
            last_path=self.workdir / "last.zip",
            history_csv=self.out / "evaluations.csv",
            name=self.config.agent,
            best_score=self.manifest.get("best_score", math.inf),
            on_checkpoint=self._checkpoint,
            wall_offset=self._wall_before,
            episodes=int(self.manifest.get("episodes", 0)),
            residual=self.config.env.residual,
        )
        self._tic, self._cpu_tic = time.perf_counter(), time.process_time()
        remaining = max(self.config.train.total_steps - model.num_timesteps, 0)
        try:
            model.learn(
                total_timesteps=remaining,
                callback=callback,
                progress_bar=True,
                reset_num_timesteps=not self.resumed,
            )
        except KeyboardInterrupt:
            self._publish()  # completes a publication the interrupt cut short
            (self.out / STAGED_MODEL).unlink(missing_ok=True)
            if not self._published:
                print(f"interrupted before the first evaluation: {self.out} unchanged")
                return 130
            self._save_bulky(model)
            self._write_manifest(model, callback, "interrupted")
            return 130
        if not self._published:
            print(f"error: no evaluation gave a finite score; {self.out} unchanged")
            return 1
        self._save_bulky(model)
        self._wall_frozen, self._cpu_frozen = self._wall(), self._cpu()
        self._write_manifest(model, callback, "trained")
        self.manifest.update(final_evaluation(self.out, self.config.train))
        self._write_manifest(model, callback, "complete")
        return 0

    def _env(self, start_episode: int, seed: int):
        from stable_baselines3.common.env_util import make_vec_env

        cfg = self.config.env
        cfg = dataclasses.replace(
            cfg,
            distribution=dataclasses.replace(
                cfg.distribution, curriculum_start_episode=start_episode
            ),
        )
        if self.config.train.vec_env == "batched":
            from learning.env.sb3_vec import BatchedVecEnv

            return BatchedVecEnv(self.config.train.n_envs, cfg, seed=seed)
        return make_vec_env(
            SSMRTrackingEnv,
            n_envs=self.config.train.n_envs,
            seed=seed,
            env_kwargs={"config": cfg},
        )

    def _model(self):
        """Build a new model, or load the last checkpoint (and replay buffer) to resume."""
        if not self.resumed:
            env = self._env(self.config.env.distribution.curriculum_start_episode, self.config.seed)
            return self.spec.build(
                env,
                self.config.algorithm,
                self.config.seed,
                str(self.workdir / "tb"),
                privileged_dim=self.config.env.observation.privileged_size,
            )
        steps = int(self.manifest.get("steps", 0))
        env = self._env(min(self.manifest.get("episodes_per_env", [0])), self.config.seed + steps)
        model = self.spec.load(str(self.workdir / "last.zip"), env=env)
        buffer = self.workdir / "replay_buffer.pkl"
        if buffer.is_file() and hasattr(model, "load_replay_buffer"):
            model.load_replay_buffer(str(buffer))
        replay = getattr(model, "replay_buffer", None)
        transitions = int(replay.size()) if hasattr(replay, "size") else None
        resume = {"steps": int(model.num_timesteps), "replay_buffer": transitions}
        self.manifest.setdefault("resumes", []).append(resume)
        return model

    def _save_bulky(self, model) -> None:
        model.save(str(self.workdir / "last.zip"))
        self._save_replay_buffer(model)
        self._resume_hashes = resume_hashes(self.workdir)

    def _save_replay_buffer(self, model) -> None:
        """The replay buffer of an off-policy agent, replaced whole (``os.replace``)."""
        if hasattr(model, "save_replay_buffer"):
            with atomic_path(self.workdir / "replay_buffer.pkl") as temporary:
                model.save_replay_buffer(str(temporary))

    def _publish(self) -> None:
        """Move a complete new best model into ``out/model.zip`` with the config beside it."""
        staged = self.out / STAGED_MODEL
        if not (self._staged_complete and staged.is_file()):
            return
        with atomic_path(self.out / "config.yaml") as temporary:
            save_run_config(self.config, temporary)
        os.replace(staged, self.out / "model.zip")
        self._published, self._staged_complete = True, False

    def _checkpoint(self, callback: TrackingEvalCallback) -> None:
        """After each evaluation (last.zip and any new best saved): publish, log, record."""
        model = callback.model
        self._staged_complete = True
        self._publish()
        self._save_replay_buffer(model)  # beside last.zip: a killed run resumes with both
        self._resume_hashes.update(resume_hashes(self.workdir))
        with (self.workdir / "progress.log").open("a") as log:
            log.write(json.dumps(self._progress_row(callback)) + "\n")
        print(json.dumps(self._progress_row(callback)), flush=True)
        self._write_manifest(model, callback, "running")
        if self.on_evaluation is not None:
            self.on_evaluation(callback.last_row)

    def _progress_row(self, callback) -> dict:
        return {
            "steps": callback.model.num_timesteps,
            "wall_s": round(self._wall(), 1),
            "best_score": round(callback.best_score, 4),
            "eval": callback.last_row,
        }

    def _wall(self) -> float:
        """Training wall time so far, s (summed over resumes; the final evaluation excluded)."""
        if self._wall_frozen is not None:
            return self._wall_frozen
        return self._wall_before + time.perf_counter() - self._tic

    def _cpu(self) -> float:
        """CPU time of this process so far, s (what the run costs on one core)."""
        if self._cpu_frozen is not None:
            return self._cpu_frozen
        return self._cpu_before + time.process_time() - self._cpu_tic

    def _write_manifest(self, model, callback, status: str) -> None:
        """Record the run's state; keeps evaluations already in the manifest. Nothing before
        the first publication (``out`` may still hold the previous run, left whole)."""
        if not self._published:
            return
        env = model.get_env()
        wall = self._wall()
        n_updates = getattr(model, "_n_updates", None)
        self.manifest.update(
            agent=self.config.agent,
            status=status,
            seed=self.config.seed,
            steps=int(model.num_timesteps),
            wall_time_s=round(wall, 1),
            cpu_time_s=round(self._cpu(), 1),
            env_steps_per_s=round(model.num_timesteps / max(wall, 1e-9), 1),
            n_updates=n_updates,
            updates_per_s=None if n_updates is None else round(n_updates / max(wall, 1e-9), 1),
            git_commit=self._commit,
            updated=datetime.now(timezone.utc).isoformat(timespec="seconds"),
            host=platform.node(),
            workdir=relative_workdir(self.workdir, self.out),
            resume_files=self._resume_hashes,
            episodes_per_env=[int(n) for n in env.get_attr("episode_index")],
            episodes=callback.episodes,
            best_score=callback.best_score,
            config=to_dict(self.config),
            integrity=integrity_record(self.out / "model.zip", self.out / "config.yaml"),
        )
        text = json.dumps(self.manifest, indent=2) + "\n"
        write_atomic(self.out / "manifest.json", text, durable=True)


def final_evaluation(out, train) -> dict:
    """``{"evaluation", "check"}`` of the checkpoint in ``out`` under the settings ``train``
    (:class:`learning.config.TrainSettings`): full runs on ``final_seeds`` (pos_rmse and TVu,
    the mean action and, for a stochastic agent, sampled actions too) and the short check
    runs that the shipped-agent tests replay."""
    tic = time.perf_counter()
    modes = evaluate_action_modes(
        out, train.final_seeds, durations(train), trust=True, progress="final evaluation"
    )
    check_durations = {"lemniscate": train.check_duration, "square": train.check_duration}
    check = evaluate_action_modes(out, train.check_seeds, check_durations, trust=True)["mean"]
    evaluation = {
        "metric": "pos_rmse after 10 s (m), nominal plant, flat ground, EKF",
        "seeds": list(train.final_seeds),
        "durations_s": durations(train),
        **_summary(modes["mean"]),
        "wall_s": round(time.perf_counter() - tic, 1),
    }
    if "sampled" in modes:
        evaluation["sampled"] = _summary(modes["sampled"])
    return {
        "evaluation": evaluation,
        "check": {
            "seeds": list(train.check_seeds),
            "durations_s": check_durations,
            **{name: values["pos_rmse"] for name, values in check.items()},
        },
    }


def _summary(results: dict) -> dict:
    """``{scenario: [pos_rmse per seed], "worst": {...}, "tvu": {scenario: [...]}}``."""
    rmse = {name: values["pos_rmse"] for name, values in results.items()}
    return {
        **rmse,
        "worst": {name: max(values) for name, values in rmse.items()},
        "tvu": {name: values["tvu"] for name, values in results.items()},
    }
