"""Replay of single transitions, sampled with their episode-aware history windows.

Storage is stable-baselines3's flat ring buffer (one row per env step) plus, per row, the
step's index inside its episode. A sampled transition ``t`` comes back with the window that
the actor saw when it acted at ``t`` and the window it will see at ``t + 1``; both are
rebuilt from the ring at sampling time, zero-padded, and never reach across an episode
start, nor into rows the ring has already overwritten.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from learning.algos.recurrent.history import DEFAULT_WINDOW, History


class HistoryReplayBuffer(ReplayBuffer):
    """SB3 replay buffer whose samples carry history windows of length ``window``.

    ``sample`` returns a :class:`ReplayBufferSamples` whose ``observations`` and
    ``next_observations`` are :class:`~learning.algos.recurrent.history.History` batches
    (``steps`` of shape (B, L, obs_dim + act_dim), ``lengths`` of shape (B,)); actions,
    rewards and dones are SB3's (B, act_dim), (B, 1), (B, 1). Time-limit truncations do
    not count as terminal, as in SB3.

    Parameters
    ----------
    buffer_size, observation_space, action_space, device, n_envs, handle_timeout_termination
        As for :class:`stable_baselines3.common.buffers.ReplayBuffer`.
    optimize_memory_usage : bool
        Must be False (the windows need ``next_observations`` stored per row).
    window : int
        History length L, >= 1.
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        window: int = DEFAULT_WINDOW,
    ):
        if optimize_memory_usage:
            raise ValueError("HistoryReplayBuffer needs optimize_memory_usage=False")
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device,
            n_envs,
            handle_timeout_termination=handle_timeout_termination,
        )
        self.window = window
        self.episode_steps = np.zeros((self.buffer_size, self.n_envs), dtype=np.int64)
        self._next_episode_step = np.zeros(self.n_envs, dtype=np.int64)

    def start_episodes(self, episode_start: np.ndarray) -> None:
        """Mark that each env flagged in ``episode_start`` (n_envs,) opens an episode next row.

        Needed when the env is reset without a ``done`` (a fresh ``learn`` call); after a
        ``done`` the next row opens an episode anyway.
        """
        self._next_episode_step[np.asarray(episode_start, dtype=bool)] = 0

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """Store one transition per env (shapes as SB3's) and its step index in the episode."""
        self.episode_steps[self.pos] = self._next_episode_step
        done = np.asarray(done, dtype=bool)
        self._next_episode_step = np.where(done, 0, self._next_episode_step + 1)
        super().add(obs, next_obs, action, reward, done, infos)

    def _get_samples(
        self, batch_inds: np.ndarray, env: VecNormalize | None = None
    ) -> ReplayBufferSamples:
        # SB3 seeds and samples with numpy's global generator; so do we, for reproducibility
        env_inds = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))  # noqa: NPY002
        (steps, lengths), (next_steps, next_lengths) = self.windows(batch_inds, env_inds, env)
        timeouts = self.timeouts[batch_inds, env_inds]
        data = (
            self.actions[batch_inds, env_inds, :],
            (self.dones[batch_inds, env_inds] * (1 - timeouts)).reshape(-1, 1),
            self._normalize_reward(self.rewards[batch_inds, env_inds].reshape(-1, 1), env),
        )
        actions, dones, rewards = map(self.to_torch, data)
        return ReplayBufferSamples(
            observations=self._history(steps, lengths),
            actions=actions,
            next_observations=self._history(next_steps, next_lengths),
            dones=dones,
            rewards=rewards,
        )

    def windows(
        self, rows: np.ndarray, env_inds: np.ndarray, env: VecNormalize | None = None
    ) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
        """The windows at and after the transitions stored in ``rows`` of ``env_inds``.

        Parameters
        ----------
        rows, env_inds : int arrays (B,)
            Ring rows and env columns of the transitions ``t``.
        env : VecNormalize, optional
            Normalises the stored (raw) observations, as SB3 does at sampling time.

        Returns
        -------
        (steps, lengths), (next_steps, next_lengths)
            float32 (B, L, step_dim) and int64 (B,) each: the window ending at ``o_t``
            and the one ending at ``o_{t+1}`` (the stored next observation, with
            ``a_t`` as its previous action).
        """
        window = self.window
        lengths = self._valid_lengths(rows, env_inds)  # (B,)
        slots = np.arange(window)  # (L,)
        valid = slots[None, :] < lengths[:, None]  # (B, L)
        idx = (rows[:, None] - lengths[:, None] + 1 + slots[None, :]) % self.buffer_size  # (B, L)
        cols = env_inds[:, None]
        obs = self._normalize_obs(self.observations[idx, cols], env)  # (B, L, obs_dim)
        prev_ok = (self.episode_steps[idx, cols] > 0) & (self._age(idx) + 1 < self._size())
        prev_action = self.actions[(idx - 1) % self.buffer_size, cols] * prev_ok[..., None]
        steps = np.concatenate([obs, prev_action], axis=-1) * valid[..., None]  # (B, L, step_dim)

        next_obs = self._normalize_obs(self.next_observations[rows, env_inds], env)  # (B, obs_dim)
        next_step = np.concatenate([next_obs, self.actions[rows, env_inds]], axis=-1)
        extended = np.concatenate([steps, np.zeros_like(steps[:, :1])], axis=1)  # (B, L+1, F)
        extended[np.arange(len(rows)), lengths] = next_step
        shift = (lengths == window).astype(np.int64)  # a full window drops its oldest step
        next_steps = extended[np.arange(len(rows))[:, None], slots[None, :] + shift[:, None]]
        next_lengths = np.minimum(lengths + 1, window)
        return (steps.astype(np.float32), lengths), (next_steps.astype(np.float32), next_lengths)

    def _history(self, steps: np.ndarray, lengths: np.ndarray) -> History:
        """Windows as a :class:`History` on the buffer's device."""
        return History(self.to_torch(steps), th.as_tensor(lengths, device=self.device))

    def _size(self) -> int:
        """Rows currently holding data."""
        return self.buffer_size if self.full else self.pos

    def _age(self, rows: np.ndarray) -> np.ndarray:
        """Steps since each row was written (0 for the newest row)."""
        return (self.pos - 1 - rows) % self.buffer_size

    def _valid_lengths(self, rows: np.ndarray, env_inds: np.ndarray) -> np.ndarray:
        """Window length at each sampled row: capped by L, the episode start and overwriting."""
        in_episode = self.episode_steps[rows, env_inds] + 1
        still_stored = self._size() - self._age(rows)
        return np.minimum(np.minimum(in_episode, still_stored), self.window)
