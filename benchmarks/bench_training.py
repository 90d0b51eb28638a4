"""Training throughput of each agent: env steps/s, gradient steps/s, time to the target.

Usage::

    python benchmarks/bench_training.py [--agents ppo td3 ...] [--steps 2000] [--updates 300]

For each agent (default config from ``learning/configs/<agent>.yaml``, one thread):

* env steps/s: ``SSMRTrackingEnv.step`` with random actions (plant + EKF + observation +
  reward), no learning;
* gradient steps/s: ``model.train`` timed on its own, after ``learning_starts`` random
  steps (off-policy) or one rollout (PPO; one PPO gradient step is one mini-batch);
* time to the target: from the shipped run (``learning/agents/<agent>/``), the training wall
  time of the first periodic evaluation with score <= 1 (both targets met on the evaluation
  seed), and the whole run's wall and CPU time, read from ``evaluations.csv`` and
  ``manifest.json``. The machine is shared, so wall times are upper bounds of a free core.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from learning.algorithms import get_spec
from learning.config import load_run_config
from learning.env import SSMRTrackingEnv

ROOT = Path(__file__).resolve().parents[1]


def env_steps_per_s(config, steps: int) -> float:
    """Random-action steps per second of one environment copy."""
    env = SSMRTrackingEnv(config.env)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (steps, 2)).astype(np.float32)
    tic = time.perf_counter()
    for action in actions:
        if any(env.step(action)[2:4]):
            env.reset()
    return steps / (time.perf_counter() - tic)


def gradient_steps_per_s(config, updates: int) -> float:
    """``model.train`` gradient steps per second with the agent's default networks."""
    from stable_baselines3.common.env_util import make_vec_env

    spec = get_spec(config.agent)
    env = make_vec_env(
        SSMRTrackingEnv, config.train.n_envs, seed=0, env_kwargs={"config": config.env}
    )
    model = spec.build(env, config.algorithm, 0, None)
    if hasattr(model, "replay_buffer"):
        model.learn(max(config.algorithm.learning_starts, config.algorithm.batch_size) + 1)
        tic = time.perf_counter()
        model.train(gradient_steps=updates, batch_size=config.algorithm.batch_size)
        return updates / (time.perf_counter() - tic)
    model.learn(model.n_steps * model.n_envs)
    per_train = model.n_epochs * math.ceil(model.n_steps * model.n_envs / model.batch_size)
    repeats = max(1, updates // per_train)
    tic = time.perf_counter()
    for _ in range(repeats):
        model.train()
    return repeats * per_train / (time.perf_counter() - tic)


def time_to_target(agent: str) -> dict:
    """Wall time to the first evaluation meeting both targets, and the run's totals."""
    folder = ROOT / "learning" / "agents" / agent
    if not (folder / "manifest.json").is_file():
        return {}
    manifest = json.loads((folder / "manifest.json").read_text())
    with (folder / "evaluations.csv").open() as file:
        first = next((r for r in csv.DictReader(file) if float(r["score"]) <= 1.0), None)
    return {
        "target_wall_s": None if first is None else float(first["wall_s"]),
        "target_steps": None if first is None else int(first["steps"]),
        "run_wall_s": manifest["wall_time_s"],
        "run_cpu_s": manifest.get("cpu_time_s"),
        "run_steps": manifest["steps"],
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--agents",
        nargs="+",
        default=[
            "ppo",
            "ddpg",
            "td3",
            "sac",
            "ppo_lstm",
            "ddpg_lstm",
            "td3_lstm",
            "sac_lstm",
        ],
    )
    parser.add_argument("--steps", type=int, default=2000, help="env steps timed")
    parser.add_argument("--updates", type=int, default=300, help="gradient steps timed")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    print(f"{'agent':9} {'env st/s':>9} {'grad st/s':>10} {'target s':>9} {'at step':>8} "
          f"{'run wall s':>10} {'run cpu s':>9}")  # fmt: skip
    for agent in args.agents:
        config = load_run_config(ROOT / "learning" / "configs" / f"{agent}.yaml")
        env_rate = env_steps_per_s(config, args.steps)
        grad_rate = gradient_steps_per_s(config, args.updates)
        t = time_to_target(agent)
        print(
            f"{agent:9} {env_rate:9.0f} {grad_rate:10.0f} {_fmt(t.get('target_wall_s')):>9} "
            f"{_fmt(t.get('target_steps')):>8} {_fmt(t.get('run_wall_s')):>10} "
            f"{_fmt(t.get('run_cpu_s')):>9}"
        )


def _fmt(value) -> str:
    return "-" if value is None else f"{value:.0f}"


if __name__ == "__main__":
    main()
