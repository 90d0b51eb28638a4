"""The recurrent backbone and the three network types built on it (plain torch).

Where the LSTM sits follows Alcayaga et al. 2025, Sec. 6.3: it reads the history window
first and the dense layers that produce the action (deterministic actor), the distribution
parameters (stochastic actor) or the value (critics) come after it. Every actor and critic owns its
LSTM (LSTM-TD3; pomdp-baselines found an actor-critic shared one "performed poorly"); the
twin critics share the critic's LSTM (see :class:`QCritics`). As in LSTM-TD3's
"current feature extraction", the dense layers also get the current step ``x_t`` directly,
so with a window of one step every network is a feed-forward function of
``x_t = [o_t, a_{t-1}]``: ``head([LSTMCell(x_t, 0, 0), x_t])``.

An actor may be given a ``step_mask`` (float (step_dim,), ones and zeros): its encoder
multiplies every step of the window by it before anything else, so the entries it zeroes
(the privileged critic's, :mod:`learning.algos.privileged`) cannot reach the action.

None of these modules knows about the losses: SB3's TD3/DDPG/SAC train them unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch as th
from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution
from torch import nn

from learning.algos.recurrent.history import History

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0
"""Clamp of the Gaussian head's log standard deviation (SB3's SAC values)."""


def mlp(
    in_dim: int, net_arch: Sequence[int], activation: type[nn.Module]
) -> tuple[nn.Sequential, int]:
    """Dense layers ``in_dim -> net_arch[0] -> ...``, each with ``activation``; and their width."""
    layers: list[nn.Module] = []
    for width in net_arch:
        layers += [nn.Linear(in_dim, width), activation()]
        in_dim = width
    return nn.Sequential(*layers), in_dim


class HistoryEncoder(nn.Module):
    """LSTM over a history window from a zero state, read at the window's last valid step.

    Parameters
    ----------
    step_dim : int
        Width of one step ``[o_k, a_{k-1}]``.
    hidden : int
        LSTM hidden size H.
    step_mask : tensor (step_dim,), optional
        Multiplies every step first (module docstring); a non-persistent buffer.

    Notes
    -----
    ``forward(History(steps (B, L, step_dim), lengths (B,))) -> (B, H + step_dim)``:
    ``[h_t, x_t]`` with ``h_t`` the LSTM output after the ``lengths[b]`` valid steps.
    """

    def __init__(self, step_dim: int, hidden: int, step_mask: th.Tensor | None = None):
        super().__init__()
        self.lstm = nn.LSTM(step_dim, hidden, batch_first=True)
        self.out_dim = hidden + step_dim
        self.register_buffer("step_mask", step_mask, persistent=False)

    def forward(self, history: History) -> th.Tensor:
        steps = history.steps if self.step_mask is None else history.steps * self.step_mask
        outputs, _ = self.lstm(steps)  # (B, L, H), zero initial state
        rows = th.arange(len(history.lengths), device=steps.device)
        last = history.lengths - 1  # (B,)
        return th.cat([outputs[rows, last], steps[rows, last]], dim=1)


class DeterministicActor(nn.Module):
    """``mu(history) = tanh(W head([h_t, x_t]) + b)``: actions in [-1, 1], shape (B, act_dim)."""

    def __init__(
        self,
        step_dim: int,
        act_dim: int,
        hidden: int,
        net_arch: Sequence[int],
        activation: type[nn.Module],
        step_mask: th.Tensor | None = None,
    ):
        super().__init__()
        self.encoder = HistoryEncoder(step_dim, hidden, step_mask)
        self.latent, width = mlp(self.encoder.out_dim, net_arch, activation)
        self.mu = nn.Sequential(nn.Linear(width, act_dim), nn.Tanh())

    def forward(self, history: History) -> th.Tensor:
        return self.mu(self.latent(self.encoder(history)))


class SquashedGaussianActor(nn.Module):
    """SAC's actor: ``a = tanh(m + s * eps)`` with ``m, log s`` read off the recurrent features.

    ``forward(history, deterministic) -> (B, act_dim)`` and
    ``action_log_prob(history) -> ((B, act_dim), (B,))`` as SB3's SAC actor.
    """

    def __init__(
        self,
        step_dim: int,
        act_dim: int,
        hidden: int,
        net_arch: Sequence[int],
        activation: type[nn.Module],
        step_mask: th.Tensor | None = None,
    ):
        super().__init__()
        self.encoder = HistoryEncoder(step_dim, hidden, step_mask)
        self.latent, width = mlp(self.encoder.out_dim, net_arch, activation)
        self.mu = nn.Linear(width, act_dim)
        self.log_std = nn.Linear(width, act_dim)
        self.action_dist = SquashedDiagGaussianDistribution(act_dim)

    def dist_params(self, history: History) -> tuple[th.Tensor, th.Tensor]:
        """Mean and clamped log standard deviation before the squash, each (B, act_dim)."""
        latent = self.latent(self.encoder(history))
        return self.mu(latent), th.clamp(self.log_std(latent), LOG_STD_MIN, LOG_STD_MAX)

    def forward(self, history: History, deterministic: bool = False) -> th.Tensor:
        mean, log_std = self.dist_params(history)
        return self.action_dist.actions_from_params(mean, log_std, deterministic=deterministic)

    def action_log_prob(self, history: History) -> tuple[th.Tensor, th.Tensor]:
        mean, log_std = self.dist_params(history)
        return self.action_dist.log_prob_from_params(mean, log_std)


class QCritics(nn.Module):
    """``n_critics`` Q heads on one recurrent critic encoder: ``Q_i = head_i([h_t, x_t, a])``.

    The critic has its own LSTM (not the actor's); its twin heads share it, as the critic
    RNN of pomdp-baselines (Ni et al., 2022) does, which halves the critic's recurrent cost.
    ``forward(history, actions (B, act_dim)) -> tuple of n_critics tensors (B, 1)``;
    ``q1_forward`` returns the first only (SB3's ContinuousCritic protocol).

    When ``actions`` carry a graph (the actor's loss ``-Q(h, mu(h))``), the LSTM runs
    without one: the actor's gradient reaches Q only through ``a``, and the gradients it
    would leave on the critic's own weights are cleared before the critic's next step in
    SB3's TD3 and SAC, so the values and every applied update are unchanged while the
    wasted backward pass through the critic's LSTM is skipped (SB3's own ``q1_forward``
    likewise extracts features without a graph).
    """

    def __init__(
        self,
        step_dim: int,
        act_dim: int,
        hidden: int,
        net_arch: Sequence[int],
        activation: type[nn.Module],
        n_critics: int,
    ):
        super().__init__()
        self.encoder = HistoryEncoder(step_dim, hidden)
        heads = []
        for _ in range(n_critics):
            latent, width = mlp(self.encoder.out_dim + act_dim, net_arch, activation)
            heads.append(nn.Sequential(latent, nn.Linear(width, 1)))
        self.heads = nn.ModuleList(heads)

    def features(self, history: History, actions: th.Tensor) -> th.Tensor:
        """``[h_t, x_t, a]``, shape (B, H + step_dim + act_dim)."""
        with th.set_grad_enabled(th.is_grad_enabled() and not actions.requires_grad):
            memory = self.encoder(history)
        return th.cat([memory, actions], dim=1)

    def forward(self, history: History, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        features = self.features(history, actions)
        return tuple(head(features) for head in self.heads)

    def q1_forward(self, history: History, actions: th.Tensor) -> th.Tensor:
        return self.heads[0](self.features(history, actions))
