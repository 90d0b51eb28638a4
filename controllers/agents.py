"""The names of the learned agents: the one table the controller registry and the agent table read.

An agent is an algorithm on a backbone: ``<algorithm>`` on an MLP, ``<algorithm>_lstm`` on
an LSTM, eight in all, in the paper's order (MLP agents first). Each agent is shipped in
versions besides itself (the randomized training, seed 0), named ``<agent>_<version>``:
``flat`` was trained on the paper's flat distribution, ``seed1`` and ``seed2`` are the
randomized training's other seeds, and ``paths`` is the fair fight's training (seed 0): the
randomized ground on many paths with corners, a dense preview, the error tails and a
privileged critic (``learning/configs/paths/``), shipped for the agents trained so far.

Besides the paper's eight, :data:`HYBRIDS` are agents built on the NMPC: the residual agents
(:data:`RESIDUAL_AGENTS`, a learned correction added to the NMPC's command) and the distilled
policies (:data:`DISTILLED_AGENTS`, networks trained to imitate the NMPC). They are kept apart
from :data:`AGENTS`, which the suite and the reports iterate as the paper's eight, and have no
versions.

Plain data, importing nothing, so that :mod:`controllers.registry` (below :mod:`learning`)
and :mod:`learning.algos.table` share it.
"""

from __future__ import annotations

#: The learning algorithms, in the paper's order.
ALGORITHMS = ("ppo", "ddpg", "td3", "sac")
#: The networks an algorithm runs on: ``mlp`` reads one observation, ``lstm`` a history.
BACKBONES = ("mlp", "lstm")
#: Versions of every learned agent besides the shipped one (randomized training, seed 0).
VERSIONS = ("flat", "seed1", "seed2", "paths")


def agent_name(algorithm: str, backbone: str) -> str:
    """The agent of ``algorithm`` on ``backbone``: ``td3`` on ``mlp`` is ``td3``, on
    ``lstm`` ``td3_lstm``."""
    if algorithm not in ALGORITHMS or backbone not in BACKBONES:
        raise ValueError(
            f"no agent {algorithm!r} on {backbone!r}; algorithms: {', '.join(ALGORITHMS)}, "
            f"backbones: {', '.join(BACKBONES)}"
        )
    return algorithm if backbone == "mlp" else f"{algorithm}_{backbone}"


#: The learned agents, MLP agents first.
AGENTS = tuple(agent_name(a, b) for b in BACKBONES for a in ALGORITHMS)


def algorithm_and_backbone(agent: str) -> tuple[str, str]:
    """The inverse of :func:`agent_name`: ``"sac_lstm"`` -> ``("sac", "lstm")``."""
    if agent not in AGENTS:
        raise ValueError(f"unknown agent {agent!r}; agents: {', '.join(AGENTS)}")
    algorithm, _, backbone = agent.partition("_")
    return algorithm, backbone or "mlp"


#: Residual agents: the NMPC's command plus a bounded learned correction, by the agent whose
#: network and training they share (:mod:`learning.env.residual`).
RESIDUAL_AGENTS = {"td3_residual": "td3", "td3_lstm_residual": "td3_lstm"}
#: Distilled policies: networks trained to imitate the NMPC (:mod:`learning.distill`).
DISTILLED_AGENTS = ("nmpc_distilled", "nmpc_distilled_lstm")
#: The hybrid agents (learning on top of the NMPC), residual ones first.
HYBRIDS = (*RESIDUAL_AGENTS, *DISTILLED_AGENTS)
