# td3_lstm on many paths with corners (the fair-fight training): the randomized ground,
# model and sensors of learning/configs/td3_lstm.yaml, plus
#  - paths drawn per episode from the path family (learning/env/paths.py; the defaults:
#    lemniscates, polygons of 3-8 corners, sharp or rounded, closed splines, speed
#    profiles that slow for corners and stop; the paper's lemniscate and square and the
#    mine route held out),
#  - a 10-point preview over 2 s and the tracking-error integral and rate terms,
#  - the privileged critic (the actor sees only the EKF-based entries),
#  - 1M env steps on 16 copies of one batched plant.
agent: td3_lstm
seed: 0
train:
  total_steps: 1000000
  n_envs: 16
  vec_env: batched
  eval_freq: 100000
env:
  randomization: randomized
  observation:
    preview_times: [0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0]
    ekf_correction: true
    error_integral: true
    error_rate: true
    privileged_critic: true
  episode_length: 60.0
  distribution:
    heading_offset_step: 0.15
    paths:
      lemniscate_weight: 1.0
      polygon_weight: 2.0
      spline_weight: 1.0
algorithm:
  actor_learning_rate: 5.1e-4
  critic_learning_rate: 3.3e-4
  gamma: 0.95
  buffer_size: 1000000
  batch_size: 128       # windows of 32 steps: 4096 LSTM steps a batch
  tau: 0.0095
  action_noise_std: 0.1
  target_noise_std: 0.1
  learning_starts: 2000
  train_freq: 1
  gradient_steps: 1     # a 1/16 update ratio: a 256-window update took about 40 ms on
                        # one core, so 0.25 would need hours for 1M steps
  actor_net: [32, 32]
  critic_net: [64, 64]
  window: 32
  lstm_hidden: 16
