"""Prioritized Experience Replay (Schaul et al., 2016), proportional variant, for SB3 / SBX.

A transition i is drawn with probability P(i) = p_i^α / Σ p^α, where p_i = |δ_i| + ε is its
last absolute TD error; new transitions enter at the largest priority seen so far. The
bias is corrected with importance-sampling weights w_i = (N · P(i))^-β / max_j w_j. Table B.2:
α = 0.4, β = 0.6, ε = 1e-6.

``sample`` keeps the drawn slots and weights in ``last_indices`` / ``last_weights``; the PER
agents (:mod:`lcer.agents.per`) weight their critic loss with them and hand the new TD errors
back through ``update_priorities``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from lcer.buffers.finite import FiniteInputMixin, check_policy
from lcer.seeding import buffer_seed


def _drop_sorted_repeats(sorted_values: np.ndarray) -> np.ndarray:
    """``np.unique`` of an already sorted array, without sorting it again."""
    keep = np.empty(sorted_values.size, dtype=bool)
    keep[0] = True
    np.not_equal(sorted_values[1:], sorted_values[:-1], out=keep[1:])
    return sorted_values[keep]


class SumTree:
    """A binary tree of sums (and minima) over ``capacity`` leaves, in flat arrays.

    Batched updates rewrite each level once (O(batch · log n) in numpy), and a batch of
    prefix-sum look-ups descends all values together.
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1, got {capacity}")
        self.capacity = capacity
        self.leaf_start = 1 << max(0, int(np.ceil(np.log2(capacity))))
        self.sums = np.zeros(2 * self.leaf_start, dtype=np.float64)
        self.mins = np.full(2 * self.leaf_start, np.inf, dtype=np.float64)

    @property
    def total(self) -> float:
        return float(self.sums[1])

    @property
    def min(self) -> float:
        return float(self.mins[1])

    def leaves(self, indices: np.ndarray) -> np.ndarray:
        return self.sums[self.leaf_start + np.asarray(indices, dtype=np.int64)]

    def update(self, indices: np.ndarray, values: np.ndarray) -> None:
        """Set leaves ``indices`` to ``values`` (non-negative); a repeated index keeps its
        last value."""
        indices = np.asarray(indices, dtype=np.int64)
        values = np.asarray(values, dtype=np.float64)
        if indices.size == 0:
            return
        if np.any(indices < 0) or np.any(indices >= self.capacity):
            raise IndexError(f"leaf indices must lie in [0, {self.capacity})")
        if np.any(values < 0) or not np.all(np.isfinite(values)):
            raise ValueError("priorities must be finite and non-negative")
        nodes = self.leaf_start + indices
        self.sums[nodes] = values
        self.mins[nodes] = values
        # sort once: the parents of a sorted array stay sorted, so each level above drops
        # its repeats with one comparison instead of np.unique's sort (1.6x faster per call,
        # benchmarks/sum_tree_update.py)
        nodes = np.unique(nodes // 2)
        while nodes[0] >= 1:
            left, right = 2 * nodes, 2 * nodes + 1
            self.sums[nodes] = self.sums[left] + self.sums[right]
            self.mins[nodes] = np.minimum(self.mins[left], self.mins[right])
            if nodes[0] == 1:
                break
            nodes = _drop_sorted_repeats(nodes // 2)

    def find(self, prefix: np.ndarray) -> np.ndarray:
        """For each v in [0, total): the leaf i with sum(leaves[:i]) <= v < sum(leaves[:i + 1])."""
        value = np.asarray(prefix, dtype=np.float64).copy()
        node = np.ones(value.shape, dtype=np.int64)
        while node[0] < self.leaf_start:
            left = 2 * node
            # never into an empty subtree: rounding can leave v a hair above the left sum
            go_right = (value >= self.sums[left]) & (self.sums[left + 1] > 0)
            value = np.where(go_right, value - self.sums[left], value)
            node = np.where(go_right, left + 1, left)
        return node - self.leaf_start


class PrioritizedReplayBuffer(FiniteInputMixin, ReplayBuffer):
    """SB3 ``ReplayBuffer`` with proportional prioritized sampling.

    :param alpha: priority exponent α (0: uniform).
    :param beta: importance-sampling exponent β (1: full correction).
    :param epsilon: added to |δ| so that no transition's probability reaches zero.
    :param seed: seed of the buffer's own generator (``None``: from numpy's global state,
        which SB3's ``seed=`` has already seeded).
    :param nonfinite: ``"raise"`` or ``"skip"`` a transition with NaN or inf
        (:mod:`lcer.buffers.finite`).
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        *,
        alpha: float = 0.4,
        beta: float = 0.6,
        epsilon: float = 1e-6,
        seed: int | None = None,
        nonfinite: str = "raise",
    ) -> None:
        self.nonfinite = check_policy(nonfinite)
        for name, value, low in (("alpha", alpha, 0.0), ("beta", beta, 0.0)):
            if not isinstance(value, int | float) or value < low:
                raise ValueError(f"{name} must be a number >= {low}, got {value!r}")
        if not isinstance(epsilon, int | float) or epsilon <= 0:
            raise ValueError(f"epsilon must be a positive number, got {epsilon!r}")
        if optimize_memory_usage:
            raise ValueError("optimize_memory_usage: not supported by PrioritizedReplayBuffer")
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=False,
            handle_timeout_termination=handle_timeout_termination,
        )
        self.alpha, self.beta, self.epsilon = float(alpha), float(beta), float(epsilon)
        self.tree = SumTree(self.buffer_size * self.n_envs)
        self.max_priority = 1.0  # of |δ| + ε, before the exponent
        self.seed = buffer_seed(seed)
        self.rng = np.random.default_rng(self.seed)
        self.last_indices = np.zeros(0, dtype=np.int64)
        self.last_weights = np.zeros(0, dtype=np.float32)

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        if not self._admit_step(obs, next_obs, action, reward):
            return
        row = self.pos
        super().add(obs, next_obs, action, reward, done, infos)
        slots = row * self.n_envs + np.arange(self.n_envs)
        self.tree.update(slots, np.full(self.n_envs, self.max_priority**self.alpha))

    @property
    def n_stored(self) -> int:
        """Number of transitions (all envs) currently stored (the name every lcer buffer
        uses; SB3's ``size()`` counts rows)."""
        return (self.buffer_size if self.full else self.pos) * self.n_envs

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        """``batch_size`` slots, one from each of ``batch_size`` equal strata of the total
        priority (lower variance than independent draws, same marginal P(i)), returned in
        random order: the strata span the whole call, and every consecutive slice of it
        (SBX's mini-batches) draws from all of the priority mass, not from one band."""
        if self.n_stored == 0:
            raise ValueError("sample: the buffer is empty")
        total = self.tree.total
        edges = (np.arange(batch_size) + self.rng.random(batch_size)) * (total / batch_size)
        slots = self.tree.find(np.minimum(edges, np.nextafter(total, 0)))
        slots = slots[self.rng.permutation(batch_size)]
        probabilities = self.tree.leaves(slots) / total
        n = self.n_stored
        smallest = self.tree.min / total  # the largest weight belongs to the least likely slot
        weights = (n * probabilities) ** -self.beta / (n * smallest) ** -self.beta
        self.last_indices = slots
        self.last_weights = weights.astype(np.float32)
        return self._samples_at(slots, env)

    def _samples_at(self, slots: np.ndarray, env: VecNormalize | None) -> ReplayBufferSamples:
        rows, envs = slots // self.n_envs, slots % self.n_envs
        data = (
            self._normalize_obs(self.observations[rows, envs, :], env),
            self.actions[rows, envs, :],
            self._normalize_obs(self.next_observations[rows, envs, :], env),
            (self.dones[rows, envs] * (1 - self.timeouts[rows, envs])).reshape(-1, 1),
            self._normalize_reward(self.rewards[rows, envs].reshape(-1, 1), env),
        )
        return ReplayBufferSamples(*tuple(map(self.to_torch, data)))

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        """p_i = |δ_i| + ε for the slots ``indices`` (as returned in ``last_indices``)."""
        indices = np.asarray(indices, dtype=np.int64).ravel()
        priorities = np.abs(np.asarray(td_errors, dtype=np.float64).ravel()) + self.epsilon
        if indices.shape != priorities.shape:
            raise ValueError(
                f"update_priorities: {indices.size} indices but {priorities.size} TD errors"
            )
        if not np.all(np.isfinite(priorities)):
            raise ValueError("update_priorities: TD errors must be finite")
        self.tree.update(indices, priorities**self.alpha)
        self.max_priority = max(self.max_priority, float(priorities.max(initial=0.0)))
