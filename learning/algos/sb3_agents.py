"""The four MLP agents on stable-baselines3: PPO, DDPG, TD3, SAC as :class:`AgentSpec`.

Hyperparameters default to paper Table 3 (actor lr 5.1e-4, critic lr 3.3e-4, gamma 0.95,
replay 1e6, mini-batch 500, tau 0.0095, exploration noise std 0.1, TD3 target noise 0.1,
PPO clip 0.2, GAE 0.95, horizon 40, SAC target entropy -5). SB3 runs actor and critic at
one learning rate; :class:`_CriticLearningRate` gives the off-policy critics their own
(Table 3). PPO trains both networks with one Adam, so it takes one rate.

Every builder takes ``privileged_dim``: with it > 0 the last ``privileged_dim`` observation
entries are the critic's alone (:mod:`learning.algos.privileged`); with 0 the model is SB3's
``MlpPolicy`` exactly as before.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from stable_baselines3 import DDPG, PPO, SAC, TD3
from stable_baselines3.common.noise import NormalActionNoise

from learning.algos.privileged import (
    AsymmetricActorCriticPolicy,
    AsymmetricSACPolicy,
    AsymmetricTD3Policy,
)
from learning.algos.table import AgentSpec

ACTIVATIONS = {"relu": torch.nn.ReLU, "tanh": torch.nn.Tanh}


@dataclass(frozen=True)
class OffPolicyConfig:
    """Shared off-policy hyperparameters (paper Table 3 where it gives them).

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


class _CriticLearningRate:
    """Mixin: after SB3 sets every optimiser to the actor's rate, the critic gets its own."""

    critic_learning_rate: float

    def _update_learning_rate(self, optimizers) -> None:
        super()._update_learning_rate(optimizers)
        for group in self.critic.optimizer.param_groups:
            group["lr"] = self.critic_learning_rate


class DDPGTracking(_CriticLearningRate, DDPG):
    """DDPG with separate actor and critic learning rates."""


class TD3Tracking(_CriticLearningRate, TD3):
    """TD3 with separate actor and critic learning rates."""


class SACTracking(_CriticLearningRate, SAC):
    """SAC with separate actor and critic learning rates."""


def off_policy_kwargs(
    config: OffPolicyConfig,
    env,
    seed,
    tensorboard_log,
    policy_kwargs: dict | None = None,
    privileged_dim: int = 0,
) -> dict:
    """Constructor arguments of SB3's DDPG, TD3 and SAC for ``config``. ``policy_kwargs``
    replaces the MLP's (``net_arch`` from actor_net / critic_net) for another backbone;
    ``privileged_dim > 0`` is passed on to the policy."""
    if policy_kwargs is None:
        policy_kwargs = dict(
            net_arch=dict(pi=list(config.actor_net), qf=list(config.critic_net)),
            activation_fn=ACTIVATIONS[config.activation],
        )
    if privileged_dim:
        policy_kwargs = {**policy_kwargs, "privileged_dim": privileged_dim}
    return dict(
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
    )


def _noise(config: DDPGConfig) -> NormalActionNoise:
    return NormalActionNoise(np.zeros(2), np.full(2, config.action_noise_std))


def _with_critic_rate(model, config: OffPolicyConfig):
    model.critic_learning_rate = config.critic_learning_rate
    return model


def build_ddpg(
    env, config: DDPGConfig, seed: int, tensorboard_log=None, privileged_dim: int = 0
) -> DDPGTracking:
    """DDPG (SB3: TD3 with one critic, no delay, no target smoothing)."""
    kwargs = off_policy_kwargs(config, env, seed, tensorboard_log, privileged_dim=privileged_dim)
    policy = AsymmetricTD3Policy if privileged_dim else "MlpPolicy"
    model = DDPGTracking(policy, action_noise=_noise(config), **kwargs)
    return _with_critic_rate(model, config)


def build_td3(
    env, config: TD3Config, seed: int, tensorboard_log=None, privileged_dim: int = 0
) -> TD3Tracking:
    """TD3 with twin critics, delayed actor updates and target policy smoothing."""
    model = TD3Tracking(
        AsymmetricTD3Policy if privileged_dim else "MlpPolicy",
        action_noise=_noise(config),
        policy_delay=config.policy_delay,
        target_policy_noise=config.target_noise_std,
        target_noise_clip=config.target_noise_clip,
        **off_policy_kwargs(config, env, seed, tensorboard_log, privileged_dim=privileged_dim),
    )
    return _with_critic_rate(model, config)


def build_sac(
    env, config: SACConfig, seed: int, tensorboard_log=None, privileged_dim: int = 0
) -> SACTracking:
    """SAC with automatic entropy tuning towards ``target_entropy``."""
    model = SACTracking(
        AsymmetricSACPolicy if privileged_dim else "MlpPolicy",
        ent_coef=f"auto_{config.initial_ent_coef}",
        target_entropy=config.target_entropy,
        **off_policy_kwargs(config, env, seed, tensorboard_log, privileged_dim=privileged_dim),
    )
    return _with_critic_rate(model, config)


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


def _loader(cls):
    def load(path, env=None):
        return cls.load(path, env=env, device="cpu")

    load.__doc__ = f"Load a {cls.__name__} checkpoint zip (CPU)."
    return load


PPO_SPEC = AgentSpec("ppo", False, PPOConfig, build_ppo, _loader(PPO), stochastic=True)
DDPG_SPEC = AgentSpec("ddpg", False, DDPGConfig, build_ddpg, _loader(DDPGTracking))
TD3_SPEC = AgentSpec("td3", False, TD3Config, build_td3, _loader(TD3Tracking))
SAC_SPEC = AgentSpec("sac", False, SACConfig, build_sac, _loader(SACTracking), stochastic=True)
