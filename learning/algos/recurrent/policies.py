"""SB3 policies for the recurrent off-policy agents: networks, optimisers and ``predict``.

A policy holds an actor, ``n_critics`` critics and their targets with the attribute names
SB3's TD3/DDPG/SAC expect (``actor``, ``actor_target``, ``critic``, ``critic_target``, each
with an ``optimizer``), so those algorithms train it unchanged. What differs from SB3's
MLP policies is the observation the networks take (a
:class:`~learning.algos.recurrent.history.History` window, not one observation) and ``predict``,
which carries that window in its ``state`` between calls.
"""

from __future__ import annotations

import copy
from abc import abstractmethod
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from learning.algos.privileged import actor_mask
from learning.algos.recurrent.history import (
    DEFAULT_WINDOW,
    History,
    HistoryState,
    empty_state,
    push,
    to_torch,
)
from learning.algos.recurrent.networks import DeterministicActor, QCritics, SquashedGaussianActor


class RecurrentPolicy(BasePolicy):
    """Actor + critics over history windows. Subclasses choose the actor (:meth:`make_actor`).

    Parameters
    ----------
    observation_space, action_space : gymnasium.spaces.Box
        Flat observation (obs_dim,) and action (act_dim,) spaces.
    lr_schedule : callable
        SB3 learning-rate schedule; the initial rate seeds both optimisers.
    window : int
        History length L (control steps).
    lstm_hidden : int
        LSTM hidden size of the actor and of the critic.
    actor_net, critic_net : sequence of int
        Dense layers after the LSTM in the actor and in each Q head.
    n_critics : int
        Number of Q networks (2 for TD3/SAC, 1 for DDPG).
    privileged_dim : int
        Trailing observation entries only the critics read (0: none); the actor's encoder
        masks them out of every step (:mod:`learning.algos.privileged`).
    activation_fn : nn.Module class
        Activation of the dense layers.
    optimizer_class, optimizer_kwargs
        As in SB3.
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        window: int = DEFAULT_WINDOW,
        lstm_hidden: int = 32,
        actor_net: Sequence[int] = (32, 32),
        critic_net: Sequence[int] = (64, 64),
        n_critics: int = 2,
        activation_fn: type[nn.Module] = nn.ReLU,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        privileged_dim: int = 0,
    ):
        super().__init__(
            observation_space,
            action_space,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            squash_output=True,
        )
        self.window, self.lstm_hidden, self.n_critics = window, lstm_hidden, n_critics
        self.actor_net, self.critic_net = list(actor_net), list(critic_net)
        self.activation_fn = activation_fn
        self.obs_dim = int(np.prod(observation_space.shape))
        self.act_dim = int(np.prod(action_space.shape))
        self.step_dim = self.obs_dim + self.act_dim
        self.privileged_dim = privileged_dim
        self.actor = self.make_actor()
        self.critic = QCritics(
            self.step_dim, self.act_dim, lstm_hidden, self.critic_net, activation_fn, n_critics
        )
        self.critic_target = self._frozen_copy(self.critic)
        for net in (self.actor, self.critic):
            net.optimizer = optimizer_class(
                net.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
            )

    @abstractmethod
    def make_actor(self) -> nn.Module:
        """The actor network (deterministic or squashed Gaussian), on :meth:`actor_step_mask`."""

    def actor_args(self) -> tuple:
        """The arguments every recurrent actor takes: ``(step_dim, act_dim, lstm_hidden,
        actor_net, activation_fn, actor_step_mask())``."""
        return (
            self.step_dim,
            self.act_dim,
            self.lstm_hidden,
            self.actor_net,
            self.activation_fn,
            self.actor_step_mask(),
        )

    def actor_step_mask(self) -> th.Tensor | None:
        """Mask of one step ``[o, a_prev]`` hiding the privileged entries (None if none)."""
        if not self.privileged_dim:
            return None
        return actor_mask(self.step_dim, self.privileged_dim, hidden_from=self.obs_dim)

    @staticmethod
    def _frozen_copy(module: nn.Module) -> nn.Module:
        """A target network: a copy of ``module`` kept in eval mode, updated by Polyak averaging."""
        target = copy.deepcopy(module)
        target.train(False)
        return target

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            lr_schedule=self._dummy_schedule,
            window=self.window,
            lstm_hidden=self.lstm_hidden,
            actor_net=self.actor_net,
            critic_net=self.critic_net,
            n_critics=self.n_critics,
            activation_fn=self.activation_fn,
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
        )
        if self.privileged_dim:  # absent from older checkpoints, which load with 0
            data.update(privileged_dim=self.privileged_dim)
        return data

    def set_training_mode(self, mode: bool) -> None:
        self.actor.train(mode)
        self.critic.train(mode)
        self.training = mode

    def initial_state(self, n_envs: int = 1) -> HistoryState:
        """Empty windows for ``n_envs`` environments."""
        return empty_state(n_envs, self.window, self.obs_dim, self.act_dim)

    def observe(
        self, obs: np.ndarray, state: HistoryState | None, episode_start: np.ndarray | None
    ) -> HistoryState:
        """Push observations (n_envs, obs_dim) into the windows; no state = new episodes."""
        obs = np.asarray(obs, dtype=np.float32).reshape(-1, self.obs_dim)
        if state is None:
            state, episode_start = self.initial_state(len(obs)), np.ones(len(obs), dtype=bool)
        elif episode_start is None:
            episode_start = np.zeros(len(obs), dtype=bool)
        return push(state, obs, episode_start)

    def act(self, state: HistoryState, deterministic: bool) -> np.ndarray:
        """Actor output for the windows of ``state``, scaled to [-1, 1], shape (n_envs, act_dim)."""
        if self.training:
            self.set_training_mode(False)
        with th.no_grad():
            return self._predict(to_torch(state, self.device), deterministic).cpu().numpy()

    def predict(
        self,
        observation: np.ndarray,
        state: HistoryState | tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, HistoryState]:
        """Act on ``observation`` (obs_dim,) or (n_envs, obs_dim) given the carried window.

        Parameters
        ----------
        observation : array (obs_dim,) or (n_envs, obs_dim)
        state : HistoryState or tuple, optional
            What the previous call returned; ``None`` starts new episodes.
        episode_start : bool array (n_envs,), optional
            True where ``observation`` opens an episode (the window is cleared first).
        deterministic : bool
            Mean action for the Gaussian actor (the deterministic actor ignores it).

        Returns
        -------
        action : array (act_dim,) or (n_envs, act_dim)
            In the action space's units.
        state : HistoryState
            The window including this step and the returned action; pass it back next call.
        """
        single = np.ndim(observation) == 1
        state = None if state is None else HistoryState(*state)
        state = self.observe(observation, state, episode_start)
        scaled = self.act(state, deterministic)
        action = self.unscale_action(scaled)
        return (action[0] if single else action), state._replace(last_action=scaled)


class RecurrentTD3Policy(RecurrentPolicy):
    """Deterministic recurrent actor with a target copy, for TD3 and DDPG."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.actor_target = self._frozen_copy(self.actor)

    def make_actor(self) -> nn.Module:
        return DeterministicActor(*self.actor_args())

    def _predict(self, observation: History, deterministic: bool = False) -> th.Tensor:
        return self.actor(observation)

    def forward(self, observation: History, deterministic: bool = False) -> th.Tensor:
        return self._predict(observation, deterministic)


class RecurrentSACPolicy(RecurrentPolicy):
    """Squashed-Gaussian recurrent actor, for SAC (SB3 passes ``use_sde``; it must be False)."""

    def __init__(self, *args, use_sde: bool = False, **kwargs):
        if use_sde:
            raise ValueError("RecurrentSACPolicy does not implement gSDE")
        super().__init__(*args, **kwargs)

    def make_actor(self) -> nn.Module:
        return SquashedGaussianActor(*self.actor_args())

    def _predict(self, observation: History, deterministic: bool = False) -> th.Tensor:
        return self.actor(observation, deterministic)

    def forward(self, observation: History, deterministic: bool = False) -> th.Tensor:
        return self._predict(observation, deterministic)
