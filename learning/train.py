"""Train an agent: ``python -m learning.train --agent NAME [options]``.

Usage::

    python -m learning.train --agent td3                      # learning/configs/td3.yaml
    python -m learning.train --agent sac --config my.yaml --seed 3 --steps 200000
    python -m learning.train --agent td3 --out learning/agents/td3   # ship it
    python -m learning.train --resume learning/agents/td3 --steps 300000

Works for every name of :data:`learning.algorithms.AGENTS` through its
:class:`~learning.algorithms.AgentSpec` (recurrent ones included): the spec builds the
model on a ``VecEnv`` of ``train.n_envs`` copies of ``SSMRTracking-v0``, then
``model.learn(steps, callback, progress_bar=True, reset_num_timesteps)`` runs with a
:class:`learning.evaluation.TrackingEvalCallback`.

Files. ``--out DIR`` (default ``train_runs/<agent>-seed<N>``) receives only what ships:
``model.zip`` (the best checkpoint by tracking score), ``config.yaml`` (the full config),
``evaluations.csv`` (periodic evaluations) and ``manifest.json`` (command, config, seed,
steps, wall time, git commit, throughput and the final evaluation of ``model.zip`` on
``train.final_seeds`` plus the short ``check`` runs the tests replay). The bulky rest
(TensorBoard logs, the last checkpoint, the replay buffer) goes to ``--workdir`` (default
``train_runs/work/<out name>``, git-ignored). An existing non-empty ``--out`` is refused
unless ``--force`` (which deletes it and its workdir first). ``--resume DIR`` continues the
run in DIR from its last checkpoint (and its replay buffer, if the agent has one and it was
saved at the end or on Ctrl-C) up to ``--steps`` (default: the config's), restarting the
heading curriculum where it stopped.

Bad input (unknown agent, bad config key or value, missing file, existing output) prints
``error: ...`` and exits with status 2; Ctrl-C saves the last checkpoint and exits 130.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import shutil
import sys
from pathlib import Path

from learning.algorithms import AGENTS
from learning.config import ConfigError, RunConfig, load_run_config
from sim.commands import UsageError, prepare_output

CONFIG_DIR = Path(__file__).resolve().parent / "configs"


def parse_args(argv=None) -> argparse.Namespace:
    """Parse the command line (see the module docstring)."""
    parser = argparse.ArgumentParser(
        prog="python -m learning.train", description="Train a tracking agent."
    )
    parser.add_argument("--agent", choices=list(AGENTS), help="agent to train")
    parser.add_argument("--config", help="run config YAML (default learning/configs/<agent>.yaml)")
    parser.add_argument("--seed", type=int, help="override the config's seed")
    parser.add_argument("--steps", type=int, help="override train.total_steps")
    parser.add_argument("--out", help="output folder (default train_runs/<agent>-seed<N>)")
    parser.add_argument("--workdir", help="folder for logs, last checkpoint, replay buffer")
    parser.add_argument("--resume", metavar="DIR", help="continue the run whose --out was DIR")
    parser.add_argument("--force", action="store_true", help="overwrite an existing --out")
    args = parser.parse_args(argv)
    if (args.agent is None) == (args.resume is None):
        parser.error("give exactly one of --agent NAME or --resume DIR")
    if args.resume and (args.config or args.seed is not None or args.out):
        parser.error("--resume takes its config, seed and folder from DIR")
    if args.steps is not None and args.steps < 1:
        parser.error("--steps must be a positive integer")
    return args


def fresh_run(args) -> tuple[RunConfig, Path, Path]:
    """Config and folders of a new run; refuses an existing output without --force."""
    config = load_run_config(args.config or CONFIG_DIR / f"{args.agent}.yaml")
    if config.agent != args.agent:
        raise ConfigError(f"config is for agent {config.agent!r}, not {args.agent!r}")
    config = dataclasses.replace(config, seed=config.seed if args.seed is None else args.seed)
    out = Path(args.out or f"train_runs/{config.agent}-seed{config.seed}")
    workdir = Path(args.workdir or Path("train_runs") / "work" / out.name)
    if args.force and out.is_dir() and any(out.iterdir()):
        shutil.rmtree(out)
        shutil.rmtree(workdir, ignore_errors=True)
    prepare_output(out, refusal="pass --force to overwrite it")
    return config, out, workdir


def resumed_run(args) -> tuple[RunConfig, Path, Path, dict]:
    """Config, folders and manifest of the run in ``--resume DIR``."""
    out = Path(args.resume)
    manifest_path = out / "manifest.json"
    if not manifest_path.is_file():
        raise UsageError(f"cannot resume {out}: no manifest.json there")
    manifest = json.loads(manifest_path.read_text())
    workdir = Path(manifest["workdir"])
    if not (workdir / "last.zip").is_file():
        raise UsageError(f"cannot resume {out}: no last checkpoint {workdir / 'last.zip'}")
    return load_run_config(out / "config.yaml"), out, workdir, manifest


def main(argv=None) -> int:
    """Entry point; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    try:
        if args.resume:
            config, out, workdir, manifest = resumed_run(args)
        else:
            (config, out, workdir), manifest = fresh_run(args), {}
        if args.steps is not None:
            config = dataclasses.replace(
                config, train=dataclasses.replace(config.train, total_steps=args.steps)
            )
        from learning.trainer import Trainer

        trainer = Trainer(config, out, workdir, manifest)
        command = "python -m learning.train " + " ".join(map(shlex.quote, argv))
        return trainer.run(command)
    except (ConfigError, UsageError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
