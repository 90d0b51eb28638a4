# Optuna search space of ppo_lstm for python -m learning.tune: each key is a dotted path
# into the run config (learning/configs/ppo_lstm.yaml), each value a distribution:
# float/int {low, high, log?, step?} or categorical {choices}. Unlisted fields keep the
# config's values.
params:
  algorithm.learning_rate: {type: float, low: 1.0e-4, high: 3.0e-3, log: true}
  algorithm.n_epochs: {type: int, low: 3, high: 15}
  algorithm.gamma: {type: categorical, choices: [0.9, 0.95, 0.98, 0.99]}
  algorithm.gae_lambda: {type: float, low: 0.8, high: 0.99}
  algorithm.clip_range: {type: categorical, choices: [0.1, 0.2, 0.3]}
  algorithm.log_std_init: {type: float, low: -2.5, high: -0.5}
  algorithm.lstm_hidden: {type: categorical, choices: [16, 32, 64]}
