"""The LSTM backbone: its history windows, networks, policies and SB3 hooks, and PPO-LSTM.

Modules (none is imported by ``learning``; :mod:`learning.algos.table` loads them lazily):

``history``   the history window ``[o_k, a_{k-1}]`` and the ``push`` that builds it
``replay``    SB3 replay that samples transitions with episode-aware windows
``networks``  the LSTM encoder and the actor/critic networks on it (plain torch)
``policies``  SB3 policies holding those networks; ``predict`` carries the window
``offpolicy`` the SB3 hooks that let DDPG/TD3/SAC learn on windows (the agents themselves
              are built in :mod:`learning.algos.sb3_agents`, on either backbone)
``ppo_lstm``  sb3-contrib's RecurrentPPO; its config and AgentSpec
"""
