"""Learned controllers: a trained agent behind the controller contract.

:class:`LearnedController` turns each :class:`controllers.base.ControllerInput` into the
observation the agent was trained on (:class:`learning.env.observations.ObservationBuilder`, the
builder the environment uses, with the previous action it applied), asks
``model.predict(obs, state, episode_start, deterministic=True)`` for a normalised action
``a`` in [-1, 1]^2 and returns ``u = (a_0 v_max, a_1 omega_max)``. A recurrent agent's
memory is carried between ``act`` calls through that protocol, with ``episode_start``
True on the first call after ``reset`` (exactly as during training), and cleared by
``reset``. A residual agent's (``env.residual`` in its config) runs the base NMPC first and
applies its command plus the bounded correction instead (:mod:`learning.deploy.residual`).

A checkpoint is a folder holding ``model.zip`` and the run's ``config.yaml`` (which names
the agent and the observation layout), or the path of a zip with ``config.yaml`` beside it.
The shipped agents live in ``learning/agents/<name>/``; the registry's factories
(``learning.deploy.controller:ppo``, ``:td3``, ..., one per learned name of the registry) load
them, or ``checkpoint=`` instead. torch is imported only when a checkpoint is loaded.
``runtime="onnx"`` runs the checkpoint's exported ``policy.onnx`` (:mod:`learning.export`)
through onnxruntime instead (``runtime="auto"``, the registry factories' default, does so
wherever onnxruntime is installed and the checkpoint's export is recorded:
:func:`resolve_runtime`), with the same ``predict`` protocol
(:class:`learning.deploy.onnx_runtime.OnnxPolicy`) and without torch; the observation layout
then comes from the export's sidecar, whose checksums tie it to the folder's
``model.zip`` and ``config.yaml``.

Before anything is unpickled, both files are checked against the sha256 record in the
``manifest.json`` beside them (:func:`learning.integrity.verify`), and on the onnx runtime
the export's two files too (:func:`learning.integrity.verify_export`); a checkpoint from
outside ``learning/agents/`` also prints a one-line notice that checkpoints are code,
unless ``trust=True`` (or ``SSMR_TRUST_CHECKPOINTS=1``).
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

import numpy as np

from controllers import registry
from controllers.agents import DISTILLED_AGENTS, training_line
from controllers.base import ControllerInput
from learning.algos.table import UnknownAgentError, get_spec
from learning.config import ConfigError, load_env_config, load_run_config
from learning.deploy.batch import LearnedBatch
from learning.deploy.integrity import (
    AGENT_DIR,
    CheckpointError,
    notify_untrusted,
    read_manifest,
    recorded_hashes,
    verify,
)
from learning.deploy.residual import ResidualBase
from learning.env.observations import ObservationBuilder, reference_sampler

#: How a learned controller runs its policy: ``auto`` (the default of the registry's factories
#: and the scenario commands) is ``onnx`` where onnxruntime is installed and the checkpoint has
#: a recorded export, else ``torch`` (:func:`resolve_runtime`).
RUNTIMES = ("auto", "torch", "onnx")


def onnx_installed() -> bool:
    """Whether onnxruntime (the optional extra ``[deploy]``) can be imported."""
    import importlib.util

    return importlib.util.find_spec("onnxruntime") is not None


def resolve_runtime(runtime: str, folder: Path, deterministic: bool = True) -> str:
    """``runtime`` itself unless it is ``auto``; ``auto`` is ``onnx`` for a deterministic
    controller when onnxruntime is installed and ``folder``'s manifest records a
    ``policy.onnx`` (``python -m learning.export``), else ``torch``. The two give the same
    actions within 1e-5 (docs/deployment.md); onnxruntime takes about half torch's step."""
    if runtime != "auto":
        return runtime
    if not (deterministic and onnx_installed() and (folder / "policy.onnx").is_file()):
        return "torch"
    return "onnx" if "policy.onnx" in recorded_hashes(folder, read_manifest(folder)) else "torch"


def checkpoint_files(path) -> tuple[Path, Path]:
    """``(model.zip, config.yaml)`` of a checkpoint folder or zip; CheckpointError if absent."""
    path = Path(path)
    model, config = (
        (path / "model.zip", path / "config.yaml")
        if path.is_dir() or path.suffix != ".zip"
        else (path, path.parent / "config.yaml")
    )
    for file in (model, config):  # a non-regular file is refused when it is hashed
        if not file.exists():
            raise CheckpointError(
                f"no checkpoint at {path}: missing {file.name} (a checkpoint is a folder "
                "with model.zip and config.yaml, e.g. written by python -m learning.train)"
            )
    return model, config


class LearnedController:
    """A trained agent as a :class:`controllers.base.Controller`.

    Parameters
    ----------
    model : object
        Anything with ``predict(obs, state, episode_start, deterministic)`` (see
        :mod:`learning.algos.table`).
    observation : learning.env.observations.ObservationConfig
        The layout the agent was trained on.
    name : str
        The agent (``td3``, ``sac_lstm``: :data:`learning.algos.table.AGENTS`), kept as
        ``agent``; ``name`` is what traces and tables call the controller, and a registry
        version (``td3_seed1``) renames it so.
    deterministic : bool
        Act on the policy's mean action (True, the default) or on a sample of it (False), as
        the stochastic agents (PPO, SAC and their LSTM versions, ``AgentSpec.stochastic``) do
        while training. Samples come from a torch random stream of the controller's own,
        seeded by ``reset(seed)`` and swapped in only around ``predict``, so a run is
        reproducible for its seed and leaves the global torch stream as it was.
    residual : learning.env.residual.ResidualConfig, optional
        A residual agent's base and bound (its ``env.residual``; the observation then has
        the ``nmpc_command`` tail): ``act`` returns the base NMPC's command plus the
        correction (:mod:`learning.deploy.residual`).

    The observation is built by :class:`learning.env.observations.ObservationBuilder`, reset with
    the controller, so layouts with ``ekf_correction``, ``error_integral`` or ``error_rate``
    terms (which need the previous step's estimate and errors) are built exactly as the
    environment builds them.
    """

    solver_failures = 0

    def __init__(
        self,
        model,
        observation,
        name: str = "learned",
        deterministic: bool = True,
        residual=None,
    ):
        if observation.nmpc_command != (residual is not None):
            raise ValueError(
                "a residual agent's controller needs both its residual config and the "
                "observation's nmpc_command tail (its env config sets both)"
            )
        self.model, self.observation, self.name = model, observation, name
        self.runtime = getattr(model, "runtime", "torch")  # OnnxPolicy says "onnx"
        self.agent = name
        self.deterministic = deterministic
        self.residual = residual
        self._base = None if residual is None else ResidualBase(residual)
        self._builder = ObservationBuilder(observation)
        limits = self._builder.limits
        self._u_scale = np.array([limits.v_max, limits.omega_max])
        self.reset()

    @classmethod
    def from_checkpoint(
        cls,
        path,
        expect_agent: str | None = None,
        deterministic: bool = True,
        runtime: str = "torch",
        trust: bool = False,
    ) -> LearnedController:
        """Load a verified checkpoint (see the module docstring) to run on ``runtime`` (one
        of :data:`RUNTIMES`); CheckpointError says what is wrong. ``trust`` silences the
        notice for a checkpoint outside the shipped agents."""
        if runtime not in RUNTIMES:
            raise CheckpointError(f"unknown runtime {runtime!r}; runtimes: {', '.join(RUNTIMES)}")
        model_path, config_path = checkpoint_files(path)
        verify(model_path, config_path)
        notify_untrusted(path, trust)
        runtime = resolve_runtime(runtime, model_path.parent, deterministic)
        if runtime == "onnx":
            model, observation, agent = _load_onnx(model_path.parent, expect_agent)
        else:
            model, observation, agent = _load_torch(model_path, config_path, path)
        if expect_agent is not None and agent != expect_agent:
            raise CheckpointError(
                f"checkpoint {path} holds a {agent!r} agent, not {expect_agent!r}"
            )
        _check_spaces(model, observation.size, model_path)
        residual = load_env_config(config_path).residual
        return cls(model, observation, agent, deterministic, residual)

    def reset(self, seed: int | None = None) -> None:
        """Forget the previous action, the memory and the previous estimate; reseed sampling."""
        self._prev_action = np.zeros(2)
        self._state = None
        self._episode_start = np.ones(1, dtype=bool)
        self._builder.reset()
        self._applied = None  # the input applied, where a residual base makes it differ
        if self._base is not None:
            self._base.reset(seed)
            self.solver_failures = 0
        self._seed = int(seed or 0)
        self._torch_state = None  # drawn from the seed at the first sampled action

    def act(self, obs: ControllerInput) -> np.ndarray:
        """u = (a_0 v_max, a_1 omega_max) for the agent's action a (mean or sampled); for a
        residual agent the base NMPC's command plus the correction a."""
        command = None if self._base is None else self._base.command(obs)
        sample = reference_sampler(obs.reference)
        o = self._builder(
            obs.t,
            obs.estimate,
            sample,
            self._prev_action,
            nmpc_command=command,
            applied=self._applied,
            held=None if self._base is None else self._base.held,
        )
        with self._own_torch_stream():
            action, self._state = self.model.predict(
                o[None],
                state=self._state,
                episode_start=self._episode_start,
                deterministic=self.deterministic,
            )
        self._episode_start = np.zeros(1, dtype=bool)
        self._prev_action = np.clip(np.asarray(action, dtype=float).reshape(-1)[:2], -1.0, 1.0)
        if self._base is None:
            return self._prev_action * self._u_scale
        self._applied = self._base.apply(command, self._prev_action)
        self.solver_failures = self._base.solver_failures
        return self._applied

    def batch(self, n: int, dt: float) -> LearnedBatch | None:
        """This agent driving ``n`` robots at once with control period ``dt`` (s), for
        :func:`sim.runner.run_episodes` (:mod:`learning.deploy.batch`); None where it cannot
        be batched: a residual agent (its base NMPC solves per robot) or a stochastic one."""
        if self._base is not None or not self.deterministic:
            return None
        return LearnedBatch(self.model, self.observation, self._builder, n, dt)

    @contextmanager
    def _own_torch_stream(self):
        """Sample from this controller's torch stream, then restore the global one."""
        if self.deterministic:
            yield
            return
        import torch

        if self._torch_state is None:
            self._torch_state = torch.Generator().manual_seed(self._seed).get_state()
        outer = torch.get_rng_state()
        torch.set_rng_state(self._torch_state)
        try:
            yield
        finally:
            self._torch_state = torch.get_rng_state()
            torch.set_rng_state(outer)


def _load_torch(model_path: Path, config_path: Path, path):
    """(SB3 model, observation config, agent name) of a checkpoint, read by torch."""
    try:
        config = load_run_config(config_path)
    except ConfigError as error:
        raise CheckpointError(f"checkpoint {path}: bad config.yaml: {error}") from None
    try:
        model = get_spec(config.agent).load(str(model_path))
    except UnknownAgentError as error:
        raise CheckpointError(f"checkpoint {path}: {error}") from None
    except Exception as error:  # any unreadable zip gets one clear message
        raise CheckpointError(
            f"cannot load the {config.agent} checkpoint {model_path}: "
            f"{type(error).__name__}: {error}"
        ) from None
    freeze_for_inference(model.policy)
    return model, config.env.observation, config.agent


def freeze_for_inference(policy) -> None:
    """Put ``policy`` in eval mode once, for good.

    SB3's ``predict`` calls ``set_training_mode(False)`` on every call, which walks every
    submodule (about 0.2 ms of a 0.5-ms control step on one core). A loaded controller never
    trains, so its policy is switched to eval mode here and the per-call switch becomes a
    no-op: the actions are the same bit for bit. Asking it to train raises.
    """
    policy.set_training_mode(False)

    def stay_in_eval_mode(mode: bool) -> None:
        if mode:
            raise RuntimeError("a policy loaded as a controller is for inference only")

    policy.set_training_mode = stay_in_eval_mode


def _load_onnx(folder: Path, expect_agent: str | None):
    """(OnnxPolicy, observation config, agent name) of a checkpoint's fresh export."""
    from learning.deploy.onnx_runtime import ExportError, OnnxPolicy

    try:
        policy = OnnxPolicy.from_checkpoint(folder, expect_agent)
    except ExportError as error:
        raise CheckpointError(str(error)) from None
    return policy, policy.observation_config, policy.agent


def _check_spaces(model, obs_size: int, path: Path) -> None:
    obs_shape = tuple(model.observation_space.shape)
    act_shape = tuple(model.action_space.shape)
    if obs_shape != (obs_size,) or act_shape != (2,):
        raise CheckpointError(
            f"checkpoint {path} does not match its config: the model takes observations "
            f"{obs_shape} and actions {act_shape}, the config builds ({obs_size},) and (2,)"
        )


def training_command(name: str, out: Path) -> str:
    """The command that trains the registered agent, hybrid or version ``name`` into ``out``:
    a version from its line's config (``td3_flat`` from ``configs/flat/td3.yaml``,
    ``td3_paths`` from ``configs/paths/td3.yaml``), a training seed ``<...>_seed<N>`` with
    ``--seed N``, a distilled policy by DAgger."""
    agent = registry.agent_of(name)
    line, number = training_line(name) or (name, 0)  # td3_flat is no line: (td3_flat, 0)
    seed = f" --seed {number}" if number else ""
    if agent in DISTILLED_AGENTS:
        student = "lstm" if agent.endswith("_lstm") else "mlp"
        return (
            f"python -m learning.distill --teacher nmpc_adaptive --student {student} "
            f"--config learning/configs/{agent}.yaml{seed} --out {out}"
        )
    tag = line.removeprefix(agent).removeprefix("_")  # "", "flat" or "paths"
    config = f" --config learning/configs/{tag}/{agent}.yaml" if tag else ""
    return f"python -m learning.train --agent {agent}{config}{seed} --out {out}"


class ShippedAgent:
    """Registry factory for the agent shipped in ``learning/agents/<name>/``: a learned
    agent or one of its versions (``td3_flat``, ``td3_seed1``: see
    :data:`controllers.registry.VERSIONS`), which holds a checkpoint of that agent."""

    def __init__(self, name: str):
        self.name = name
        self.agent = registry.agent_of(name)

    def __call__(
        self, params=None, checkpoint=None, runtime: str = "auto", trust: bool = False
    ) -> LearnedController:
        """Load the shipped agent, or ``checkpoint`` (a folder or zip) instead, on ``runtime``.

        ``params`` (the nominal model) is accepted for the registry contract; a learned
        policy does not use it. ``trust`` silences the notice for an outside checkpoint.
        """
        shipped = AGENT_DIR / self.name
        if checkpoint is None and not (shipped / "model.zip").is_file():
            raise CheckpointError(
                f"{self.name} has no shipped checkpoint ({shipped / 'model.zip'} is missing); "
                f"train one with: {training_command(self.name, shipped)}"
            )
        controller = LearnedController.from_checkpoint(
            checkpoint if checkpoint is not None else shipped,
            expect_agent=self.agent,
            runtime=runtime,
            trust=trust,
        )
        controller.name = self.name  # td3_seed1's runs are labelled td3_seed1, not td3
        return controller


def __getattr__(name: str) -> ShippedAgent:
    """``learning.deploy.controller.<name>``: the registry factory of each learned controller and
    of each version of one.

    The registry names them (``registry.names(kind="learned", versions=True)`` and the
    hybrids with their training seeds, ``registry.names(kind="hybrid", versions=True)``, entry
    points ``"learning.deploy.controller:<name>"``); this module keeps no second list.
    """
    if name in registry.names(versions=True, hybrids=True) and registry.kind(name) != "classical":
        return ShippedAgent(name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def checkpoint_controller(
    params=None, checkpoint=None, name: str = "", runtime: str = "auto", trust: bool = False
) -> LearnedController:
    """Registry factory of a checkpoint folder named on a command line
    (``--controller path/to/run_folder``, :func:`controllers.registry.resolve`): the folder's
    agent, verified and, outside the shipped agents, with the trust notice unless ``trust``;
    named ``name`` (the folder's name) in traces and tables. ``params`` is accepted for the
    registry contract; a learned policy does not use it."""
    if checkpoint is None:
        raise CheckpointError("checkpoint_controller needs checkpoint=<folder>")
    controller = LearnedController.from_checkpoint(checkpoint, runtime=runtime, trust=trust)
    controller.name = name or Path(checkpoint).name
    return controller
