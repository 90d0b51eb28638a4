"""From agent name to a lazily imported :class:`AgentSpec`.

An agent is anything with the stable-baselines3 model protocol that the training command,
the evaluation callback and :class:`learning.deploy.controller.LearnedController` rely on:

* ``learn(total_timesteps, callback=None, progress_bar=False, reset_num_timesteps=True)``
  with ``callback`` an SB3 ``BaseCallback`` (called as SB3 calls it: ``init_callback``,
  ``on_training_start``, ``on_step`` after every vectorised step, ``on_training_end``);
* ``predict(obs, state=None, episode_start=None, deterministic=True) -> (action, state)``
  for ``obs`` of shape (n_envs, obs_dim), ``episode_start`` a bool array (n_envs,);
  an MLP agent returns ``state=None``, a recurrent one its memory, fed back next call;
* ``save(path)``, ``num_timesteps``, ``get_env()`` and ``logger`` (an SB3 Logger);
* optionally ``save_replay_buffer(path)`` / ``load_replay_buffer(path)`` (off-policy), used
  when a run is resumed.

:class:`AgentSpec` builds and loads one: ``build(env, config, seed, tensorboard_log,
privileged_dim=0)`` gets an SB3 ``VecEnv`` (``TrainSettings.n_envs`` Monitor-wrapped copies
of :class:`learning.env.single.SSMRTrackingEnv`), the agent's frozen config dataclass instance
(read from the ``algorithm:`` section of the YAML, unknown keys rejected), the integer seed,
a TensorBoard folder (or None) and how many trailing observation entries only the critic
may read (``env.observation.privileged_size``, :mod:`learning.algos.privileged`; 0: none);
``load(path, env=None)`` reads a checkpoint zip written by ``save``.

The agents' names are :data:`controllers.agents.AGENTS`, the registry's too, and the hybrid
agents built on the NMPC, :data:`controllers.agents.HYBRIDS`; :data:`TRAINABLE` is both. Their
specs live in modules each with a ``SPECS`` dict by name, imported only when asked for, so
listing the agents imports no torch (:func:`spec_module`): :mod:`learning.algos.recurrent.ppo_lstm`
for PPO-LSTM (sb3-contrib's), :mod:`learning.algos.residual` for the residual agents,
:mod:`learning.algos.distilled` for the distilled policies, :mod:`learning.algos.sb3_agents` for
the others.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from controllers.agents import AGENTS, DISTILLED_AGENTS, HYBRIDS, RESIDUAL_AGENTS

__all__ = ["AGENTS", "TRAINABLE", "AgentSpec", "UnknownAgentError", "get_spec", "spec_module"]

#: Every agent with a spec: the paper's eight, then the hybrids.
TRAINABLE = (*AGENTS, *HYBRIDS)


def spec_module(name: str) -> str:
    """The module whose ``SPECS`` holds the :class:`AgentSpec` of agent ``name``."""
    if name == "ppo_lstm":
        return "learning.algos.recurrent.ppo_lstm"
    if name in RESIDUAL_AGENTS:
        return "learning.algos.residual"
    if name in DISTILLED_AGENTS:
        return "learning.algos.distilled"
    return "learning.algos.sb3_agents"


class UnknownAgentError(ValueError):
    """An agent name that is not in :data:`AGENTS` (or whose module is not available)."""


@dataclass(frozen=True)
class AgentSpec:
    """How to build and load one agent.

    Attributes
    ----------
    name : str
        A name of :data:`TRAINABLE`.
    recurrent : bool
        True if ``predict`` carries a memory state between calls.
    config : type
        Frozen dataclass of the agent's hyperparameters (the YAML ``algorithm:`` section).
    build : callable
        ``build(env, config, seed, tensorboard_log, privileged_dim=0) -> model``.
    load : callable
        ``load(path, env=None) -> model``.
    stochastic : bool
        True if the policy is a distribution (PPO, SAC): ``predict(deterministic=False)``
        samples it, ``deterministic=True`` takes its mean; False for deterministic actors.
    residual : bool
        True if the action corrects the NMPC's command: the run config must set
        ``env.residual`` (:mod:`learning.env.residual`), and only such agents may.
    """

    name: str
    recurrent: bool
    config: type
    build: Callable[..., Any]
    load: Callable[..., Any]
    stochastic: bool = False
    residual: bool = False


def get_spec(name: str) -> AgentSpec:
    """Import and return the :class:`AgentSpec` of agent ``name``."""
    if name not in TRAINABLE:
        raise UnknownAgentError(f"unknown agent {name!r}; agents: {', '.join(TRAINABLE)}")
    try:
        module = importlib.import_module(spec_module(name))
    except ModuleNotFoundError as error:
        raise UnknownAgentError(
            f"agent {name!r} is known but its module is not available ({error})"
        ) from None
    spec = module.SPECS.get(name)
    if not isinstance(spec, AgentSpec) or spec.name != name:
        raise UnknownAgentError(f"{spec_module(name)} has no AgentSpec of {name!r}")
    return spec
