"""The residual agents: the NMPC's command plus a bounded learned correction.

Checked here: a zero correction is the NMPC exactly (closed loop, the deployed controller
against the registry's ``nmpc``, in both modes); the applied input never leaves the bound
around the NMPC's command; the integrated mode's correction is the clipped running sum of
the actions, in the env and in the deployed controller, and the observation carries it;
the vector env's robot k is the single env seeded alike (both modes); both residual
agents start at the zero correction; a tiny training runs, saves, loads, and exports its
correction to ONNX, which acts as torch does; bad settings are refused in one line.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import yaml
from stable_baselines3.common.env_util import make_vec_env

from controllers import registry
from controllers.agents import AGENTS, DISTILLED_AGENTS, HYBRIDS, RESIDUAL_AGENTS
from learning.algos.table import TRAINABLE, get_spec, spec_module
from learning.config import ConfigError, parse_run_config
from learning.deploy.controller import CheckpointError, LearnedController, training_command
from learning.deploy.residual import sidecar_entry
from learning.env.episode import EnvConfig
from learning.env.observations import ObservationConfig, observation_entries
from learning.env.residual import ResidualConfig, applied_input
from learning.env.single import SSMRTrackingEnv
from learning.env.vector import SSMRTrackingVectorEnv
from plant.interface import PlantConfig
from plant.params import ModelParams
from scenarios.suite_plan import controllers_for
from sim.references import Lemniscate
from sim.runner import run_episode
from tests.conftest import TINY_ALGORITHM, TINY_TRAIN

LIMITS = ModelParams().limits
SCALE = np.array([LIMITS.v_max, LIMITS.omega_max])
#: A short residual env: 3-s episodes, so that a 40-step run crosses an autoreset.
SHORT = EnvConfig(episode_length=3.0, residual=ResidualConfig())
#: The same with the integrated correction.
SHORT_INTEGRATED = EnvConfig(episode_length=3.0, residual=ResidualConfig(mode="integrated"))
#: Both modes, the direct one in the slow tier (the configs default to the integrated one).
MODES = [pytest.param(SHORT, marks=pytest.mark.slow), SHORT_INTEGRATED]


def residual_model(agent: str, config: EnvConfig = SHORT, seed: int = 0):
    """The untrained ``agent`` (its tiny algorithm settings) on one residual env."""
    spec = get_spec(agent)
    env = make_vec_env(SSMRTrackingEnv, n_envs=1, seed=seed, env_kwargs={"config": config})
    algorithm = spec.config(**TINY_ALGORITHM[RESIDUAL_AGENTS[agent]])
    return spec.build(env, algorithm, seed, None)


def test_the_hybrids_are_named_apart_from_the_papers_eight():
    assert HYBRIDS == ("td3_residual", "td3_lstm_residual", *DISTILLED_AGENTS)
    assert not set(HYBRIDS) & set(AGENTS) and len(AGENTS) == 8
    assert TRAINABLE == (*AGENTS, *HYBRIDS)
    assert registry.names(kind="hybrid") == list(HYBRIDS)
    assert not set(HYBRIDS) & set(registry.names())  # the suite's default: the paper's
    assert set(HYBRIDS) <= set(registry.names(hybrids=True))
    assert all(registry.kind(name) == "hybrid" for name in HYBRIDS)
    seeds = [f"{h}_{s}" for s in ("seed1", "seed2") for h in HYBRIDS]
    assert registry.names(kind="hybrid", versions=True) == [*HYBRIDS, *seeds]
    assert all(registry.agent_of(s) == s.rsplit("_", 1)[0] for s in seeds)
    assert controllers_for("memory", ["nmpc_distilled"]) == [
        "nmpc_distilled", "nmpc_distilled_seed1", "nmpc_distilled_seed2"
    ]  # fmt: skip
    assert spec_module("td3_residual") == "learning.algos.residual"
    assert {spec_module(name) for name in DISTILLED_AGENTS} == {"learning.algos.distilled"}


def test_a_hybrid_without_a_shipped_checkpoint_names_it_and_the_training_command(
    monkeypatch, tmp_path
):
    """With an empty agents folder (so the test holds whichever hybrids are shipped)."""
    monkeypatch.setattr("learning.deploy.controller.AGENT_DIR", tmp_path / "agents")
    with pytest.raises(CheckpointError) as error:
        registry.make("td3_lstm_residual")
    message = str(error.value)
    assert f"{tmp_path / 'agents' / 'td3_lstm_residual' / 'model.zip'} is missing" in message
    assert "python -m learning.train --agent td3_lstm_residual --out" in message
    with pytest.raises(CheckpointError, match="--agent td3_lstm_residual --seed 1 --out"):
        registry.make("td3_lstm_residual_seed1")


@pytest.mark.parametrize(
    "name, command",
    [
        ("nmpc_distilled_lstm_seed2", "python -m learning.distill --teacher nmpc_adaptive "
         "--student lstm --config learning/configs/nmpc_distilled_lstm.yaml --seed 2 --out X"),
        ("td3_flat", "python -m learning.train --agent td3 --config "
         "learning/configs/flat/td3.yaml --out X"),
        ("sac_lstm_paths_seed1", "python -m learning.train --agent sac_lstm --config "
         "learning/configs/paths/sac_lstm.yaml --seed 1 --out X"),
    ],
)  # fmt: skip
def test_the_training_command_of_a_version_names_its_config_and_seed(name, command):
    assert training_command(name, "X") == command


def test_the_applied_input_stays_within_the_bound_of_the_nmpc_command():
    rng = np.random.default_rng(0)
    bound = 0.3
    u_base = rng.uniform(-1.0, 1.0, (10_000, 2)) * SCALE
    action = rng.uniform(-1.0, 1.0, (10_000, 2))
    u = applied_input(u_base, action, bound, LIMITS)
    assert np.all(np.abs(u - u_base) <= bound * SCALE + 1e-12)
    assert np.all(np.abs(u) <= SCALE)
    inside = np.all(np.abs(u_base + bound * action * SCALE) < SCALE, axis=1)
    assert 0.5 < inside.mean() < 1.0  # both cases occur
    np.testing.assert_allclose(
        u[inside] - u_base[inside], bound * action[inside] * SCALE, atol=1e-12
    )
    clipped = ~inside
    assert np.all(np.isclose(np.abs(u[clipped]), SCALE).any(axis=1))  # on a limit
    np.testing.assert_array_equal(applied_input(u_base, 0.0 * action, bound, LIMITS), u_base)


def test_the_env_applies_the_nmpc_command_plus_a_bounded_correction():
    """In the env, for random actions: the input applied minus the command the NMPC gave on
    the step's estimate is at most bound * range, exactly bound * a * range off the limits;
    the observation's tail is that command over the limits."""
    config = EnvConfig(episode_length=3.0, residual=ResidualConfig(bound=0.25))
    env = SSMRTrackingEnv(config)
    obs, _ = env.reset(seed=3)
    names = [entry["name"] for entry in observation_entries(config.observation, LIMITS)]
    tail = [names.index("u_nmpc_v"), names.index("u_nmpc_omega")]
    rng = np.random.default_rng(1)
    unclipped = 0
    for _ in range(25):
        command = env._base.command[0].copy()
        np.testing.assert_allclose(obs[tail], command / SCALE, atol=1e-6)
        action = rng.uniform(-1.0, 1.0, 2)
        obs, *_ = env.step(action)
        u = env.plant_step.u
        assert np.all(np.abs(u - command) <= 0.25 * SCALE + 1e-12)
        if np.all(np.abs(command + 0.25 * action * SCALE) < SCALE):
            np.testing.assert_allclose(u - command, 0.25 * action * SCALE, atol=1e-12)
            unclipped += 1
    assert unclipped > 10


def held_tail(config: EnvConfig) -> list[int]:
    """Indices of the observation's held correction (c_held_v, c_held_omega)."""
    names = [entry["name"] for entry in observation_entries(config.observation, LIMITS)]
    return [names.index("c_held_v"), names.index("c_held_omega")]


def test_the_integrated_correction_is_the_clipped_running_sum_of_the_actions():
    """c_k = clip(c_{k-1} + rate a_k, -1, 1) from c_0 = 0: the observation shows c_{k-1}, the
    input applied is the NMPC's command plus bound c_k (v_max, omega_max) off the limits, and
    the penalty is -penalty |c_k|^2; actions of one sign drive c onto its bound and hold it."""
    residual = ResidualConfig(mode="integrated", rate=0.1, bound=0.25, penalty=0.3)
    config = EnvConfig(episode_length=5.0, residual=residual)
    env = SSMRTrackingEnv(config)
    obs, _ = env.reset(seed=3)
    tail = held_tail(config)
    rng = np.random.default_rng(1)
    held, unclipped, at_bound = np.zeros(2), 0, 0
    for k in range(40):
        np.testing.assert_allclose(obs[tail], held, atol=1e-6)
        command = env._base.command[0].copy()
        action = rng.uniform(-1.0, 1.0, 2) if k % 2 else np.array([1.0, -1.0])
        held = np.clip(held + 0.1 * action, -1.0, 1.0)
        obs, _, _, _, info = env.step(action)
        u = env.plant_step.u
        assert np.all(np.abs(u - command) <= 0.25 * SCALE + 1e-12)
        if np.all(np.abs(command + 0.25 * held * SCALE) < SCALE):
            np.testing.assert_allclose(u - command, 0.25 * held * SCALE, atol=1e-12)
            unclipped += 1
        assert info["r_correction"] == pytest.approx(-0.3 * float(held @ held), abs=1e-15)
        at_bound += bool(np.any(np.abs(held) == 1.0))
    assert unclipped > 10 and at_bound > 5  # both the sum and its clip were exercised


def test_the_deployed_integrated_residual_holds_its_correction_as_the_env_does():
    """Behind the controller contract, a policy that always asks a = (0.3, -0.5): the k-th
    observation's held tail is clip(k rate a) and the base keeps that correction."""

    class Constant:
        def __init__(self):
            self.seen = []

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            self.seen.append(obs[0].copy())
            return np.array([[0.3, -0.5]]), None

    model, config = Constant(), SHORT_INTEGRATED
    controller = LearnedController(
        model, config.observation, "td3_residual", residual=config.residual
    )
    run_episode(controller, Lemniscate(), PlantConfig(), seed=2, duration=3.0)
    tail = held_tail(config)
    for k, obs in enumerate(model.seen):
        expected = np.clip(k * 0.1 * np.array([0.3, -0.5]), -1.0, 1.0)
        np.testing.assert_allclose(obs[tail], expected, atol=1e-6)
    assert len(model.seen) >= 30 and model.seen[-1][tail][1] == pytest.approx(-1.0)
    controller.reset()
    assert np.array_equal(controller._base.held, np.zeros(2))


def test_the_integrated_sidecar_states_its_rule():
    entry = sidecar_entry(ResidualConfig(mode="integrated", rate=0.2))
    assert entry["mode"] == "integrated" and entry["rate"] == 0.2
    assert "c = clip(c_prev + rate * a, -1, 1)" in entry["rule"]
    assert "c = a;" in sidecar_entry(ResidualConfig())["rule"]


def test_the_reward_pays_the_correction_penalty_in_closed_form():
    """Two envs seeded alike, penalties 0.05 and 0: same plant, same tracking terms, and
    rewards apart by exactly -0.05 |a|^2 on every step (the vector env's robot too)."""
    configs = [dataclasses.replace(SHORT, residual=ResidualConfig(penalty=k)) for k in (0.05, 0.0)]
    envs = [SSMRTrackingEnv(config) for config in configs]
    vector = SSMRTrackingVectorEnv(1, configs[0])
    for env in envs:
        env.reset(seed=4)
    vector.reset(seed=4)
    rng = np.random.default_rng(2)
    for _ in range(20):
        action = rng.uniform(-1.0, 1.0, 2)
        (_, paid, *_, info), (_, free, *_, info_free) = (env.step(action) for env in envs)
        _, vector_reward, *_ = vector.step(action[None])
        assert info["r_correction"] == pytest.approx(-0.05 * float(action @ action), abs=1e-15)
        assert paid - free == pytest.approx(-0.05 * float(action @ action), abs=1e-12)
        assert info_free["r_correction"] == 0.0
        assert vector_reward[0] == pytest.approx(paid, abs=1e-9)


@pytest.mark.parametrize("agent", list(RESIDUAL_AGENTS))
def test_a_residual_agent_starts_at_the_zero_correction(agent):
    model = residual_model(agent)
    env = SSMRTrackingEnv(SHORT)
    obs, _ = env.reset(seed=0)
    state, start = None, np.ones(1, dtype=bool)
    for _ in range(5):
        action, state = model.predict(obs[None], state, start, deterministic=True)
        assert np.array_equal(action, np.zeros((1, 2)))
        obs, *_ = env.step(action[0] + 0.5)  # move the observation off its start
        start = np.zeros(1, dtype=bool)


@pytest.mark.parametrize("config", MODES, ids=["direct", "integrated"])
def test_a_zero_correction_is_the_nmpc_exactly_in_a_closed_loop_run(config):
    model = residual_model("td3_residual", config)
    controller = LearnedController(
        model, config.observation, "td3_residual", residual=config.residual
    )
    nmpc = registry.make("nmpc")
    runs = [
        run_episode(c, Lemniscate(), PlantConfig(), seed=4, duration=12.0)
        for c in (controller, nmpc)
    ]
    for column in ("x", "y", "psi", "x_hat", "psi_hat", "u_v", "u_omega"):
        np.testing.assert_array_equal(runs[0].column(column), runs[1].column(column))
    assert np.ptp(runs[1].column("u_omega")) > 0.5  # the NMPC steered: not a trivial trace


@pytest.mark.parametrize("config", MODES, ids=["direct", "integrated"])
def test_the_vector_envs_robot_k_is_the_single_env_seeded_alike(config):
    n, seed = 2, 5
    envs = SSMRTrackingVectorEnv(n, config)
    singles = [SSMRTrackingEnv(config) for _ in range(n)]
    obs, _ = envs.reset(seed=seed)
    single_obs = [env.reset(seed=seed + k)[0] for k, env in enumerate(singles)]
    np.testing.assert_allclose(obs, single_obs, rtol=0, atol=1e-6)
    rng = np.random.default_rng(2)
    ends = 0
    for _ in range(40):
        actions = rng.uniform(-1.0, 1.0, (n, 2)).astype(np.float32)
        obs, reward, terminated, truncated, info = envs.step(actions)
        for k, env in enumerate(singles):
            o, r, te, tr, _ = env.step(actions[k])
            assert (te, tr) == (terminated[k], truncated[k])
            assert reward[k] == pytest.approx(r, abs=1e-9)
            if te or tr:
                ends += 1
                np.testing.assert_allclose(info["final_obs"][k], o, rtol=0, atol=1e-6)
                o, _ = env.reset()
            np.testing.assert_allclose(obs[k], o, rtol=0, atol=1e-6)
            np.testing.assert_allclose(envs._base.command[k], env._base.command[0], atol=1e-9)
            np.testing.assert_allclose(envs._base.held[k], env._base.held[0], atol=1e-12)
    assert ends >= n  # every robot crossed an autoreset


def tiny_residual_config(folder, agent: str = "td3_residual", **env) -> dict:
    """The tests' tiny training config (conftest's) of a residual agent, as data."""
    return {
        "agent": agent,
        "train": dict(TINY_TRAIN),
        "env": {"episode_length": 10.0, "residual": {"bound": 0.2}, **env},
        "algorithm": TINY_ALGORITHM[RESIDUAL_AGENTS[agent]],
    }


@pytest.mark.slow  # 12 s
def test_a_tiny_training_runs_saves_loads_and_exports_the_correction(tmp_path):
    from learning.deploy.export import export_checkpoint
    from learning.deploy.onnx_runtime import OnnxPolicy
    from learning.training.train import main

    path = tmp_path / "td3_residual.yaml"
    data = tiny_residual_config(tmp_path)
    data["env"]["observation"] = {"privileged_critic": True, "ekf_correction": True}
    data["env"]["residual"]["mode"] = "integrated"  # the shipped configs' mode
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "run"
    argv = ["--agent", "td3_residual", "--config", str(path), "--out", str(out)]
    assert main([*argv, "--workdir", str(tmp_path / "work")]) == 0
    controller = LearnedController.from_checkpoint(out, expect_agent="td3_residual", trust=True)
    assert controller.residual == ResidualConfig(bound=0.2, mode="integrated")
    onnx_path, sidecar_path = export_checkpoint(out, expect_agent="td3_residual", trust=True)
    sidecar = json.loads(sidecar_path.read_text())
    assert sidecar["residual"]["base"] == "nmpc" and sidecar["residual"]["bound"] == 0.2
    assert sidecar["residual"]["mode"] == "integrated"
    names = [entry["name"] for entry in sidecar["observation"]["entries"]]
    assert names.index("u_nmpc_omega") == names.index("u_nmpc_v") + 1
    assert names.index("c_held_v") == names.index("u_nmpc_omega") + 1
    assert names.index("u_nmpc_v") < names.index("privileged_true_e_s")
    policy = OnnxPolicy.from_checkpoint(out, "td3_residual")
    rng = np.random.default_rng(0)
    observations = rng.uniform(-1.0, 1.0, (200, controller.observation.size)).astype(np.float32)
    torch_actions = controller.model.predict(observations, deterministic=True)[0]
    onnx_actions = np.array([policy.predict(o)[0] for o in observations]).reshape(-1, 2)
    assert np.abs(onnx_actions - torch_actions).max() <= 1e-5
    assert np.abs(torch_actions).max() > 1e-3  # trained away from zero: not a vacuous check
    onnx_controller = LearnedController.from_checkpoint(out, runtime="onnx", trust=True)
    runs = [
        run_episode(c, Lemniscate(), PlantConfig(), seed=1, duration=3.0)
        for c in (controller, onnx_controller)
    ]
    np.testing.assert_allclose(runs[0].column("u_v"), runs[1].column("u_v"), atol=1e-4)


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"bound": 0.0}, "residual bound must be in (0, 1]"),
        ({"bound": 1.5}, "residual bound must be in (0, 1]"),
        ({"bound": float("nan")}, "residual bound must be in (0, 1]"),
        ({"bound": True}, "residual bound must be a number"),
        ({"base": "pi"}, "residual base must be one of nmpc, got 'pi'"),
        ({"mode": "hold"}, "residual mode must be one of direct, integrated, got 'hold'"),
        ({"rate": 0.0}, "residual rate must be in (0, 1]"),
        ({"rate": 1.5}, "residual rate must be in (0, 1]"),
        ({"rate": "fast"}, "residual rate must be a number in (0, 1]"),
    ],
)
def test_bad_residual_settings_are_refused(settings, message):
    with pytest.raises(ValueError) as error:
        ResidualConfig(**settings)
    assert message in str(error.value)


@pytest.mark.parametrize(
    ("agent", "env", "message"),
    [
        ("td3_residual", {"residual": None}, "td3_residual corrects the NMPC's command; its env"),
        ("td3", {}, "env.residual: only the residual agents (td3_residual, td3_lstm_residual)"),
        ("td3_residual", {"residual": {"bound": "0.2"}}, "env.residual.bound: expected a number"),
        ("td3_residual", {"residual": {"bound": 2}}, "residual bound must be in (0, 1]"),
        ("td3_residual", {"residual": {"gain": 1}}, "env.residual: unknown key(s) ['gain']"),
        (
            "td3_residual",
            {"residual": None, "observation": {"nmpc_command": True}},
            "observation.nmpc_command is the residual env's tail",
        ),
        (
            "td3_residual",
            {"observation": {"held_correction": True}},
            "observation.held_correction is the integrated residual env's tail",
        ),
    ],
)
def test_bad_residual_run_configs_are_refused_with_their_location(tmp_path, agent, env, message):
    data = tiny_residual_config(tmp_path, **env)
    data["agent"] = agent
    with pytest.raises(ConfigError) as error:
        parse_run_config(data, "run.yaml")
    assert message in str(error.value)
    assert "\n" not in str(error.value)


def test_a_residual_run_config_round_trips_with_the_nmpc_command_tail(tmp_path):
    from learning.config import load_run_config, save_run_config

    config = parse_run_config(tiny_residual_config(tmp_path), "run.yaml")
    assert config.env.observation.nmpc_command
    assert config.env.observation.size == ObservationConfig().size + 2
    assert load_run_config(save_run_config(config, tmp_path / "c.yaml")) == config
    data = tiny_residual_config(tmp_path, residual={"mode": "integrated", "rate": 0.2})
    integrated = parse_run_config(data, "run.yaml")
    assert integrated.env.observation.held_correction
    assert integrated.env.observation.size == ObservationConfig().size + 4
    assert load_run_config(save_run_config(integrated, tmp_path / "i.yaml")) == integrated


@pytest.mark.parametrize(
    "name, change", [("penalty03", dict(penalty=0.3, rate=0.1)), ("rate01", dict(rate=0.1))]
)
def test_each_residual_ablation_changes_only_what_its_header_names(name, change):
    """learning/configs/ablation/td3_residual_<name>.yaml is td3_residual.yaml but for the
    residual settings its header names."""
    from learning.config import CONFIG_DIR, load_run_config

    shipped = load_run_config(CONFIG_DIR / "td3_residual.yaml")
    ablation = load_run_config(CONFIG_DIR / "ablation" / f"td3_residual_{name}.yaml")
    assert ablation.env.residual == dataclasses.replace(shipped.env.residual, **change)
    assert dataclasses.replace(ablation.env, residual=shipped.env.residual) == shipped.env
    assert (ablation.agent, ablation.train, ablation.algorithm) == (
        shipped.agent,
        shipped.train,
        shipped.algorithm,
    )


def test_the_shipped_residual_configs_are_the_fair_fight_configs_plus_the_residual():
    """Everything but the agent, the residual section (integrated), the budget, the memory
    ground in the evaluations and the actor's start (later, slower, after a longer random
    start) is the base agent's fair-fight config
    (learning/configs/paths/<base>.yaml), as the files say."""
    from learning.config import CONFIG_DIR, load_run_config

    for agent, base in RESIDUAL_AGENTS.items():
        config = load_run_config(CONFIG_DIR / f"{agent}.yaml")
        integrated = ResidualConfig(mode="integrated", rate=0.3, penalty=0.1)
        assert config.agent == agent and config.env.residual == integrated
        assert config.env.observation.privileged_critic and config.train.total_steps == 300_000
        fair = load_run_config(CONFIG_DIR / "paths" / f"{base}.yaml")
        observation = dataclasses.replace(
            config.env.observation, nmpc_command=False, held_correction=False
        )
        assert observation == fair.env.observation
        assert (
            dataclasses.replace(config.env, residual=None, observation=fair.env.observation)
            == fair.env
        )
        start = dict(actor_learning_rate=1e-4, learning_starts=10_000, actor_start=30_000)
        assert config.algorithm == dataclasses.replace(fair.algorithm, **start)
        assert config.train.eval_conditions == ("nominal", "memory")
        budget = dict(total_steps=1, eval_freq=1, eval_conditions=("nominal",))
        assert dataclasses.replace(config.train, **budget) == (
            dataclasses.replace(fair.train, **budget)
        )


def test_the_train_command_refuses_a_bad_residual_config_in_one_line(tmp_path, capsys):
    from learning.training.train import main

    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(tiny_residual_config(tmp_path, residual={"bound": -1})))
    argv = ["--agent", "td3_residual", "--config", str(path), "--out", str(tmp_path / "o")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "residual bound must be in (0, 1]" in err
    assert err.count("\n") == 1


def test_a_deployed_residual_needs_its_config_and_the_observation_tail():
    with pytest.raises(ValueError, match="needs both its residual config"):
        LearnedController(object(), SHORT.observation, "td3_residual")
    with pytest.raises(ValueError, match="needs both its residual config"):
        LearnedController(object(), ObservationConfig(), "td3", residual=ResidualConfig())
