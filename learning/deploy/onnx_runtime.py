"""An exported policy (:mod:`learning.export`) run by onnxruntime, behind SB3's predict protocol.

:class:`OnnxPolicy` reads ``policy.onnx`` and its sidecar ``policy.json`` and answers
``predict(obs, state, episode_start, deterministic=True) -> (action, state)`` exactly as the
torch agent does, so :class:`learning.deploy.controller.LearnedController` drives either. The
memory of a recurrent agent is carried in ``state`` as torch carries it:

``feedforward`` (ppo, ddpg, td3, sac)
    ``action = f(obs)``; ``state`` stays None.
``history`` (ddpg_lstm, td3_lstm, sac_lstm)
    ``state`` is the :class:`learning.algos.recurrent.history.HistoryState` window; each call
    pushes ``[o_t, a_{t-1}]`` into it with the same :func:`~learning.algos.recurrent.history.push`
    that torch uses, then ``action = f(window, length)``.
``lstm`` (ppo_lstm)
    ``state = (h, c)``, each (1, 1, H); ``(action, h', c') = f(obs, h, c, episode_start)``,
    the graph zeroing ``h, c`` where ``episode_start`` is 1.

Before anything is parsed, :meth:`OnnxPolicy.from_checkpoint` checks ``policy.onnx`` and
``policy.json`` against the hashes the checkpoint's ``manifest.json`` records for them
(:func:`learning.deploy.integrity.verify_export`); the sidecar's types are checked
(:func:`read_sidecar`) and its observation layout compared with ``config.yaml``'s.
:attr:`OnnxPolicy.observation_config` is the layout the controller then builds, the error
tails and the dense preview included (a sidecar from before a field existed reads as its
default).

Neither torch nor stable-baselines3 is imported: a robot needs numpy, gymnasium and
onnxruntime (the optional extra ``[deploy]``). One intra-op and one inter-op thread: the
networks are tiny and a second thread only costs synchronisation.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from gymnasium import spaces

from harness.userfiles import clip, read_json
from learning.algos.recurrent.history import HistoryState, empty_state, push
from learning.config import ConfigError, from_dict, load_env_config
from learning.deploy.integrity import CheckpointError, sha256_file, verify_export
from learning.env.observations import ObservationConfig

ONNX_NAME = "policy.onnx"
"""File name of a checkpoint's exported policy (beside ``model.zip``)."""

KINDS = ("feedforward", "history", "lstm")
ACT_DIM = 2


class ExportError(ValueError):
    """An export that is missing, stale, unreadable, or a missing optional extra."""


def sidecar_path(onnx_path: str | Path) -> Path:
    """The sidecar JSON of an ONNX file: the same path with the suffix ``.json``."""
    return Path(onnx_path).with_suffix(".json")


def require(module: str, purpose: str):
    """Import ``module``, or raise ExportError naming the ``[deploy]`` extra that brings it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise ExportError(
            f"{purpose} needs the Python package {module!r}, which is in the optional extra "
            "[deploy]: pip install -e '.[deploy]'"
        ) from None


def read_sidecar(path: Path) -> dict:
    """The sidecar JSON at ``path``, every entry the runtime uses checked for its type;
    ExportError naming the entry, the expected type and the value otherwise."""
    sidecar = read_json(path, error=ExportError)

    def entry(value, keys: str, kinds, expected: str):
        for key in keys.split("."):
            value = value.get(key) if isinstance(value, dict) else None
        if not isinstance(value, kinds) or isinstance(value, bool):
            raise ExportError(f"sidecar {path}: {keys}: expected {expected}, got {clip(value)}")
        return value

    entry(sidecar, "agent", str, "the agent's name")
    if entry(sidecar, "kind", str, "a policy kind") not in KINDS:
        raise ExportError(f"sidecar {path}: kind: expected one of {', '.join(KINDS)}")
    if entry(sidecar, "observation.size", int, "an integer") < 1:
        raise ExportError(f"sidecar {path}: observation.size: expected a positive integer")
    entry(sidecar, "observation.config", dict, "a mapping of ObservationConfig fields")
    for side in ("inputs", "outputs"):
        for k in range(len(entry(sidecar, side, list, "a list of graph inputs/outputs"))):
            entry(sidecar[side][k], "name", str, f"{side}[{k}] to have a name")
    if sidecar["kind"] == "history":
        entry(sidecar, "history.window", int, "an integer window length")
    if sidecar["kind"] == "lstm":
        entry(sidecar, "lstm.hidden", int, "an integer LSTM size")
    if "source_sha256" in sidecar:
        entry(sidecar, "source_sha256", dict, "a mapping of file names to sha256")
    return sidecar


class OnnxPolicy:
    """An exported policy with the ``predict`` protocol of :mod:`learning.algos.table`.

    Parameters
    ----------
    onnx_path : str or Path
        The ``.onnx`` file; its sidecar (:func:`sidecar_path`) must lie beside it.

    Attributes
    ----------
    sidecar : dict
        The sidecar's content (agent, kind, inputs, outputs, observation layout, scaling).
    observation_space, action_space : gymnasium.spaces.Box
        (obs_dim,) and (2,), both in [-1, 1].
    """

    #: The runtime a :class:`learning.deploy.controller.LearnedController` on it reports.
    runtime = "onnx"

    def __init__(self, onnx_path: str | Path):
        ort = require("onnxruntime", "the onnx runtime")
        onnx_path = Path(onnx_path)
        try:
            self.sidecar = read_sidecar(sidecar_path(onnx_path))
        except ExportError as error:
            raise ExportError(f"unreadable sidecar: {error}") from None
        self.kind = self.sidecar["kind"]
        self.obs_dim = self.sidecar["observation"]["size"]
        self._inputs = [i["name"] for i in self.sidecar["inputs"]]
        self._outputs = [o["name"] for o in self.sidecar["outputs"]]
        self._window = self.sidecar["history"]["window"] if self.kind == "history" else 0
        self._hidden = self.sidecar["lstm"]["hidden"] if self.kind == "lstm" else 0
        options = ort.SessionOptions()
        options.intra_op_num_threads = options.inter_op_num_threads = 1
        try:
            self._session = ort.InferenceSession(
                str(onnx_path), options, providers=["CPUExecutionProvider"]
            )
        except Exception as error:  # onnxruntime raises its own types for unreadable files
            raise ExportError(f"cannot load {onnx_path}: {type(error).__name__}: {error}") from None
        graph = (
            [i.name for i in self._session.get_inputs()],
            [o.name for o in self._session.get_outputs()],
        )
        if graph != (self._inputs, self._outputs):
            raise ExportError(f"{onnx_path}: its sidecar names other inputs or outputs {graph}")
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(self.obs_dim,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(ACT_DIM,), dtype=np.float32)

    @classmethod
    def from_checkpoint(cls, folder: str | Path, agent: str | None = None) -> OnnxPolicy:
        """The export in checkpoint ``folder``; ExportError if absent, not the export the
        manifest records, of another agent than ``agent`` (if given), made from another
        ``model.zip`` or ``config.yaml`` than the folder holds now, or for another
        observation layout than ``config.yaml``'s."""
        folder = Path(folder)
        onnx_path = folder / ONNX_NAME
        remedy = f"export it with: python -m learning.export --agent {agent or 'NAME'}"
        remedy += f" --checkpoint {folder}"
        if not (onnx_path.exists() and sidecar_path(onnx_path).exists()):
            raise ExportError(f"no ONNX export in {folder}; {remedy}")
        try:
            verify_export(folder, remedy)
        except CheckpointError as error:
            raise ExportError(str(error)) from None
        policy = cls(onnx_path)
        if agent is not None and policy.agent != agent:
            raise ExportError(f"{onnx_path} is a {clip(policy.agent)} policy, not {agent!r}")
        sources = policy.sidecar.get("source_sha256") or {}
        for name in ("model.zip", "config.yaml"):
            file = folder / name
            if name not in sources or not file.is_file() or sha256_file(file) != sources[name]:
                raise ExportError(f"{onnx_path} was exported from another {name}; {remedy}")
        try:
            trained_on = load_env_config(folder / "config.yaml").observation
        except ConfigError as error:
            raise ExportError(f"checkpoint {folder}: bad config.yaml: {error}") from None
        if policy.observation_config != trained_on:
            raise ExportError(
                f"{sidecar_path(onnx_path)}: its observation layout differs from "
                f"{folder / 'config.yaml'}'s; {remedy}"
            )
        return policy

    @property
    def agent(self) -> str:
        """The agent's name, from the sidecar."""
        return self.sidecar["agent"]

    @property
    def observation_config(self) -> ObservationConfig:
        """The :class:`learning.env.observations.ObservationConfig` the policy was trained on
        (ExportError if the sidecar's fields are not one)."""
        config = self.sidecar["observation"]["config"]
        try:
            return from_dict(ObservationConfig, config, "sidecar observation.config")
        except ConfigError as error:
            raise ExportError(str(error)) from None

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """The deterministic action for ``observation`` (obs_dim,) or (1, obs_dim).

        Parameters
        ----------
        observation : array
            One observation, in [-1, 1].
        state : None, HistoryState or (h, c)
            What the previous call returned; None starts a new episode.
        episode_start : bool array (1,), optional
            True where ``observation`` opens an episode (memory cleared first).
        deterministic : bool
            Must be True: the export holds the deterministic policy only.

        Returns
        -------
        action : array (2,) or (1, 2), float32 in [-1, 1]
        state : None, HistoryState or (h, c)
        """
        if not deterministic:
            raise ValueError("an exported policy is deterministic: call with deterministic=True")
        single = np.ndim(observation) == 1
        obs = np.asarray(observation, dtype=np.float32)
        if obs.shape not in ((self.obs_dim,), (1, self.obs_dim)):
            if obs.ndim == 2 and obs.shape[1] == self.obs_dim:
                raise ValueError(
                    f"an exported policy acts for one robot, got {len(obs)} observations"
                )
            raise ValueError(
                f"observation must have shape ({self.obs_dim},) or (1, {self.obs_dim}), "
                f"got {obs.shape}"
            )
        if not np.all(np.isfinite(obs)):
            raise ValueError(f"observation must be finite, got {clip(obs.tolist())}")
        obs = obs.reshape(1, self.obs_dim)
        starts = None if episode_start is None else np.asarray(episode_start, bool).reshape(1)
        if self.kind == "feedforward":
            (action,) = self._session.run(self._outputs, {self._inputs[0]: obs})
        elif self.kind == "history":
            action, state = self._history_step(obs, state, starts)
        else:
            action, state = self._lstm_step(obs, state, starts)
        return (action[0] if single else action), state

    def predict_rows(self, observations, state=None, episode_start=None):
        """The deterministic actions of B robots, each with its own memory.

        The graph takes one robot, so each robot is one session call; a windowed agent's
        windows are pushed for all B in one call. ``observations`` (B, obs_dim) in [-1, 1];
        ``state`` is what the previous call returned (None: every robot starts an episode);
        ``episode_start`` bool (B,), True where a robot starts one (default: none does).
        Returns actions (B, 2) float32 and the state, robot k's the same as :meth:`predict`
        gives it alone.
        """
        obs = np.asarray(observations, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(f"observations must have shape (B, {self.obs_dim}), got {obs.shape}")
        if not np.all(np.isfinite(obs)):
            raise ValueError("observations must be finite")
        n = len(obs)
        if state is None:
            starts = np.ones(n, bool)
        elif episode_start is None:  # as predict: a state without starts goes on
            starts = np.zeros(n, bool)
        else:
            starts = np.asarray(episode_start, bool).reshape(n)
        if self.kind == "history":
            if state is None:
                state = empty_state(n, self._window, self.obs_dim, ACT_DIM)
            state = push(HistoryState(*state), obs, starts)
            actions = np.concatenate(
                [
                    self._session.run(self._outputs, dict(zip(self._inputs, window)))[0]
                    for window in zip(state.steps[:, None], state.lengths[:, None])
                ]
            )
            return actions, state._replace(last_action=actions)
        if self.kind == "lstm":
            if state is None:
                state = tuple(np.zeros((n, 1, 1, self._hidden), np.float32) for _ in range(2))
            h, c = (np.array(s, dtype=np.float32) for s in state)
            actions = np.empty((n, ACT_DIM), np.float32)
            for k in range(n):
                feed = (obs[k : k + 1], h[k], c[k], starts[k : k + 1].astype(np.float32))
                actions[k], h[k], c[k] = self._session.run(
                    self._outputs, dict(zip(self._inputs, feed))
                )
            return actions, (h, c)
        rows = [self._session.run(self._outputs, {self._inputs[0]: o[None]})[0] for o in obs]
        return np.concatenate(rows), None

    def _history_step(self, obs, state, starts):
        if state is None:
            state, starts = empty_state(1, self._window, self.obs_dim, ACT_DIM), np.ones(1, bool)
        state = push(HistoryState(*state), obs, np.zeros(1, bool) if starts is None else starts)
        feed = dict(zip(self._inputs, (state.steps, state.lengths)))
        (action,) = self._session.run(self._outputs, feed)
        return action, state._replace(last_action=action)

    def _lstm_step(self, obs, state, starts):
        if state is None:
            zeros = np.zeros((1, 1, self._hidden), dtype=np.float32)
            state = (zeros, zeros)
        start = np.zeros(1, np.float32) if starts is None else starts.astype(np.float32)
        h, c = (np.asarray(s, dtype=np.float32) for s in state)
        action, h, c = self._session.run(self._outputs, dict(zip(self._inputs, (obs, h, c, start))))
        return action, (h, c)
