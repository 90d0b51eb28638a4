"""The learned-controller adapter with what the robust agents need: sampled actions and memory.

:class:`AgentController` is :class:`controllers.learned.LearnedController` (same checkpoint
loading, same contract, the same observation for every existing layout) with two additions:

* ``deterministic``: True (the default, and the only mode of the base class) acts with the
  policy's mean action; False samples the policy's distribution, as the stochastic agents
  (PPO, SAC and their LSTM versions, ``AgentSpec.stochastic``) do while training. The
  samples come from a torch random stream of the controller's own, seeded by ``reset(seed)``
  and swapped in only around ``predict``, so a run is reproducible for its seed and
  leaves the global torch stream (a training run's) as it was.
* the observation is built by :class:`learning.observations.ObservationBuilder`, reset with
  the controller, so layouts with ``ekf_correction`` terms (which need the previous
  estimate) are built exactly as the environment builds them.

It is a subclass, not an edit of the base class, only because that module is being moved
into ``learning/`` (issue 9); once it lives there both additions belong in it.
"""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np

from controllers.base import ControllerInput
from controllers.learned import LearnedController
from learning.observations import ObservationBuilder, reference_sampler


class AgentController(LearnedController):
    """A trained agent as a controller, acting on its mean or on sampled actions.

    Parameters
    ----------
    model, observation, name
        As :class:`controllers.learned.LearnedController`.
    deterministic : bool
        Mean action (True) or a sample of the policy (False); deterministic actors give the
        same action either way.
    """

    def __init__(self, model, observation, name: str = "learned", deterministic: bool = True):
        self.deterministic = deterministic
        self._builder = ObservationBuilder(observation)
        limits = self._builder.limits
        self._scale = np.array([limits.v_max, limits.omega_max])
        super().__init__(model, observation, name)

    @classmethod
    def from_checkpoint(
        cls, path, expect_agent: str | None = None, deterministic: bool = True
    ) -> AgentController:
        """Load a checkpoint as the base class does, acting as ``deterministic`` says."""
        controller = super().from_checkpoint(path, expect_agent=expect_agent)
        controller.deterministic = deterministic
        return controller

    def reset(self, seed: int | None = None) -> None:
        """Forget the previous action, the memory and the previous estimate; reseed sampling."""
        self._action = np.zeros(2)
        self._memory = None
        self._starts = np.ones(1, dtype=bool)
        self._builder.reset()
        self._seed = int(seed or 0)
        self._torch_state = None  # drawn from the seed at the first sampled action

    def act(self, obs: ControllerInput) -> np.ndarray:
        """u = (a_0 v_max, a_1 omega_max) for the agent's action a (mean or sampled)."""
        o = self._builder(obs.t, obs.estimate, reference_sampler(obs.reference), self._action)
        with self._own_torch_stream():
            action, self._memory = self.model.predict(
                o[None], state=self._memory, episode_start=self._starts,
                deterministic=self.deterministic,
            )  # fmt: skip
        self._starts = np.zeros(1, dtype=bool)
        self._action = np.clip(np.asarray(action, dtype=float).reshape(-1)[:2], -1.0, 1.0)
        return self._action * self._scale

    @contextmanager
    def _own_torch_stream(self):
        """Sample from this controller's torch stream, then restore the global one."""
        if self.deterministic:
            yield
            return
        import torch

        if self._torch_state is None:
            self._torch_state = torch.Generator().manual_seed(self._seed).get_state()
        outer = torch.get_rng_state()
        torch.set_rng_state(self._torch_state)
        try:
            yield
        finally:
            self._torch_state = torch.get_rng_state()
            torch.set_rng_state(outer)
