# nmpc_distilled_lstm: DAgger from the adaptive NMPC (python -m learning.distill --teacher nmpc_adaptive
# --student lstm --config learning/configs/nmpc_distilled_lstm.yaml), docs/hybrids.md. The episodes are the
# fair fight's (learning/configs/paths/): randomized ground, model and sensors, paths
# drawn from the path family, the 10-point preview over 2 s with the EKF-correction and
# error tails; no privileged entries (a student has no critic). 8 rounds of 42 episodes
# of 60 s: about 200k labelled states.
agent: nmpc_distilled_lstm
seed: 0
env:
  randomization: randomized
  observation:
    preview_times: [0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.4, 1.6, 1.8, 2.0]
    ekf_correction: true
    error_integral: true
    error_rate: true
  episode_length: 60.0
  distribution:
    heading_offset_step: 0.15
    paths:
      lemniscate_weight: 1.0
      polygon_weight: 2.0
      spline_weight: 1.0
algorithm:
  teacher: nmpc_adaptive
  rounds: 8
  episodes_per_round: 42
  beta_decay: 0.5
  net_arch: [64, 64]
  epochs: 10
