"""The training environment ``SSMRTracking-v0``: what an agent sees, does and is paid.

- :mod:`learning.env.single`: one robot, a Gymnasium ``Env``;
- :mod:`learning.env.vector`: N robots on the batched plant, a Gymnasium ``VectorEnv``;
- :mod:`learning.env.sb3_vec`: the vector env behind Stable-Baselines3's ``VecEnv``;
- :mod:`learning.env.episode`: the one episode definition both envs run (config, draws,
  references as arrays, outcome rules);
- :mod:`learning.env.observations`: the observation table, shared with the deployed
  controller and the ONNX sidecar;
- :mod:`learning.env.reward`: the tracking reward;
- :mod:`learning.env.residual`: the residual agents' base NMPC and bounded correction;
- :mod:`learning.env.randomization`: the per-episode ground, model and sensor draws;
- :mod:`learning.env.ops`: math for one robot (floats) or N (arrays), picked by type.
"""
