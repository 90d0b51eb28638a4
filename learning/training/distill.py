"""Distil a controller into a policy by DAgger: ``python -m learning.distill``.

Usage::

    python -m learning.distill --teacher nmpc_adaptive --student mlp \
        --config learning/configs/td3.yaml --out runs/nmpc_distilled
    python -m learning.distill --teacher nmpc_adaptive --student lstm \
        --config learning/configs/td3.yaml --out runs/nmpc_distilled_lstm --rounds 10 --seed 1
    python -m learning.distill --teacher nmpc_adaptive --student mlp \
        --out runs/nmpc_distilled --resume --rounds 12   # continue, up to 12 rounds

DAgger (Ross, Gordon and Bagnell 2011, Alg. 3.1). Round ``k = 0 .. K-1`` runs
``episodes_per_round`` training episodes of ``SSMRTracking-v0``, drawn from the ``env:``
section of ``--config`` (its training distribution, randomization and observation layout).
At every step the teacher (:data:`learning.algos.distilled.TEACHERS`, reset per episode)
runs alongside on what the robot has: the EKF estimate, its covariance and the period's raw
sensor samples (the adaptive NMPC keeps its own slip EKF on them). Its command ``u``,
normalised by the input limits, ``a* = clip((u_v / v_max, u_omega / omega_max), -1, 1)``,
labels the state. The applied action is ``a*`` with probability ``beta_k = p^k``
(:func:`learning.algos.distilled.beta`; round 0: the teacher alone) and the student's
otherwise (the student of round ``k - 1``), drawn per step; the teacher is told the input
applied (:meth:`controllers.nmpc.NMPCController.applied_input`), so its rate limit and slip
EKF follow the plant. Round ``k``'s samples join those of rounds ``0 .. k - 1`` (the
aggregate dataset ``D_k``) and the student is refitted to all of ``D_k`` by mean squared error
(:func:`learning.algos.distilled.fit`, from its previous weights). The run ships the last
round's student (Ross et al. choose among the round policies on validation runs; the last
is the one trained on the most states of its own).

Files, all in ``--out``: ``rounds/round_<k>/samples.npz`` (round k's own samples: ``obs``,
``prev_action``, ``label``, ``episode``, ``step``, ``round``) and ``rounds/round_<k>/model.zip``
(the student after round k), written when the round is complete; ``model.zip`` (the latest
student) and ``config.yaml`` (the run's config: agent ``nmpc_distilled`` or
``nmpc_distilled_lstm``, the env, the DAgger settings as ``algorithm:``); ``manifest.json``
(command, seed, per-round statistics, the sha256 of every round file and the integrity
record of :mod:`learning.deploy.integrity`); ``distill.log`` (one JSON line per round); and,
when the last round is done, the ONNX export ``policy.onnx`` + ``policy.json`` of
:mod:`learning.deploy.export`, its hashes recorded in the manifest.

Resuming. A round's files are written only when it is complete, so Ctrl-C (exit 130) keeps
every finished round and drops the one under way. ``--resume`` continues the run in ``--out``
at its next round, after checking every round file against the sha256 the manifest
records; with the same seed it gives what an uninterrupted run gives, sample for sample and
weight for weight (every round draws its episodes, mixing and fit from ``(seed, k)``).

Bad input (unknown teacher or student, bad ``--rounds``, missing or bad config, an output
folder holding other files) prints one ``error: ...`` line and exits with status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import platform
import shlex
import shutil
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from harness.commands import UsageError, git_commit, interruptible
from harness.store import atomic_path, write_atomic
from harness.userfiles import read_yaml, sha256_file
from learning.config import (
    ConfigError,
    RunConfig,
    from_dict,
    load_run_config,
    save_run_config,
    to_dict,
)
from learning.deploy.integrity import CheckpointError, integrity_record, read_manifest, verify
from learning.deploy.onnx_runtime import ExportError
from learning.training.run_folder import (
    claim_output,
    hold_output,
    is_run_manifest,
    release_output,
)

#: Where the rounds' files go inside ``--out``, and their names.
ROUNDS_DIR = "rounds"
SAMPLES, STUDENT = "samples.npz", "model.zip"
#: The arrays of a round's samples (module docstring).
FIELDS = ("obs", "prev_action", "label", "episode", "step", "round")
LOG = "distill.log"


def round_folder(out, k: int) -> Path:
    """``<out>/rounds/round_<k>`` (two digits, so the folders sort in order)."""
    return Path(out) / ROUNDS_DIR / f"round_{k:02d}"


def round_seeds(seed: int, k: int) -> tuple[int, int, int]:
    """The episode, mixing and fit seeds of round ``k`` of a run seeded ``seed``."""
    return tuple(int(s) for s in np.random.SeedSequence([seed, k]).generate_state(3))


# ---- one round ---------------------------------------------------------------------------


class Teacher:
    """The teacher controller and the scale of its commands."""

    def __init__(self, name: str):
        from plant.params import ModelParams

        limits = ModelParams().limits
        self.name, self.controller = name, teacher_controller(name)
        self.u_scale = np.array([limits.v_max, limits.omega_max])


@functools.cache
def teacher_controller(name: str):
    """The teacher on the nominal model (what the designer knows). Building it generates
    and compiles its solver (seconds); it is reset before every episode, so one process
    keeps one per name."""
    from controllers import registry
    from plant.params import ModelParams

    return registry.make(name, ModelParams())


def drive_episode(env, teacher: Teacher, student, beta_k: float, rng, seed=None):
    """One episode of ``env`` driven by the mixture of teacher and student (module
    docstring); returns the episode's samples (arrays by :data:`FIELDS`, without
    ``episode`` and ``round``) and its statistics.

    ``student`` None (round 0) lets the teacher drive; ``seed`` reseeds the env's stream
    (the first episode of a round).
    """
    from controllers.base import ControllerInput

    obs, _ = env.reset(seed=seed)
    teacher.controller.reset(int(rng.integers(2**31 - 1)))
    dt = env.config.plant_config().dt
    rows = {"obs": [], "prev_action": [], "label": []}
    prev, state, disagreement, by_teacher, done = np.zeros(2), None, [], 0, False
    while not done:
        out = env.plant_step
        command = teacher.controller.act(
            ControllerInput(
                env.reference_time, out.estimate, out.covariance, env.reference, dt,
                tuple(out.measurements),
            )
        )  # fmt: skip
        label = np.clip(command / teacher.u_scale, -1.0, 1.0)
        action, use_teacher = label, rng.random() < beta_k
        if student is not None:
            first = np.array([not rows["obs"]])
            proposal, state = student.predict(obs[None], state, first)
            disagreement.append(np.abs(proposal[0] - label))
            action = label if use_teacher else np.asarray(proposal[0], dtype=float)
            if state is not None:  # the window holds the action applied, as in deployment
                state = state._replace(last_action=action[None].astype(np.float32))
        by_teacher += bool(use_teacher or student is None)
        for name, value in (("obs", obs), ("prev_action", prev), ("label", label)):
            rows[name].append(value)
        obs, _, terminated, truncated, info = env.step(action)
        teacher.controller.applied_input(env.plant_step.u)
        prev, done = np.clip(action, -1.0, 1.0), terminated or truncated
    samples = {name: np.array(values, dtype=np.float32) for name, values in rows.items()}
    samples["step"] = np.arange(len(rows["obs"]), dtype=np.int64)
    stats = {
        "steps": len(rows["obs"]),
        "teacher_steps": by_teacher,
        "terminated": bool(terminated),
        "final_distance_m": float(info["distance"]),
        "student_mae": float(np.mean(disagreement)) if disagreement else None,
    }
    return samples, stats


def collect_round(config: RunConfig, k: int, first_episode: int, teacher, student, progress):
    """Round ``k``'s samples (arrays by :data:`FIELDS`) and statistics: its
    ``episodes_per_round`` episodes, numbered from ``first_episode`` (the heading curriculum
    continues there), driven with ``beta_k``."""
    from learning.env.single import SSMRTrackingEnv

    settings = config.algorithm
    env_seed, mix_seed, _ = round_seeds(config.seed, k)
    distribution = dataclasses.replace(
        config.env.distribution,
        curriculum_start_episode=config.env.distribution.curriculum_start_episode + first_episode,
    )
    env = SSMRTrackingEnv(dataclasses.replace(config.env, distribution=distribution))
    rng = np.random.default_rng(mix_seed)
    beta_k = _beta(k, settings.beta_decay)
    parts, episodes = [], []
    tic = time.process_time()
    for e in range(settings.episodes_per_round):
        samples, stats = drive_episode(
            env, teacher, student, beta_k, rng, env_seed if e == 0 else None
        )
        samples["episode"] = np.full(stats["steps"], first_episode + e, dtype=np.int64)
        samples["round"] = np.full(stats["steps"], k, dtype=np.int64)
        parts.append(samples)
        episodes.append(stats)
        progress.update(1)
    cpu = time.process_time() - tic
    data = {name: np.concatenate([p[name] for p in parts]) for name in FIELDS}
    maes = [s["student_mae"] for s in episodes if s["student_mae"] is not None]
    stats = {
        "round": k,
        "beta": beta_k,
        "episodes": len(episodes),
        "samples": len(data["label"]),
        "teacher_share": sum(s["teacher_steps"] for s in episodes) / len(data["label"]),
        "terminated": sum(s["terminated"] for s in episodes),
        "final_distance_m": [round(s["final_distance_m"], 4) for s in episodes],
        "student_mae_on_visited": float(np.mean(maes)) if maes else None,
        "collect_cpu_s": round(cpu, 3),
        "labels_per_cpu_s": round(len(data["label"]) / max(cpu, 1e-9), 1),
    }
    return data, stats


def _beta(k: int, decay: float) -> float:
    from learning.algos.distilled import beta

    return beta(k, decay)


def load_samples(path) -> dict:
    """A round's ``samples.npz`` as arrays (no pickles: ``allow_pickle=False``)."""
    with np.load(path, allow_pickle=False) as archive:
        return {name: archive[name] for name in FIELDS}


def aggregate(out, k: int) -> dict:
    """The aggregate dataset ``D_k``: the samples of rounds ``0 .. k``, in round order."""
    parts = [load_samples(round_folder(out, j) / SAMPLES) for j in range(k + 1)]
    return {name: np.concatenate([p[name] for p in parts]) for name in FIELDS}


# ---- the run -----------------------------------------------------------------------------


class DistillRun:
    """One distillation run (new or resumed) in ``out``; see the module docstring.

    Parameters
    ----------
    config : RunConfig
        Agent ``nmpc_distilled(_lstm)``, seed, env, and the DAgger settings (``algorithm``).
    out : Path
    manifest : dict
        The manifest so far (``{}`` for a new run).
    """

    def __init__(self, config: RunConfig, out: Path, manifest: dict):
        self.config, self.out, self.manifest = config, Path(out), dict(manifest)
        self.manifest.setdefault("rounds", [])
        self.manifest.setdefault("round_files", {})
        self._wall_before = float(self.manifest.get("wall_time_s", 0.0))
        self._cpu_before = float(self.manifest.get("cpu_time_s", 0.0))
        self._commit = git_commit()  # the code this process trains with, read at its start

    @property
    def rounds_done(self) -> int:
        return len(self.manifest["rounds"])

    def run(self, command: str) -> int:
        """Run the rounds left, then export; exit status (130 after Ctrl-C). ``out`` is held
        (:func:`learning.training.run_folder.hold_output`) until the run ends."""
        import torch
        from tqdm import tqdm

        torch.set_num_threads(1)
        hold_output(self.out)
        self._tic, self._cpu_tic = time.perf_counter(), time.process_time()
        self.manifest.setdefault("commands", []).append(command)
        settings = self.config.algorithm
        left = max(settings.rounds - self.rounds_done, 0)
        try:
            student = self._student()
            teacher = Teacher(settings.teacher)
            with tqdm(
                total=left * settings.episodes_per_round, desc="DAgger", unit="episode"
            ) as progress:
                for k in range(self.rounds_done, settings.rounds):
                    progress.set_postfix(round=k, beta=round(_beta(k, settings.beta_decay), 4))
                    student = self._round(k, teacher, student, progress)
            self._export()
            return 0
        except KeyboardInterrupt:
            self._write_manifest("interrupted")
            print(f"interrupted: {self.rounds_done} round(s) kept in {self.out}", file=sys.stderr)
            return 130
        finally:
            release_output(self.out)

    def _student(self):
        """The student after the last finished round, or a new one (seeded by the run)."""
        import torch

        from learning.algos.distilled import DistilledStudent

        if self.rounds_done:
            return DistilledStudent.load(round_folder(self.out, self.rounds_done - 1) / STUDENT)
        from learning.env.observations import ObservationConfig

        observation: ObservationConfig = self.config.env.observation
        torch.manual_seed(self.config.seed)
        return DistilledStudent(self.config.agent, observation.size, self.config.algorithm)

    def _round(self, k: int, teacher: Teacher, student, progress):
        """Collect, aggregate, fit and publish round ``k``; returns the refitted student."""
        from learning.algos.distilled import fit

        first_episode = sum(r["episodes"] for r in self.manifest["rounds"])
        driver = student if k > 0 else None
        samples, stats = collect_round(self.config, k, first_episode, teacher, driver, progress)
        folder = round_folder(self.out, k)
        staged = folder.with_name(folder.name + ".partial")
        shutil.rmtree(staged, ignore_errors=True)  # left by a run killed mid-round
        staged.mkdir(parents=True)
        np.savez(staged / SAMPLES, **samples)
        dataset = _joined(aggregate(self.out, k - 1) if k > 0 else {}, samples)
        tic = time.process_time()
        stats.update(fit(student, dataset, round_seeds(self.config.seed, k)[2]))
        stats.update(aggregate_samples=len(dataset["label"]))
        stats["fit_cpu_s"] = round(time.process_time() - tic, 3)
        student.save(staged / STUDENT)
        shutil.rmtree(folder, ignore_errors=True)
        staged.rename(folder)  # the round is complete only once its folder has its name
        self._publish(k, folder, stats)
        return student

    def _publish(self, k: int, folder: Path, stats: dict) -> None:
        """The round's files into the manifest, its student to ``model.zip``, the log."""
        for name in (SAMPLES, STUDENT):
            relative = (folder / name).relative_to(self.out).as_posix()
            self.manifest["round_files"][relative] = sha256_file(folder / name)
        with atomic_path(self.out / "config.yaml") as temporary:
            save_run_config(self.config, temporary)
        with atomic_path(self.out / "model.zip") as temporary:
            shutil.copyfile(folder / STUDENT, temporary)
        self.manifest["rounds"].append(stats)
        with (self.out / LOG).open("a") as log:
            log.write(json.dumps(stats) + "\n")
        print(_round_line(stats), file=sys.stderr, flush=True)
        self._write_manifest("running")

    def _export(self) -> None:
        """The ONNX export of the shipped student, its hashes added to the manifest, then
        the agents' final evaluation and check runs (:func:`final_evaluation`)."""
        from learning.deploy.export import export_checkpoint
        from learning.training.trainer import final_evaluation

        self._write_manifest("complete")
        export_checkpoint(self.out, expect_agent=self.config.agent, trust=True)
        self.manifest = read_manifest(self.out)  # record_export added the export's hashes
        self.manifest.update(final_evaluation(self.out, self.config.train))
        text = json.dumps(self.manifest, indent=2) + "\n"
        write_atomic(self.out / "manifest.json", text, durable=True)

    def _write_manifest(self, status: str) -> None:
        """Record the run; nothing before its first round (``out`` then holds no student)."""
        if not self.rounds_done:
            return
        rounds = self.manifest["rounds"]
        labels = sum(r["samples"] for r in rounds)
        collect_cpu = sum(r["collect_cpu_s"] for r in rounds)
        wall = self._wall_before + time.perf_counter() - self._tic
        cpu = self._cpu_before + time.process_time() - self._cpu_tic
        self.manifest.update(
            agent=self.config.agent,
            teacher=self.config.algorithm.teacher,
            status=status,
            seed=self.config.seed,
            labelled_states=labels,
            labels_per_cpu_s=round(labels / max(collect_cpu, 1e-9), 1),
            wall_time_s=round(wall, 1),
            cpu_time_s=round(cpu, 1),
            git_commit=self._commit,
            updated=datetime.now(timezone.utc).isoformat(timespec="seconds"),
            host=platform.node(),
            config=to_dict(self.config),
            integrity=integrity_record(self.out / "model.zip", self.out / "config.yaml"),
        )
        text = json.dumps(self.manifest, indent=2) + "\n"
        write_atomic(self.out / "manifest.json", text, durable=True)


def _joined(dataset: dict, samples: dict) -> dict:
    """``dataset`` (arrays by :data:`FIELDS`, or empty) followed by ``samples``."""
    if not dataset:
        return dict(samples)
    return {name: np.concatenate([dataset[name], samples[name]]) for name in FIELDS}


def _round_line(stats: dict) -> str:
    mae = stats["student_mae_on_visited"]
    return (
        f"round {stats['round']}: beta {stats['beta']:.4f}, {stats['samples']} samples "
        f"({stats['aggregate_samples']} aggregated), "
        f"student |a - a*| on visited states {'-' if mae is None else f'{mae:.4f}'}, "
        f"fit mae {stats['mae']:.4f}, {stats['labels_per_cpu_s']:.0f} labels/CPU-s"
    )


# ---- the command -------------------------------------------------------------------------


class _Parser(argparse.ArgumentParser):
    """An argument parser whose mistakes are one-line UsageErrors (exit status 2)."""

    def error(self, message: str):
        raise UsageError(message)


def parse_args(argv) -> argparse.Namespace:
    """Parse and check the command line (see the module docstring)."""
    from learning.algos.distilled import STUDENTS, TEACHERS

    parser = _Parser(
        prog="python -m learning.distill",
        description="Distil a controller into a policy by DAgger (Ross et al. 2011).",
    )
    parser.add_argument("--teacher", required=True, help=f"teacher: {', '.join(TEACHERS)}")
    parser.add_argument("--student", required=True, help=f"student: {', '.join(STUDENTS)}")
    parser.add_argument(
        "--config", help="run config YAML whose env: section draws the training episodes"
    )
    parser.add_argument("--out", required=True, help="run folder")
    parser.add_argument("--rounds", type=int, help="DAgger rounds K (default: the config's, 8)")
    parser.add_argument("--episodes", type=int, help="episodes per round (default 8)")
    parser.add_argument("--seed", type=int, help="override the config's seed")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out")
    parser.add_argument(
        "--force", action="store_true", help="replace the distillation run in an existing --out"
    )
    args = parser.parse_args(argv)
    if args.teacher not in TEACHERS:
        raise UsageError(f"unknown teacher {args.teacher!r}; teachers: {', '.join(TEACHERS)}")
    if args.student not in STUDENTS:
        raise UsageError(f"unknown student {args.student!r}; students: {', '.join(STUDENTS)}")
    for name in ("rounds", "episodes"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise UsageError(f"--{name} must be a positive integer, got {getattr(args, name)}")
    if args.resume and (args.config or args.seed is not None or args.force):
        raise UsageError("--resume takes its config and seed from --out (no --config, --seed)")
    if not args.resume and not args.config:
        raise UsageError("a new run needs --config FILE (or --resume to continue --out)")
    return args


def fresh_config(args) -> RunConfig:
    """The run config of a new run: ``--config``'s env, seed and train sections (the latter
    for the final evaluation's seeds and run lengths), and its ``algorithm:`` section too
    when it is a distilled run's config; then the command line's overrides."""
    from learning.algos.distilled import STUDENTS, DistillConfig

    agent = STUDENTS[args.student]
    data = read_yaml(args.config, error=ConfigError)
    if not isinstance(data, dict):
        raise ConfigError(f"{args.config}: needs a mapping of keys at the top")
    own = data.get("agent") == agent
    settings = from_dict(DistillConfig, (data.get("algorithm") or {}) if own else {},
                         f"{args.config}.algorithm")  # fmt: skip
    sections = {"agent": agent, "env": data.get("env") or {}, "train": data.get("train") or {}}
    base = from_dict(RunConfig, sections, args.config)
    seed = data.get("seed", 0) if args.seed is None else args.seed
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ConfigError(f"{args.config}.seed: expected an integer, got {seed!r}")
    if base.env.observation.privileged_critic:
        raise ConfigError(
            f"{args.config}: env.observation.privileged_critic is true; a student has no "
            "critic and must not read the simulator's truth: set it to false"
        )
    return dataclasses.replace(base, seed=seed, algorithm=settings)


def with_overrides(config: RunConfig, args) -> RunConfig:
    """``config`` with the teacher, ``--rounds`` and ``--episodes`` of the command line."""
    overrides = {"teacher": args.teacher, "rounds": args.rounds}
    overrides["episodes_per_round"] = args.episodes
    overrides = {name: value for name, value in overrides.items() if value is not None}
    return dataclasses.replace(config, algorithm=dataclasses.replace(config.algorithm, **overrides))


def resumed_run(args) -> tuple[RunConfig, dict]:
    """The config and manifest of the run in ``--out``, every file checked against it."""
    out = Path(args.out)
    if not (out / "manifest.json").is_file():
        raise UsageError(f"cannot resume {out}: no manifest.json there")
    manifest = read_manifest(out)
    if not is_run_manifest(out / "manifest.json") or "round_files" not in manifest:
        raise UsageError(f"cannot resume {out}: it holds no distillation run")
    verify(out / "model.zip", out / "config.yaml")
    config = load_run_config(out / "config.yaml")
    from learning.algos.distilled import STUDENTS

    if config.agent != STUDENTS[args.student] or config.algorithm.teacher != args.teacher:
        raise UsageError(
            f"cannot resume {out}: it distils {config.algorithm.teacher} into "
            f"{config.agent}, not {args.teacher} into {STUDENTS[args.student]}"
        )
    hold_output(out)
    try:
        for relative, digest in manifest["round_files"].items():
            path = out / relative
            if not path.is_file() or sha256_file(path) != digest:
                raise UsageError(
                    f"cannot resume {out}: {path} is missing or not the file this run saved "
                    "(its sha256 differs from manifest.json)"
                )
    finally:
        release_output(out)
    return config, manifest


def claim_fresh(out: Path, force: bool) -> None:
    """Take ``out`` for a new run (:func:`learning.training.run_folder.claim_output`) and,
    with ``force``, remove the round files of the distillation run it held (those its
    manifest records; nothing else)."""
    previous = out / "manifest.json"
    recorded = {}
    if force and previous.is_file() and is_run_manifest(previous):
        recorded = read_manifest(out).get("round_files") or {}
    claim_output(out, force)
    try:
        for relative in recorded:
            (out / relative).unlink(missing_ok=True)
        for folder in sorted((out / ROUNDS_DIR).glob("round_*")):
            if folder.is_dir() and not any(folder.iterdir()):
                folder.rmdir()
        (out / LOG).unlink(missing_ok=True)
    finally:
        release_output(out)


@interruptible
def main(argv=None) -> int:
    """Entry point; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = parse_args(argv)
        if args.resume:
            config, manifest = resumed_run(args)
        else:
            config, manifest = fresh_config(args), {}
            claim_fresh(Path(args.out), args.force)
        config = with_overrides(config, args)
        command = "python -m learning.distill " + " ".join(map(shlex.quote, argv))
        status = DistillRun(config, Path(args.out), manifest).run(command)
    except (ConfigError, CheckpointError, ExportError, UsageError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    if status == 0:
        print(f"wrote {args.out}/ (model.zip, config.yaml, manifest.json, policy.onnx, rounds/)")
    return status
