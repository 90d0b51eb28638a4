"""PPO-LSTM: sb3-contrib's RecurrentPPO, the standard recurrent PPO, with a small LSTM.

Alcayaga et al. 2025 (Sec. 6.3) put the LSTM of a stochastic agent before the distribution
head and into the state-value critic: here the actor and the critic each own an LSTM
(``shared_lstm=False``, ``enable_critic_lstm=True``) read by the dense layers ``actor_net`` /
``critic_net`` that produce the Gaussian's mean and V. Unlike the off-policy agents'
windows, the hidden state runs over the whole episode, carried by ``predict`` and reset at
each episode start; the rollouts are trained on as sequences cut at episode starts
(sb3-contrib's recurrent buffer). Hyperparameters are the MLP PPO's
(:class:`learning.algos.sb3_agents.PPOConfig`). With ``privileged_dim > 0`` the actor's
LSTM reads the observation with the critic-only entries masked
(:class:`AsymmetricRecurrentPolicy`), the critic's LSTM the whole of it.
"""

from __future__ import annotations

from dataclasses import dataclass

from sb3_contrib import RecurrentPPO
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy

from learning.algos.privileged import AsymmetricActorCriticMixin
from learning.algos.sb3_agents import PPOConfig, loader, ppo_kwargs
from learning.algos.table import AgentSpec


@dataclass(frozen=True)
class RecurrentPPOConfig(PPOConfig):
    """:class:`~learning.algos.sb3_agents.PPOConfig` plus ``lstm_hidden``, the LSTM size (ours)."""

    lstm_hidden: int = 32

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.lstm_hidden < 1:
            raise ValueError("lstm_hidden must be >= 1")


class AsymmetricRecurrentPolicy(AsymmetricActorCriticMixin, RecurrentActorCriticPolicy):
    """sb3-contrib's LSTM policy with a privileged critic (:mod:`learning.algos.privileged`)."""


def build(
    env, config: RecurrentPPOConfig, seed: int, tensorboard_log=None, privileged_dim: int = 0
) -> RecurrentPPO:
    """RecurrentPPO with separate actor and critic LSTMs and dense heads."""
    lstm = dict(
        lstm_hidden_size=config.lstm_hidden,
        n_lstm_layers=1,
        shared_lstm=False,
        enable_critic_lstm=True,
    )
    if not privileged_dim:
        kwargs = ppo_kwargs(config, seed, tensorboard_log, **lstm)
        return RecurrentPPO("MlpLstmPolicy", env, **kwargs)
    kwargs = ppo_kwargs(config, seed, tensorboard_log, privileged_dim=privileged_dim, **lstm)
    return RecurrentPPO(AsymmetricRecurrentPolicy, env, **kwargs)


#: The agent spec of this module, by name (:mod:`learning.algos.table`).
SPECS = {
    "ppo_lstm": AgentSpec(
        "ppo_lstm", True, RecurrentPPOConfig, build, loader(RecurrentPPO), stochastic=True
    )
}
