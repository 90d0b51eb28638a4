# TD3-LSTM residual on SSMRTracking-v0: the nominal NMPC's command plus a learned correction
# of at most 20 % of each input's limit (learning/env/residual.py, docs/hybrids.md), trained
# on the fair fight's distribution: everything not marked RESIDUAL is
# learning/configs/paths/td3_lstm.yaml.
agent: td3_lstm_residual
seed: 0
train:
  total_steps: 300000       # RESIDUAL: the NMPC does most of the work from step 0
  n_envs: 16
  vec_env: batched
  eval_freq: 30000
  eval_conditions: [nominal, memory]   # RESIDUAL: the best checkpoint is chosen on the
                                       # suite's memory ground too, where a correction has
                                       # something to correct (docs/hybrids.md)
env:
  randomization: randomized
  observation:
    preview_times: [0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0]
    ekf_correction: true
    error_integral: true
    error_rate: true
    privileged_critic: true
  episode_length: 60.0
  residual:                  # RESIDUAL: u = clip(u_nmpc + bound c (v_max, omega_max))
    base: nmpc               # the nominal NMPC, one real-time iteration a period
    bound: 0.2               # |u - u_nmpc| <= 0.2 v_max, 0.2 omega_max
    mode: integrated         # c = clip(c_prev + rate a): the action moves a held correction;
                             # a one-period correction (mode: direct) was below what the
                             # critic resolves in four runs (docs/hybrids.md)
    rate: 0.3                # a full correction builds up in 0.33 s (at 0.1, in 1 s, the
                             # nominal square lost more at its corners: docs/hybrids.md)
    penalty: 0.1             # r -= 0.1 |c|^2 a step (the held correction's cost)
  distribution:
    heading_offset_step: 0.15
    paths:
      lemniscate_weight: 1.0
      polygon_weight: 2.0
      spline_weight: 1.0
algorithm:
  actor_learning_rate: 1.0e-4   # RESIDUAL: a fifth of the paper's (see actor_start)
  critic_learning_rate: 3.3e-4
  gamma: 0.95
  buffer_size: 1000000
  batch_size: 128       # windows of 32 steps: 4096 LSTM steps a batch
  tau: 0.0095
  action_noise_std: 0.1
  target_noise_std: 0.1
  learning_starts: 10000   # RESIDUAL: uniform corrections first, so the critic sees them all
  actor_start: 30000       # RESIDUAL: the critic's burn-in; with the actor learning from
                           # the first update the first run's actor was at a = (-1, -1)
                           # within 100 updates and stayed there (docs/hybrids.md)
  train_freq: 1
  gradient_steps: 1     # a 1/16 update ratio: a 256-window update took about 40 ms on
                        # one core, so 0.25 would need hours for 1M steps
  actor_net: [32, 32]
  critic_net: [64, 64]
  window: 32
  lstm_hidden: 16
