"""Gradient updates per second of the off-policy agents: SB3's own loop against ours.

Usage::

    python -m benchmarks.bench_updates [--agents td3 sac_lstm ...] [--updates 96]
        [--rounds 3] [--threads 1 2] [--privileged off on]

For each agent at its shipped config (``learning/configs/<agent>.yaml``: networks, batch
size, window, ``gradient_steps`` per ``train`` call), with the asymmetric critic off and on
and at each torch thread count, two models from one seed are timed on one filled replay
buffer (random transitions, an episode every 600 rows, no env stepping in the timed part):

* ``stock``: ``build_off_policy(..., stock=True)``, SB3's ``train`` and replay sampling;
* ``ours``: the shipped classes (fused Adam, tensor replay gather, foreach Polyak, one loss
  read-back per ``train`` call, the actor's backward stopping at its own parameters).

Each round times ``--updates`` updates of each model, as ``train(gradient_steps)`` calls of
the config's size, stock then ours, so a change in the shared machine's load hits both;
the figure is the median over rounds of updates/s. The speed-up is ours / stock.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from pathlib import Path

import numpy as np
import torch
from stable_baselines3.common.logger import Logger

from controllers.agents import algorithm_and_backbone
from learning.algos.sb3_agents import OFF_POLICY_AGENTS, build_off_policy
from learning.config import load_run_config
from learning.env.sb3_vec import BatchedVecEnv

ROOT = Path(__file__).resolve().parents[1]
#: Rows per synthetic episode in the filled buffer (a 60-s episode at 0.1 s a step).
EPISODE_ROWS = 600


def agent_config(agent: str, privileged: bool):
    """The shipped run config of ``agent``, with the asymmetric critic on or off."""
    config = load_run_config(ROOT / "learning" / "configs" / f"{agent}.yaml")
    observation = dataclasses.replace(config.env.observation, privileged_critic=privileged)
    return dataclasses.replace(config, env=dataclasses.replace(config.env, observation=observation))


def fill(buffer, seed: int = 0) -> None:
    """Fill ``buffer`` to capacity with standard-normal observations and rewards, uniform
    actions in [-1, 1] and an episode end every :data:`EPISODE_ROWS` rows."""
    rng = np.random.default_rng(seed)
    n_envs = buffer.n_envs
    obs_dim, act_dim = buffer.obs_shape[0], buffer.action_dim
    block = 1024  # distinct random rows, reused cyclically (their values do not change speed)
    obs = rng.standard_normal((block + 1, n_envs, obs_dim)).astype(np.float32)
    actions = rng.uniform(-1, 1, (block, n_envs, act_dim)).astype(np.float32)
    rewards = rng.standard_normal((block, n_envs)).astype(np.float32)
    for row in range(buffer.buffer_size):
        k = row % block
        done = np.full(n_envs, row % EPISODE_ROWS == EPISODE_ROWS - 1)
        buffer.add(obs[k], obs[k + 1], actions[k], rewards[k], done, [{}] * n_envs)


def models(agent: str, privileged: bool) -> tuple:
    """(stock model, our model) of ``agent`` from seed 0, sharing one filled replay buffer."""
    config = agent_config(agent, privileged)
    env = BatchedVecEnv(config.train.n_envs, config.env, seed=0)
    algorithm, backbone = algorithm_and_backbone(agent)
    built = [
        build_off_policy(
            algorithm,
            backbone,
            env,
            config.algorithm,
            seed=0,
            privileged_dim=config.env.observation.privileged_size,
            stock=stock,
        )
        for stock in (True, False)
    ]
    fill(built[0].replay_buffer)
    # ours reads the same arrays through its own buffer class
    vars(built[1].replay_buffer).update(vars(built[0].replay_buffer))
    for model in built:
        model.set_logger(Logger(folder=None, output_formats=[]))
    return (*built, config.algorithm)


def time_updates(model, updates: int, gradient_steps: int, batch_size: int) -> float:
    """Updates per second of ``updates`` updates as ``train(gradient_steps)`` calls."""
    calls = max(1, updates // gradient_steps)
    tic = time.perf_counter()
    for _ in range(calls):
        model.train(gradient_steps=gradient_steps, batch_size=batch_size)
    return calls * gradient_steps / (time.perf_counter() - tic)


def compare(agent: str, privileged: bool, threads: int, updates: int, rounds: int):
    """Median updates/s of (stock, ours) over ``rounds`` interleaved rounds."""
    torch.set_num_threads(threads)
    stock, ours, algo = models(agent, privileged)
    for model in (stock, ours):  # warm-up: first-call allocations, fused-kernel set-up
        time_updates(model, algo.gradient_steps, algo.gradient_steps, algo.batch_size)
    rates = {"stock": [], "ours": []}
    for _ in range(rounds):
        for name, model in (("stock", stock), ("ours", ours)):
            rates[name].append(time_updates(model, updates, algo.gradient_steps, algo.batch_size))
    return statistics.median(rates["stock"]), statistics.median(rates["ours"])


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", nargs="+", default=list(OFF_POLICY_AGENTS))
    parser.add_argument("--updates", type=int, default=96, help="updates timed per round")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (median)")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--privileged", nargs="+", choices=["off", "on"], default=["off", "on"])
    args = parser.parse_args(argv)
    unknown = [agent for agent in args.agents if agent not in OFF_POLICY_AGENTS]
    if unknown:
        parser.error(f"not an off-policy agent: {', '.join(unknown)}")
    if min(args.updates, args.rounds, *args.threads) < 1:
        parser.error("--updates, --rounds and --threads must be >= 1")
    print(f"{'agent':9} {'priv':>4} {'thr':>3} {'stock up/s':>10} {'ours up/s':>9} {'speed-up':>8}")
    for agent in args.agents:
        for privileged in args.privileged:
            for threads in args.threads:
                stock, ours = compare(agent, privileged == "on", threads, args.updates, args.rounds)
                print(
                    f"{agent:9} {privileged:>4} {threads:3d} {stock:10.1f} {ours:9.1f} "
                    f"{ours / stock:7.2f}x",
                    flush=True,
                )


if __name__ == "__main__":
    main()
