"""Train every combination of agents, seeds and distributions: ``python -m learning.sweep``.

Usage::

    python -m learning.sweep --agents td3,td3_lstm --seeds 0-2
    python -m learning.sweep --agents td3,sac --seeds 0-4 --distribution flat,randomized
    python -m learning.sweep --agents td3 --seeds 0-2 --configs learning/configs/flat \\
        --executor ray --address ray://head:10001

Each run starts from ``<configs>/<agent>.yaml`` with its seed (and, with
``--distribution``, ``env.randomization``; with ``--steps``, ``train.total_steps``)
replaced, and is trained by :func:`learning.train.main` exactly as ``python -m
learning.train`` would, into ``<out>/runs/<agent>-<distribution>-seed<N>-<hash>/``
(``model.zip``, ``config.yaml``, ``evaluations.csv``, ``manifest.json``; the bulky files in
``<out>/work/<same name>``). ``<hash>`` is the first 10 hex digits of the SHA-256 of the
run's full config (:func:`config_hash`), so a changed config is a new run.

Resuming: a run whose manifest says ``complete`` for the same config hash is skipped; an
unfinished one with a last checkpoint (in the working folder its manifest names, relative
to the run folder) continues from it and its replay buffer (``learning.train --resume``),
even after a ``kill -9``; any other leftover (a run killed before its first evaluation)
is deleted and trained again. ``<out>/sweep.csv`` lists every run with its status and the
final evaluation's worst-seed pos_rmse per scenario (m).

One sweep process writes a sweep folder at a time (:class:`harness.store.FolderLock`); a
second is refused, naming the first, and each training holds its own run folder. Seeds
are parsed by :func:`harness.store.parse_seeds` (at most :data:`harness.store.MAX_SEEDS`).

``--executor local`` (default, ``--workers`` processes) or ``--executor ray`` runs the
trainings through :mod:`harness.executors`; the files are the same either way. Bad input
prints ``error: ...`` and exits with status 2.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

from harness.commands import UsageError, interruptible
from harness.executors import add_backend_arguments, backend_from_args
from harness.store import (
    LOCK_NAME,
    FolderLock,
    atomic_path,
    check_writable_folder,
    command_line,
    parse_seeds,
)
from harness.userfiles import read_json
from learning.algos.table import TRAINABLE
from learning.config import CONFIG_DIR, ConfigError, load_run_config, parse_run_config, to_dict
from learning.training.run_folder import workdir_of


@dataclass(frozen=True)
class SweepRun:
    """One training of the sweep, as plain data for a worker.

    config : the full run config as YAML-ready data; hash : :func:`config_hash` of it;
    out, workdir : the run's folders; config_file : where its config YAML is written.
    """

    name: str
    agent: str
    seed: int
    distribution: str
    config: dict
    hash: str
    out: str
    workdir: str
    config_file: str


def config_hash(config: dict) -> str:
    """First 10 hex digits of SHA-256 over the config as canonical JSON (sorted keys)."""
    text = json.dumps(config, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:10]


def parse_args(argv=None) -> argparse.Namespace:
    """Parse the command line (see the module docstring)."""
    parser = argparse.ArgumentParser(
        prog="python -m learning.sweep",
        description="Train every combination of agents, seeds and distributions.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--agents", required=True, help="comma-separated agent names")
    parser.add_argument("--seeds", default="0", help="seeds, e.g. 0-2 or 0,3,7")
    parser.add_argument(
        "--distribution",
        default=None,
        help="comma-separated env.randomization names (default: each config's own)",
    )
    parser.add_argument("--configs", type=Path, default=CONFIG_DIR, help="folder of <agent>.yaml")
    parser.add_argument("--steps", type=int, default=None, help="override train.total_steps")
    parser.add_argument("--out", type=Path, default=Path("train_runs/sweep"), help="sweep folder")
    parser.add_argument("--workers", type=int, default=1, help="processes of --executor local")
    add_backend_arguments(parser)
    args = parser.parse_args(argv)
    if args.steps is not None and args.steps < 1:
        parser.error("--steps must be a positive integer")
    return args


def plan(args) -> list[SweepRun]:
    """Every (agent, distribution, seed) run with its config and folders."""
    agents = [a.strip() for a in args.agents.split(",") if a.strip()]
    unknown = [a for a in agents if a not in TRAINABLE]
    if unknown or not agents:
        raise UsageError(f"unknown agent(s) {unknown}; agents: {', '.join(TRAINABLE)}")
    seeds = parse_seeds(args.seeds)
    names = args.distribution.split(",") if args.distribution else [None]
    runs = []
    for agent in agents:
        base = to_dict(load_run_config(args.configs / f"{agent}.yaml"))
        if base["agent"] != agent:
            raise ConfigError(f"{args.configs / f'{agent}.yaml'} is for agent {base['agent']!r}")
        for distribution in names:
            for seed in seeds:
                runs.append(_run(args, base, distribution, seed))
    return runs


def _run(args, base: dict, distribution: str | None, seed: int) -> SweepRun:
    data = json.loads(json.dumps(base))
    data["seed"] = seed
    if distribution is not None:
        data["env"]["randomization"] = distribution.strip()
    if args.steps is not None:
        data["train"]["total_steps"] = args.steps
    where = f"{data['agent']} with distribution {distribution!r}"
    config = to_dict(parse_run_config(data, where))
    digest = config_hash(config)
    label = config["env"]["randomization"]["name"]
    name = f"{config['agent']}-{label}-seed{seed}-{digest}"
    root = args.out.resolve()  # absolute: a Ray worker does not run in this directory
    return SweepRun(
        name,
        config["agent"],
        seed,
        label,
        config,
        digest,
        str(root / "runs" / name),
        str(root / "work" / name),
        str(root / "configs" / f"{name}.yaml"),
    )


def read_manifest(run: SweepRun) -> dict:
    """The run's manifest, or ``{}`` if it has none (or an unreadable one)."""
    path = Path(run.out) / "manifest.json"
    try:
        return read_json(path)
    except ValueError:
        return {}


def is_finished(run: SweepRun) -> bool:
    """Its manifest says ``complete`` for a config with the same hash."""
    manifest = read_manifest(run)
    return manifest.get("status") == "complete" and config_hash(manifest["config"]) == run.hash


def train_run(run: SweepRun) -> dict:
    """Worker: train (or continue) one run through :func:`learning.train.main`.

    Returns ``{"name", "action": "trained" | "resumed", "exit": status}``.
    """
    from learning.config import save_run_config
    from learning.training.train import main as train

    out, workdir = Path(run.out), Path(run.workdir)
    manifest = read_manifest(run)
    recorded = workdir_of(out, manifest)
    if recorded is not None and (recorded / "last.zip").is_file():
        return {"name": run.name, "action": "resumed", "exit": train(["--resume", str(out)])}
    shutil.rmtree(out, ignore_errors=True)
    shutil.rmtree(workdir, ignore_errors=True)
    save_run_config(parse_run_config(run.config, run.name), run.config_file)
    argv = ["--agent", run.agent, "--config", run.config_file, "--out", str(out)]
    status = train([*argv, "--workdir", str(workdir)])
    return {"name": run.name, "action": "trained", "exit": status}


def write_summary(runs: list[SweepRun], path: Path) -> None:
    """``sweep.csv``: one row per run (status and worst-seed pos_rmse per scenario, m)."""
    fields = ["agent", "distribution", "seed", "hash", "status", "steps", "wall_time_s"]
    fields += ["lemniscate_worst_pos_rmse", "square_worst_pos_rmse", "folder"]
    with atomic_path(path) as temporary, temporary.open("w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=fields)
        writer.writeheader()
        for run in runs:
            manifest = read_manifest(run)
            worst = manifest.get("evaluation", {}).get("worst", {})
            writer.writerow(
                {
                    "agent": run.agent,
                    "distribution": run.distribution,
                    "seed": run.seed,
                    "hash": run.hash,
                    "status": manifest.get("status", "missing"),
                    "steps": manifest.get("steps", ""),
                    "wall_time_s": manifest.get("wall_time_s", ""),
                    "lemniscate_worst_pos_rmse": worst.get("lemniscate", ""),
                    "square_worst_pos_rmse": worst.get("square", ""),
                    "folder": run.out,
                }
            )


def open_sweep_folder(out: Path, command: str) -> FolderLock:
    """Lock the sweep folder ``out`` (creating it and its subfolders) and return the lock;
    refuses a non-empty folder that holds no sweep (no ``runs/``) and a folder another
    sweep is writing."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"output {out} exists and is not a folder")
    check_writable_folder(out)
    if out.is_dir() and not (out / "runs").is_dir():
        if any(p.name != LOCK_NAME for p in out.iterdir()):
            raise UsageError(f"output {out} is not empty; it holds no sweep; choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    lock = FolderLock(out, command)
    lock.acquire()
    for name in ("runs", "work", "configs"):
        (out / name).mkdir(exist_ok=True)
    return lock


@interruptible
def main(argv=None) -> int:
    """Entry point; returns 0 when every run is complete, 1 if one failed, 2 on bad input."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    try:
        runs = plan(args)
        backend = backend_from_args(args, args.workers)
        lock = open_sweep_folder(args.out, command_line("python -m learning.sweep", argv))
    except KeyboardInterrupt:
        print("interrupted before any training", file=sys.stderr)
        return 130
    except (ConfigError, UsageError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    with lock:
        return run_sweep(runs, backend, args.out)


def run_sweep(runs: list[SweepRun], backend, out: Path) -> int:
    """Train the unfinished runs, then write ``sweep.csv``; the exit status."""
    todo = [run for run in runs if not is_finished(run)]
    print(
        f"{len(runs)} runs: {len(runs) - len(todo)} finished, {len(todo)} to train on "
        f"{backend.describe()}",
        file=sys.stderr,
    )
    failed = 0
    try:
        for result in backend.map_unordered(train_run, todo):
            failed += result["exit"] != 0
            print(f"{result['name']}: {result['action']}, exit {result['exit']}", file=sys.stderr)
    except RuntimeError as error:  # e.g. a Ray address that is no Ray cluster
        print(f"error: {error}; finished runs are kept in {out}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # Ctrl-C or kill: the workers are stopped (map_unordered)
        print(
            f"interrupted: workers stopped; finished runs are kept in {out}, and the same "
            "command continues each unfinished one from its last checkpoint",
            file=sys.stderr,
        )
        return 130
    write_summary(runs, out / "sweep.csv")
    print(f"sweep summary: {out / 'sweep.csv'}", file=sys.stderr)
    return 1 if failed else 0
