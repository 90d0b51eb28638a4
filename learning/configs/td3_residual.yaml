# TD3 residual on SSMRTracking-v0: the NMPC's command plus a learned correction of at
# most 20 % of each input's limit (learning/env/residual.py, docs/hybrids.md).
# Everything not marked RESIDUAL is learning/configs/td3.yaml.
agent: td3_residual
seed: 0
train:
  # ROBUST: 16 copies on one batched plant, 8 gradient steps per 16
  # transitions (a 0.5 update ratio), (td3.yaml: 160k steps, ~7 min on one core). The flat agents took
  # one step and one update at a time (80-120k updates, 9-17 min).
  total_steps: 200000         # RESIDUAL: 200k steps for now
  n_envs: 16
  vec_env: batched
  eval_freq: 16000
env:
  # ROBUST: the randomized training distribution, drawn per episode (learning/env/randomization.py):
  # ground with slip and yaw slip U[0, 0.35], drift U[-0.05, 0.05] m/s, rolling resistance
  # U[0, 0.2] m/s^2, unevenness U[0, 0.4] m/s^2, in half the episodes a switch to a second
  # draw at U[5, 55] s; true b1, b2 each x U[0.75, 1.35], b4, b6 each x U[0.85, 1.15];
  # sensor noise x [0.5, 2] (log-uniform). The mud preset's neighbourhood is held out.
  randomization: randomized
  observation:
    ekf_correction: true       # slip-revealing terms, for the MLP and LSTM agents alike
    privileged_critic: true    # RESIDUAL: the critic reads the true errors and ground
  episode_length: 60.0
  residual:                    # RESIDUAL: u = clip(u_nmpc + bound a (v_max, omega_max))
    base: nmpc                 # the nominal NMPC, one real-time iteration a period
    bound: 0.2                 # |u - u_nmpc| <= 0.2 v_max, 0.2 omega_max
  distribution:
    # DEVIATION: pi/3600 rad per episode would reach only ~0.05 rad in the ~17 episodes
    # each of the 16 copies runs; the curriculum reaches 2 pi/3 after ~14 of them.
    heading_offset_step: 0.15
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
  target_noise_std: 0.1
  learning_starts: 2000
  train_freq: 1
  gradient_steps: 8
  actor_net: [32, 32]
  critic_net: [64, 64]
