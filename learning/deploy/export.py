"""Export an agent's deterministic policy to ONNX: ``python -m learning.export --agent NAME``.

The graph maps what the policy reads to the normalised action ``a`` in [-1, 1]^2 (the robot
applies ``u = (a_0 v_max, a_1 omega_max)``); one robot per call (batch 1), float32:

============  ==========================  ==============================================
kind          agents                      inputs -> outputs
============  ==========================  ==============================================
feedforward   ppo, ddpg, td3, sac         ``obs`` (1, n) -> ``action`` (1, 2)
history       ddpg_lstm, td3_lstm,        ``history`` (1, L, n + 2), ``length`` (1,) int64
              sac_lstm                    -> ``action`` (1, 2)
lstm          ppo_lstm                    ``obs`` (1, n), ``h``, ``c`` (1, 1, H),
                                          ``episode_start`` (1,) -> ``action``, ``h_out``,
                                          ``c_out``
============  ==========================  ==============================================

Deterministic means what ``predict(deterministic=True)`` returns: PPO's Gaussian mean
clipped to [-1, 1], SAC's ``tanh`` of its mean, the DDPG and TD3 actor (already ``tanh``).
The history window is :mod:`learning.algos.recurrent.history`'s (left-aligned steps
``[o_k, a_{k-1}]``, ``length`` of them valid); the LSTM state is sb3-contrib's, zeroed where
``episode_start`` is 1: ``(h, c) <- (1 - episode_start) (h, c)`` before the step.

Beside ``FILE.onnx`` goes ``FILE.json``: the agent, the kind, each input and output with its
shape and meaning, the observation layout (every field of its
:class:`learning.env.observations.ObservationConfig`, the optional tails included, and the
name, scale and unit of every entry, from
:func:`learning.env.observations.observation_entries`), the action scaling, the window or LSTM
size, the control period and the SHA-256 of the ``model.zip`` and ``config.yaml`` it came
from (:class:`learning.deploy.onnx_runtime.OnnxPolicy` refuses a stale export). The default
``--out`` is ``policy.onnx`` in the checkpoint folder, where ``--runtime onnx`` of the
scenario scripts looks; an export already there is replaced and the hashes of both files are
added to the checkpoint's ``manifest.json`` (which ``--runtime onnx`` checks them against).
A residual agent's export is its correction only (the NMPC stays CasADi): the sidecar's
``residual`` entry names the base controller and the bound (:mod:`learning.deploy.residual`).
An ``--out`` whose ``.onnx`` or ``.json`` would replace a file that is not an export (a
checkpoint's ``manifest.json``, say) is refused. Needs the extra ``[deploy]``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import sys
import warnings
from dataclasses import asdict
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch as th
from torch import nn

from harness.userfiles import read_json
from learning.algos.table import TRAINABLE
from learning.deploy.controller import (
    AGENT_DIR,
    CheckpointError,
    LearnedController,
    checkpoint_files,
)
from learning.deploy.integrity import (
    TRUST_HELP,
    TRUST_OPTION,
    record_export,
    sha256_file,
    write_atomic,
)
from learning.deploy.onnx_runtime import ONNX_NAME, ExportError, require, sidecar_path
from learning.deploy.residual import sidecar_entry as residual_sidecar
from plant.interface import PlantConfig
from plant.params import InputLimits

FORMAT_VERSION = 1
#: The ``format`` entry of every sidecar: what marks a ``.json`` as an export's.
FORMAT = "ssmr-tracking exported policy"


def io(name: str, shape: list[int], meaning: str, dtype: str = "float32") -> dict:
    """The sidecar entry of one graph input or output."""
    return {"name": name, "shape": shape, "dtype": dtype, "meaning": meaning}


ACTION = io("action", [1, 2], "normalised action [a_v, a_omega] in [-1, 1] (see 'action')")


class PolicyGraph(NamedTuple):
    """A module computing the deterministic action, its example inputs and named I/O."""

    kind: str
    module: nn.Module
    example: tuple[th.Tensor, ...]
    inputs: list[dict]
    outputs: list[dict]


class GaussianMean(nn.Module):
    """PPO: ``a = clip(W pi(obs) + b, -1, 1)``, the mean of the Gaussian, clipped."""

    def __init__(self, policy):
        super().__init__()
        self.policy = policy

    def forward(self, obs: th.Tensor) -> th.Tensor:
        p = self.policy
        features = p.pi_features_extractor(obs)
        return th.clamp(p.action_net(p.mlp_extractor.forward_actor(features)), -1.0, 1.0)


class SquashedMean(nn.Module):
    """SAC: ``a = tanh(m(obs))``, the squashed mean."""

    def __init__(self, policy):
        super().__init__()
        self.actor = policy.actor

    def forward(self, obs: th.Tensor) -> th.Tensor:
        return th.tanh(self.actor.get_action_dist_params(obs)[0])


class DeterministicActor(nn.Module):
    """DDPG, TD3: ``a = mu(obs)`` (the actor ends in tanh)."""

    def __init__(self, policy):
        super().__init__()
        self.actor = policy.actor

    def forward(self, obs: th.Tensor) -> th.Tensor:
        return self.actor(obs)


class HistoryActor(nn.Module):
    """LSTM off-policy agents: ``a = mu(window)`` or, for SAC, ``tanh(m(window))``."""

    def __init__(self, policy):
        super().__init__()
        self.actor = policy.actor

    def forward(self, history: th.Tensor, length: th.Tensor) -> th.Tensor:
        from learning.algos.recurrent.history import History

        window = History(history, length)
        if hasattr(self.actor, "dist_params"):
            return th.tanh(self.actor.dist_params(window)[0])
        return self.actor(window)


class LSTMGaussianMean(nn.Module):
    """RecurrentPPO: one LSTM step from ``(1 - start) (h, c)``, then the clipped mean."""

    def __init__(self, policy):
        super().__init__()
        self.policy = policy

    def forward(self, obs, h, c, episode_start):
        p = self.policy
        keep = (1.0 - episode_start).view(1, -1, 1)
        out, (h_out, c_out) = p.lstm_actor(p.pi_features_extractor(obs)[None], (keep * h, keep * c))
        mean = p.action_net(p.mlp_extractor.forward_actor(out[0]))
        return th.clamp(mean, -1.0, 1.0), h_out, c_out


def policy_graph(model, obs_dim: int) -> PolicyGraph:
    """The :class:`PolicyGraph` of a loaded agent (SB3, sb3-contrib or ours recurrent)."""
    from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.sac.policies import SACPolicy
    from stable_baselines3.td3.policies import TD3Policy

    from learning.algos.distilled import RecurrentStudentPolicy, StudentPolicy
    from learning.algos.recurrent.policies import RecurrentPolicy

    policy = model.policy
    space = policy.action_space
    if space.shape != (2,) or np.any(space.low != -1.0) or np.any(space.high != 1.0):
        raise ExportError(f"the export expects the action space [-1, 1]^2, got {space}")
    obs = io("obs", [1, obs_dim], "the observation (see 'observation'), in [-1, 1]")
    if isinstance(policy, (RecurrentPolicy, RecurrentStudentPolicy)):
        shape = [1, policy.window, policy.step_dim]
        inputs = [
            io(
                "history",
                shape,
                "left-aligned window of steps [o_k, a_{k-1}], oldest first, "
                "zeros after the valid steps (see 'history')",
            ),
            io("length", [1], "number of valid steps in the window, 1..L", dtype="int64"),
        ]
        example = (th.zeros(shape), th.ones(1, dtype=th.int64))
        return PolicyGraph("history", HistoryActor(policy), example, inputs, [ACTION])
    if isinstance(policy, RecurrentActorCriticPolicy):
        state = [1, 1, policy.lstm_actor.hidden_size]
        inputs = [
            obs,
            io("h", state, "actor LSTM hidden state (zeros at the start)"),
            io("c", state, "actor LSTM cell state (zeros at the start)"),
            io("episode_start", [1], "1 on an episode's first step (h, c zeroed first), else 0"),
        ]
        outputs = [
            ACTION,
            io("h_out", state, "hidden state, fed back as h next step"),
            io("c_out", state, "cell state, fed back as c next step"),
        ]
        example = (th.zeros(1, obs_dim), th.zeros(state), th.zeros(state), th.ones(1))
        return PolicyGraph("lstm", LSTMGaussianMean(policy), example, inputs, outputs)
    heads = {
        ActorCriticPolicy: GaussianMean,
        SACPolicy: SquashedMean,
        TD3Policy: DeterministicActor,
        StudentPolicy: DeterministicActor,  # the distilled students' actor ends in tanh too
    }
    for policy_type, head in heads.items():
        if isinstance(policy, policy_type):
            return PolicyGraph(
                "feedforward", head(policy), (th.zeros(1, obs_dim),), [obs], [ACTION]
            )
    raise ExportError(f"cannot export a policy of type {type(policy).__name__}")


def to_onnx(graph: PolicyGraph, path: Path) -> int:
    """Write ``graph`` to ``path`` with torch's ONNX exporter, in the canonical form of
    :func:`canonical_bytes` (the same checkpoint gives the same bytes); returns the opset."""
    require("onnx", "the ONNX export")
    require("onnxscript", "the ONNX export")
    graph.module.eval()
    names = {
        "input_names": [i["name"] for i in graph.inputs],
        "output_names": [o["name"] for o in graph.outputs],
    }
    try:
        with _quiet_exporter(), th.no_grad():
            program = th.onnx.export(
                graph.module, graph.example, dynamo=True, verbose=False, **names
            )
        model = program.model_proto
    except Exception as error:  # the exporter's own error types; one line for the user
        raise ExportError(
            f"torch's ONNX exporter failed: {type(error).__name__}: {error}"
        ) from None
    write_atomic(path, canonical_bytes(model))
    return int(next(o.version for o in model.opset_import if o.domain == ""))


#: The producer recorded in every exported graph (torch's version goes to the sidecar).
PRODUCER = ("ssmr-tracking learning.export", str(FORMAT_VERSION))


def canonical_bytes(model) -> bytes:
    """The ONNX ``model`` serialised so that an export depends only on the checkpoint.

    torch's exporter annotates every node, input and output with ``metadata_props`` that
    name where the export ran from: the exporting module (``__main__`` or
    ``learning.deploy.export``), the absolute paths and line numbers of its stack trace.
    They are dropped here (onnxruntime never reads them), the producer is fixed to
    :data:`PRODUCER`, the doc string emptied, and the message serialised with
    protobuf's deterministic field order. Node and tensor names are the exporter's, which
    follow the module's structure and so repeat for the same policy.
    """
    model.producer_name, model.producer_version = PRODUCER
    model.doc_string = ""
    del model.metadata_props[:]
    graphs = [model.graph]
    while graphs:
        graph = graphs.pop()
        for item in (*graph.node, *graph.input, *graph.output, *graph.value_info):
            del item.metadata_props[:]
        for node in graph.node:
            for attribute in node.attribute:
                graphs += [attribute.g] if attribute.HasField("g") else []
                graphs += list(attribute.graphs)
    for function in model.functions:
        del function.metadata_props[:]
        for node in function.node:
            del node.metadata_props[:]
    return model.SerializeToString(deterministic=True)


@contextlib.contextmanager
def _quiet_exporter():
    """Silence the exporter's progress lines and warnings (it reports failures by raising)."""
    logger = logging.getLogger("torch.onnx")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(sys.stderr):
            warnings.simplefilter("ignore")
            yield
    finally:
        logger.setLevel(level)


def sidecar(
    graph: PolicyGraph, controller, sources: tuple[Path, Path], opset: int, onnx_name: str
) -> dict:
    """The sidecar JSON content (see the module docstring); ``sources`` are the
    checkpoint's ``model.zip`` and ``config.yaml``."""
    from learning.env.observations import observation_entries

    observation, limits = controller.observation, InputLimits()
    policy = controller.model.policy
    out = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "agent": controller.agent,
        "kind": graph.kind,
        "onnx": onnx_name,
        "opset": opset,
        "torch_version": th.__version__,
        "control_period_s": PlantConfig().dt,
        "source_sha256": {file.name: sha256_file(file) for file in sources},
        "inputs": graph.inputs,
        "outputs": graph.outputs,
        "observation": {
            "layout": observation.layout,
            "size": observation.size,
            "dtype": "float32",
            "config": asdict(observation),
            "rule": "entry i = clip(q_i / scale_i, -1, 1); errors are reference minus "
            "estimate, angles wrapped to (-pi, pi]; built from the EKF estimate",
            "entries": observation_entries(observation, limits),
        },
        "action": {
            "names": ["a_v", "a_omega"],
            "range": [-1.0, 1.0],
            "scale": [limits.v_max, limits.omega_max],
            "units": ["m/s", "rad/s"],
            "rule": "u = clip(a, -1, 1) * scale; a is also the next observation's previous action",
        },
    }
    if graph.kind == "history":
        out["history"] = {
            "window": policy.window,
            "step_dim": policy.step_dim,
            "rule": "step k = [o_k, a_{k-1}] (a_{-1} = 0); the n <= L steps of the current "
            "episode fill slots 0..n-1 oldest first, later slots are zero; a full "
            "window drops its oldest step; length = n",
        }
    if controller.residual is not None:
        out["residual"] = residual_sidecar(controller.residual)
        out["action"]["rule"] = "a corrects the base controller's command (see 'residual')"
    if graph.kind == "lstm":
        out["lstm"] = {
            "hidden": policy.lstm_actor.hidden_size,
            "layers": 1,
            "rule": "feed h_out, c_out back as h, c; episode_start = 1 resets them",
        }
    return out


def export_checkpoint(
    checkpoint: str | Path,
    out: str | Path | None = None,
    expect_agent: str | None = None,
    trust: bool = False,
) -> tuple[Path, Path]:
    """Export the checkpoint's policy to ``out`` (default ``<checkpoint>/policy.onnx``);
    ``trust`` silences the notice for a checkpoint outside the shipped agents.

    Returns
    -------
    (onnx_path, sidecar_path)
    """
    model_zip, config_yaml = checkpoint_files(checkpoint)
    folder = model_zip.parent
    out = Path(out) if out is not None else folder / ONNX_NAME
    if out.suffix != ".onnx":
        raise ExportError(f"--out must name a .onnx file, got {out}")
    if not out.parent.is_dir():
        raise ExportError(f"--out {out}: no folder {out.parent}")
    refuse_foreign_targets(out)
    controller = LearnedController.from_checkpoint(
        checkpoint, expect_agent=expect_agent, trust=trust
    )
    graph = policy_graph(controller.model, controller.observation.size)
    opset = to_onnx(graph, out)
    meta = sidecar(graph, controller, (model_zip, config_yaml), opset, out.name)
    write_atomic(sidecar_path(out), json.dumps(meta, indent=1) + "\n")
    if out.resolve() == (folder / ONNX_NAME).resolve():
        record_export(folder)
    return out, sidecar_path(out)


def refuse_foreign_targets(out: Path) -> None:
    """ExportError unless ``out`` and its sidecar are new files or an earlier export: a
    ``.json`` that is not a sidecar (a checkpoint's ``manifest.json``) and a ``.onnx``
    without a sidecar beside it are someone's files, never replaced."""
    side = sidecar_path(out)
    if not (out.exists() or side.exists()):
        return
    try:
        content = read_json(side, error=ExportError)
    except ExportError:  # missing or unreadable: not an export's sidecar
        content = None
    is_export = isinstance(content, dict) and content.get("format") == FORMAT
    if not is_export:
        raise ExportError(
            f"--out {out} would replace {side if side.exists() else out}, which is not an "
            "export; choose another --out"
        )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m learning.export",
        description="Export a trained agent's deterministic policy to ONNX, with a sidecar "
        "JSON describing its inputs, outputs, observation layout and action scaling.",
    )
    parser.add_argument("--agent", required=True, help=f"agent: {', '.join(TRAINABLE)}")
    parser.add_argument(
        "--checkpoint",
        type=Path,
        default=None,
        help="checkpoint folder (default: the shipped learning/agents/NAME)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="ONNX file to write, its sidecar JSON beside it (default: policy.onnx in the "
        "checkpoint folder, replaced if there)",
    )
    parser.add_argument(TRUST_OPTION, action="store_true", help=TRUST_HELP)
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    try:
        if args.agent not in TRAINABLE:
            raise ExportError(f"unknown agent {args.agent!r}; agents: {', '.join(TRAINABLE)}")
        checkpoint = args.checkpoint or AGENT_DIR / args.agent
        onnx_path, json_path = export_checkpoint(
            checkpoint, args.out, expect_agent=args.agent, trust=args.trust
        )
    except (ExportError, CheckpointError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"wrote {onnx_path} and {json_path}")
    return 0
