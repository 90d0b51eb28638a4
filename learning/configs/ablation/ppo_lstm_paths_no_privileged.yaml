# Fair-fight ablation (privileged critic off): learning/configs/paths/ppo_lstm.yaml with the
# critic reading what the actor reads. Same paths, layout and budget.
agent: ppo_lstm
seed: 0
train:
  total_steps: 1000000      # 5M would take about 2 h here (41k env steps/min measured)
  n_envs: 64                 # 64 copies x horizon 40 = 2560 transitions per update
  vec_env: batched
  eval_freq: 100000
env:
  randomization: randomized
  observation:
    preview_times: [0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0]
    ekf_correction: true
    error_integral: true
    error_rate: true
    privileged_critic: false
  episode_length: 60.0
  distribution:
    heading_offset_step: 0.07
    paths:
      lemniscate_weight: 1.0
      polygon_weight: 2.0
      spline_weight: 1.0
algorithm:
  learning_rate: 5.1e-4
  n_steps: 40
  batch_size: 640
  n_epochs: 10
  gamma: 0.95
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  log_std_init: -1.6         # std 0.2 of the normalised action: tracking needs little noise
  actor_net: [32, 32]
  critic_net: [64, 64]
  lstm_hidden: 32
