"""Deep-RL trajectory tracking: the ``SSMRTracking-v0`` environment and its training tools.

Importing this package registers ``SSMRTracking-v0`` with Gymnasium (lazily: the entry
point is a string, so neither torch nor stable-baselines3 is imported here)::

    import gymnasium, learning
    env = gymnasium.make("SSMRTracking-v0")            # default EnvConfig
    env = gymnasium.make("SSMRTracking-v0", config=my_env_config)
    envs = gymnasium.make_vec(                         # N robots on one batched plant
        "SSMRTracking-v0", num_envs=64, vectorization_mode="vector_entry_point"
    )
"""

import gymnasium

ENV_ID = "SSMRTracking-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(
        id=ENV_ID,
        entry_point="learning.env:SSMRTrackingEnv",
        vector_entry_point="learning.vector_env:SSMRTrackingVectorEnv",
    )
