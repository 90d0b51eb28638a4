"""The residual agents: TD3 on an MLP or an LSTM correcting the NMPC's command.

``td3_residual`` and ``td3_lstm_residual`` (:data:`controllers.agents.RESIDUAL_AGENTS`) are the
``td3`` and ``td3_lstm`` agents of :mod:`learning.algos.sb3_agents`, built by the one
off-policy builder on a residual env (``EnvConfig.residual``, :mod:`learning.env.residual`),
whose action ``a`` moves the NMPC's command by ``bound * a * (v_max, omega_max)``. Their actor
starts at the zero correction (:func:`start_at_zero_correction`): its output layer's weights
and bias are zero, so ``mu(o) = tanh(0) = 0`` for every observation and the untrained agent
is the NMPC. The layer before it still gets gradients (the output layer's do not vanish), so
training moves the correction away from zero where the critic says it pays.
"""

from __future__ import annotations

from functools import partial

import torch
from torch import nn

from controllers.agents import RESIDUAL_AGENTS, algorithm_and_backbone
from learning.algos.sb3_agents import OFF_POLICY_AGENTS, build_off_policy, loader
from learning.algos.table import AgentSpec


def start_at_zero_correction(policy) -> None:
    """Zero the weights and bias of the last linear layer of ``policy.actor`` (in place,
    so its optimiser keeps the same parameters) and copy the actor into its target."""
    last = [module for module in policy.actor.modules() if isinstance(module, nn.Linear)][-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()
    policy.actor_target.load_state_dict(policy.actor.state_dict())


def build_residual(
    agent: str, env, config, seed: int, tensorboard_log=None, privileged_dim: int = 0
):
    """The residual ``agent`` on ``env`` (an SB3 VecEnv of residual envs): the off-policy
    builder's agent of the same algorithm and backbone, its actor at the zero correction."""
    residual = getattr(env.get_attr("config")[0], "residual", None)
    if residual is None:
        raise ValueError(
            f"{agent} corrects the NMPC's command: its env needs a residual section "
            "(env.residual in the run config)"
        )
    algorithm, backbone = algorithm_and_backbone(RESIDUAL_AGENTS[agent])
    model = build_off_policy(
        algorithm, backbone, env, config, seed, tensorboard_log, privileged_dim
    )
    start_at_zero_correction(model.policy)
    return model


def _residual_spec(name: str) -> AgentSpec:
    base = OFF_POLICY_AGENTS[RESIDUAL_AGENTS[name]]
    return AgentSpec(
        name,
        recurrent=base.policy == "LstmPolicy",
        config=base.config,
        build=partial(build_residual, name),
        load=loader(base.model_class),
        residual=True,
    )


#: The residual agents' specs, by name (:mod:`learning.algos.table`).
SPECS = {name: _residual_spec(name) for name in RESIDUAL_AGENTS}
