"""The agents: the table of agent names and how each one is built and trained.

- :mod:`learning.algos.table`: agent name -> :class:`~learning.algos.table.AgentSpec`;
- :mod:`learning.algos.sb3_agents`: PPO, DDPG, TD3 and SAC with MLP networks;
- :mod:`learning.algos.recurrent`: the four LSTM agents;
- :mod:`learning.algos.privileged`: the asymmetric (privileged) critic.
"""
