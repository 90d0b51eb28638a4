"""ONNX exports of the shipped agents: onnxruntime acts as torch does, and the files say how.

The check that matters: for every shipped agent, the exported ``policy.onnx`` run by
:class:`learning.deploy.onnx_runtime.OnnxPolicy` gives torch's deterministic action within 1e-5 on
1,000 observations recorded in the training environment with the agent itself acting (two
episodes, so a recurrent agent's memory is also cleared once in the middle), each runtime
carrying its own memory. Then: the scenario CLI's ``--runtime onnx`` reproduces the torch
run's metrics; stale, missing and unreadable exports and a missing ``[deploy]`` extra each
get one clear error.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import shutil
import subprocess
import sys

import numpy as np
import pytest

from controllers import registry
from learning.algos.table import AGENTS
from learning.config import load_run_config
from learning.deploy import controller as deploy_controller
from learning.deploy.controller import (
    AGENT_DIR,
    CheckpointError,
    LearnedController,
    resolve_runtime,
)
from learning.deploy.integrity import record as record_integrity
from learning.deploy.onnx_runtime import ONNX_NAME, ExportError, OnnxPolicy, require, sidecar_path
from learning.env.observations import ObservationConfig, build_observation, observation_entries
from learning.env.single import SSMRTrackingEnv
from plant.params import InputLimits
from scenarios import experiment

SHIPPED = list(AGENTS)
N_OBS = 1000
ACTION_ATOL = 1e-5
deploy = pytest.mark.skipif(
    importlib.util.find_spec("onnxruntime") is None, reason="needs the optional extra [deploy]"
)


def record(name: str, steps: int = N_OBS, seed: int = 0):
    """``steps`` observations, episode starts and torch's actions, the agent acting in its
    training environment (episodes of 60 s: the second one starts at step 600)."""
    controller = LearnedController.from_checkpoint(AGENT_DIR / name)
    env = SSMRTrackingEnv(load_run_config(AGENT_DIR / name / "config.yaml").env)
    obs, _ = env.reset(seed=seed)
    state, start = None, True
    rows = []
    for _ in range(steps):
        action, state = controller.model.predict(
            obs[None], state=state, episode_start=np.array([start]), deterministic=True
        )
        rows.append((obs, start, action[0]))
        obs, _, terminated, truncated, _ = env.step(action[0])
        start = terminated or truncated
        if start:
            obs, _ = env.reset()
    observations, starts, actions = (np.array(column) for column in zip(*rows))
    return observations, starts, actions


#: The fast tier's exports: an MLP actor and both kinds of recurrent graph (PPO-LSTM's state,
#: the off-policy window); the other five (about 2 s each) in the slow tier.
FAST_EXPORTS = ("td3", "ppo_lstm", "td3_lstm")


@deploy
@pytest.mark.parametrize(
    "name", [n if n in FAST_EXPORTS else pytest.param(n, marks=pytest.mark.slow) for n in SHIPPED]
)
def test_onnxruntime_acts_as_torch_on_recorded_observations(name):
    observations, starts, torch_actions = record(name)
    assert starts.sum() >= 2, "the recording must cross an episode start"
    policy = OnnxPolicy.from_checkpoint(AGENT_DIR / name, name)  # fresh: checksums match
    state, actions = None, []
    for obs, start in zip(observations, starts):
        action, state = policy.predict(obs, state=state, episode_start=np.array([start]))
        actions.append(action)
    worst = np.abs(np.array(actions) - torch_actions).max()
    assert worst <= ACTION_ATOL, f"{name}: largest action difference {worst:.2e}"
    assert np.abs(torch_actions).max() > 0.1  # the agent did act: not a vacuous comparison


@deploy
@pytest.mark.parametrize("name", SHIPPED)
def test_sidecar_names_the_graph_inputs_outputs_and_scalings(name):
    policy = OnnxPolicy(AGENT_DIR / name / ONNX_NAME)
    meta, session = policy.sidecar, policy._session
    assert [(i.name, i.shape) for i in session.get_inputs()] == [
        (i["name"], i["shape"]) for i in meta["inputs"]
    ]
    assert [o.name for o in session.get_outputs()] == [o["name"] for o in meta["outputs"]]
    config = load_run_config(AGENT_DIR / name / "config.yaml").env.observation
    assert meta["agent"] == name and meta["observation"]["layout"] == config.layout
    assert len(meta["observation"]["entries"]) == meta["observation"]["size"] == config.size
    limits = InputLimits()
    assert meta["action"]["scale"] == [limits.v_max, limits.omega_max]
    assert meta["control_period_s"] == pytest.approx(0.1)
    if meta["kind"] == "history":
        window = meta["history"]["window"]
        assert meta["inputs"][0]["shape"] == [1, window, config.size + 2]


@pytest.mark.parametrize("layout", ["paper", "robot_preview"])
def test_observation_entries_give_each_entry_its_quantity_and_scale(layout):
    """Against build_observation: a robot at the origin heading along x, a reference that
    stands still at a known pose, so every quantity is known in closed form."""
    config = ObservationConfig(layout=layout, preview_times=(0.5, 1.5))
    limits = InputLimits()
    x_r, y_r, psi_r, v_r, omega_r = 0.3, -0.2, 0.4, 0.5, -0.6
    v, omega, prev = 0.7, 0.9, (0.25, -0.5)
    obs = build_observation(
        config, limits, 0.0, [0, 0, 0, v, omega], lambda t: (x_r, y_r, psi_r, v_r, omega_r), prev
    )
    quantity = {
        "x": 0.0,
        "y": 0.0,
        "sin_psi": 0.0,
        "cos_psi": 1.0,
        "v": v,
        "omega": omega,
        "e_x": x_r,
        "e_y": y_r,
        "e_psi": psi_r,
        "e_v": v_r - v,
        "e_omega": omega_r - omega,
        "e_s": x_r,
        "e_n": y_r,
        "v_r": v_r,
        "omega_r": omega_r,
        "a_v_prev": prev[0],
        "a_omega_prev": prev[1],
    }
    for tau in config.preview_times:
        quantity.update({f"d_s@{tau:g}s": x_r, f"d_n@{tau:g}s": y_r, f"d_psi@{tau:g}s": psi_r})
    entries = observation_entries(config, limits)
    assert len(entries) == config.size == len(obs)
    expected = [np.clip(quantity[e["name"]] / e["scale"], -1, 1) for e in entries]
    np.testing.assert_allclose(obs, expected, atol=1e-7)
    assert any(e["scale"] == math.pi for e in entries)


# --- the export command ------------------------------------------------------------------


@deploy
@pytest.mark.slow
def test_export_command_rebuilds_the_shipped_recurrent_ppo_graph(tmp_path, capsys):
    """A fresh export of ppo_lstm (the graph with the most inputs) acts as the shipped file."""
    from learning.deploy.export import main

    out = tmp_path / "ppo_lstm.onnx"
    assert main(["--agent", "ppo_lstm", "--out", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    fresh, shipped = OnnxPolicy(out), OnnxPolicy(AGENT_DIR / "ppo_lstm" / ONNX_NAME)
    assert (
        json.loads(sidecar_path(out).read_text())["source_sha256"]
        == (shipped.sidecar["source_sha256"])
    )
    rng = np.random.default_rng(3)
    states = [None, None]
    for k, obs in enumerate(rng.uniform(-1, 1, (50, fresh.obs_dim)).astype(np.float32)):
        start = np.array([k % 20 == 0])
        (a, states[0]), (b, states[1]) = (
            p.predict(obs, s, start) for p, s in zip((fresh, shipped), states)
        )
        np.testing.assert_allclose(a, b, atol=1e-6)


@pytest.mark.slow
@deploy
@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_export_is_what_the_exporter_makes_now(name, tmp_path):
    from learning.deploy.export import export_checkpoint

    onnx_path, _ = export_checkpoint(AGENT_DIR / name, tmp_path / "p.onnx", expect_agent=name)
    observations, starts, torch_actions = record(name, steps=300)
    policy, state, worst = OnnxPolicy(onnx_path), None, 0.0
    for obs, start, expected in zip(observations, starts, torch_actions):
        action, state = policy.predict(obs, state=state, episode_start=np.array([start]))
        worst = max(worst, float(np.abs(action - expected).max()))
    assert worst <= ACTION_ATOL


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--agent", "dqn"], "unknown agent 'dqn'"),
        (["--agent", "td3", "--out", "x.pt"], "must name a .onnx file"),
        (["--agent", "td3", "--out", "no/such/dir/x.onnx"], "no folder"),
        (["--agent", "td3", "--checkpoint", "no/such/run"], "no checkpoint at"),
        (["--agent", "td3", "--checkpoint", str(AGENT_DIR / "sac")], "holds a 'sac' agent"),
    ],
)
def test_export_command_bad_input_is_one_line_and_exit_2(argv, message, capsys):
    from learning.deploy.export import main

    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err and err.count("\n") == 1


# --- loading an export ------------------------------------------------------------------


def _copy_checkpoint(name, folder):
    shutil.copytree(AGENT_DIR / name, folder)
    return folder


@deploy
def test_a_stale_export_is_refused_with_the_command_that_renews_it(tmp_path):
    folder = _copy_checkpoint("td3", tmp_path / "td3")
    with open(folder / "config.yaml", "a") as f:
        f.write("# edited after the export\n")
    record_integrity(folder)  # as a retrain does: the manifest is renewed, the export is not
    with pytest.raises(CheckpointError, match=r"another config\.yaml.*learning\.export"):
        LearnedController.from_checkpoint(folder, runtime="onnx", trust=True)


@deploy
def test_a_missing_or_foreign_export_is_refused(tmp_path):
    """A copied-in export fails the manifest's hashes; recorded anyway (``learning.integrity
    record``), it still fails the sidecar's agent and source checks; garbage fails to load."""
    folder = _copy_checkpoint("sac", tmp_path / "sac")
    (folder / ONNX_NAME).unlink()
    with pytest.raises(CheckpointError, match="no ONNX export in .*--agent sac --checkpoint"):
        LearnedController.from_checkpoint(folder, expect_agent="sac", runtime="onnx")
    shutil.copy(AGENT_DIR / "td3" / ONNX_NAME, folder / ONNX_NAME)
    shutil.copy(AGENT_DIR / "td3" / "policy.json", folder / "policy.json")
    with pytest.raises(CheckpointError, match=r"policy\.onnx differs from the export manifest"):
        LearnedController.from_checkpoint(folder, expect_agent="sac", runtime="onnx")
    record_integrity(folder)
    with pytest.raises(CheckpointError, match="is a 'td3' policy, not 'sac'"):
        LearnedController.from_checkpoint(folder, expect_agent="sac", runtime="onnx")
    with pytest.raises(CheckpointError, match=r"exported from another model\.zip"):
        LearnedController.from_checkpoint(folder, runtime="onnx")
    (folder / ONNX_NAME).write_bytes(b"not an onnx graph")
    shutil.copy(AGENT_DIR / "sac" / "policy.json", folder / "policy.json")
    record_integrity(folder)
    with pytest.raises(CheckpointError, match="cannot load .*policy.onnx"):
        LearnedController.from_checkpoint(folder, runtime="onnx")
    (folder / "policy.json").write_text("{not json")
    record_integrity(folder)
    with pytest.raises(CheckpointError, match="unreadable sidecar"):
        LearnedController.from_checkpoint(folder, runtime="onnx")


def test_an_unknown_runtime_is_refused():
    with pytest.raises(CheckpointError, match="unknown runtime 'tflite'; runtimes: auto, torch"):
        LearnedController.from_checkpoint(AGENT_DIR / "td3", runtime="tflite")


@deploy
def test_auto_runs_onnxruntime_where_the_export_is_recorded_and_torch_elsewhere(tmp_path):
    assert registry.make("td3").runtime == "onnx"  # the factories' default is auto
    assert registry.make("td3", runtime="torch").runtime == "torch"
    bare = tmp_path / "td3"  # the checkpoint without its export files
    bare.mkdir()
    for name in ("model.zip", "config.yaml", "manifest.json"):
        shutil.copy(AGENT_DIR / "td3" / name, bare / name)
    assert LearnedController.from_checkpoint(bare, runtime="auto", trust=True).runtime == "torch"
    assert resolve_runtime("auto", AGENT_DIR / "td3", deterministic=False) == "torch"


def test_auto_is_torch_without_onnxruntime_and_the_suite_s_cache_knows_it(monkeypatch):
    with_onnx, pi = experiment.code_fingerprint("td3"), experiment.code_fingerprint("pi")
    monkeypatch.setattr(deploy_controller, "onnx_installed", lambda: False)
    experiment._fingerprint.cache_clear()
    try:
        assert resolve_runtime("auto", AGENT_DIR / "td3") == "torch"
        assert registry.make("td3").runtime == "torch"
        assert experiment.code_fingerprint("td3") != with_onnx
        assert experiment.code_fingerprint("pi") == pi  # a classical run has no runtime
    finally:
        experiment._fingerprint.cache_clear()


def test_a_missing_deploy_extra_is_named(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import onnxruntime now fails
    with pytest.raises(ExportError, match=r"extra \[deploy\]: pip install -e '\.\[deploy\]'"):
        require("onnxruntime", "the onnx runtime")
    from scenarios.square import main

    argv = [
        "--controller",
        "td3",
        "--duration",
        "12",
        "--runtime",
        "onnx",
        "--no-plot",
        "--output",
        str(tmp_path),
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "[deploy]" in err and err.count("\n") == 1


@deploy
def test_the_exported_policy_rejects_what_it_cannot_do():
    policy = OnnxPolicy(AGENT_DIR / "td3" / ONNX_NAME)
    obs = np.zeros(policy.obs_dim, dtype=np.float32)
    with pytest.raises(ValueError, match="deterministic"):
        policy.predict(obs, deterministic=False)
    with pytest.raises(ValueError, match="one robot"):
        policy.predict(np.zeros((2, policy.obs_dim), dtype=np.float32))


@deploy
def test_the_onnx_runtime_needs_no_torch():
    code = (
        "import sys, numpy as np\n"
        "from learning.deploy.controller import AGENT_DIR, LearnedController\n"
        "for name in ('td3_lstm', 'ppo_lstm', 'sac'):\n"
        "    c = LearnedController.from_checkpoint(AGENT_DIR / name, runtime='onnx')\n"
        "    obs = np.zeros((1, c.observation.size), np.float32)\n"
        "    a, s = c.model.predict(obs, None, np.ones(1, bool))\n"
        "    assert a.shape == (1, 2)\n"
        "print(sorted(m for m in ('torch', 'stable_baselines3') if m in sys.modules))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


# --- the scenario command line ----------------------------------------------------------


def _metrics(folder):
    with open(folder / "metrics.csv") as f:
        return list(csv.DictReader(f))


@deploy
def test_runtime_onnx_reproduces_the_torch_metrics(tmp_path):
    """15 s of the square for one agent of each graph kind: every metric but the compute
    time agrees to 1e-4 relative (float32 round-off, through a closed loop)."""
    from scenarios.square import main

    base = ["--controller", "sac,td3_lstm,ppo_lstm", "--compare", "", "--duration", "15"]
    for runtime in ("torch", "onnx"):
        out = tmp_path / runtime
        assert main([*base, "--runtime", runtime, "--no-plot", "--output", str(out)]) == 0
    torch_rows, onnx_rows = _metrics(tmp_path / "torch"), _metrics(tmp_path / "onnx")
    assert [r["controller"] for r in onnx_rows] == ["sac", "td3_lstm", "ppo_lstm"]
    for t_row, o_row in zip(torch_rows, onnx_rows):
        for key, value in t_row.items():
            if key in ("controller", "scenario") or key.startswith("step_ms"):
                continue
            assert float(o_row[key]) == pytest.approx(
                float(value), rel=1e-4, abs=1e-9, nan_ok=True
            ), key


def test_the_cli_runs_learned_controllers_on_one_torch_thread(tmp_path):
    import torch

    from scenarios.square import main

    torch.set_num_threads(2)
    try:
        argv = ["--controller", "td3", "--compare", "", "--duration", "11", "--no-plot"]
        assert main([*argv, "--output", str(tmp_path)]) == 0
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(1)


@deploy
def test_onnxruntime_runs_on_one_thread():
    options = OnnxPolicy(AGENT_DIR / "sac" / ONNX_NAME)._session.get_session_options()
    assert options.intra_op_num_threads == 1 and options.inter_op_num_threads == 1


# --- an agent with the error tails and a dense preview ---------------------------------------

TAILED = {
    "preview_times": [0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0],
    "ekf_correction": True,
    "error_integral": True,
    "error_rate": True,
    "privileged_critic": True,
}


class BothRuntimes:
    """Drives the closed loop with the torch controller and asks the onnx one too, with the
    same inputs; keeps both normalised actions of every step."""

    def __init__(self, torch_controller, onnx_controller):
        self.torch, self.onnx, self.name = torch_controller, onnx_controller, "both"
        self.actions = []

    def reset(self, seed=None):
        self.torch.reset(seed), self.onnx.reset(seed)

    def act(self, obs):
        u_torch, u_onnx = self.torch.act(obs), self.onnx.act(obs)
        scale = np.array([InputLimits().v_max, InputLimits().omega_max])
        self.actions.append((u_torch / scale, u_onnx / scale))
        return u_torch


@deploy
@pytest.mark.slow  # trains td3_lstm and runs both runtimes closed loop: about a minute
def test_an_agent_with_the_error_tails_exports_and_acts_alike_on_both_runtimes(tmp_path):
    """td3_lstm (a history graph: the window holds the whole observation) trained by the
    tiny config with the dense preview, every tail and the privileged critic; exported, the
    sidecar names the tails and the onnx controller rebuilds the training observation from
    it, and acts as torch within 1e-5 through 15 s of the lemniscate."""
    import yaml

    from learning.deploy.export import export_checkpoint
    from learning.training.train import main as train
    from plant.interface import PlantConfig
    from sim.references import Lemniscate
    from sim.runner import run_episode
    from tests.conftest import write_tiny_config

    path = write_tiny_config(tmp_path, "td3_lstm")
    data = yaml.safe_load(path.read_text())
    data["env"]["observation"] = TAILED
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "run"
    argv = ["--agent", "td3_lstm", "--config", str(path), "--out", str(out)]
    assert train([*argv, "--workdir", str(tmp_path / "work")]) == 0
    export_checkpoint(out, trust=True)

    trained_on = load_run_config(out / "config.yaml").env.observation
    assert trained_on.actor_size == 50 and trained_on.size == 65
    meta = json.loads((out / "policy.json").read_text())
    names = [e["name"] for e in meta["observation"]["entries"]]
    assert names == [e["name"] for e in observation_entries(trained_on, InputLimits())]
    assert {"int_e_s", "int_e_psi", "rate_e_n", "d_psi@2s"} <= set(names)
    torch_controller = LearnedController.from_checkpoint(out, trust=True)
    onnx_controller = LearnedController.from_checkpoint(out, runtime="onnx", trust=True)
    assert onnx_controller.observation == trained_on == torch_controller.observation

    both = BothRuntimes(torch_controller, onnx_controller)
    run_episode(both, Lemniscate(), PlantConfig(), seed=0, duration=15.0)
    torch_actions, onnx_actions = (np.array(column) for column in zip(*both.actions))
    assert len(torch_actions) == 150 and np.abs(torch_actions).max() > 0.05
    worst = np.abs(onnx_actions - torch_actions).max()
    assert worst <= ACTION_ATOL, f"largest action difference {worst:.2e}"
