# Fair-fight ablation (dense against 3-point preview): learning/configs/paths/ppo_lstm.yaml with
# the round's earlier layout, a preview at 0.5, 1 and 2 s and no tracking-error integral
# or rate terms. Same paths, budget and privileged critic.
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
    preview_times: [0.5, 1.0, 2.0]
    ekf_correction: true
    error_integral: false
    error_rate: false
    privileged_critic: true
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
