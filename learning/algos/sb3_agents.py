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
from stable_baselines3 import DDPG, PPO, SAC, TD3
from stable_baselines3.common.noise import NormalActionNoise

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
    """DDPG: ``action_noise_std``, Gaussian exploration std of the normalised action."""

    action_noise_std: float = 0.1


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


class DDPGTracking(CriticLearningRate, DDPG):
    """DDPG (Lillicrap et al., 2016; SB3's TD3 with one critic, no delay, no target
    smoothing) with separate actor and critic learning rates."""


class TD3Tracking(CriticLearningRate, TD3):
    """TD3 (Fujimoto et al., 2018) with separate actor and critic learning rates."""


class SACTracking(CriticLearningRate, SAC):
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
):
    """The off-policy agent ``algorithm`` (ddpg, td3, sac) on ``backbone`` (mlp, lstm)."""
    agent = OFF_POLICY_AGENTS[agent_name(algorithm, backbone)]
    policy_kwargs = _policy_kwargs(backbone, config)
    policy = agent.policy
    if privileged_dim:
        policy_kwargs["privileged_dim"] = privileged_dim
        policy = agent.privileged_policy or policy
    model = agent.model_class(
        policy,
        env=env,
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
