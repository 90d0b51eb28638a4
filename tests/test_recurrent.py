"""The LSTM agents: memory contract, episode-aware replay, training smoke runs, configs.

Reference implementations here are plain Python loops over the known episodes; the code
under test is vectorised. The off-policy agents' claims checked: windows never cross an
episode start nor reach overwritten rows, the window ``predict`` carries equals the one
the replay rebuilds, a window of one step is the stated feed-forward function, padding
cannot leak, the critic's graph-free LSTM in the actor loss changes no gradient.
"""

from __future__ import annotations

import dataclasses
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.utils import set_random_seed

from learning.algos.recurrent.history import History, HistoryState, empty_state, push
from learning.algos.recurrent.networks import DeterministicActor, QCritics
from learning.algos.recurrent.replay import HistoryReplayBuffer
from learning.algos.table import get_spec
from learning.config import load_run_config, parse_run_config
from learning.env.single import EnvConfig, SSMRTrackingEnv

th.set_num_threads(1)  # one core per process (two threads on a shared core spin and crawl)

LSTM_AGENTS = ["ppo_lstm", "ddpg_lstm", "td3_lstm", "sac_lstm"]
OFF_POLICY = ["ddpg_lstm", "td3_lstm", "sac_lstm"]
TINY = {
    "ppo_lstm": {"n_steps": 32, "batch_size": 32, "n_epochs": 1, "lstm_hidden": 8},
    **{
        name: {
            "buffer_size": 1000,
            "batch_size": 16,
            "learning_starts": 50,
            "window": 3,
            "lstm_hidden": 8,
            "actor_net": [16],
            "critic_net": [16],
        }
        for name in OFF_POLICY
    },
}


# ---------------------------------------------------------------- a known episode stream


def _episodes(lengths, truncated_every=2):
    """Transitions of consecutive episodes; obs = [episode, step], action = 100 e + k + 1.

    Returns a list of dicts (obs (2,), next_obs (2,), action (1,), done, truncated).
    """
    stream = []
    for e, n in enumerate(lengths):
        for k in range(n):
            last = k == n - 1
            stream.append(
                dict(
                    obs=np.array([e, k], np.float32),
                    next_obs=np.array([e, k + 1], np.float32),
                    action=np.array([100.0 * e + k + 1], np.float32),
                    done=last,
                    truncated=last and e % truncated_every == 0,
                )
            )
    return stream


def _filled_buffer(stream, size, window):
    box = gym.spaces.Box(-1e4, 1e4, (2,), np.float32)
    buffer = HistoryReplayBuffer(
        size, box, gym.spaces.Box(-1e4, 1e4, (1,), np.float32), device="cpu", window=window
    )
    for tr in stream:
        info = [{"TimeLimit.truncated": tr["truncated"]}]
        buffer.add(
            tr["obs"][None],
            tr["next_obs"][None],
            tr["action"][None],
            np.zeros(1),
            np.array([tr["done"]]),
            info,
        )
    return buffer


def _expected_window(stream, g, first_kept, window):
    """Plain reference: the left-aligned window of transition ``g`` (steps, length)."""
    e = stream[g]["obs"][0]
    members = [
        h for h in range(max(first_kept, g - window + 1), g + 1) if stream[h]["obs"][0] == e
    ]  # contiguous tail of g's episode
    steps = np.zeros((window, 3), np.float32)
    for j, h in enumerate(members):
        same = h - 1 >= first_kept and stream[h - 1]["obs"][0] == e
        prev = stream[h - 1]["action"] if same else np.zeros(1)
        steps[j] = np.concatenate([stream[h]["obs"], prev])
    return steps, len(members)


def _expected_next(stream, g, first_kept, window):
    steps, n = _expected_window(stream, g, first_kept, window)
    rows = [*steps[:n], np.concatenate([stream[g]["next_obs"], stream[g]["action"]])][-window:]
    out = np.zeros((window, 3), np.float32)
    out[: len(rows)] = rows
    return out, len(rows)


@pytest.mark.parametrize(("size", "window"), [(200, 4), (23, 4), (23, 1), (17, 6)])
def test_every_replay_window_stays_inside_its_episode(size, window):
    stream = _episodes([3, 1, 7, 12, 2, 9, 5, 1, 4])  # 44 transitions; size 23 wraps the ring
    buffer = _filled_buffer(stream, size, window)
    first_kept = max(0, len(stream) - size)
    globals_ = np.arange(first_kept, len(stream))
    rows = globals_ % size
    (steps, lengths), (next_steps, next_lengths) = buffer.windows(rows, np.zeros_like(rows))
    for b, g in enumerate(globals_):
        want, n = _expected_window(stream, g, first_kept, window)
        assert lengths[b] == n, g
        np.testing.assert_array_equal(steps[b], want, err_msg=f"transition {g}")
        want_next, n_next = _expected_next(stream, g, first_kept, window)
        assert next_lengths[b] == n_next, g
        np.testing.assert_array_equal(next_steps[b], want_next, err_msg=f"next of {g}")


def test_sampled_batches_are_single_episode_windows_with_truncations_not_terminal():
    stream = _episodes([5, 4, 6, 3])  # episodes 0 and 2 end truncated, 1 and 3 terminal
    buffer = _filled_buffer(stream, 100, 4)
    set_random_seed(0)  # SB3 samples with numpy's global generator
    batch = buffer.sample(256)
    steps, lengths = batch.observations
    valid = th.arange(4)[None] < lengths[:, None]  # (B, L)
    episode, step = steps[..., 0], steps[..., 1]
    current = episode.gather(1, (lengths - 1)[:, None])
    assert th.all((episode == current) | ~valid)
    assert th.all((step[:, 1:] - step[:, :-1] == 1) | ~valid[:, 1:])
    assert th.all(steps[~valid] == 0)
    by_action = {float(tr["action"][0]): tr for tr in stream}
    for action, done in zip(batch.actions[:, 0].tolist(), batch.dones[:, 0].tolist()):
        tr = by_action[action]
        assert done == float(tr["done"] and not tr["truncated"])


def test_predict_window_equals_the_replay_window():
    """The window ``push`` carries at test time is the one training rebuilds from replay."""
    stream = _episodes([3, 1, 7, 12, 2])
    window = 4
    buffer = _filled_buffer(stream, 100, window)
    state = empty_state(1, window, 2, 1)
    for g, tr in enumerate(stream):
        start = np.array([g == 0 or stream[g - 1]["done"]])
        state = push(state, tr["obs"][None], start)
        (steps, lengths), _ = buffer.windows(np.array([g]), np.array([0]))
        assert state.lengths[0] == lengths[0]
        np.testing.assert_array_equal(state.steps[0], steps[0], err_msg=f"transition {g}")
        state = state._replace(last_action=tr["action"][None])


def test_push_clears_the_window_at_an_episode_start():
    state = empty_state(2, 3, 1, 1)._replace(last_action=np.array([[7.0], [8.0]], np.float32))
    for t in range(5):
        state = push(state, np.full((2, 1), t, np.float32), np.array([t == 0, t in (0, 3)]))
        state = state._replace(last_action=np.full((2, 1), 10.0 + t, np.float32))
    assert list(state.lengths) == [3, 2]
    np.testing.assert_array_equal(state.steps[0], [[2, 11], [3, 12], [4, 13]])
    np.testing.assert_array_equal(state.steps[1], [[3, 0], [4, 13], [0, 0]])


# ---------------------------------------------------------------- the networks


def _history(steps, lengths):
    return History(th.as_tensor(steps, dtype=th.float32), th.as_tensor(lengths))


def test_window_of_one_is_a_feed_forward_function_of_the_current_step():
    """L = 1: mu(x_t) = head([o * tanh(i * g), x_t]) with the LSTM gates at zero state."""
    th.manual_seed(0)
    actor = DeterministicActor(step_dim=5, act_dim=2, hidden=6, net_arch=[8], activation=th.nn.ReLU)
    x = th.randn(4, 1, 5)
    lstm = actor.encoder.lstm
    gates = x[:, 0] @ lstm.weight_ih_l0.T + lstm.bias_ih_l0 + lstm.bias_hh_l0  # h0 = c0 = 0
    i, _, g, o = gates.chunk(4, dim=1)  # PyTorch order: input, forget, cell, output
    h = th.sigmoid(o) * th.tanh(th.sigmoid(i) * th.tanh(g))
    expected = actor.mu(actor.latent(th.cat([h, x[:, 0]], dim=1)))
    actual = actor(History(x, th.ones(4, dtype=th.long)))
    th.testing.assert_close(actual, expected)


def test_padding_after_the_valid_steps_cannot_leak():
    th.manual_seed(1)
    actor = DeterministicActor(5, 2, 6, [8], th.nn.ReLU)
    steps = th.randn(3, 4, 5)
    lengths = th.tensor([1, 2, 4])
    noisy = steps.clone()
    for b, n in enumerate(lengths):
        noisy[b, n:] = 100.0 * th.randn_like(noisy[b, n:])
        exact = actor(History(steps[b : b + 1, :n], th.tensor([n])))
        th.testing.assert_close(actor(History(noisy, lengths))[b : b + 1], exact)


def test_actor_loss_gradient_is_unchanged_by_the_graph_free_critic_lstm():
    th.manual_seed(2)
    actor = DeterministicActor(5, 2, 6, [8], th.nn.ReLU)
    critic = QCritics(5, 2, 6, [8], th.nn.ReLU, n_critics=2)
    history = History(th.randn(16, 3, 5), th.randint(1, 4, (16,)))
    (-critic.q1_forward(history, actor(history)).mean()).backward()
    fast = [p.grad.clone() for p in actor.parameters()]
    actor.zero_grad()
    memory = critic.encoder(history)  # with its graph, as a plain implementation would
    q = critic.heads[0](th.cat([memory, actor(history)], dim=1))
    (-q.mean()).backward()
    for a, b in zip(fast, (p.grad for p in actor.parameters())):
        th.testing.assert_close(a, b)
    assert critic.encoder.lstm.weight_ih_l0.grad is not None  # the plain path did reach it


# ---------------------------------------------------------------- agents on the real env


def _vec_env(n_envs=1, seed=0, episode_length=3.0):
    config = EnvConfig(episode_length=episode_length)
    return make_vec_env(SSMRTrackingEnv, n_envs=n_envs, seed=seed, env_kwargs={"config": config})


def _build(name, seed=0, tensorboard_log=None, n_envs=1):
    spec = get_spec(name)
    config = parse_run_config({"agent": name, "algorithm": TINY[name]}).algorithm
    return spec, spec.build(_vec_env(n_envs, seed), config, seed, tensorboard_log)


def _rollout(model, n_steps=40, n_envs=1, seed=3):
    """Deterministic actions on a fresh env, the state carried, with one episode restart."""
    env = SSMRTrackingEnv(EnvConfig(episode_length=3.0))
    obs, _ = env.reset(seed=seed)
    state, start, actions = None, np.ones(n_envs, bool), []
    for t in range(n_steps):
        action, state = model.predict(np.repeat(obs[None], n_envs, 0), state, start, True)
        actions.append(action)
        obs, _, terminated, truncated, _ = env.step(action[0])
        start = np.full(n_envs, terminated or truncated or t == n_steps // 2)
        if terminated or truncated:
            obs, _ = env.reset()
    return np.array(actions)


@pytest.mark.parametrize("name", LSTM_AGENTS)
def test_train_save_load_predict(tmp_path, name):
    spec, model = _build(name, tensorboard_log=str(tmp_path / "tb"))
    assert spec.recurrent
    model.learn(total_timesteps=160)
    assert model.num_timesteps >= 160 and model.get_env() is not None
    model.save(tmp_path / "model.zip")
    with zipfile.ZipFile(tmp_path / "model.zip") as zf:
        assert not any("replay" in n for n in zf.namelist())
    assert (tmp_path / "model.zip").stat().st_size < 200_000
    assert any((tmp_path / "tb").rglob("events.out.tfevents*"))
    loaded = spec.load(str(tmp_path / "model.zip"))
    np.testing.assert_allclose(_rollout(loaded), _rollout(model), atol=1e-6)


@pytest.mark.parametrize("name", LSTM_AGENTS)
def test_state_resets_at_episode_start(name):
    _, model = _build(name)
    env = SSMRTrackingEnv(EnvConfig(episode_length=3.0))
    obs, _ = env.reset(seed=1)
    fresh, _ = model.predict(obs[None], None, np.ones(1, bool), True)
    state, start = None, np.ones(1, bool)
    for _ in range(12):  # build up some memory on other observations
        _, state = model.predict(env.step(env.action_space.sample())[0][None], state, start, True)
        start = np.zeros(1, bool)
    carried, _ = model.predict(obs[None], state, np.zeros(1, bool), True)
    restarted, _ = model.predict(obs[None], state, np.ones(1, bool), True)
    np.testing.assert_allclose(restarted, fresh, atol=1e-6)
    assert not np.allclose(carried, fresh, atol=1e-6)


@pytest.mark.parametrize("name", ["td3_lstm", "sac_lstm"])
def test_training_is_deterministic_under_a_seed(name):
    runs = []
    for _ in range(2):
        _, model = _build(name, seed=5)
        model.learn(total_timesteps=120)
        runs.append(th.cat([p.detach().flatten() for p in model.policy.parameters()]))
    th.testing.assert_close(runs[0], runs[1], rtol=0, atol=0)


class _RecordWindows(BaseCallback):
    """Records the rollout window of each step and the replay row it is stored in."""

    def __init__(self):
        super().__init__()
        self.records = []

    def _on_step(self) -> bool:
        state, row = self.model._rollout_state, self.model.replay_buffer.pos
        self.records.append((row, state.steps.copy(), state.lengths.copy()))
        return True


def test_training_rollouts_act_on_the_windows_the_replay_rebuilds():
    _, model = _build("td3_lstm", n_envs=2)
    recorder = _RecordWindows()
    model.learn(total_timesteps=200, callback=recorder)  # 3-s episodes: several restarts
    buffer = model.replay_buffer
    assert buffer.episode_steps[: buffer.pos].min() == 0 and buffer.episode_steps.max() > 3
    for row, steps, lengths in recorder.records:
        for e in range(2):
            (want, n), _ = buffer.windows(np.array([row]), np.array([e]))
            assert lengths[e] == n[0]
            np.testing.assert_allclose(steps[e], want[0], atol=1e-7)


def test_resumed_training_opens_a_new_episode_in_the_reloaded_replay(tmp_path):
    spec, model = _build("sac_lstm")
    model.learn(total_timesteps=70)  # stops mid-episode (3-s episodes are 30 steps)
    model.save(tmp_path / "last.zip")
    model.save_replay_buffer(tmp_path / "replay.pkl")
    resumed = spec.load(str(tmp_path / "last.zip"), env=_vec_env(seed=9))
    resumed.load_replay_buffer(tmp_path / "replay.pkl")
    row = resumed.replay_buffer.pos
    assert resumed.replay_buffer.episode_steps[row - 1, 0] > 0
    resumed.learn(total_timesteps=20, reset_num_timesteps=False)
    assert resumed.num_timesteps == 90
    np.testing.assert_array_equal(
        resumed.replay_buffer.episode_steps[row : row + 20, 0], np.arange(20)
    )


def test_predict_accepts_a_tuple_state_and_one_observation():
    _, model = _build("td3_lstm")
    obs = np.zeros(model.observation_space.shape, np.float32)
    action, state = model.predict(obs)
    assert action.shape == (2,) and isinstance(state, HistoryState)
    again, _ = model.predict(obs, tuple(state), np.zeros(1, bool))
    assert again.shape == (2,)


# ---------------------------------------------------------------- configs


@pytest.mark.parametrize("name", LSTM_AGENTS)
def test_shipped_configs_load_and_keep_the_mlp_agents_settings(name):
    config = load_run_config(f"learning/configs/flat/{name}.yaml")
    assert config.agent == name and config.algorithm.lstm_hidden <= 64
    mlp = load_run_config(f"learning/configs/flat/{name.removesuffix('_lstm')}.yaml")
    assert config.env == mlp.env
    shared = {f.name for f in dataclasses.fields(mlp.algorithm)}
    assert shared < {f.name for f in dataclasses.fields(config.algorithm)}


@pytest.mark.parametrize("name", LSTM_AGENTS)
def test_a_trained_model_from_the_shipped_config_fits_the_zip_limit(tmp_path, name):
    """tests/test_shipped_agents.py allows 450 kB; Adam's state counts once it is filled."""
    config = load_run_config(f"learning/configs/flat/{name}.yaml")
    fast = {"n_steps": 16, "batch_size": 16} if name == "ppo_lstm" else {"learning_starts": 10}
    algorithm = dataclasses.replace(config.algorithm, **fast)
    model = get_spec(name).build(_vec_env(), algorithm, 0, None)
    model.learn(total_timesteps=20)
    model.save(tmp_path / "model.zip")
    assert (tmp_path / "model.zip").stat().st_size < 400_000


@pytest.mark.parametrize(("key", "value"), [("window", 0), ("lstm_hidden", 0)])
def test_bad_memory_settings_are_rejected(key, value):
    with pytest.raises(ValueError, match=key):
        parse_run_config({"agent": "td3_lstm", "algorithm": {key: value}})


# ---------------------------------------------------------------- it learns from memory


class _MaskVelocity(gym.ObservationWrapper):
    """Pendulum-v1 without the angular velocity: a POMDP only history can solve."""

    def __init__(self, env):
        super().__init__(env)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def observation(self, obs):
        return obs[:2].astype(np.float32)


def _pendulum_return(window: int, steps: int = 12_000) -> float:
    from stable_baselines3.common.noise import NormalActionNoise

    from learning.algos.sb3_agents import RecurrentTD3

    env = _MaskVelocity(gym.make("Pendulum-v1"))
    model = RecurrentTD3(
        "LstmPolicy",
        env,
        learning_rate=1e-3,
        batch_size=256,
        learning_starts=1000,
        gamma=0.98,
        action_noise=NormalActionNoise(np.zeros(1), np.full(1, 0.1)),
        seed=0,
        policy_kwargs=dict(window=window, actor_net=[64, 64], critic_net=[64, 64]),
        device="cpu",
    )
    model.critic_learning_rate = 1e-3
    model.learn(steps)
    returns = []
    for episode in range(5):
        obs, _ = env.reset(seed=100 + episode)
        state, start, total = None, np.ones(1, bool), 0.0
        for _ in range(200):
            action, state = model.predict(obs[None], state, start, deterministic=True)
            obs, reward, *_ = env.step(action[0])
            start, total = np.zeros(1, bool), total + reward
        returns.append(total)
    return float(np.mean(returns))


@pytest.mark.slow
def test_memory_solves_a_pomdp_that_a_one_step_window_cannot():
    with_memory, without = _pendulum_return(window=5), _pendulum_return(window=1)
    assert with_memory > -800 and with_memory > without + 300, (with_memory, without)
