"""The names of the learned agents: the one table the controller registry and the agent table read.

An agent is an algorithm on a backbone: ``<algorithm>`` on an MLP, ``<algorithm>_lstm`` on
an LSTM, eight in all, in the paper's order (MLP agents first). Each agent is shipped in
versions besides itself (the randomized training, seed 0), named ``<agent>_<version>``:
``flat`` was trained on the paper's flat distribution, ``seed1`` and ``seed2`` are the
randomized training's other seeds, and ``paths`` is the fair fight's training (seed 0): the
randomized ground on many paths with corners, a dense preview, the error tails and a
privileged critic (``learning/configs/paths/``), shipped for the agents trained so far, with
its other training seeds ``paths_seed1`` and ``paths_seed2``.

A *training line* is one training recipe in its seeds: the study's line ``<agent>`` (seed 0),
``<agent>_seed1``, ``<agent>_seed2`` and the fair fight's line ``<agent>_paths``,
``<agent>_paths_seed1``, ``<agent>_paths_seed2`` (:func:`training_line`); the reports pool a
line's seeds under its head's name.

Besides the paper's eight, :data:`HYBRIDS` are agents built on the NMPC: the residual agents
(:data:`RESIDUAL_AGENTS`, a learned correction added to the NMPC's command) and the distilled
policies (:data:`DISTILLED_AGENTS`, networks trained to imitate the NMPC). They are kept apart
from :data:`AGENTS`, which the suite and the reports iterate as the paper's eight. A hybrid's
only versions are its training seeds, ``<hybrid>_seed1`` and ``<hybrid>_seed2``: its training
line is ``nmpc_distilled``, ``nmpc_distilled_seed1``, ``nmpc_distilled_seed2``.

Plain data, importing nothing, so that :mod:`controllers.registry` (below :mod:`learning`)
and :mod:`learning.algos.table` share it.
"""

from __future__ import annotations

#: The learning algorithms, in the paper's order.
ALGORITHMS = ("ppo", "ddpg", "td3", "sac")
#: The networks an algorithm runs on: ``mlp`` reads one observation, ``lstm`` a history.
BACKBONES = ("mlp", "lstm")
#: The other training seeds of a training line, as suffixes of its head (``td3_seed1``,
#: ``td3_paths_seed1``).
SEED_SUFFIXES = ("seed1", "seed2")
#: The training lines besides the agent's own: the version tag of each line's head.
LINES = ("paths",)
#: Versions of every learned agent besides the shipped one (randomized training, seed 0).
VERSIONS = (
    "flat",
    *SEED_SUFFIXES,
    *(tag for line in LINES for tag in (line, *(f"{line}_{s}" for s in SEED_SUFFIXES))),
)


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


def training_line(name: str) -> tuple[str, int] | None:
    """The training line and training seed of a learned or hybrid agent's version name: ``td3`` and
    ``td3_seed2`` are seeds 0 and 2 of line ``td3``, ``td3_paths`` and ``td3_paths_seed1``
    seeds 0 and 1 of line ``td3_paths``; a hybrid's line is itself and its seeds
    (``nmpc_distilled_seed1`` is seed 1 of line ``nmpc_distilled``); None for any other name
    (a flat-trained version, a classical controller, a name of one's own)."""
    for hybrid in HYBRIDS:
        if name == hybrid:
            return hybrid, 0
        for suffix in SEED_SUFFIXES:
            if name == f"{hybrid}_{suffix}":
                return hybrid, int(suffix.removeprefix("seed"))
    for agent in AGENTS:
        if name == agent:
            return agent, 0
        tag = name.removeprefix(f"{agent}_")
        if tag == name or tag not in VERSIONS or tag == "flat":
            continue
        for suffix in SEED_SUFFIXES:  # "seed1" -> line "", "paths_seed1" -> line "paths"
            if tag == suffix or tag.endswith(f"_{suffix}"):
                line = tag.removesuffix(suffix).removesuffix("_")
                return "_".join(filter(None, (agent, line))), int(suffix.removeprefix("seed"))
        return f"{agent}_{tag}", 0
    return None


def line_seeds(head: str) -> list[str]:
    """The names of every training seed of the line whose seed 0 is ``head``, in order:
    ``td3_paths`` -> ``td3_paths``, ``td3_paths_seed1``, ``td3_paths_seed2`` (a hybrid's:
    ``nmpc_distilled`` -> ``nmpc_distilled``, ``nmpc_distilled_seed1``, ...)."""
    if training_line(head) != (head, 0):
        raise ValueError(f"{head!r} heads no training line (an agent or <agent>_<line>)")
    return [head, *(f"{head}_{s}" for s in SEED_SUFFIXES)]


#: Residual agents: the NMPC's command plus a bounded learned correction, by the agent whose
#: network and training they share (:mod:`learning.env.residual`).
RESIDUAL_AGENTS = {"td3_residual": "td3", "td3_lstm_residual": "td3_lstm"}
#: Distilled policies: networks trained to imitate the NMPC (:mod:`learning.distill`).
DISTILLED_AGENTS = ("nmpc_distilled", "nmpc_distilled_lstm")
#: The hybrid agents (learning on top of the NMPC), residual ones first.
HYBRIDS = (*RESIDUAL_AGENTS, *DISTILLED_AGENTS)
