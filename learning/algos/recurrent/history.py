"""The history window: the last ``L`` steps of the current episode, as the LSTM reads them.

Anchor: LSTM-TD3 (Meng et al., 2021, "Memory-based deep reinforcement learning for POMDPs"):
the recurrent networks see a short window of past observations and actions and run their
LSTM over it from a zero state at every pass, so training and acting compute exactly the
same function of the same window and no hidden state is ever stored or goes stale.

One step of the window is ``x_k = [o_k, a_{k-1}]`` (the observation and the action that led
to it; ``a_{k-1} = 0`` at an episode's first step), so ``step_dim = obs_dim + act_dim``.
Windows are *left-aligned*: the ``n`` valid steps of an episode occupy slots ``0 .. n-1``
(oldest first, ``x_t`` in slot ``n - 1``) and the slots after them are zero. Nothing from
before the episode start ever enters a window. A causal LSTM's output at slot ``n - 1``
depends only on slots ``0 .. n-1``, so the padding cannot leak into the features.

The same :func:`push` builds the window at test time (one control step at a time, carried
in the ``state`` of ``predict``) and during data collection; the replay buffer rebuilds the
identical window from stored transitions (``tests/test_recurrent.py`` checks both agree).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

if TYPE_CHECKING:  # torch only where tensors are made: the ONNX runtime pushes windows without it
    import torch as th

DEFAULT_WINDOW = 8
"""Default window length L (steps of 0.1 s); ours, LSTM-TD3 uses 1-5 on MuJoCo POMDPs."""


class History(NamedTuple):
    """A batch of left-aligned history windows as tensors (what the networks take).

    Attributes
    ----------
    steps : tensor (B, L, step_dim)
        ``[o_k, a_{k-1}]`` for the last ``lengths[b]`` steps of the episode, oldest first,
        zeros after them.
    lengths : int64 tensor (B,)
        Number of valid steps, in ``[1, L]``; slot ``lengths - 1`` holds the current step.
    """

    steps: th.Tensor
    lengths: th.Tensor


class HistoryState(NamedTuple):
    """The recurrent state ``predict`` carries between control steps (numpy, per env).

    Attributes
    ----------
    steps : float32 array (n_envs, L, step_dim)
        Left-aligned window up to and including the last observation pushed.
    lengths : int64 array (n_envs,)
        Valid steps in each window (0 before the first observation).
    last_action : float32 array (n_envs, act_dim)
        The action applied after the last observation, scaled to [-1, 1]; it becomes the
        ``a_{k-1}`` half of the next step.
    """

    steps: np.ndarray
    lengths: np.ndarray
    last_action: np.ndarray


def empty_state(n_envs: int, window: int, obs_dim: int, act_dim: int) -> HistoryState:
    """An all-empty state for ``n_envs`` environments (every window has length 0)."""
    return HistoryState(
        steps=np.zeros((n_envs, window, obs_dim + act_dim), dtype=np.float32),
        lengths=np.zeros(n_envs, dtype=np.int64),
        last_action=np.zeros((n_envs, act_dim), dtype=np.float32),
    )


def push(state: HistoryState, obs: np.ndarray, episode_start: np.ndarray) -> HistoryState:
    """Append ``[o_t, a_{t-1}]`` to each window, clearing the windows of new episodes first.

    Parameters
    ----------
    state : HistoryState
        Windows up to ``t - 1`` and ``last_action = a_{t-1}``; not modified.
    obs : array (n_envs, obs_dim)
        The observations ``o_t``.
    episode_start : bool array (n_envs,)
        True where ``o_t`` is the first observation of an episode: that window restarts
        empty and the previous action counts as zero.

    Returns
    -------
    HistoryState
        Windows up to ``t`` (full windows drop their oldest step); ``last_action`` is the
        input's, to be replaced by ``a_t`` once it is chosen.
    """
    starts = np.asarray(episode_start, dtype=bool).reshape(-1)
    steps = np.where(starts[:, None, None], 0.0, state.steps).astype(np.float32)
    lengths = np.where(starts, 0, state.lengths)
    prev_action = np.where(starts[:, None], 0.0, state.last_action)
    full = lengths == steps.shape[1]
    steps[full] = np.roll(steps[full], -1, axis=1)
    lengths = lengths - full
    steps[np.arange(len(steps)), lengths] = np.concatenate([obs, prev_action], axis=1)
    return HistoryState(steps, lengths + 1, state.last_action)


def to_torch(state: HistoryState, device: th.device | str = "cpu") -> History:
    """The windows of ``state`` as a :class:`History` batch on ``device``."""
    import torch as th

    return History(
        steps=th.as_tensor(state.steps, device=device),
        lengths=th.as_tensor(state.lengths, device=device),
    )
