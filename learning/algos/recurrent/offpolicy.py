"""Recurrent DDPG, TD3 and SAC: SB3's algorithms, unchanged, over history windows.

An algorithm x backbone split: the losses, target updates, entropy tuning, logging,
callbacks, progress bar, ``save``/``load`` and ``predict`` are stable-baselines3's own
TD3/DDPG/SAC; :class:`HistoryMixin` only swaps the replay buffer for
:class:`~learning.algos.recurrent.replay.HistoryReplayBuffer` and keeps the window of each
training env, so the networks of :mod:`learning.algos.recurrent.policies` get windows both when
acting and when learning. DDPG is TD3 without target smoothing, twin critics or delay, as
SB3 does it. The hyperparameters are the MLP agents' dataclasses
(:mod:`learning.algos.sb3_agents`) plus the window and the LSTM size, and the critic keeps its
own learning rate the same way, so an MLP agent and its LSTM variant differ only in the
network and the data it is fed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from stable_baselines3 import DDPG, SAC, TD3
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise

from learning.algos.recurrent.history import DEFAULT_WINDOW, HistoryState
from learning.algos.recurrent.policies import RecurrentSACPolicy, RecurrentTD3Policy
from learning.algos.recurrent.replay import HistoryReplayBuffer
from learning.algos.sb3_agents import (
    ACTIVATIONS,
    DDPGConfig,
    OffPolicyConfig,
    SACConfig,
    TD3Config,
    _CriticLearningRate,
    off_policy_kwargs,
)
from learning.algos.table import AgentSpec


class HistoryMixin:
    """Give an SB3 off-policy algorithm a history-window replay and per-env rollout windows.

    The window length is ``policy_kwargs["window"]`` (default
    :data:`~learning.algos.recurrent.history.DEFAULT_WINDOW`), shared by policy and buffer.
    During collection ``_rollout_state`` holds each env's window and the action actually
    applied (noise and warm-up included); it is cleared at every episode start, exactly as
    ``predict`` clears it at test time.
    """

    _rollout_state: HistoryState | None = None

    def _setup_model(self) -> None:
        window = self.policy_kwargs.setdefault("window", DEFAULT_WINDOW)
        self.replay_buffer_class = HistoryReplayBuffer
        self.replay_buffer_kwargs = {**self.replay_buffer_kwargs, "window": window}
        super()._setup_model()

    def _setup_learn(self, *args, **kwargs):
        """SB3's set-up; an env reset there (new run, loaded model) also opens replay episodes."""
        total_timesteps, callback = super()._setup_learn(*args, **kwargs)
        self.replay_buffer.start_episodes(self._last_episode_starts)
        return total_timesteps, callback

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """SB3's exploration (warm-up uniform, else policy + noise) on the rollout windows."""
        state = self.policy.observe(self._last_obs, self._rollout_state, self._last_episode_starts)
        if self.num_timesteps < learning_starts:
            uniform = np.array([self.action_space.sample() for _ in range(n_envs)])
            scaled = self.policy.scale_action(uniform)
        else:
            scaled = self.policy.act(state, deterministic=False)
        if action_noise is not None:
            scaled = np.clip(scaled + action_noise(), -1, 1)
        self._rollout_state = state._replace(last_action=scaled.astype(np.float32))
        return self.policy.unscale_action(scaled), scaled

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray,
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """SB3's storage; ``dones`` mark the next observations as episode starts."""
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        self._last_episode_starts = np.asarray(dones, dtype=bool)

    def _excluded_save_params(self) -> list[str]:
        """Not saved: the rollout's windows and last observation (a loaded model resets)."""
        rollout = ["_rollout_state", "_last_obs", "_last_original_obs"]
        return [*super()._excluded_save_params(), *rollout]


class RecurrentTD3(HistoryMixin, _CriticLearningRate, TD3):
    """TD3 (Fujimoto et al., 2018) on history windows; the critic has its own learning rate."""

    policy_aliases: ClassVar[dict[str, type]] = {"LstmPolicy": RecurrentTD3Policy}


class RecurrentDDPG(HistoryMixin, _CriticLearningRate, DDPG):
    """DDPG (Lillicrap et al., 2016), SB3's TD3 special case, on history windows."""

    policy_aliases: ClassVar[dict[str, type]] = {"LstmPolicy": RecurrentTD3Policy}


class RecurrentSAC(HistoryMixin, _CriticLearningRate, SAC):
    """SAC (Haarnoja et al., 2018) with a squashed-Gaussian actor on history windows."""

    policy_aliases: ClassVar[dict[str, type]] = {"LstmPolicy": RecurrentSACPolicy}


@dataclass(frozen=True)
class MemoryConfig:
    """The recurrent part of an agent's config (ours: short and tiny, for one CPU core).

    A mixin placed before an MLP agent's config dataclass, whose checks it extends.

    Attributes
    ----------
    window : int
        History length L, in control steps of 0.1 s (>= 1; 1 = feed-forward on
        [o_t, a_{t-1}]): the actor and the critics see the last L * 0.1 s of the episode.
        Set it in the YAML's ``algorithm:`` section; the shipped agents use 5 (0.5 s).
    lstm_hidden : int
        LSTM hidden size of the actor and of the critic.
    """

    window: int = DEFAULT_WINDOW
    lstm_hidden: int = 32

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.window < 1 or self.lstm_hidden < 1:
            raise ValueError("window and lstm_hidden must be >= 1")


@dataclass(frozen=True)
class RecurrentDDPGConfig(MemoryConfig, DDPGConfig):
    """:class:`~learning.algos.sb3_agents.DDPGConfig` plus :class:`MemoryConfig`."""


@dataclass(frozen=True)
class RecurrentTD3Config(MemoryConfig, TD3Config):
    """:class:`~learning.algos.sb3_agents.TD3Config` plus :class:`MemoryConfig`."""


@dataclass(frozen=True)
class RecurrentSACConfig(MemoryConfig, SACConfig):
    """:class:`~learning.algos.sb3_agents.SACConfig` plus :class:`MemoryConfig`."""


def _common_kwargs(
    config: OffPolicyConfig, env, seed: int, tensorboard_log, privileged_dim: int
) -> dict:
    """The MLP agents' constructor arguments with the LSTM policy and its window."""
    lstm = dict(
        window=config.window,
        lstm_hidden=config.lstm_hidden,
        actor_net=list(config.actor_net),
        critic_net=list(config.critic_net),
        activation_fn=ACTIVATIONS[config.activation],
    )
    kwargs = off_policy_kwargs(config, env, seed, tensorboard_log, lstm, privileged_dim)
    return dict(policy="LstmPolicy", **kwargs)


def _noise(config: DDPGConfig, env) -> NormalActionNoise:
    """Gaussian exploration noise of std ``action_noise_std`` on the normalised action."""
    act_dim = env.action_space.shape[0]
    return NormalActionNoise(np.zeros(act_dim), np.full(act_dim, config.action_noise_std))


def _with_critic_rate(model, config: OffPolicyConfig):
    model.critic_learning_rate = config.critic_learning_rate
    return model


def build_ddpg_lstm(
    env, config: RecurrentDDPGConfig, seed: int, tensorboard_log=None, privileged_dim: int = 0
) -> RecurrentDDPG:
    """Recurrent DDPG: one critic, no delay, no target smoothing."""
    kwargs = _common_kwargs(config, env, seed, tensorboard_log, privileged_dim)
    model = RecurrentDDPG(action_noise=_noise(config, env), **kwargs)
    return _with_critic_rate(model, config)


def build_td3_lstm(
    env, config: RecurrentTD3Config, seed: int, tensorboard_log=None, privileged_dim: int = 0
) -> RecurrentTD3:
    """Recurrent TD3: twin Q heads, delayed actor updates, target policy smoothing."""
    model = RecurrentTD3(
        action_noise=_noise(config, env),
        policy_delay=config.policy_delay,
        target_policy_noise=config.target_noise_std,
        target_noise_clip=config.target_noise_clip,
        **_common_kwargs(config, env, seed, tensorboard_log, privileged_dim),
    )
    return _with_critic_rate(model, config)


def build_sac_lstm(
    env, config: RecurrentSACConfig, seed: int, tensorboard_log=None, privileged_dim: int = 0
) -> RecurrentSAC:
    """Recurrent SAC with automatic entropy tuning towards ``target_entropy``."""
    model = RecurrentSAC(
        ent_coef=f"auto_{config.initial_ent_coef}",
        target_entropy=config.target_entropy,
        **_common_kwargs(config, env, seed, tensorboard_log, privileged_dim),
    )
    return _with_critic_rate(model, config)


def _loader(cls):
    def load(path, env=None):
        return cls.load(path, env=env, device="cpu")

    load.__doc__ = f"Load a {cls.__name__} checkpoint zip (CPU)."
    return load


DDPG_SPEC = AgentSpec(
    "ddpg_lstm", True, RecurrentDDPGConfig, build_ddpg_lstm, _loader(RecurrentDDPG)
)
TD3_SPEC = AgentSpec("td3_lstm", True, RecurrentTD3Config, build_td3_lstm, _loader(RecurrentTD3))
SAC_SPEC = AgentSpec(
    "sac_lstm", True, RecurrentSACConfig, build_sac_lstm, _loader(RecurrentSAC), stochastic=True
)
