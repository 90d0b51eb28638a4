agent: sac_lstm
seed: 1
train:
  total_steps: 1000000
  n_envs: 16
  vec_env: batched
  eval_freq: 100000
  eval_seeds:
  - 0
  eval_conditions:
  - nominal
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
    - 0.2
    - 0.4
    - 0.6
    - 0.8
    - 1.0
    - 1.2
    - 1.4
    - 1.6
    - 1.8
    - 2.0
    preview_scale: 2.0
    ekf_correction: true
    correction_scale:
    - 0.05
    - 0.05
    - 0.03
    - 0.07
    - 0.1
    error_integral: true
    integral_time: 5.0
    integral_scale:
    - 1.0
    - 1.0
    - 0.5
    error_rate: true
    nmpc_command: false
    held_correction: false
    privileged_critic: true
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
    heading_offset_step: 0.15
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
    paths:
      lemniscate_weight: 1.0
      polygon_weight: 2.0
      spline_weight: 1.0
      speed:
      - 0.2
      - 0.8
      omega_max: 1.0
      acceleration: 0.3
      lemniscate_scale:
      - 0.5
      - 1.5
      polygon_corners:
      - 3
      - 8
      polygon_side:
      - 1.5
      - 6.0
      rectangle_share: 0.3
      rounded_share: 0.5
      corner_radius:
      - 0.3
      - 1.5
      spline_points:
      - 5
      - 9
      spline_radius:
      - 1.5
      - 5.0
      profile_share: 0.5
      corner_speed:
      - 0.1
      - 0.3
      stop_probability: 0.2
      stop_duration:
      - 1.0
      - 4.0
      held_out_shape: 0.5
      held_out_speed: 0.15
      dt: 0.05
  episode_length: 60.0
  max_distance: 2.0
  terrain: flat
  estimator: ekf
  randomization:
    name: randomized
    terrain:
      slip_ratio:
      - 0.0
      - 0.35
      yaw_slip:
      - 0.0
      - 0.35
      lateral_drift:
      - -0.05
      - 0.05
      rolling_resistance:
      - 0.0
      - 0.2
      unevenness:
      - 0.0
      - 0.4
      switch_probability: 0.5
      switch_time:
      - 5.0
      - 55.0
      held_out:
      - mud
      held_out_margin: 0.05
    b12_scale:
    - 0.75
    - 1.35
    b46_scale:
    - 0.85
    - 1.15
    sensor_noise_scale:
    - 0.5
    - 2.0
  residual: null
algorithm:
  actor_learning_rate: 0.00051
  critic_learning_rate: 0.00033
  gamma: 0.95
  buffer_size: 1000000
  batch_size: 128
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
  target_entropy: -5.0
  initial_ent_coef: 1.0
  window: 32
  lstm_hidden: 16
