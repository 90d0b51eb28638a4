"""Train an agent: ``python -m learning.train --agent NAME [options]``.

Usage::

    python -m learning.train --agent td3                      # learning/configs/td3.yaml
    python -m learning.train --agent sac --config my.yaml --seed 3 --steps 200000
    python -m learning.train --config my_td3.yaml               # the agent the file names
    python -m learning.train --agent td3 --config learning/configs/td3.yaml \
        --seed 0 --out runs/robust/td3-seed0    # as the shipped td3 was made
    python -m learning.train --agent ppo --n-envs 16 --vec-env batched   # one batched plant
    python -m learning.train --resume runs/robust/td3-seed0 --steps 300000

Works for every name of :func:`rl_trainable` (the eight agents and the residual ones; the
distilled policies learn by imitation, ``python -m learning.distill``) through its
:class:`~learning.algos.table.AgentSpec` (recurrent ones included): the spec builds the
model on a ``VecEnv`` of ``train.n_envs`` copies of ``SSMRTracking-v0`` (``--n-envs``; a
``DummyVecEnv``, or one batched plant with ``train.vec_env: batched``), then
``model.learn(steps, callback, progress_bar=True, reset_num_timesteps)`` runs with a
:class:`learning.evaluation.TrackingEvalCallback`.

Files. ``--out DIR`` (default ``train_runs/<agent>-seed<N>``) receives only what ships:
``model.zip`` (the best checkpoint by tracking score), ``config.yaml`` (the full config),
``evaluations.csv`` (periodic evaluations) and ``manifest.json`` (command, config, seed,
steps, wall time, git commit, throughput, the sha256 of model.zip and config.yaml that
loading verifies (:mod:`learning.integrity`) and the final evaluation of ``model.zip`` on
``train.final_seeds`` plus the short ``check`` runs the tests replay). They appear at the
first evaluation (``train.eval_freq`` steps), each replaced by ``os.replace`` of a complete
file. The bulky rest (TensorBoard logs, the last checkpoint, the replay buffer) goes to
``--workdir`` (default ``train_runs/work/<out name>-<key of the resolved --out>``,
git-ignored). An existing non-empty ``--out`` is refused unless ``--force``, which replaces
only the files this tool wrote there (:mod:`learning.training.run_folder`): the previous agent stays
until the new run has a better one, and the user's other files are never touched.
``--resume DIR`` continues the run in DIR from its last checkpoint (and its replay buffer,
if the agent has one and it was saved at the end or on Ctrl-C) up to ``--steps`` (default:
the config's), restarting the heading curriculum where it stopped; it loads them only from
the run's own working folder and only if their sha256 is the one the run recorded.

Bad input (unknown agent, bad config key or value, missing file, existing output) prints
``error: ...`` and exits with status 2; Ctrl-C saves the last checkpoint and exits 130.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
from pathlib import Path

from controllers.agents import DISTILLED_AGENTS
from harness.commands import UsageError, interruptible
from learning.algos.table import TRAINABLE
from learning.config import CONFIG_DIR, VEC_ENVS, ConfigError, RunConfig, load_run_config
from learning.deploy.integrity import CheckpointError, read_manifest, verify
from learning.training.run_folder import (
    RUN_FILES,
    check_resumable,
    claim_output,
    claim_workdir,
    default_workdir,
    is_run_manifest,
)


def rl_trainable() -> list[str]:
    """The agents trained by reinforcement learning here: :data:`TRAINABLE` (read when
    called, so an agent added to it is offered) less the distilled policies."""
    return [name for name in TRAINABLE if name not in DISTILLED_AGENTS]


def parse_args(argv=None) -> argparse.Namespace:
    """Parse the command line (see the module docstring)."""
    parser = argparse.ArgumentParser(
        prog="python -m learning.train", description="Train a tracking agent."
    )
    parser.add_argument(
        "--agent",
        choices=rl_trainable(),
        help="agent to train (default: the one --config names)",
    )
    parser.add_argument("--config", help="run config YAML (default learning/configs/<agent>.yaml)")
    parser.add_argument("--seed", type=int, help="override the config's seed")
    parser.add_argument("--steps", type=int, help="override train.total_steps")
    parser.add_argument("--n-envs", type=int, help="override train.n_envs")
    parser.add_argument(
        "--vec-env",
        "--vec-backend",  # its name until 2026-12-18
        dest="vec_env",
        choices=VEC_ENVS,
        help="override train.vec_env: dummy (DummyVecEnv) or batched (one batched plant)",
    )
    parser.add_argument("--out", help="output folder (default train_runs/<agent>-seed<N>)")
    parser.add_argument("--workdir", help="folder for logs, last checkpoint, replay buffer")
    parser.add_argument("--resume", metavar="DIR", help="continue the run whose --out was DIR")
    parser.add_argument(
        "--force", action="store_true", help="replace the training run in an existing --out"
    )
    args = parser.parse_args(argv)
    if args.resume is None and args.agent is None and args.config is None:
        parser.error("give --agent NAME, --config FILE (it names its agent) or --resume DIR")
    if args.resume and args.agent:
        parser.error("--resume takes its agent from DIR; give --agent or --resume, not both")
    if args.resume and (args.config or args.seed is not None or args.out):
        parser.error("--resume takes its config, seed and folder from DIR")
    if args.steps is not None and args.steps < 1:
        parser.error("--steps must be a positive integer")
    if args.n_envs is not None and args.n_envs < 1:
        parser.error("--n-envs must be a positive integer")
    if args.resume and (args.n_envs is not None or args.vec_env):
        parser.error("--resume takes its --n-envs and --vec-env from DIR")
    return args


def fresh_run(args) -> tuple[RunConfig, Path, Path, dict]:
    """Config, folders and initial manifest of a new run; refuses an existing output without
    --force and folders holding files this tool did not write."""
    config = load_run_config(args.config or CONFIG_DIR / f"{args.agent}.yaml")
    if args.agent is not None and config.agent != args.agent:
        raise ConfigError(f"config is for agent {config.agent!r}, not {args.agent!r}")
    if config.agent in DISTILLED_AGENTS:
        raise ConfigError(
            f"{config.agent} learns by imitation: train it with python -m learning.distill"
        )
    config = dataclasses.replace(config, seed=config.seed if args.seed is None else args.seed)
    overrides = {"n_envs": args.n_envs, "vec_env": args.vec_env}
    overrides = {name: value for name, value in overrides.items() if value is not None}
    config = dataclasses.replace(config, train=dataclasses.replace(config.train, **overrides))
    out = Path(args.out or f"train_runs/{config.agent}-seed{config.seed}")
    workdir = Path(args.workdir) if args.workdir else default_workdir(out)
    claim_output(out, args.force)
    return config, out, workdir, {"run_id": claim_workdir(workdir, out)}


def resumed_run(args) -> tuple[RunConfig, Path, Path, dict]:
    """Config, folders and manifest of the run in ``--resume DIR``, after checking that its
    files are the ones it recorded (:func:`learning.training.run_folder.check_resumable`)."""
    out = Path(args.resume)
    if not (out / "manifest.json").is_file():
        raise UsageError(f"cannot resume {out}: no manifest.json there")
    manifest = read_manifest(out)
    if not is_run_manifest(out / "manifest.json") or "run_id" not in manifest:
        raise UsageError(
            f"cannot resume {out}: its manifest.json records no run id (not a training run "
            "of this version); start a new run instead"
        )
    verify(out / "model.zip", out / "config.yaml")
    workdir = Path(args.workdir) if args.workdir else out / manifest.get("workdir", "")
    check_resumable(out, workdir, manifest)
    return load_run_config(out / "config.yaml"), out, workdir, manifest


#: What a finished run leaves in its ``--out`` folder.
def run_summary(out: Path, workdir: Path, manifest: dict) -> str:
    """The end of a finished run: a table (agent, env steps, wall and CPU time, and per
    reference the final evaluation's worst pos_rmse over its seeds against the target),
    where everything was written, and the next commands.

    The best *score* that chose ``model.zip`` is
    :func:`learning.training.evaluation.score`: the largest ratio pos_rmse / target over
    the evaluation seeds and both references, dimensionless (<= 1: every target met), or
    the mean of that over the grounds of ``train.eval_conditions`` where there are several.
    It is not the tuner's objective, the worst pos_rmse itself in m.
    """
    evaluation, train = manifest["evaluation"], manifest["config"]["train"]
    agent, seeds = manifest["agent"], evaluation["seeds"]
    lines = [
        f"finished: {agent}, {manifest['steps']:,} env steps, "
        f"{manifest['wall_time_s'] / 60:.1f} min wall, {manifest['cpu_time_s'] / 60:.1f} min CPU",
        "",
        f"final evaluation of model.zip: pos_rmse after 10 s (m), worst of seeds {seeds}",
        f"{'reference':<11}  {'worst':>7}  {'target':>7}  met",
    ]
    for name in ("lemniscate", "square"):
        worst, target = evaluation["worst"][name], train[f"target_{name}"]
        lines.append(
            f"{name:<11}  {worst:7.4f}  {target:7.4f}  {'yes' if worst <= target else 'no'}"
        )
    grounds = train.get("eval_conditions", ["nominal"])
    meaning = "the largest pos_rmse / target over the periodic evaluations' seeds and references"
    if len(grounds) > 1:
        meaning = f"the mean over the grounds {', '.join(grounds)} of {meaning}"
    lines += [
        f"best score {manifest['best_score']:.3f} ({meaning}; <= 1 meets every target)",
        "",
        f"wrote {out}/ ({', '.join(RUN_FILES)})",
        f"logs, last checkpoint and replay buffer in {workdir}/",
        "",
        "next:",
        f"  python -m scenarios.lemniscate --controller {out} --compare nmpc,pi --trust",
        f"  python -m scenarios.square --controller {out} --compare nmpc,pi --trust",
        f"  python -m learning.export --agent {agent} --checkpoint {out} --trust",
    ]
    return "\n".join(lines)


@interruptible
def main(argv=None) -> int:
    """Entry point; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    try:
        config, out, workdir, manifest = (resumed_run if args.resume else fresh_run)(args)
        if args.steps is not None:
            config = dataclasses.replace(
                config, train=dataclasses.replace(config.train, total_steps=args.steps)
            )
        from learning.training.trainer import Trainer

        trainer = Trainer(config, out, workdir, manifest, resumed=bool(args.resume))
        command = "python -m learning.train " + " ".join(map(shlex.quote, argv))
        status = trainer.run(command)
        if status == 0:
            print(run_summary(out, workdir, read_manifest(out)))
        return status
    except (ConfigError, CheckpointError, UsageError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
