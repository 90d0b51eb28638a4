"""The SB3 hooks that let DDPG, TD3 and SAC learn on history windows.

:class:`HistoryMixin` goes before an SB3 off-policy algorithm (as
:mod:`learning.algos.sb3_agents` composes the LSTM agents): the losses, target updates,
entropy tuning, logging, callbacks, progress bar, ``save``/``load`` and ``predict`` stay
stable-baselines3's own; the mixin only swaps the replay buffer for
:class:`~learning.algos.recurrent.replay.HistoryReplayBuffer` and keeps the window of each
training env, so the networks of :mod:`learning.algos.recurrent.policies` get windows both
when acting and when learning.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise

from learning.algos.recurrent.history import DEFAULT_WINDOW, HistoryState
from learning.algos.recurrent.replay import HistoryReplayBuffer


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
