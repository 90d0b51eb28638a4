# PPO on SSMRTracking-v0. Reference settings: Table 3 of Alcayaga et al. 2025;
# deviations are marked DEVIATION.
agent: ppo
seed: 0
train:
  # DEVIATION: the paper trains up to 3000 episodes; on-policy PPO needs more steps than the
  # off-policy agents, but each costs little more than the simulator step.
  total_steps: 800000
  n_envs: 16                 # 16 copies x horizon 40 = 640 transitions per update
  eval_freq: 50000
env:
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
