"""The shipped agents in learning/agents/<name>/ load by name and reproduce their manifests.

Fast checks replay each manifest's short ``check`` runs (``check_seeds`` x
``check_duration`` s on the nominal lemniscate and square, EKF in the loop) and compare
the position RMSE after 10 s within TOLERANCE: the loop is deterministic for a given seed,
so only floating-point differences between machines (BLAS, torch builds) remain, and a
closed loop amplifies them a little. The slow check replays the full 5-seed evaluation.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from controllers import registry
from controllers.agents import DISTILLED_AGENTS
from learning.algos.table import get_spec
from learning.config import ABLATION_DIR, CONFIG_DIR, load_run_config
from learning.deploy.controller import AGENT_DIR
from learning.training.evaluation import evaluate

#: Every agent in its three training seeds and its flat-trained version: always shipped.
REQUIRED = [n for n in registry.names(kind="learned", versions=True) if "_paths" not in n]
#: The fair fight's versions and the hybrids: shipped as their trainings are done.
OPTIONAL = [
    n
    for n in (
        *registry.names(kind="learned", versions=True),
        *registry.names(kind="hybrid", versions=True),
    )
    if n not in REQUIRED
]
REGISTERED = REQUIRED + [n for n in OPTIONAL if (AGENT_DIR / n).is_dir()]
#: The agents the targets bind: the shipped (randomized, seed 0) ones and the flat-trained.
TARGETED = [n for n in REGISTERED if not n.endswith(("_seed1", "_seed2"))]
#: Recorded as ``-dirty``: td3_paths's run completed (its manifest's last write, which took
#: the commit then) while the tree held uncommitted documentation edits (docs/training.md);
#: nmpc_distilled_lstm started at 3fc252d while the residual configs' penalty edit, committed
#: next as c6c47d5 and nothing a distillation reads, was uncommitted. ddpg_flat, td3_flat
#: (at 6812d72) and ppo_lstm_flat (at ee0dff0) were trained on 2026-12-13 from trees whose
#: uncommitted edits no record keeps; what vouches for them is that the slow tier reproduces
#: each one's full evaluation from today's code (test_shipped_agent_reproduces_its_full_evaluation).
RECORDED_DIRTY = {"td3_paths", "nmpc_distilled_lstm", "ddpg_flat", "td3_flat", "ppo_lstm_flat"}
TOLERANCE = {"rel": 0.02, "abs": 2e-3}  # m: 2 % or 2 mm, whichever is larger
#: Weights, targets and Adam state, no replay buffer: the robust td3_lstm takes 412 kB, the
#: fair fight's (a 67-entry critic input with the privileged entries, windows of 32) 596 kB.
MAX_ZIP_BYTES = 700_000
TARGETS = {"lemniscate": 0.15, "square": 0.30}


def _manifest(name: str) -> dict:
    path = AGENT_DIR / name / "manifest.json"
    if not path.is_file():
        pytest.fail(f"{name} is not shipped: no {path}")
    return json.loads(path.read_text())


def test_the_shipped_folders_are_the_registered_learned_controllers():
    folders = {p.name for p in AGENT_DIR.iterdir() if p.is_dir()}
    assert folders == set(REGISTERED) and set(REQUIRED) <= folders
    assert len(REQUIRED) == 8 * 4  # each agent, its flat-trained version, its seeds 1 and 2


@pytest.fixture(params=REGISTERED)
def name(request):
    return request.param


def test_shipped_files_are_small_and_complete(name):
    folder = AGENT_DIR / name
    assert {"model.zip", "config.yaml", "manifest.json"} <= {p.name for p in folder.iterdir()}
    assert (folder / "model.zip").stat().st_size < MAX_ZIP_BYTES
    manifest = _manifest(name)
    agent = registry.agent_of(name)
    assert manifest["status"] == "complete" and manifest["agent"] == agent
    command = manifest["commands"][0]
    if agent in DISTILLED_AGENTS:
        assert command.startswith("python -m learning.distill --teacher nmpc_adaptive")
    else:
        assert command.startswith(f"python -m learning.train --agent {agent}")
    budget = "labelled_states" if agent in DISTILLED_AGENTS else "steps"
    for key in ("seed", budget, "wall_time_s", "git_commit", "config", "evaluation"):
        assert key in manifest


@pytest.mark.parametrize("targeted", TARGETED)
def test_manifest_meets_the_tracking_targets_in_every_seed(targeted):
    evaluation = _manifest(targeted)["evaluation"]
    assert len(evaluation["seeds"]) == 5
    for scenario, target in TARGETS.items():
        assert max(evaluation[scenario]) <= target, (scenario, evaluation[scenario])


#: The fast tier reruns the check of each agent's own version; the training seeds' (another
#: draw of the same code path, about 25 s together) run in the slow tier.
CHECKED = [
    pytest.param(n, marks=pytest.mark.slow) if n.endswith(("_seed1", "_seed2")) else n
    for n in REGISTERED
]


@pytest.mark.parametrize("version", CHECKED)
def test_shipped_agent_reproduces_its_check_runs(version):
    check = _manifest(version)["check"]
    controller = registry.make(version)
    results = evaluate(controller, check["seeds"], check["durations_s"])
    for scenario in ("lemniscate", "square"):
        assert results[scenario] == pytest.approx(check[scenario], **TOLERANCE), scenario


@pytest.mark.slow
def test_shipped_agent_reproduces_its_full_evaluation(name):
    evaluation = _manifest(name)["evaluation"]
    results = evaluate(registry.make(name), evaluation["seeds"], evaluation["durations_s"])
    for scenario in ("lemniscate", "square"):
        assert results[scenario] == pytest.approx(evaluation[scenario], **TOLERANCE), scenario


def test_each_version_was_trained_as_its_name_says(name):
    """Every version from a clean tree (but RECORDED_DIRTY's); ``<agent>`` and
    ``<agent>_seed<N>``: the randomized distribution, seed 0 or N; ``<agent>_flat``: the
    paper's flat distribution; ``<agent>_paths``, ``<agent>_paths_seed<N>`` and the hybrids:
    the randomized distribution on the path family, seed 0 or N."""
    manifest = _manifest(name)
    config = load_run_config(AGENT_DIR / name / "config.yaml")
    randomization = config.env.randomization.name
    if name not in RECORDED_DIRTY:
        assert not manifest["git_commit"].endswith("-dirty")
    on_paths = "_paths" in name or name in registry.names(kind="hybrid", versions=True)
    assert (config.env.distribution.paths is not None) == on_paths
    if name.endswith("_flat"):
        assert randomization == "flat"
        return
    assert randomization == "randomized"
    assert manifest["seed"] == (int(name.rsplit("_seed", 1)[1]) if "_seed" in name else 0)


def _config_it_trains_from(folder) -> object:
    """The repository config a shipped folder would be trained from today: the ablation's
    own, ``flat/<agent>.yaml`` for a flat version, else the agent's default config."""
    if folder.parent == ABLATION_DIR:
        return CONFIG_DIR / "ablation" / f"{folder.name}.yaml"
    agent = registry.agent_of(folder.name)
    if folder.name.endswith("_flat"):
        return CONFIG_DIR / "flat" / f"{agent}.yaml"
    if "_paths" in folder.name:
        return CONFIG_DIR / "paths" / f"{agent}.yaml"
    return CONFIG_DIR / f"{agent}.yaml"


#: Every folder holding a shipped checkpoint: the agents and their versions, the ablations.
SHIPPED_FOLDERS = [AGENT_DIR / n for n in REGISTERED] + sorted(
    p for p in ABLATION_DIR.iterdir() if p.is_dir()
)


@pytest.mark.parametrize("folder", SHIPPED_FOLDERS, ids=lambda folder: folder.name)
def test_each_shipped_config_is_the_config_it_would_train_from_today(folder):
    """The manifests record the command of the day (``configs/robust/...`` for the shipped
    agents); the settings it read are the ones in today's config file, seed aside."""
    shipped = load_run_config(folder / "config.yaml")
    today = load_run_config(_config_it_trains_from(folder))
    assert shipped == dataclasses.replace(today, seed=shipped.seed)


@pytest.mark.parametrize("folder", SHIPPED_FOLDERS, ids=lambda folder: folder.name)
def test_every_shipped_checkpoint_loads_with_its_agent_s_loader(folder):
    """The classes the zips pickled under their old module paths (``learning.recurrent.*``,
    ``learning.privileged``) resolve, and the model acts in the normalised action box."""
    config = load_run_config(folder / "config.yaml")
    spec = get_spec(config.agent)
    model = spec.load(folder / "model.zip")
    obs = np.zeros((1, *model.observation_space.shape), np.float32)
    action, _ = model.predict(obs, episode_start=np.ones(1, bool), deterministic=True)
    assert action.shape == (1, 2) and np.all(np.abs(action) <= 1.0)
    if config.agent in DISTILLED_AGENTS:  # a student, MLP or LSTM, is no SB3 model
        assert type(model.policy).__module__ == "learning.algos.distilled"
    elif spec.recurrent and config.agent != "ppo_lstm":
        assert type(model.policy).__module__ == "learning.algos.recurrent.policies"
        assert model.replay_buffer_class.__module__ == "learning.algos.recurrent.replay"
    elif config.env.observation.privileged_critic:  # the recurrent policies mask their own
        mixin = "AsymmetricActorCriticMixin" if config.agent == "ppo_lstm" else None
        if mixin:  # sb3-contrib's LSTM policy with the privileged mixin, in its own module
            assert mixin in {cls.__name__ for cls in type(model.policy).__mro__}
        else:
            assert type(model.policy).__module__ == "learning.algos.privileged"


def test_a_loaded_policy_stays_in_eval_mode_and_acts_as_plain_sb3_does():
    from stable_baselines3 import TD3

    frozen = registry.make("td3_flat", runtime="torch").model
    plain = TD3.load(str(AGENT_DIR / "td3_flat" / "model.zip"))
    obs = np.random.default_rng(0).uniform(-1, 1, (16, *plain.observation_space.shape))
    np.testing.assert_array_equal(
        frozen.predict(obs, deterministic=True)[0], plain.predict(obs, deterministic=True)[0]
    )
    assert not any(module.training for module in frozen.policy.modules())
    with pytest.raises(RuntimeError, match="inference only"):
        frozen.policy.set_training_mode(True)


def test_a_version_is_labelled_by_its_registered_name_and_knows_its_agent():
    controller = registry.make("td3_flat")
    assert controller.name == "td3_flat" and controller.agent == "td3"
