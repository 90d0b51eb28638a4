"""The agents: the table of agent names and how each one is built and trained.

- :mod:`learning.algos.table`: agent name -> :class:`~learning.algos.table.AgentSpec`;
- :mod:`learning.algos.sb3_agents`: PPO, and DDPG, TD3 and SAC on an MLP or an LSTM;
- :mod:`learning.algos.recurrent`: the LSTM backbone and PPO-LSTM;
- :mod:`learning.algos.privileged`: the asymmetric (privileged) critic;
- :mod:`learning.algos.residual`: the residual agents, TD3 correcting the NMPC's command.
"""
