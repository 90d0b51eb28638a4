"""The four LSTM agents: PPO-LSTM, DDPG-LSTM, TD3-LSTM, SAC-LSTM (paper 6.3).

Modules (none is imported by ``learning``; :mod:`learning.algos.table` loads them lazily):

``history``   the history window ``[o_k, a_{k-1}]`` and the ``push`` that builds it
``replay``    SB3 replay that samples transitions with episode-aware windows
``networks``  the LSTM encoder and the actor/critic networks on it (plain torch)
``policies``  SB3 policies holding those networks; ``predict`` carries the window
``offpolicy`` SB3's DDPG/TD3/SAC on the recurrent policies; their configs and AgentSpecs
``ppo_lstm``  sb3-contrib's RecurrentPPO; its config and AgentSpec
"""
