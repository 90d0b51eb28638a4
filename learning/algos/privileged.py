"""Asymmetric actor-critic (Pinto et al. 2017): the critic reads privileged entries, the actor not.

With ``env.observation.privileged_critic`` the observation is ``[o_actor, o_priv]``: the
last ``privileged_dim`` entries are what only the simulator knows
(:func:`learning.env.observations.privileged_terms`). Every policy here gives its actor an
:class:`ActorView`, which multiplies the observation by the mask ``m = [1, ..., 1, 0, ...,
0]`` (``privileged_dim`` zeros), and its critic the whole vector. The actor's output is then
a function of ``o_actor`` alone (its first layer's weights on the masked entries get zero
input and zero gradient), so a deployed agent that feeds zeros there acts exactly as in
training; only the value or Q estimates (training-time quantities) use ``o_priv``.

The mask keeps the actor's input width, which SB3's actor-critic policies share between
actor and critic. The policies add only the ``privileged_dim`` constructor argument (saved
with the model); the mask is a non-persistent buffer, so state dicts keep SB3's keys.
"""

from __future__ import annotations

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.preprocessing import get_flattened_obs_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.sac.policies import SACPolicy
from stable_baselines3.td3.policies import TD3Policy
from torch import nn


def actor_mask(width: int, privileged_dim: int, hidden_from: int | None = None) -> th.Tensor:
    """Float mask (width,): ones, then ``privileged_dim`` zeros ending at ``hidden_from``
    (default: the end of the vector)."""
    end = width if hidden_from is None else hidden_from
    if not 0 < privileged_dim <= end <= width:
        raise ValueError(f"cannot hide {privileged_dim} of {width} entries ending at {end}")
    mask = th.ones(width)
    mask[end - privileged_dim : end] = 0.0
    return mask


class ActorView(BaseFeaturesExtractor):
    """The flattened observation with its last ``privileged_dim`` entries set to zero."""

    def __init__(self, observation_space: spaces.Box, privileged_dim: int):
        width = get_flattened_obs_dim(observation_space)
        super().__init__(observation_space, features_dim=width)
        self.flatten = nn.Flatten()
        self.register_buffer("mask", actor_mask(width, privileged_dim), persistent=False)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.flatten(observations) * self.mask


class AsymmetricActorCriticMixin:
    """For SB3's ``ActorCriticPolicy`` family (PPO, sb3-contrib's RecurrentPPO): separate
    feature extractors, the actor's an :class:`ActorView`, the critic's the whole vector.

    SB3 reads the actor's features through ``pi_features_extractor`` on every path
    (``forward``, ``evaluate_actions``, ``get_distribution``) and the critic's through
    ``vf_features_extractor``; neither holds parameters, so replacing the actor's after
    SB3's set-up leaves the optimiser and the initialisation unchanged.
    """

    def __init__(self, *args, privileged_dim: int, **kwargs):
        kwargs["share_features_extractor"] = False
        super().__init__(*args, **kwargs)
        self.privileged_dim = privileged_dim
        self.pi_features_extractor = ActorView(self.observation_space, privileged_dim)
        self.features_extractor = self.pi_features_extractor

    def _get_constructor_parameters(self) -> dict:
        return {**super()._get_constructor_parameters(), "privileged_dim": self.privileged_dim}


class AsymmetricActorCriticPolicy(AsymmetricActorCriticMixin, ActorCriticPolicy):
    """PPO's MLP policy with a privileged critic."""


class _AsymmetricActorMixin:
    """For SB3's TD3Policy and SACPolicy: every actor (and its target) gets an
    :class:`ActorView`; the critics get their own full extractors (never shared)."""

    def __init__(self, *args, privileged_dim: int, **kwargs):
        self.privileged_dim = privileged_dim  # make_actor runs inside SB3's __init__
        kwargs["share_features_extractor"] = False
        super().__init__(*args, **kwargs)

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None):
        return super().make_actor(ActorView(self.observation_space, self.privileged_dim))

    def _get_constructor_parameters(self) -> dict:
        return {**super()._get_constructor_parameters(), "privileged_dim": self.privileged_dim}


class AsymmetricTD3Policy(_AsymmetricActorMixin, TD3Policy):
    """TD3's and DDPG's MLP policy with a privileged critic."""


class AsymmetricSACPolicy(_AsymmetricActorMixin, SACPolicy):
    """SAC's MLP policy with a privileged critic."""
