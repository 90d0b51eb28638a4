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
        flat = th.from_numpy(batch_inds * self.n_envs + env_inds)
        dones = self._rows(self.dones)[flat] * (1 - self._rows(self.timeouts)[flat])
        rewards = self._rows(self.rewards)[flat]
        if env is not None:
            rewards = th.from_numpy(self._normalize_reward(rewards.numpy(), env))
        return ReplayBufferSamples(
            observations=self._history(steps, lengths),
            actions=self._rows(self.actions)[flat].to(self.device),
            next_observations=self._history(next_steps, next_lengths),
            dones=dones.to(self.device),
            rewards=rewards.to(self.device),
        )

    def windows(
        self, rows: np.ndarray, env_inds: np.ndarray, env: VecNormalize | None = None
    ) -> tuple[tuple[th.Tensor, th.Tensor], tuple[th.Tensor, th.Tensor]]:
        """The windows at and after the transitions stored in ``rows`` of ``env_inds``.

        Gathered in torch from views of the ring (one indexed read per field, no
        per-field numpy copies).

        Parameters
        ----------
        rows, env_inds : int arrays (B,)
            Ring rows and env columns of the transitions ``t``.
        env : VecNormalize, optional
            Normalises the stored (raw) observations, as SB3 does at sampling time.

        Returns
        -------
        (steps, lengths), (next_steps, next_lengths)
            float32 (B, L, step_dim) and int64 (B,) CPU tensors each: the window ending at
            ``o_t`` and the one ending at ``o_{t+1}`` (the stored next observation, with
            ``a_t`` as its previous action).
        """
        window, batch = self.window, len(rows)
        lengths = th.from_numpy(self._valid_lengths(rows, env_inds))  # (B,)
        slots = th.arange(window)  # (L,)
        valid = slots[None, :] < lengths[:, None]  # (B, L)
        start = th.from_numpy(rows)[:, None] - lengths[:, None] + 1
        idx = (start + slots[None, :]) % self.buffer_size  # (B, L) ring rows
        cols = th.from_numpy(env_inds)[:, None]
        flat = idx * self.n_envs + cols  # (B, L) rows of the (buffer_size * n_envs) views
        obs = self._normalized(self._rows(self.observations)[flat], env)  # (B, L, obs_dim)
        age = (self.pos - 1 - idx) % self.buffer_size
        prev_ok = (self._rows(self.episode_steps)[flat, 0] > 0) & (age + 1 < self._size())
        prev_flat = (idx - 1) % self.buffer_size * self.n_envs + cols
        prev_action = self._rows(self.actions)[prev_flat] * prev_ok[..., None]
        steps = th.cat([obs, prev_action], dim=-1) * valid[..., None]  # (B, L, step_dim)

        last = th.from_numpy(rows * self.n_envs + env_inds)  # (B,)
        next_obs = self._normalized(self._rows(self.next_observations)[last], env)
        next_step = th.cat([next_obs, self._rows(self.actions)[last]], dim=-1)  # (B, step_dim)
        extended = th.cat([steps, th.zeros_like(steps[:, :1])], dim=1)  # (B, L + 1, step_dim)
        batch_rows = th.arange(batch)
        extended[batch_rows, lengths] = next_step
        shift = (lengths == window).long()  # a full window drops its oldest step
        next_steps = extended[batch_rows[:, None], slots[None, :] + shift[:, None]]
        next_lengths = th.clamp(lengths + 1, max=window)
        return (steps, lengths), (next_steps, next_lengths)

    def _rows(self, array: np.ndarray) -> th.Tensor:
        """A (buffer_size * n_envs, width) torch view of a ring array (shares its memory)."""
        return th.from_numpy(array).reshape(self.buffer_size * self.n_envs, -1)

    def _normalized(self, obs: th.Tensor, env: VecNormalize | None) -> th.Tensor:
        """``obs`` as float32, through the env's observation normalisation (SB3's) if any."""
        if env is None:
            return obs.float()
        return th.from_numpy(self._normalize_obs(obs.numpy(), env).astype(np.float32))

    def _history(self, steps: th.Tensor, lengths: th.Tensor) -> History:
        """Windows as a :class:`History` on the buffer's device."""
        return History(steps.to(self.device), lengths.to(self.device))

    def _size(self) -> int:
        """Rows currently holding data."""
        return self.buffer_size if self.full else self.pos

    def _valid_lengths(self, rows: np.ndarray, env_inds: np.ndarray) -> np.ndarray:
        """Window length at each sampled row: capped by L, the episode start and overwriting."""
        in_episode = self.episode_steps[rows, env_inds] + 1
        still_stored = self._size() - (self.pos - 1 - rows) % self.buffer_size
        return np.minimum(np.minimum(in_episode, still_stored), self.window)
