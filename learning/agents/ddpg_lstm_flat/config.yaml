agent: ddpg_lstm
seed: 0
train:
  total_steps: 80000
  n_envs: 1
  eval_freq: 8000
  eval_seeds:
  - 0
  final_seeds:
  - 0
  - 1
  - 2
  - 3
  - 4
  lemniscate_duration: 168.0
  square_duration: 333.3
  target_lemniscate: 0.15
  target_square: 0.3
  check_seeds:
  - 0
  check_duration: 40.0
env:
  observation:
    layout: robot_preview
    position_scale: 10.0
    error_scale: 1.0
    preview_times:
    - 0.5
    - 1.0
    - 2.0
    preview_scale: 2.0
  reward:
    k_x: 4.0
    k_y: 4.0
    k_xy: 1.0
    k_psi: 0.5
    k_v: 1.0
    k_omega: 0.05
    k_s: 0.1
    eps_s: 0.05
    k_alpha: 0.05
    eps_alpha: 0.1
    k_shape: 5.0
    termination_penalty: 100.0
  distribution:
    spread: 0.25
    heading_offset_step: 0.0175
    heading_offset_max: 2.0943951023931953
    lateral_offset: 0.3
    random_phase: true
    rectangle_fraction: 0.0
    rectangle_side:
    - 3.0
    - 7.0
    rectangle_speed:
    - 0.3
    - 0.7
    curriculum_start_episode: 0
  episode_length: 60.0
  max_distance: 2.0
  terrain: flat
  estimator: ekf
algorithm:
  actor_learning_rate: 0.00051
  critic_learning_rate: 0.00033
  gamma: 0.95
  buffer_size: 1000000
  batch_size: 500
  tau: 0.0095
  learning_starts: 2000
  train_freq: 1
  gradient_steps: 1
  actor_net:
  - 32
  - 32
  critic_net:
  - 64
  - 64
  activation: relu
  action_noise_std: 0.1
  window: 5
  lstm_hidden: 16
