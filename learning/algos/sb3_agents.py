"""The agents on stable-baselines3: PPO, and DDPG, TD3 and SAC on an MLP or an LSTM.

The off-policy agents are one grid, algorithm x backbone (:mod:`controllers.agents`)::

              mlp                            lstm
    ddpg      DDPG,  SB3's MlpPolicy          DDPG + HistoryMixin, RecurrentTD3Policy
    td3       TD3,   SB3's MlpPolicy          TD3  + HistoryMixin, RecurrentTD3Policy
    sac       SAC,   SB3's MlpPolicy          SAC  + HistoryMixin, RecurrentSACPolicy

built by the one :func:`build_off_policy`: the algorithm gives the SB3 class and its own
arguments (exploration noise, TD3's target smoothing and delay, SAC's entropy target), the
backbone the policy and its network arguments; the LSTM backbone adds
:class:`~learning.algos.recurrent.offpolicy.HistoryMixin`, SB3's hooks for history windows.
An MLP agent and its LSTM version differ only in the network and the data it is fed. PPO-LSTM
is sb3-contrib's RecurrentPPO (:mod:`learning.algos.recurrent.ppo_lstm`).

Hyperparameters default to Table 3 of Alcayaga et al. 2025 (actor lr 5.1e-4, critic lr
3.3e-4, gamma 0.95, replay 1e6, mini-batch 500, tau 0.0095, exploration noise std 0.1, TD3
target noise 0.1, PPO clip 0.2, GAE 0.95, horizon 40, SAC target entropy -5). SB3 runs
actor and critic at one learning rate; :class:`CriticLearningRate` gives the off-policy
critics their own (Table 3). PPO trains both networks with one Adam, so it takes one rate.

The off-policy classes train with SB3's losses and update rules but a faster loop
(:class:`FastTD3Updates`, :class:`FastSACUpdates`, :class:`TensorReplayBuffer`): fused Adam,
replay samples gathered straight into tensors, target networks averaged with one ``_foreach``
call per network and the losses read back once per ``train`` call instead of once per update.
``build_off_policy(..., stock=True)`` builds the same agent on SB3's own loop (the reference
of ``tests/test_updates.py`` and ``benchmarks/bench_updates.py``).

Every builder takes ``privileged_dim``: with it > 0 the last ``privileged_dim`` observation
entries are the critic's alone (:mod:`learning.algos.privileged`); with 0 the MLP agents'
model is SB3's ``MlpPolicy`` exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from stable_baselines3 import DDPG, PPO, SAC, TD3
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from controllers.agents import agent_name, algorithm_and_backbone
from learning.algos.privileged import (
    AsymmetricActorCriticPolicy,
    AsymmetricSACPolicy,
    AsymmetricTD3Policy,
)
from learning.algos.recurrent.history import DEFAULT_WINDOW
from learning.algos.recurrent.offpolicy import HistoryMixin
from learning.algos.recurrent.policies import RecurrentSACPolicy, RecurrentTD3Policy
from learning.algos.table import AgentSpec

ACTIVATIONS = {"relu": torch.nn.ReLU, "tanh": torch.nn.Tanh}


@dataclass(frozen=True)
class OffPolicyConfig:
    """Shared off-policy hyperparameters (Table 3 of Alcayaga et al. 2025 where it gives them).

    Attributes
    ----------
    actor_learning_rate, critic_learning_rate : float
        Adam step sizes (Table 3: 5.1e-4, 3.3e-4).
    gamma : float
        Discount per 0.1-s step (Table 3: 0.95, a 2-s horizon).
    buffer_size : int
        Replay capacity, transitions (Table 3: 1e6).
    batch_size : int
        Mini-batch (Table 3: 500).
    tau : float
        Polyak factor of the target networks (Table 3: 0.0095).
    learning_starts : int
        Random-action steps before the first update.
    train_freq, gradient_steps : int
        ``gradient_steps`` updates every ``train_freq`` environment steps (the
        update-to-data ratio is their quotient).
    actor_net, critic_net : tuple of int
        Hidden-layer widths.
    activation : {"relu", "tanh"}
    """

    actor_learning_rate: float = 5.1e-4
    critic_learning_rate: float = 3.3e-4
    gamma: float = 0.95
    buffer_size: int = 1_000_000
    batch_size: int = 500
    tau: float = 0.0095
    learning_starts: int = 2000
    train_freq: int = 1
    gradient_steps: int = 1
    actor_net: tuple[int, ...] = (32, 32)
    critic_net: tuple[int, ...] = (64, 64)
    activation: str = "relu"

    def __post_init__(self) -> None:
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {', '.join(ACTIVATIONS)}")
        if not (0 < self.gamma <= 1 and 0 < self.tau <= 1):
            raise ValueError("gamma and tau must be in (0, 1]")
        if min(self.buffer_size, self.batch_size, self.train_freq, self.gradient_steps) < 1:
            raise ValueError("buffer_size, batch_size, train_freq, gradient_steps must be >= 1")
        if self.actor_learning_rate <= 0 or self.critic_learning_rate <= 0:
            raise ValueError("learning rates must be > 0")


@dataclass(frozen=True)
class DDPGConfig(OffPolicyConfig):
    """DDPG (and TD3) exploration and actor start.

    Attributes
    ----------
    action_noise_std : float
        Gaussian exploration std of the normalised action.
    actor_start : int
        Environment steps before the actor's first update, the critic's burn-in (0: with the
        first update). Until then the actor stays as built and only the critic learns, from
        the exploration around it. A residual agent needs it: its correction changes the
        reward little, so an early critic's slope in the action is noise of one sign, and
        Adam moves an actor that starts at zero into tanh's saturation in about a hundred
        updates, where it stays.
    """

    action_noise_std: float = 0.1
    actor_start: int = 0

    def __post_init__(self) -> None:
        super().__post_init__()
        if isinstance(self.actor_start, bool) or not isinstance(self.actor_start, int):
            raise ValueError(
                f"actor_start must be a whole number of steps, got {self.actor_start!r}"
            )
        if self.actor_start < 0:
            raise ValueError(f"actor_start must be >= 0 steps, got {self.actor_start}")


@dataclass(frozen=True)
class TD3Config(DDPGConfig):
    """TD3: target policy smoothing std and clip, actor update period."""

    target_noise_std: float = 0.1
    target_noise_clip: float = 0.5
    policy_delay: int = 2


@dataclass(frozen=True)
class SACConfig(OffPolicyConfig):
    """SAC: target entropy (Table 3: -5 nats) and the initial entropy coefficient."""

    target_entropy: float = -5.0
    initial_ent_coef: float = 1.0


@dataclass(frozen=True)
class MemoryConfig:
    """The LSTM backbone's part of an agent's config (ours: short and tiny, for one CPU core).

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
    """:class:`DDPGConfig` plus :class:`MemoryConfig`."""


@dataclass(frozen=True)
class RecurrentTD3Config(MemoryConfig, TD3Config):
    """:class:`TD3Config` plus :class:`MemoryConfig`."""


@dataclass(frozen=True)
class RecurrentSACConfig(MemoryConfig, SACConfig):
    """:class:`SACConfig` plus :class:`MemoryConfig`."""


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters.

    Attributes
    ----------
    learning_rate : float
        One Adam for actor and critic.
    n_steps : int
        Rollout horizon per environment copy (Table 3: 40).
    batch_size, n_epochs : int
        Mini-batch and passes per rollout.
    gamma, gae_lambda, clip_range : float
        Table 3: 0.95, 0.95, 0.2.
    ent_coef, vf_coef, max_grad_norm : float
    log_std_init : float
        Initial log std of the Gaussian policy (normalised action).
    actor_net, critic_net : tuple of int
    activation : {"relu", "tanh"}
    """

    learning_rate: float = 5.1e-4
    n_steps: int = 40
    batch_size: int = 500
    n_epochs: int = 10
    gamma: float = 0.95
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    log_std_init: float = -1.0
    actor_net: tuple[int, ...] = (32, 32)
    critic_net: tuple[int, ...] = (64, 64)
    activation: str = "tanh"

    def __post_init__(self) -> None:
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {', '.join(ACTIVATIONS)}")
        if min(self.n_steps, self.batch_size, self.n_epochs) < 1:
            raise ValueError("n_steps, batch_size and n_epochs must be >= 1")


class CriticLearningRate:
    """Mixin: after SB3 sets every optimiser to the actor's rate, the critic gets its own."""

    critic_learning_rate: float

    def _update_learning_rate(self, optimizers) -> None:
        super()._update_learning_rate(optimizers)
        for group in self.critic.optimizer.param_groups:
            group["lr"] = self.critic_learning_rate


def fuse_adam(*optimizers: torch.optim.Optimizer) -> None:
    """Run every Adam in ``optimizers`` on torch's fused kernel (one pass over all parameters).

    The maths is Adam's; only the kernel changes (about 4x faster a step at these sizes on
    one CPU thread). Set on the parameter groups at each ``train`` call rather than at
    construction, because ``load_state_dict`` (SB3's ``load``) restores each group's saved
    ``fused``/``foreach`` flags.
    """
    for optimizer in optimizers:
        if isinstance(optimizer, torch.optim.Adam):
            for group in optimizer.param_groups:
                group["foreach"], group["fused"] = False, True


def polyak(params: list[torch.Tensor], targets: list[torch.Tensor], tau: float) -> None:
    """``target <- (1 - tau) target + tau param`` for every pair, as SB3's ``polyak_update``
    (the same two operations, so bit for bit the same), in two ``_foreach`` calls."""
    if not targets:
        return
    with torch.no_grad():
        torch._foreach_mul_(targets, 1 - tau)
        torch._foreach_add_(targets, params, alpha=tau)


class TensorReplayBuffer(ReplayBuffer):
    """SB3's replay buffer, sampled by indexing torch views of its arrays.

    Same storage, same two index draws from numpy's global generator (so the same batches as
    SB3's), but each field is one ``index_select`` into a fresh tensor instead of a numpy
    fancy index and a copy into torch. Falls back to SB3's sampling with a ``VecNormalize``
    env or ``optimize_memory_usage``.
    """

    def _get_samples(self, batch_inds: np.ndarray, env=None) -> ReplayBufferSamples:
        if env is not None or self.optimize_memory_usage:
            return super()._get_samples(batch_inds, env)
        env_inds = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))  # noqa: NPY002
        flat = torch.from_numpy(batch_inds * self.n_envs + env_inds)

        def gather(array: np.ndarray) -> torch.Tensor:
            rows = torch.from_numpy(array).reshape(self.buffer_size * self.n_envs, -1)
            return rows.index_select(0, flat).to(self.device)

        return ReplayBufferSamples(
            observations=gather(self.observations),
            actions=gather(self.actions),
            next_observations=gather(self.next_observations),
            dones=gather(self.dones) * (1 - gather(self.timeouts)),
            rewards=gather(self.rewards),
        )


def _record_means(logger, losses: dict[str, list[torch.Tensor]]) -> None:
    """Log the mean of each non-empty list of scalar tensors (one host read per key)."""
    for key, values in losses.items():
        if values:
            logger.record(key, torch.stack(values).mean().item())


class FastTD3Updates:
    """SB3's TD3 ``train`` (also DDPG's: one critic, no delay, no smoothing), faster.

    Per update, with ``y = r + gamma (1 - d) min_i Q'_i(s', clip(mu'(s') + clip(eps, -c, c),
    -1, 1))``, ``eps ~ N(0, sigma^2)``: every critic regresses ``Q_i(s, a)`` on ``y`` (sum of
    mean squared errors); every ``policy_delay``-th update the actor ascends ``Q_1(s, mu(s))``
    (once ``actor_start`` env steps are done, :class:`DDPGConfig`) and the targets move by
    Polyak averaging with ``tau``. Same losses, same order of random
    draws and same logger keys as SB3; the speed comes from :func:`fuse_adam`,
    :func:`polyak`, reading the losses back once per call, and the actor's backward pass
    stopping at the actor's parameters (SB3's also fills the critic's gradients, which the
    next critic update discards unread).
    """

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
        fuse_adam(self.actor.optimizer, self.critic.optimizer)
        actor_params = list(self.actor.parameters())
        averaged = [
            (list(self.critic.parameters()), list(self.critic_target.parameters()), self.tau),
            (list(self.actor.parameters()), list(self.actor_target.parameters()), self.tau),
            (self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0),
            (self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0),
        ]
        losses = {"train/actor_loss": [], "train/critic_loss": []}
        for _ in range(gradient_steps):
            self._n_updates += 1
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            critic_loss = self._critic_loss(data)
            losses["train/critic_loss"].append(critic_loss.detach())
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()
            if self._n_updates % self.policy_delay == 0:
                if self.num_timesteps >= getattr(self, "actor_start", 0):
                    actor_loss = -self.critic.q1_forward(
                        data.observations, self.actor(data.observations)
                    ).mean()
                    losses["train/actor_loss"].append(actor_loss.detach())
                    self.actor.optimizer.zero_grad()
                    actor_loss.backward(inputs=actor_params)
                    self.actor.optimizer.step()
                for params, targets, tau in averaged:
                    polyak(params, targets, tau)
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        _record_means(self.logger, losses)

    def _critic_loss(self, data: ReplayBufferSamples) -> torch.Tensor:
        """``sum_i mean (Q_i(s, a) - y)^2`` with TD3's smoothed target ``y`` (class docstring)."""
        discounts = data.discounts if data.discounts is not None else self.gamma
        with torch.no_grad():
            # drawn before the target actor runs, as SB3 does, so the random stream matches
            noise = torch.empty_like(data.actions).normal_(0, self.target_policy_noise)
            noise = noise.clamp(-self.target_noise_clip, self.target_noise_clip)
            next_actions = (self.actor_target(data.next_observations) + noise).clamp(-1, 1)
            next_q = torch.cat(self.critic_target(data.next_observations, next_actions), dim=1)
            next_q = next_q.min(dim=1, keepdim=True).values
            target_q = data.rewards + (1 - data.dones) * discounts * next_q
        current_q = self.critic(data.observations, data.actions)
        return sum(F.mse_loss(q, target_q) for q in current_q)


class FastSACUpdates:
    """SB3's SAC ``train``, faster (as :class:`FastTD3Updates`).

    Per update, with ``a~, log pi = actor(s)``: the entropy coefficient ``alpha = exp(log
    alpha)`` descends ``-log alpha (log pi + H_target)``; the critics regress on ``y = r +
    gamma (1 - d) (min_i Q'_i(s', a') - alpha log pi(a'|s'))``, ``a' ~ pi(.|s')`` (half the
    sum of mean squared errors); the actor descends ``alpha log pi - min_i Q_i(s, a~)``; every
    ``target_update_interval``-th update the critic targets move by Polyak averaging.
    """

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers.append(self.ent_coef_optimizer)
        self._update_learning_rate(optimizers)
        fuse_adam(*optimizers)
        actor_params = list(self.actor.parameters())
        averaged = [
            (list(self.critic.parameters()), list(self.critic_target.parameters()), self.tau),
            (self.batch_norm_stats, self.batch_norm_stats_target, 1.0),
        ]
        losses = {
            "train/ent_coef": [],
            "train/actor_loss": [],
            "train/critic_loss": [],
            "train/ent_coef_loss": [],
        }
        for gradient_step in range(gradient_steps):
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            if self.use_sde:
                self.actor.reset_noise()
            actions_pi, log_prob = self.actor.action_log_prob(data.observations)
            log_prob = log_prob.reshape(-1, 1)
            ent_coef = self._entropy_step(log_prob, losses["train/ent_coef_loss"])
            losses["train/ent_coef"].append(ent_coef.detach().reshape(()))

            critic_loss = self._critic_loss(data, ent_coef)
            losses["train/critic_loss"].append(critic_loss.detach())
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()

            q_pi = torch.cat(self.critic(data.observations, actions_pi), dim=1)
            actor_loss = (ent_coef * log_prob - q_pi.min(dim=1, keepdim=True).values).mean()
            losses["train/actor_loss"].append(actor_loss.detach())
            self.actor.optimizer.zero_grad()
            actor_loss.backward(inputs=actor_params)
            self.actor.optimizer.step()
            if gradient_step % self.target_update_interval == 0:
                for params, targets, tau in averaged:
                    polyak(params, targets, tau)
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        _record_means(self.logger, losses)

    def _entropy_step(self, log_prob: torch.Tensor, ent_coef_losses: list) -> torch.Tensor:
        """The coefficient alpha for this update; with ``ent_coef="auto"``, one Adam step
        on ``-log alpha (log pi + H_target)`` after reading it (SB3's order)."""
        if self.ent_coef_optimizer is None or self.log_ent_coef is None:
            return self.ent_coef_tensor
        ent_coef = torch.exp(self.log_ent_coef.detach())
        loss = -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()
        ent_coef_losses.append(loss.detach())
        self.ent_coef_optimizer.zero_grad()
        loss.backward()
        self.ent_coef_optimizer.step()
        return ent_coef

    def _critic_loss(self, data: ReplayBufferSamples, ent_coef: torch.Tensor) -> torch.Tensor:
        """``0.5 sum_i mean (Q_i(s, a) - y)^2`` with SAC's soft target ``y`` (class docstring)."""
        discounts = data.discounts if data.discounts is not None else self.gamma
        with torch.no_grad():
            next_actions, next_log_prob = self.actor.action_log_prob(data.next_observations)
            next_q = torch.cat(self.critic_target(data.next_observations, next_actions), dim=1)
            next_q = next_q.min(dim=1, keepdim=True).values
            next_q = next_q - ent_coef * next_log_prob.reshape(-1, 1)
            target_q = data.rewards + (1 - data.dones) * discounts * next_q
        current_q = self.critic(data.observations, data.actions)
        return 0.5 * sum(F.mse_loss(q, target_q) for q in current_q)


class DDPGTracking(CriticLearningRate, FastTD3Updates, DDPG):
    """DDPG (Lillicrap et al., 2016; SB3's TD3 with one critic, no delay, no target
    smoothing) with separate actor and critic learning rates."""


class TD3Tracking(CriticLearningRate, FastTD3Updates, TD3):
    """TD3 (Fujimoto et al., 2018) with separate actor and critic learning rates."""


class SACTracking(CriticLearningRate, FastSACUpdates, SAC):
    """SAC (Haarnoja et al., 2018) with separate actor and critic learning rates."""


class RecurrentDDPG(HistoryMixin, DDPGTracking):
    """:class:`DDPGTracking` on history windows."""

    policy_aliases: ClassVar[dict[str, type]] = {"LstmPolicy": RecurrentTD3Policy}


class RecurrentTD3(HistoryMixin, TD3Tracking):
    """:class:`TD3Tracking` on history windows."""

    policy_aliases: ClassVar[dict[str, type]] = {"LstmPolicy": RecurrentTD3Policy}


class RecurrentSAC(HistoryMixin, SACTracking):
    """:class:`SACTracking` with a squashed-Gaussian actor on history windows."""

    policy_aliases: ClassVar[dict[str, type]] = {"LstmPolicy": RecurrentSACPolicy}


@dataclass(frozen=True)
class OffPolicyAgent:
    """One cell of the algorithm x backbone grid: its SB3 class, config and policy.

    ``policy`` is what the class is built with; ``privileged_policy`` replaces it when the
    critic reads privileged entries (None: ``policy`` takes ``privileged_dim`` itself).
    """

    model_class: type
    config: type
    policy: str
    privileged_policy: type | None


#: The grid, by agent name.
OFF_POLICY_AGENTS = {
    "ddpg": OffPolicyAgent(DDPGTracking, DDPGConfig, "MlpPolicy", AsymmetricTD3Policy),
    "td3": OffPolicyAgent(TD3Tracking, TD3Config, "MlpPolicy", AsymmetricTD3Policy),
    "sac": OffPolicyAgent(SACTracking, SACConfig, "MlpPolicy", AsymmetricSACPolicy),
    "ddpg_lstm": OffPolicyAgent(RecurrentDDPG, RecurrentDDPGConfig, "LstmPolicy", None),
    "td3_lstm": OffPolicyAgent(RecurrentTD3, RecurrentTD3Config, "LstmPolicy", None),
    "sac_lstm": OffPolicyAgent(RecurrentSAC, RecurrentSACConfig, "LstmPolicy", None),
}


def stock_class(name: str) -> type:
    """The agent ``name``'s class on SB3's own ``train`` and replay sampling (without
    :class:`FastTD3Updates`, :class:`FastSACUpdates`): the reference that the benchmark
    times and the equivalence test compares against."""
    algorithm, backbone = algorithm_and_backbone(name)
    sb3_class = {"ddpg": DDPG, "td3": TD3, "sac": SAC}[algorithm]
    bases = (CriticLearningRate, sb3_class)
    if backbone != "mlp":
        bases = (HistoryMixin, *bases)
    aliases = OFF_POLICY_AGENTS[name].model_class.policy_aliases
    namespace = {"policy_aliases": aliases, "__module__": __name__}
    return type(f"Stock{sb3_class.__name__}_{backbone}", bases, namespace)


def _algorithm_kwargs(algorithm: str, config: OffPolicyConfig, env) -> dict:
    """What one algorithm adds to SB3's off-policy arguments: DDPG and TD3 explore with
    Gaussian noise of std ``action_noise_std`` on the normalised action, TD3 smooths its
    target and delays its actor, SAC tunes its entropy towards ``target_entropy``."""
    if algorithm == "sac":
        return dict(
            ent_coef=f"auto_{config.initial_ent_coef}", target_entropy=config.target_entropy
        )
    act_dim = env.action_space.shape[0]
    noise = NormalActionNoise(np.zeros(act_dim), np.full(act_dim, config.action_noise_std))
    if algorithm == "ddpg":
        return dict(action_noise=noise)
    return dict(
        action_noise=noise,
        policy_delay=config.policy_delay,
        target_policy_noise=config.target_noise_std,
        target_noise_clip=config.target_noise_clip,
    )


def _policy_kwargs(backbone: str, config: OffPolicyConfig) -> dict:
    """The networks: SB3's ``net_arch`` for the MLP, the window and sizes for the LSTM."""
    activation_fn = ACTIVATIONS[config.activation]
    if backbone == "mlp":
        net_arch = dict(pi=list(config.actor_net), qf=list(config.critic_net))
        return dict(net_arch=net_arch, activation_fn=activation_fn)
    return dict(
        window=config.window,
        lstm_hidden=config.lstm_hidden,
        actor_net=list(config.actor_net),
        critic_net=list(config.critic_net),
        activation_fn=activation_fn,
    )


def build_off_policy(
    algorithm: str,
    backbone: str,
    env,
    config: OffPolicyConfig,
    seed: int,
    tensorboard_log=None,
    privileged_dim: int = 0,
    stock: bool = False,
):
    """The off-policy agent ``algorithm`` (ddpg, td3, sac) on ``backbone`` (mlp, lstm);
    with ``stock``, on SB3's own update loop (:func:`stock_class`)."""
    name = agent_name(algorithm, backbone)
    agent = OFF_POLICY_AGENTS[name]
    model_class = stock_class(name) if stock else agent.model_class
    fast_replay = backbone == "mlp" and not stock
    replay_buffer_class = TensorReplayBuffer if fast_replay else None
    policy_kwargs = _policy_kwargs(backbone, config)
    policy = agent.policy
    if privileged_dim:
        policy_kwargs["privileged_dim"] = privileged_dim
        policy = agent.privileged_policy or policy
    model = model_class(
        policy,
        env=env,
        replay_buffer_class=replay_buffer_class,
        learning_rate=config.actor_learning_rate,
        buffer_size=config.buffer_size,
        learning_starts=config.learning_starts,
        batch_size=config.batch_size,
        tau=config.tau,
        gamma=config.gamma,
        train_freq=config.train_freq,
        gradient_steps=config.gradient_steps,
        policy_kwargs=policy_kwargs,
        tensorboard_log=tensorboard_log,
        seed=seed,
        device="cpu",
        verbose=0,
        **_algorithm_kwargs(algorithm, config, env),
    )
    model.critic_learning_rate = config.critic_learning_rate
    if algorithm != "sac":
        model.actor_start = config.actor_start  # saved with the model, so a resume keeps it
    return model


def ppo_kwargs(config: PPOConfig, seed: int, tensorboard_log=None, **policy_kwargs) -> dict:
    """Keyword arguments of SB3's PPO (and sb3-contrib's RecurrentPPO) for ``config``;
    ``policy_kwargs`` add to the policy's (e.g. the LSTM's size, ``privileged_dim``)."""
    return dict(
        learning_rate=config.learning_rate,
        n_steps=config.n_steps,
        batch_size=config.batch_size,
        n_epochs=config.n_epochs,
        gamma=config.gamma,
        gae_lambda=config.gae_lambda,
        clip_range=config.clip_range,
        ent_coef=config.ent_coef,
        vf_coef=config.vf_coef,
        max_grad_norm=config.max_grad_norm,
        policy_kwargs=dict(
            net_arch=dict(pi=list(config.actor_net), vf=list(config.critic_net)),
            activation_fn=ACTIVATIONS[config.activation],
            log_std_init=config.log_std_init,
            **policy_kwargs,
        ),
        tensorboard_log=tensorboard_log,
        seed=seed,
        device="cpu",
        verbose=0,
    )


def build_ppo(
    env, config: PPOConfig, seed: int, tensorboard_log=None, privileged_dim: int = 0
) -> PPO:
    """PPO with separate actor and critic MLPs."""
    if not privileged_dim:
        return PPO("MlpPolicy", env, **ppo_kwargs(config, seed, tensorboard_log))
    kwargs = ppo_kwargs(config, seed, tensorboard_log, privileged_dim=privileged_dim)
    return PPO(AsymmetricActorCriticPolicy, env, **kwargs)


def loader(cls):
    """``load(path, env=None)`` of an :class:`AgentSpec` for the SB3 class ``cls`` (CPU)."""

    def load(path, env=None):
        return cls.load(path, env=env, device="cpu")

    load.__doc__ = f"Load a {cls.__name__} checkpoint zip (CPU)."
    return load


def _off_policy_spec(name: str) -> AgentSpec:
    algorithm, backbone = algorithm_and_backbone(name)
    agent = OFF_POLICY_AGENTS[name]
    return AgentSpec(
        name,
        recurrent=backbone != "mlp",
        config=agent.config,
        build=partial(build_off_policy, algorithm, backbone),
        load=loader(agent.model_class),
        stochastic=algorithm == "sac",
    )


#: The agent specs of this module, by name (:mod:`learning.algos.table`).
SPECS = {
    "ppo": AgentSpec("ppo", False, PPOConfig, build_ppo, loader(PPO), stochastic=True),
    **{name: _off_policy_spec(name) for name in OFF_POLICY_AGENTS},
}
