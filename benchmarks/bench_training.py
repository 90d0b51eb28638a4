"""Training throughput of each agent: env steps/s, gradient steps/s, time to the target.

Usage::

    python benchmarks/bench_training.py [--agents ppo td3 ...] [--steps 2000] [--updates 300]
    python benchmarks/bench_training.py --training [--agents ppo ppo_lstm] [--train-steps 4000]

For each agent (the flat config ``learning/configs/flat/<agent>.yaml``, one thread):

* env steps/s: ``SSMRTrackingEnv.step`` with random actions (plant + EKF + observation +
  reward), no learning;
* gradient steps/s: ``model.train`` timed on its own, after ``learning_starts`` random
  steps (off-policy) or one rollout (PPO; one PPO gradient step is one mini-batch);
* time to the target: from the shipped run (``learning/agents/<agent>/``), the training wall
  time of the first periodic evaluation with score <= 1 (both targets met on the evaluation
  seed), and the whole run's wall and CPU time, read from ``evaluations.csv`` and
  ``manifest.json``. The machine is shared, so wall times are upper bounds of a free core.

With ``--training``: env steps/s and gradient steps/s IN training (``model.learn`` of
``--train-steps`` steps, collection and updates together, as the manifests'
``env_steps_per_s``), at n_envs = 1 (DummyVecEnv) and 16 (DummyVecEnv and the batched
vector env, ``train.vec_env: batched``), after a warm-up that fills ``learning_starts``
(off-policy) or runs one rollout (PPO), so every timed step trains.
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

from controllers import registry
from learning.algos.table import get_spec
from learning.config import load_run_config
from learning.env.single import SSMRTrackingEnv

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


def _training_env(config, n_envs: int, backend: str):
    if backend == "batched":
        from learning.env.sb3_vec import BatchedVecEnv

        return BatchedVecEnv(n_envs, config.env, seed=0)
    from stable_baselines3.common.env_util import make_vec_env

    return make_vec_env(SSMRTrackingEnv, n_envs, seed=0, env_kwargs={"config": config.env})


def training_rates(config, n_envs: int, backend: str, steps: int) -> tuple[float, float]:
    """(env steps/s, gradient steps/s) of ``model.learn`` on ``n_envs`` copies."""
    model = get_spec(config.agent).build(
        _training_env(config, n_envs, backend), config.algorithm, 0, None
    )
    off_policy = hasattr(model, "replay_buffer")
    if off_policy:
        warm = config.algorithm.learning_starts + n_envs
        per_update = 1
    else:
        warm = model.n_steps * n_envs
        per_update = math.ceil(model.n_steps * n_envs / model.batch_size)  # epochs -> batches
    model.learn(warm)
    steps0, updates0 = model.num_timesteps, model._n_updates
    tic = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    wall = time.perf_counter() - tic
    updates = (model._n_updates - updates0) * per_update
    return (model.num_timesteps - steps0) / wall, updates / wall


def training_table(agents, steps: int) -> None:
    """Print :func:`training_rates` per agent at n_envs 1 (dummy) and 16 (dummy, batched)."""
    print(f"{'agent':9} {'n_envs':>6} {'backend':>8} {'env st/s':>9} {'grad st/s':>10}")
    for agent in agents:
        config = load_run_config(ROOT / "learning" / "configs" / "flat" / f"{agent}.yaml")
        for n_envs, backend in ((1, "dummy"), (16, "dummy"), (16, "batched")):
            env_rate, grad_rate = training_rates(config, n_envs, backend, steps)
            print(f"{agent:9} {n_envs:6d} {backend:>8} {env_rate:9.0f} {grad_rate:10.0f}")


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
    parser.add_argument("--agents", nargs="+", default=registry.names(kind="learned"))
    parser.add_argument("--steps", type=int, default=2000, help="env steps timed")
    parser.add_argument("--updates", type=int, default=300, help="gradient steps timed")
    parser.add_argument(
        "--training", action="store_true", help="time model.learn at n_envs 1 and 16 instead"
    )
    parser.add_argument("--train-steps", type=int, default=4000, help="env steps of learn")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    if args.training:
        training_table(args.agents, args.train_steps)
        return
    print(
        f"{'agent':9} {'env st/s':>9} {'grad st/s':>10} {'target s':>9} {'at step':>8} "
        f"{'run wall s':>10} {'run cpu s':>9}"
    )
    for agent in args.agents:
        config = load_run_config(ROOT / "learning" / "configs" / "flat" / f"{agent}.yaml")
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
