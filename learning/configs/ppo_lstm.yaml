# PPO-LSTM on SSMRTracking-v0 under the randomized training distribution.
# Everything not marked ROBUST is learning/configs/flat/ppo_lstm.yaml.
agent: ppo_lstm
seed: 0
train:
  # ROBUST: on one batched plant; 600k steps, ~11 min on one core: its
  # updates, not the simulation, take the time (1.7x faster batched than on DummyVecEnv)
  total_steps: 600000
  n_envs: 16                 # 16 copies x horizon 40 = 640 transitions per update
  vec_env: batched
  eval_freq: 50000
env:
  # ROBUST: the randomized training distribution, drawn per episode (learning/env/randomization.py):
  # ground with slip and yaw slip U[0, 0.35], drift U[-0.05, 0.05] m/s, rolling resistance
  # U[0, 0.2] m/s^2, unevenness U[0, 0.4] m/s^2, in half the episodes a switch to a second
  # draw at U[5, 55] s; true b1, b2 each x U[0.75, 1.35], b4, b6 each x U[0.85, 1.15];
  # sensor noise x [0.5, 2] (log-uniform). The mud preset's neighbourhood is held out.
  randomization: randomized
  observation:
    ekf_correction: true       # slip-revealing terms, for the MLP and LSTM agents alike
    privileged_critic: false   # asymmetric critic: off until its ablation shows it helps
  episode_length: 60.0
  distribution:
    # DEVIATION: the curriculum counts episodes per environment copy (~80 each here);
    # compressed to reach 2 pi/3 after ~30 of them.
    heading_offset_step: 0.07
    rectangle_fraction: 0.0    # lemniscates only, as in the paper (see td3.yaml)
algorithm:
  # DEVIATION: SB3's PPO trains actor and critic with one Adam, so one rate (Table 3's actor rate)
  learning_rate: 5.1e-4
  n_steps: 40
  # DEVIATION: mini-batch 320 (Table 3: 500 exceeds the 640-transition rollout's halves)
  batch_size: 320
  n_epochs: 10
  gamma: 0.95
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  log_std_init: -1.6         # std 0.2 of the normalised action: tracking needs little noise
  actor_net: [32, 32]
  critic_net: [64, 64]
  # LSTM (ours): one small LSTM in the actor and one in the critic, state over the whole episode
  lstm_hidden: 32
