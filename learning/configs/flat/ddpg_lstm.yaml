# DDPG-LSTM on SSMRTracking-v0. Reference settings: Table 3 of Alcayaga et al. 2025;
# deviations are marked DEVIATION.
agent: ddpg_lstm
seed: 0
train:
  # DEVIATION: the paper trains up to 3000 episodes (~1e6 steps at 60 s each); our budget is
  # ~15 min on one core. A TD3 trial met both targets from ~40k steps.
  total_steps: 80000
  n_envs: 1
  eval_freq: 8000
env:
  episode_length: 60.0
  distribution:
    # DEVIATION: pi/3600 rad per episode would reach only ~0.1 rad in our ~150 episodes;
    # the curriculum is compressed to reach 2 pi/3 after ~120 episodes.
    heading_offset_step: 0.0175
    # lemniscates only, as in the paper: a trial with 30 % random squares tracked both the
    # lemniscate and the square worse (TD3, 60k steps: 0.134/0.169 m vs 0.053/0.115 m)
    rectangle_fraction: 0.0
algorithm:
  actor_learning_rate: 5.1e-4
  critic_learning_rate: 3.3e-4
  gamma: 0.95
  buffer_size: 1000000
  batch_size: 500
  tau: 0.0095
  action_noise_std: 0.1
  learning_starts: 2000
  train_freq: 1
  gradient_steps: 1
  actor_net: [32, 32]
  critic_net: [64, 64]
  # LSTM (ours): a 0.5-s history window (LSTM-TD3); one small LSTM in the actor, one in the
  # critic. 16 units: with the MLP agent's dense layers kept, the shipped zip (weights,
  # targets, Adam state) stays under 400 kB; a 32-unit LSTM with a [32] critic learned slower
  window: 5
  lstm_hidden: 16
