"""Stable-Baselines3 ``VecEnv`` over :class:`learning.env.vector.SSMRTrackingVectorEnv`.

``train.vec_env: batched`` (or ``--vec-env batched``) trains on it: the N copies
are one batched plant instead of SB3's ``DummyVecEnv`` of N ``Monitor``-wrapped single
envs. The contract is the one SB3's algorithms read from ``DummyVecEnv`` + ``Monitor``:
``step_wait`` returns ``(obs, rewards, dones, infos)`` with a list of N info dicts; an env
whose episode ended is already reset (its next episode's first observation is in ``obs``),
its info holds ``terminal_observation``, ``TimeLimit.truncated`` and Monitor's ``episode``
summary ``{"r", "l", "t"}``. Seeding follows ``DummyVecEnv``: ``seed(s)`` gives env k the
seed s + k at the next ``reset()``.
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from learning.env.single import EnvConfig
from learning.env.vector import SSMRTrackingVectorEnv

#: Attributes the vector env holds one of per env (lists or arrays indexed by env).
PER_ENV_ATTRIBUTES = ("episode_index", "conditions", "references")


class BatchedVecEnv(VecEnv):
    """SB3 view of N ``SSMRTracking-v0`` copies on one batched plant.

    Parameters
    ----------
    num_envs : int
    config : EnvConfig, optional
    seed : int, optional
        Seed of the first reset (env k: seed + k).
    """

    def __init__(self, num_envs: int, config: EnvConfig | None = None, seed: int | None = None):
        self.venv = SSMRTrackingVectorEnv(num_envs, config)
        super().__init__(
            num_envs, self.venv.single_observation_space, self.venv.single_action_space
        )
        self._actions = None
        if seed is not None:
            self.seed(seed)

    def reset(self) -> np.ndarray:
        """Reset every env with the stored seeds (``seed()``), then forget them."""
        seeds = self._seeds
        seed = None if seeds[0] is None else [int(s) for s in seeds]
        obs, _ = self.venv.reset(seed=seed)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        obs, rewards, terminated, truncated, info = self.venv.step(self._actions)
        dones = terminated | truncated
        infos = [{} for _ in range(self.num_envs)]
        for k in np.flatnonzero(dones):
            infos[k] = {
                "terminal_observation": info["final_obs"][k],
                "TimeLimit.truncated": bool(truncated[k] and not terminated[k]),
                "episode": {
                    "r": float(info["episode"]["r"][k]),
                    "l": int(info["episode"]["l"][k]),
                    "t": float(info["episode"]["t"][k]),
                },
            }
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list:
        """Env k's value of a per-env attribute (:data:`PER_ENV_ATTRIBUTES`), else the vector
        env's, once per selected env (they share it)."""
        value = getattr(self.venv, attr_name)
        indices = list(self._get_indices(indices))
        if attr_name in PER_ENV_ATTRIBUTES:
            return [value[k] for k in indices]
        return [value] * len(indices)

    def set_attr(self, attr_name: str, value, indices=None) -> None:
        """Set env k's value of a per-env attribute, or the shared one."""
        if attr_name not in PER_ENV_ATTRIBUTES:
            setattr(self.venv, attr_name, value)
            return
        for k in self._get_indices(indices):
            getattr(self.venv, attr_name)[k] = value

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list:
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result] * len(self._get_indices(indices))

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        """True for Monitor (the episode summaries are Monitor's), else False."""
        from stable_baselines3.common.monitor import Monitor

        return [wrapper_class is Monitor] * len(self._get_indices(indices))
