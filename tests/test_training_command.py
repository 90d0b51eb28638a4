"""Training command, configs and checkpoints: smoke runs of every MLP agent and bad inputs."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile

import numpy as np
import pytest
import yaml

from controllers import agents as agent_names
from controllers import registry
from controllers.base import ControllerInput
from learning.algos.table import AGENTS, UnknownAgentError, get_spec
from learning.config import ConfigError, load_run_config, parse_run_config
from learning.deploy.controller import CheckpointError, LearnedController
from learning.deploy.integrity import record
from learning.training.train import main, parse_args
from sim.references import Lemniscate, initial_state
from tests.conftest import write_tiny_config

MLP_AGENTS = ["ppo", "ddpg", "td3", "sac"]


def _train(tmp_path, agent, *extra):
    out, work = tmp_path / f"{agent}-out", tmp_path / f"{agent}-work"
    args = [
        "--agent",
        agent,
        "--config",
        str(write_tiny_config(tmp_path, agent)),
        "--out",
        str(out),
    ]
    return main([*args, "--workdir", str(work), *extra]), out, work


@pytest.mark.parametrize(
    # the fast tier: an on-policy and an off-policy agent; DDPG and SAC (2-4 s each) slow
    "agent",
    [a if a in ("ppo", "td3") else pytest.param(a, marks=pytest.mark.slow) for a in MLP_AGENTS],
)
def test_train_save_load_and_act_through_the_adapter(tmp_path, agent):
    status, out, work = _train(tmp_path, agent)
    assert status == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["status"] == "complete" and manifest["steps"] >= 256
    assert manifest["commands"][0].startswith(f"python -m learning.train --agent {agent}")
    assert len(manifest["evaluation"]["lemniscate"]) == 1 and "square" in manifest["check"]
    assert {p.name for p in out.iterdir()} == {
        "model.zip",
        "config.yaml",
        "manifest.json",
        "evaluations.csv",
    }
    assert (work / "tb").is_dir() and (work / "last.zip").is_file()
    controller = registry.make(agent, checkpoint=out)
    reference = Lemniscate()
    controller.reset(0)
    state = initial_state(reference)
    u = controller.act(ControllerInput(0.0, state, np.zeros((5, 5)), reference))
    assert u.shape == (2,) and abs(u[0]) <= 1.0 and abs(u[1]) <= 2.0


def test_resume_continues_to_the_new_step_count(tmp_path):
    status, out, _ = _train(tmp_path, "td3")
    assert status == 0
    assert main(["--resume", str(out), "--steps", "384"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["steps"] >= 384 and len(manifest["commands"]) == 2


def test_existing_output_is_not_overwritten_without_force(tmp_path, capsys):
    assert _train(tmp_path, "td3")[0] == 0
    before = (tmp_path / "td3-out" / "model.zip").read_bytes()
    assert _train(tmp_path, "td3")[0] == 2
    assert "--force" in capsys.readouterr().err
    assert (tmp_path / "td3-out" / "model.zip").read_bytes() == before


def test_the_table_names_all_eight_agents():
    assert set(AGENTS) == {*MLP_AGENTS, "ppo_lstm", "ddpg_lstm", "td3_lstm", "sac_lstm"}
    assert list(AGENTS) == registry.names(kind="learned")  # the registry's list, in order
    with pytest.raises(UnknownAgentError, match="agents: ppo"):
        get_spec("a2c")
    for agent in MLP_AGENTS:
        assert get_spec(agent).name == agent and not get_spec(agent).recurrent


def test_agent_names_are_the_algorithm_by_backbone_grid():
    grid = [(a, b) for b in agent_names.BACKBONES for a in agent_names.ALGORITHMS]
    assert [agent_names.agent_name(a, b) for a, b in grid] == list(agent_names.AGENTS)
    assert [agent_names.algorithm_and_backbone(n) for n in agent_names.AGENTS] == grid
    assert registry.AGENTS is agent_names.AGENTS and AGENTS is agent_names.AGENTS
    for bad in (
        lambda: agent_names.agent_name("a2c", "mlp"),
        lambda: agent_names.agent_name("td3", "gru"),
    ):
        with pytest.raises(ValueError, match="backbones: mlp, lstm"):
            bad()
    with pytest.raises(ValueError, match="unknown agent 'td3_gru'"):
        agent_names.algorithm_and_backbone("td3_gru")


@pytest.mark.parametrize("agent", ["ddpg", "td3", "sac", "ddpg_lstm", "td3_lstm", "sac_lstm"])
def test_one_off_policy_builder_makes_each_cell_of_the_grid(agent):
    """Same algorithm, same SB3 loss class whatever the backbone; the LSTM backbone adds the
    history hooks and its window replay; the critic keeps its own learning rate."""
    from stable_baselines3 import DDPG, SAC, TD3
    from stable_baselines3.common.env_util import make_vec_env

    from learning.algos.recurrent.offpolicy import HistoryMixin
    from learning.algos.recurrent.replay import HistoryReplayBuffer
    from learning.env.single import EnvConfig, SSMRTrackingEnv

    algorithm, backbone = agent_names.algorithm_and_backbone(agent)
    spec = get_spec(agent)
    config = spec.config(buffer_size=100, batch_size=8, learning_starts=10)
    env = make_vec_env(
        SSMRTrackingEnv, n_envs=1, env_kwargs={"config": EnvConfig(episode_length=2.0)}
    )
    model = spec.build(env, config, 0, None)
    sb3_class = {"ddpg": DDPG, "td3": TD3, "sac": SAC}[algorithm]
    assert isinstance(model, sb3_class) and spec.recurrent == (backbone == "lstm")
    assert isinstance(model, HistoryMixin) == spec.recurrent
    assert isinstance(model.replay_buffer, HistoryReplayBuffer) == spec.recurrent
    assert spec.stochastic == (algorithm == "sac")
    model.learn(total_timesteps=20)
    assert [g["lr"] for g in model.critic.optimizer.param_groups] == [3.3e-4]
    assert [g["lr"] for g in model.actor.optimizer.param_groups] == [5.1e-4]
    batch = model.replay_buffer.sample(4)
    q_values = model.critic(batch.observations, batch.actions)
    assert len(q_values) == (1 if algorithm == "ddpg" else 2)  # DDPG: SB3's one critic


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"agent": "td3", "colour": 1}, "unknown key.*'colour'"),
        ({"agent": "td3", "env": {"reward": {"k_q": 1.0}}}, r"config\.env\.reward.*'k_q'"),
        ({"agent": "td3", "algorithm": {"lr": 1e-3}}, r"algorithm.*'lr'"),
        ({"agent": "td3", "algorithm": {"batch_size": 1.5}}, "expected an integer"),
        ({"agent": "td3", "train": {"n_envs": "two"}}, "expected an integer"),
        ({"agent": "td3", "env": {"observation": {"layout": "global"}}}, "layout"),
        ({"agent": "td3", "algorithm": {"gamma": 2.0}}, "gamma"),
        ({"agent": "td3", "train": {"check_duration": 8.0}}, "check_duration must exceed the 10"),
        ({"agent": "td3", "train": {"square_duration": 10.0}}, "square_duration must exceed"),
        ({"agent": "dqn"}, "unknown agent"),
        ({"seed": 1}, "'agent'"),
    ],
)
def test_bad_config_is_rejected_with_its_location(data, message):
    with pytest.raises(ConfigError, match=message):
        parse_run_config(data)


def test_a_renamed_key_is_read_under_either_name_but_not_both():
    """``train.vec_backend`` is ``train.vec_env``'s old name (the shipped config.yaml files)."""
    old = parse_run_config({"agent": "td3", "train": {"vec_backend": "batched"}})
    new = parse_run_config({"agent": "td3", "train": {"vec_env": "batched"}})
    assert old == new and new.train.vec_env == "batched"
    assert parse_run_config({"agent": "td3"}).train.vec_env == "dummy"
    with pytest.raises(ConfigError, match="'vec_backend' is the old name of 'vec_env'"):
        parse_run_config({"agent": "td3", "train": {"vec_backend": "dummy", "vec_env": "dummy"}})
    with pytest.raises(ConfigError, match="vec_env must be one of"):
        parse_run_config({"agent": "td3", "train": {"vec_backend": "gpu"}})


def test_shipped_yaml_configs_load():
    for agent in MLP_AGENTS:
        path = f"learning/configs/{agent}.yaml"
        assert load_run_config(path).agent == agent


@pytest.mark.parametrize(
    "argv",
    [
        ["--agent", "td3", "--config", "/nonexistent.yaml"],
        ["--resume", "/nonexistent-run"],
    ],
)
def test_cli_bad_input_exits_nonzero_with_a_message(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "Traceback" not in err


def test_config_alone_names_the_agent_and_agent_with_resume_is_refused(tmp_path):
    config = tmp_path / "sac.yaml"
    config.write_text("agent: sac\n")
    args = parse_args(["--config", str(config)])
    assert args.agent is None and load_run_config(args.config).agent == "sac"
    with pytest.raises(SystemExit):
        parse_args(["--resume", str(tmp_path), "--agent", "td3"])
    with pytest.raises(SystemExit):
        parse_args([])


def test_cli_unknown_agent_and_bad_key_in_a_subprocess(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("agent: td3\nalgorithm: {learning_rate: 0.1}\n")
    for args in (["--agent", "dqn"], ["--agent", "td3", "--config", str(bad)]):
        result = subprocess.run(
            [sys.executable, "-m", "learning.train", *args], capture_output=True, text=True
        )
        assert result.returncode == 2 and "Traceback" not in result.stderr
        assert "dqn" in result.stderr or "learning_rate" in result.stderr


def test_missing_corrupt_and_mismatched_checkpoints_give_clear_errors(tmp_path):
    with pytest.raises(CheckpointError, match="missing model.zip"):
        LearnedController.from_checkpoint(tmp_path / "nothing")
    status, out, _ = _train(tmp_path, "td3")
    assert status == 0
    with pytest.raises(CheckpointError, match="holds a 'td3' agent, not 'sac'"):
        registry.make("sac", checkpoint=out)
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / "config.yaml").write_text((out / "config.yaml").read_text())
    (corrupt / "model.zip").write_bytes(b"not a zip")
    record(corrupt)  # trusted on purpose: the test is about what loading then says
    with pytest.raises(CheckpointError, match="cannot load the td3 checkpoint"):
        LearnedController.from_checkpoint(corrupt)
    other = tmp_path / "other-layout"
    other.mkdir()
    config = yaml.safe_load((out / "config.yaml").read_text())
    config["env"]["observation"]["layout"] = "paper"
    (other / "config.yaml").write_text(yaml.safe_dump(config))
    (other / "model.zip").write_bytes((out / "model.zip").read_bytes())
    record(other)
    with pytest.raises(CheckpointError, match="does not match its config"):
        LearnedController.from_checkpoint(other)
    assert zipfile.is_zipfile(out / "model.zip")


def test_registry_import_does_not_import_torch():
    code = "import sys, controllers.registry, learning; print('torch' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.stdout.strip() == "False", result.stderr
