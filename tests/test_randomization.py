"""The randomized training distribution: ranges, switches, held-out preset, config and env."""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, replace

import gymnasium.utils.env_checker
import numpy as np
import pytest

from learning.config import ConfigError, load_run_config, parse_run_config, save_run_config
from learning.env.observations import ObservationConfig
from learning.env.randomization import (
    DISTRIBUTIONS,
    PATCH_FIELDS,
    RandomizationConfig,
    TerrainRanges,
    draw_episode_conditions,
    scaled_sensors,
)
from learning.env.single import EnvConfig, SSMRTrackingEnv
from plant.params import ModelParams
from plant.sensors import SensorConfig
from plant.terrain import PRESETS, Terrain

RANDOMIZED = DISTRIBUTIONS["randomized"]
N_DRAWS = 3000
NOMINAL = ModelParams()


@pytest.fixture(scope="module")
def draws():
    rng = np.random.default_rng(2024)
    return [draw_episode_conditions(rng, RANDOMIZED) for _ in range(N_DRAWS)]


def _patches(draws):
    """Every drawn patch: the bases and the switched-to ones."""
    return [d.terrain.base for d in draws] + [p for d in draws for _, p in d.terrain.schedule]


def test_patch_fields_stay_in_their_ranges_and_fill_them(draws):
    patches = _patches(draws)
    ranges = RANDOMIZED.terrain
    for name in PATCH_FIELDS:
        low, high = getattr(ranges, name)
        values = np.array([getattr(p, name) for p in patches])
        assert values.min() >= low and values.max() <= high, name
        width = high - low
        # U[low, high]: the mean is the midpoint within 4 standard errors, and the sample
        # reaches within 1 % of each end (miss probability (0.99)^n, n > 3000)
        sem = width / math.sqrt(12 * len(values))
        assert values.mean() == pytest.approx((low + high) / 2, abs=4 * sem), name
        assert values.min() < low + 0.01 * width and values.max() > high - 0.01 * width, name


def test_the_ground_switches_in_about_half_the_episodes(draws):
    switched = [d.terrain.schedule for d in draws if d.terrain.schedule]
    share = len(switched) / N_DRAWS
    assert share == pytest.approx(0.5, abs=4 * math.sqrt(0.25 / N_DRAWS))
    times = np.array([s[0][0] for s in switched])
    low, high = RANDOMIZED.terrain.switch_time
    assert times.min() >= low and times.max() <= high
    assert times.mean() == pytest.approx(
        (low + high) / 2, abs=4 * (high - low) / math.sqrt(12 * len(times))
    )
    assert all(len(s) == 1 for s in switched)


def test_model_scales_are_independent_uniforms_and_the_rest_stays_nominal(draws):
    ratios = np.array([np.array(d.params.beta) / np.array(NOMINAL.beta) for d in draws])
    for index, (low, high) in {
        0: (0.75, 1.35),
        1: (0.75, 1.35),
        3: (0.85, 1.15),
        5: (0.85, 1.15),
    }.items():
        assert ratios[:, index].min() >= low - 1e-12 and ratios[:, index].max() <= high + 1e-12
        sem = (high - low) / math.sqrt(12 * N_DRAWS)
        assert ratios[:, index].mean() == pytest.approx((low + high) / 2, abs=4 * sem)
    np.testing.assert_allclose(ratios[:, [2, 4]], 1.0, rtol=0, atol=0)
    correlation = np.corrcoef(ratios[:, 0], ratios[:, 1])[0, 1]
    assert abs(correlation) < 4 / math.sqrt(N_DRAWS)  # b1 and b2 drawn each on its own
    assert all(d.params.x_c == NOMINAL.x_c for d in draws)


def test_sensor_noise_factor_is_log_uniform(draws):
    scales = np.array([d.sensor_noise_scale for d in draws])
    assert scales.min() >= 0.5 and scales.max() <= 2.0
    logs = np.log(scales)
    half_width = math.log(2.0)
    assert logs.mean() == pytest.approx(0.0, abs=4 * 2 * half_width / math.sqrt(12 * N_DRAWS))


def test_same_seed_same_draw_other_seed_differs():
    a = [draw_episode_conditions(np.random.default_rng(7), RANDOMIZED) for _ in range(2)]
    assert a[0] == a[1]
    b = draw_episode_conditions(np.random.default_rng(8), RANDOMIZED)
    assert b != a[0]


def test_the_flat_distribution_is_nominal_and_draws_nothing():
    rng = np.random.default_rng(3)
    before = rng.bit_generator.state
    ground = Terrain.from_preset("gravel")
    conditions = draw_episode_conditions(rng, DISTRIBUTIONS["flat"], ground=ground)
    assert rng.bit_generator.state == before
    assert conditions == (ground, NOMINAL, 1.0)


def test_no_draw_lands_next_to_the_held_out_mud(draws):
    ranges = RANDOMIZED.terrain
    assert ranges.near_held_out(PRESETS["mud"]) == "mud"
    assert all(ranges.near_held_out(p) is None for p in _patches(draws))
    # the box is tight: one field moved by 1.5 margins leaves it
    width = ranges.slip_ratio[1] - ranges.slip_ratio[0]
    moved = replace(PRESETS["mud"], slip_ratio=0.30 - 1.5 * ranges.held_out_margin * width)
    assert ranges.near_held_out(moved) is None
    assert ranges.near_held_out(PRESETS["slippery_uneven"]) is None


class _ScriptedRng:
    """Returns mud's values for the first patch, then mid-range values."""

    def __init__(self):
        self.values = [getattr(PRESETS["mud"], f) for f in PATCH_FIELDS]

    def uniform(self, low, high):
        return self.values.pop(0) if self.values else (low + high) / 2

    def random(self):
        return 0.99  # no switch


def test_a_draw_equal_to_mud_is_drawn_again():
    conditions = draw_episode_conditions(_ScriptedRng(), RANDOMIZED)
    base = conditions.terrain.base
    assert base.slip_ratio == pytest.approx(0.175) and base != PRESETS["mud"]


def test_ranges_inside_a_held_out_box_are_an_error():
    mud = PRESETS["mud"]
    ranges = TerrainRanges(**{f: (getattr(mud, f), getattr(mud, f)) for f in PATCH_FIELDS})
    with pytest.raises(ValueError, match="held-out"):
        draw_episode_conditions(np.random.default_rng(0), RandomizationConfig(terrain=ranges))


def test_scaled_sensors_scale_only_the_noise():
    scaled = scaled_sensors(SensorConfig(), 2.0)
    for name, spec in SensorConfig().specs().items():
        other = scaled.specs()[name]
        assert other.noise_std == pytest.approx(2 * spec.noise_std)
        assert replace(other, noise_std=spec.noise_std) == spec
    nominal = SensorConfig()
    assert scaled_sensors(nominal, 1.0) is nominal


# --- configs -------------------------------------------------------------------------------


def test_named_and_explicit_distributions_parse_and_round_trip(tmp_path):
    named = parse_run_config({"agent": "td3", "env": {"randomization": "randomized"}})
    assert named.env.randomization == RANDOMIZED
    explicit = parse_run_config(
        {
            "agent": "td3",
            "env": {
                "randomization": {
                    "name": "narrow",
                    "b12_scale": [0.9, 1.1],
                    "terrain": {"slip_ratio": [0.0, 0.1], "held_out": []},
                }
            },
        }
    )
    r = explicit.env.randomization
    assert r.b12_scale == (0.9, 1.1) and r.terrain.slip_ratio == (0.0, 0.1)
    assert r.terrain.yaw_slip == RANDOMIZED.terrain.yaw_slip and r.terrain.held_out == ()
    assert load_run_config(save_run_config(explicit, tmp_path / "c.yaml")) == explicit
    no_ground = parse_run_config({"agent": "td3", "env": {"randomization": {"terrain": None}}})
    assert no_ground.env.randomization.terrain is None


@pytest.mark.parametrize(
    ("randomization", "message"),
    [
        ({"friction": [0, 1]}, "unknown key.*'friction'"),
        ({"terrain": {"mu": [0, 1]}}, r"randomization\.terrain.*unknown key.*'mu'"),
        ("bumpy", "unknown randomization 'bumpy'"),
        ({"b12_scale": [1.2, 0.8]}, "low <= high"),
        ({"b46_scale": [0.0, 1.0]}, "positive"),
        ({"terrain": {"slip_ratio": [0.0, 1.2]}}, "slip_ratio"),
        ({"terrain": {"held_out": ["swamp"]}}, "swamp"),
        ({"terrain": {"switch_time": [5.0, 90.0]}}, "ends after the episode"),
        (3, "expected one of str, RandomizationConfig"),
    ],
)
def test_bad_randomization_is_rejected_with_its_location(randomization, message):
    with pytest.raises(ConfigError, match=message):
        parse_run_config({"agent": "td3", "env": {"randomization": randomization}})


def test_a_terrain_preset_and_a_drawn_ground_exclude_each_other():
    with pytest.raises(ConfigError, match="exclude each other"):
        parse_run_config({"agent": "td3", "env": {"terrain": "mud", "randomization": "randomized"}})
    flat_mud = parse_run_config({"agent": "td3", "env": {"terrain": "mud"}})
    assert flat_mud.env.randomization == DISTRIBUTIONS["flat"]


@pytest.mark.parametrize(
    "agent", ["ppo", "ddpg", "td3", "sac", "ppo_lstm", "ddpg_lstm", "td3_lstm", "sac_lstm"]
)
def test_shipped_agent_configs_parse_to_their_distributions(agent):
    flat = load_run_config(f"learning/agents/{agent}_flat/config.yaml")
    assert flat.env.randomization == DISTRIBUTIONS["flat"]
    assert flat.env.observation.size == flat.env.observation.actor_size
    robust = load_run_config(f"learning/agents/{agent}/config.yaml")
    assert robust.env.randomization == DISTRIBUTIONS["randomized"]
    assert robust.env.observation.ekf_correction


# --- the environment -----------------------------------------------------------------------


def _randomized_env(max_distance: float = 2.0, **observation) -> SSMRTrackingEnv:
    return SSMRTrackingEnv(
        EnvConfig(
            randomization="randomized",
            observation=ObservationConfig(**observation),
            max_distance=max_distance,
        )
    )


def test_each_episode_runs_on_its_drawn_conditions():
    env = _randomized_env()
    seen = set()
    for episode in range(6):
        env.reset(seed=episode)
        plant = env._plant.config
        assert plant.params == env.conditions.params and plant.terrain == env.conditions.terrain
        noise = plant.sensors.position.noise_std / SensorConfig().position.noise_std
        assert noise == pytest.approx(env.conditions.sensor_noise_scale)
        assert env.plant_step.patch == env.conditions.terrain.patch_at(0.0, 0.0, 0.0)
        seen.add(env.conditions.params.beta)
    assert len(seen) == 6


def test_switched_ground_takes_over_at_its_time():
    env = _randomized_env(max_distance=1e3)  # standing still must not terminate
    for seed in range(20):
        env.reset(seed=seed)
        if env.conditions.terrain.schedule:
            break
    t_switch, patch = env.conditions.terrain.schedule[0]
    patches = []
    for _ in range(int(t_switch / 0.1) + 2):
        _, _, terminated, truncated, _ = env.step(np.zeros(2, np.float32))
        patches.append((env.plant_step.t, env.plant_step.patch))
        assert not (terminated or truncated)
    assert all(p == env.conditions.terrain.base for t, p in patches if t < t_switch)
    assert patches[-1][1] == patch


def test_same_seed_same_randomized_rollout():
    def rollout():
        env = _randomized_env(ekf_correction=True, privileged_critic=True)
        rows = [env.reset(seed=11)[0]]
        rng = np.random.default_rng(0)
        for _ in range(40):
            rows.append(env.step(rng.uniform(-1, 1, 2).astype(np.float32))[0])
        return np.array(rows)

    np.testing.assert_array_equal(rollout(), rollout())


@pytest.mark.parametrize(
    "observation",
    [
        {},
        {"ekf_correction": True, "privileged_critic": True},
        {"layout": "paper", "ekf_correction": True},
    ],
)
def test_both_env_checkers_pass_with_randomization_on(observation):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = _randomized_env(**observation)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gymnasium.utils.env_checker.check_env(env, skip_render_check=True)
        sb3_check_env(env, warn=True)


# --- the example robust configs ------------------------------------------------------------

ALL_AGENTS = ["ppo", "ddpg", "td3", "sac", "ppo_lstm", "ddpg_lstm", "td3_lstm", "sac_lstm"]


#: What a robust config may change in its flat config's algorithm: the update schedule of 16
#: batched copies, the LSTM's batch and window (the configs' ROBUST comments say why).
ROBUST_ALGORITHM_KEYS = {"train_freq", "gradient_steps", "batch_size", "window"}


def _changed(a, b) -> set[str]:
    return {k for k, v in asdict(a).items() if asdict(b)[k] != v}


@pytest.mark.parametrize("agent", ALL_AGENTS)
def test_robust_configs_are_the_flat_ones_on_the_randomized_distribution(agent):
    robust = load_run_config(f"learning/configs/{agent}.yaml")
    flat = load_run_config(f"learning/configs/flat/{agent}.yaml")
    assert robust.agent == agent and robust.env.randomization == RANDOMIZED
    observation = robust.env.observation
    assert observation.ekf_correction and not observation.privileged_critic
    assert replace(observation, ekf_correction=False) == flat.env.observation
    same_env = replace(
        robust.env,
        randomization="flat",
        observation=flat.env.observation,
        distribution=replace(
            robust.env.distribution,
            heading_offset_step=flat.env.distribution.heading_offset_step,
        ),
    )
    assert same_env == flat.env
    assert robust.train.n_envs == 16 and robust.train.vec_env == "batched"
    assert _changed(robust.algorithm, flat.algorithm) <= ROBUST_ALGORITHM_KEYS


@pytest.mark.parametrize(
    "name, base, field",
    [
        ("td3_lstm_window8", "td3_lstm", ("algorithm", "window")),
        ("td3_lstm_window32", "td3_lstm", ("algorithm", "window")),
        ("td3_privileged", "td3", ("observation", "privileged_critic")),
        ("td3_paper", "td3", ("observation", "layout")),
        ("td3_lstm_paper", "td3_lstm", ("observation", "layout")),
    ],
)
def test_each_ablation_config_changes_one_thing_of_its_robust_config(name, base, field):
    ablation = load_run_config(f"learning/configs/ablation/{name}.yaml")
    robust = load_run_config(f"learning/configs/{base}.yaml")
    assert ablation.train == robust.train
    assert replace(ablation.env, observation=robust.env.observation) == robust.env
    group, key = field
    changed_observation = _changed(ablation.env.observation, robust.env.observation)
    changed_algorithm = _changed(ablation.algorithm, robust.algorithm)
    assert changed_observation | changed_algorithm == {key}
    assert (changed_observation if group == "observation" else changed_algorithm) == {key}


@pytest.mark.parametrize("agent", ["ppo_lstm", "ddpg_lstm", "td3_lstm", "sac_lstm"])
def test_robust_lstm_agents_see_what_their_mlp_versions_see(agent):
    lstm = load_run_config(f"learning/configs/{agent}.yaml")
    mlp = load_run_config(f"learning/configs/{agent.removesuffix('_lstm')}.yaml")
    assert lstm.env == mlp.env
