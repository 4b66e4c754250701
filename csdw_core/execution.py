"""How a trained chunk policy is executed in a rollout: receding horizon or temporal ensembling.

A policy predicts ``H`` future joint targets per observation. Two ways to turn chunks into one
target per control step, chosen at evaluation time (the trained weights do not change):

* receding horizon (:class:`csdw_core.policy.modeling.RecedingHorizonController`): execute
  the first ``n_action_steps`` targets of a chunk, then predict a new one;
* temporal ensembling (:class:`TemporalEnsembleController`, ACT: Zhao et al., 2023): predict
  a chunk at every step and execute, for the current step, the weighted mean of every chunk
  that covers it, weight ``exp(-coeff * i)`` for the ``i``-th oldest (``i = 0``). ``coeff = 0``
  is the plain mean; a larger ``coeff`` leans on the older predictions less. ACT's default
  is 0.01. One chunk per step costs one flow integration per step instead of one per
  ``n_action_steps``.

The controller is the same for every supervision setting (it is a field of the evaluation
plan, never of a setting).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np


class TemporalEnsembleController:
    """ACT-style temporal ensembling of a :class:`~csdw_core.policy.modeling.FlowMatchingPolicy`.

    ::

        step t:   chunk c_t = [a_t^t ... a_{t+H-1}^t] predicted from the observation at t
                  target  = sum_i w_i a_t^{t_i} / sum_i w_i   over chunks t_0 < t_1 < ... <= t
                            covering t (t - t_i < H), w_i = exp(-coeff * i), t_0 the oldest

    Args:
        policy: the trained policy (``sample_actions`` returns raw targets ``(1, H, D)``).
        coeff: the ensembling coefficient (>= 0, finite).
        generator: the flow noise's generator (one per trial: reruns are identical).
        every: predict a new chunk every ``every`` steps only (1 = ACT's rule; larger values
            ensemble the chunks already predicted in between, at less compute).
    """

    def __init__(self, policy: Any, coeff: float, generator: Any = None, every: int = 1) -> None:
        coeff = float(coeff)
        if not math.isfinite(coeff) or coeff < 0:
            raise ValueError(
                f"temporal ensembling coefficient must be finite and >= 0, got {coeff}"
            )
        if not 1 <= every <= policy.config.chunk_size:
            raise ValueError(f"every must be in [1, {policy.config.chunk_size}], got {every}")
        self.every = int(every)
        self.policy = policy
        self.coeff = coeff
        self.generator = generator
        self.horizon = int(policy.config.chunk_size)
        # weights of 1, 2, ..., H overlapping chunks (oldest first)
        self._weights = np.exp(-coeff * np.arange(self.horizon, dtype=np.float64))
        self._chunks: deque[tuple[int, np.ndarray]] = deque()
        self._previous_state: np.ndarray | None = None
        self._t = 0
        self.replans = 0

    def reset(self) -> None:
        self._chunks.clear()
        self._previous_state = None
        self._t = 0
        self.replans = 0

    def act(self, obs: dict[str, Any]) -> np.ndarray:
        """The next joint target ``(D,)`` for a gym observation (one call per env step)."""
        from csdw_core.policy.modeling import act_alone

        return act_alone(self, obs)

    # -- the batched protocol (csdw_core.evaluate.rollout_many) --------------------------------
    def needs_chunk(self) -> bool:
        """On every ``every``-th step (every step by default)."""
        return self._t % self.every == 0

    def chunk_input(self, obs: dict[str, Any]) -> tuple[dict[str, Any], Any]:
        """``(observation batch of 1, flow noise (1, H, D))`` for this step's chunk."""
        from csdw_core.policy.modeling import chunk_input

        return chunk_input(self.policy, obs, self._previous_state, self.generator)

    def step(self, obs: dict[str, Any], chunk: np.ndarray | None) -> np.ndarray:
        """Advance one step, with the chunk ``(H, D)`` predicted from ``obs`` when :meth:`needs_chunk`."""
        if chunk is not None:
            self._chunks.append((self._t, np.asarray(chunk, dtype=np.float64)))
            self.replans += 1
        elif self.needs_chunk():
            raise ValueError(f"step {self._t} re-plans: it needs a chunk")
        while self._t - self._chunks[0][0] >= self.horizon:
            self._chunks.popleft()
        targets = np.stack([c[self._t - t0] for t0, c in self._chunks])  # oldest first
        w = self._weights[: len(targets)]
        self._previous_state = np.asarray(obs["agent_pos"], dtype=np.float32).copy()
        self._t += 1
        return ((w[:, None] * targets).sum(axis=0) / w.sum()).astype(np.float32)


def make_controller(policy: Any, temporal_ensemble: float | None, generator: Any = None) -> Any:
    """The rollout controller: temporal ensembling with ``temporal_ensemble`` as its
    coefficient, or the policy's receding horizon when it is None."""
    if temporal_ensemble is None:
        from csdw_core.policy.modeling import RecedingHorizonController

        return RecedingHorizonController(policy, generator=generator)
    return TemporalEnsembleController(policy, temporal_ensemble, generator=generator)
