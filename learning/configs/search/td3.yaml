# Optuna search space of td3 for python -m learning.tune: each key is a dotted path
# into the run config (learning/configs/td3.yaml), each value a distribution:
# float/int {low, high, log?, step?} or categorical {choices}. Unlisted fields keep the
# config's values.
params:
  algorithm.actor_learning_rate: {type: float, low: 1.0e-4, high: 3.0e-3, log: true}
  algorithm.critic_learning_rate: {type: float, low: 1.0e-4, high: 3.0e-3, log: true}
  algorithm.gamma: {type: categorical, choices: [0.9, 0.95, 0.98, 0.99]}
  algorithm.batch_size: {type: categorical, choices: [64, 128, 256, 500]}
  algorithm.tau: {type: float, low: 1.0e-3, high: 5.0e-2, log: true}
  algorithm.action_noise_std: {type: float, low: 0.05, high: 0.3}
  algorithm.target_noise_std: {type: float, low: 0.05, high: 0.3}
