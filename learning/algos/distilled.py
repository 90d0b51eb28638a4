"""Students distilled from a teacher controller: ``nmpc_distilled`` and ``nmpc_distilled_lstm``.

A student is a deterministic actor trained by imitation (DAgger, :mod:`learning.training.distill`)
to output the teacher's command normalised by the input limits, ``a = (u_v / v_max,
u_omega / omega_max)`` in [-1, 1]^2:

``mlp`` (agent ``nmpc_distilled``)
    ``a = tanh(W h(o) + b)`` with ``h`` the dense layers of the agents' actors
    (``net_arch``, default (32, 32), ReLU) on one observation ``o``.
``lstm`` (agent ``nmpc_distilled_lstm``)
    The recurrent agents' actor (:class:`learning.algos.recurrent.networks.DeterministicActor`)
    over the history window of :mod:`learning.algos.recurrent.history`: the last ``window``
    steps ``x_k = [o_k, a_{k-1}]`` of the episode, run from a zero LSTM state (hidden
    ``lstm_hidden``, default 32), then the dense layers and ``tanh``. Training on windows of
    the episode sequences is truncated backpropagation through time over ``window`` steps,
    and acting computes the same function of the same window.

The model (:class:`DistilledStudent`) has the ``predict`` protocol of
:mod:`learning.algos.table`, so :class:`learning.deploy.controller.LearnedController` runs it
behind the controller contract, and ``learning.export`` writes its ONNX graph (``feedforward``
or ``history``, the kinds of the MLP and LSTM off-policy agents) with the same sidecar. Its
``model.zip`` holds ``student.json`` (agent, observation size, settings) and ``weights.pt``
(a torch state dict, read with ``weights_only=True``: no pickled code).
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch as th
from gymnasium import spaces
from torch import nn

from harness.commands import UsageError
from learning.algos.recurrent.history import (
    DEFAULT_WINDOW,
    HistoryState,
    empty_state,
    push,
    to_torch,
)
from learning.algos.recurrent.networks import DeterministicActor, mlp
from learning.algos.table import AgentSpec

#: Student backbone -> agent name.
STUDENTS = {"mlp": "nmpc_distilled", "lstm": "nmpc_distilled_lstm"}
#: The controllers a student may be distilled from.
TEACHERS = ("nmpc_adaptive",)
ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh}
ACT_DIM = 2


@dataclass(frozen=True)
class DistillConfig:
    """DAgger and student settings (the ``algorithm:`` section of a distilled run's config).

    Attributes
    ----------
    teacher : str
        The controller imitated, one of :data:`TEACHERS`.
    rounds : int
        DAgger rounds K (round 0: the teacher drives).
    episodes_per_round : int
        Training episodes driven and labelled per round.
    beta_decay : float
        p of the mixing schedule ``beta_k = p^k`` (:func:`beta`), in [0, 1).
    net_arch : tuple of int
        Dense layers of the actor (the agents' actor size).
    activation : {"relu", "tanh"}
    window : int
        History window L of the LSTM student, steps of 0.1 s.
    lstm_hidden : int
        LSTM hidden size H of the LSTM student.
    learning_rate : float
        Adam step size of the MSE fit.
    epochs : int
        Passes over the aggregated dataset per round.
    batch_size : int
        Mini-batch of the fit, samples.
    """

    teacher: str = "nmpc_adaptive"
    rounds: int = 8
    episodes_per_round: int = 8
    beta_decay: float = 0.5
    net_arch: tuple[int, ...] = (32, 32)
    activation: str = "relu"
    window: int = DEFAULT_WINDOW
    lstm_hidden: int = 32
    learning_rate: float = 1e-3
    epochs: int = 20
    batch_size: int = 256

    def __post_init__(self) -> None:
        if self.teacher not in TEACHERS:
            raise ValueError(f"unknown teacher {self.teacher!r}; teachers: {', '.join(TEACHERS)}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {', '.join(ACTIVATIONS)}")
        if not 0 <= self.beta_decay < 1:
            raise ValueError(f"beta_decay must be in [0, 1), got {self.beta_decay}")
        for name in ("rounds", "episodes_per_round", "window", "lstm_hidden", "epochs"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.batch_size < 1 or not self.learning_rate > 0 or not self.net_arch:
            raise ValueError("batch_size must be >= 1, learning_rate > 0, net_arch non-empty")


def beta(round_index: int, decay: float) -> float:
    """Probability that the teacher's command is applied at a step of round ``k``:
    ``beta_k = p^k`` (Ross et al. 2011, Sec. 3: beta_1 = 1, then p^(i-1); our k = i - 1),
    so round 0 is driven by the teacher alone and later rounds ever more by the student."""
    if round_index < 0:
        raise ValueError(f"round index must be >= 0, got {round_index}")
    return decay**round_index


class StudentPolicy(nn.Module):
    """The student's actor: ``forward(obs (B, n)) -> a (B, 2)`` in [-1, 1] (module docstring).

    ``actor`` is the network the ONNX export runs; ``recurrent`` says whether it reads
    history windows (:class:`RecurrentStudentPolicy`).
    """

    recurrent = False
    #: What the actor outputs (the agents' policies have one too; the export checks it).
    action_space = spaces.Box(-1.0, 1.0, shape=(ACT_DIM,), dtype=np.float32)

    def __init__(self, obs_dim: int, config: DistillConfig):
        super().__init__()
        layers, width = mlp(obs_dim, config.net_arch, ACTIVATIONS[config.activation])
        self.actor = nn.Sequential(layers, nn.Linear(width, ACT_DIM), nn.Tanh())

    def forward(self, inputs: th.Tensor) -> th.Tensor:
        return self.actor(inputs)

    def set_training_mode(self, mode: bool) -> None:
        """Train or eval mode (SB3's policy method, which the learned controller freezes)."""
        self.train(mode)


class RecurrentStudentPolicy(StudentPolicy):
    """The LSTM student: ``forward(History) -> a (B, 2)``, the recurrent agents' actor."""

    recurrent = True

    def __init__(self, obs_dim: int, config: DistillConfig):
        nn.Module.__init__(self)
        self.window, self.step_dim = config.window, obs_dim + ACT_DIM
        activation = ACTIVATIONS[config.activation]
        self.actor = DeterministicActor(
            self.step_dim, ACT_DIM, config.lstm_hidden, config.net_arch, activation
        )


class DistilledStudent:
    """A student policy with the ``predict`` / ``save`` / ``load`` protocol of the agents.

    Parameters
    ----------
    agent : str
        A value of :data:`STUDENTS`.
    obs_dim : int
        Observation size n.
    config : DistillConfig
    """

    def __init__(self, agent: str, obs_dim: int, config: DistillConfig):
        if agent not in STUDENTS.values():
            raise ValueError(f"unknown student {agent!r}; students: {', '.join(STUDENTS.values())}")
        self.agent, self.obs_dim, self.config = agent, int(obs_dim), config
        self.recurrent = agent == STUDENTS["lstm"]
        policy_class = RecurrentStudentPolicy if self.recurrent else StudentPolicy
        self.policy = policy_class(self.obs_dim, config)
        self.policy.eval()
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(self.obs_dim,), dtype=np.float32)
        self.action_space = self.policy.action_space

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """The action for ``observation`` (n_envs, n) or (n,), and the next state.

        The MLP student keeps no state (None). The LSTM student's state is the
        :class:`~learning.algos.recurrent.history.HistoryState` window, pushed with
        ``[o_t, a_{t-1}]`` first (cleared where ``episode_start``); its ``last_action`` is
        the returned action, which a caller that applied another one replaces. The policy
        is deterministic, so ``deterministic`` changes nothing.
        """
        single = np.ndim(observation) == 1
        obs = np.asarray(observation, dtype=np.float32).reshape(-1, self.obs_dim)
        with th.no_grad():
            if not self.recurrent:
                action = self.policy(th.as_tensor(obs)).numpy()
            else:
                if state is None:
                    state = empty_state(len(obs), self.policy.window, self.obs_dim, ACT_DIM)
                    episode_start = np.ones(len(obs), dtype=bool)
                starts = np.zeros(len(obs), bool) if episode_start is None else episode_start
                state = push(HistoryState(*state), obs, starts)
                action = self.policy(to_torch(state)).numpy()
                state = state._replace(last_action=action)
        return (action[0] if single else action), state

    def save(self, path) -> Path:
        """Write ``student.json`` and ``weights.pt`` into the zip ``path``; returns it."""
        weights = io.BytesIO()
        th.save(self.policy.state_dict(), weights)
        meta = {"agent": self.agent, "obs_dim": self.obs_dim, "config": asdict(self.config)}
        with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
            archive.writestr("student.json", json.dumps(meta, indent=1) + "\n")
            archive.writestr("weights.pt", weights.getvalue())
        return Path(path)

    @classmethod
    def load(cls, path, env=None) -> DistilledStudent:
        """Read a zip written by :meth:`save` (``env`` is accepted for the agents' protocol)."""
        with zipfile.ZipFile(path) as archive:
            meta = json.loads(archive.read("student.json"))
            weights = archive.read("weights.pt")
        config = meta["config"]
        config = DistillConfig(**{**config, "net_arch": tuple(config["net_arch"])})
        student = cls(meta["agent"], meta["obs_dim"], config)
        state = th.load(io.BytesIO(weights), weights_only=True)
        student.policy.load_state_dict(state)
        return student


def history_windows(
    obs: np.ndarray, prev_action: np.ndarray, step: np.ndarray, window: int
) -> tuple[np.ndarray, np.ndarray]:
    """The left-aligned history window of every sample of a dataset of whole episodes.

    Samples are rows of episodes stored in order (``step`` counts 0, 1, ... within each),
    so sample i's window is rows ``i - n + 1 .. i`` with ``n = min(step_i + 1, L)``: the
    steps ``[o_k, a_{k-1}]`` (``a_{-1} = 0``) that :func:`~learning.algos.recurrent.history.push`
    holds at that step, oldest first, zeros after. Returns ``(steps (N, L, n + 2),
    lengths (N,))``.
    """
    rows = np.concatenate([obs, prev_action], axis=1).astype(np.float32)
    lengths = np.minimum(np.asarray(step) + 1, window).astype(np.int64)
    slots = np.arange(window)
    index = np.arange(len(rows))[:, None] - (lengths[:, None] - 1) + slots
    valid = slots[None, :] < lengths[:, None]
    steps = rows[np.where(valid, index, 0)] * valid[..., None]
    return steps.astype(np.float32), lengths


def fit(student: DistilledStudent, dataset: dict, seed: int) -> dict:
    """Fit the student to the dataset's labels by mean squared error; returns the fit's
    ``{"mse", "mae"}`` over the whole dataset after training (dimensionless, normalised
    actions).

    ``dataset`` holds ``obs`` (N, n), ``prev_action`` (N, 2), ``label`` (N, 2) and ``step``
    (N,) of whole episodes in order. Adam (``learning_rate``) over ``epochs`` shuffled
    passes of ``batch_size``, from the student's current weights (a fresh optimiser), with
    torch and the shuffle seeded by ``seed``.
    """
    config = student.config
    inputs = _inputs(student, dataset)
    labels = th.as_tensor(np.asarray(dataset["label"], dtype=np.float32))
    th.manual_seed(seed)
    rng = np.random.default_rng(seed)
    optimizer = th.optim.Adam(student.policy.parameters(), lr=config.learning_rate)
    student.policy.train()
    for _ in range(config.epochs):
        order = rng.permutation(len(labels))
        for start in range(0, len(order), config.batch_size):
            batch = th.as_tensor(order[start : start + config.batch_size])
            loss = th.mean((student.policy(_take(inputs, batch)) - labels[batch]) ** 2)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    student.policy.eval()
    with th.no_grad():
        error = student.policy(inputs) - labels
    return {"mse": float(th.mean(error**2)), "mae": float(th.mean(th.abs(error)))}


def _inputs(student: DistilledStudent, dataset: dict):
    """What the student's network reads for every sample: observations or windows."""
    obs = np.asarray(dataset["obs"], dtype=np.float32)
    if not student.recurrent:
        return th.as_tensor(obs)
    steps, lengths = history_windows(
        obs, dataset["prev_action"], dataset["step"], student.policy.window
    )
    return to_torch(HistoryState(steps, lengths, np.zeros((len(obs), ACT_DIM))))


def _take(inputs, index: th.Tensor):
    """Rows ``index`` of a tensor or of a History batch."""
    if isinstance(inputs, th.Tensor):
        return inputs[index]
    return type(inputs)(*(part[index] for part in inputs))


def _not_trained_here(*_args, **_kwargs):
    raise UsageError(
        "a distilled student is trained by imitation, not by python -m learning.train: "
        "python -m learning.distill --teacher nmpc_adaptive --student mlp|lstm ..."
    )


SPECS = {
    name: AgentSpec(
        name=name,
        recurrent=backbone == "lstm",
        config=DistillConfig,
        build=_not_trained_here,
        load=DistilledStudent.load,
    )
    for backbone, name in STUDENTS.items()
}
