"""NMER: Neighborhood Mixup Experience Replay (Sander et al.; thesis §2.4.3, Algorithm C.5)."""

from __future__ import annotations

import numpy as np
import torch as th
from gymnasium import spaces

from lcer.buffers.base import MixupReplayBuffer
from lcer.buffers.mixup import Transitions, mixup
from lcer.clustering import KNN_BACKENDS, knn_indices
from lcer.termination import TerminationFn


class NMERReplayBuffer(MixupReplayBuffer):
    """Mixup of every sample with one of its k nearest neighbours in the z-space.

    The neighbours of all stored transitions are recomputed (exact search) at every update,
    as the thesis measures it. ``lam ~ Beta(mixup_alpha, mixup_alpha)``; ``x = lam * x_s +
    (1 - lam) * x_n`` (Eq. 2.43). Transitions stored since the last update, and neighbours
    overwritten since, have no valid neighbourhood: such a sample is returned unchanged.

    :param n_neighbors: k, the size of the neighbourhood (the sample itself excluded).
    :param mixup_alpha: parameter of the symmetric Beta distribution of ``lam``.
    :param knn_backend: ``"faiss"`` (default, exact ``IndexFlatL2``) or ``"sklearn"``.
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
        n_neighbors: int = 10,
        mixup_alpha: float = 1.0,
        knn_backend: str = "faiss",
        update_every: int | None = None,
        termination_fn: str | TerminationFn | None = None,
        seed: int | None = None,
        z_observation_columns: np.ndarray | None = None,
        defer_first_fit: bool = True,
        nonfinite: str = "raise",
    ) -> None:
        if (
            isinstance(n_neighbors, bool)
            or not isinstance(n_neighbors, int | np.integer)
            or (n_neighbors < 1)
        ):
            raise ValueError(f"n_neighbors must be an integer >= 1, got {n_neighbors!r}")
        if not (np.isfinite(mixup_alpha) and mixup_alpha > 0):
            raise ValueError(f"mixup_alpha must be a finite number > 0, got {mixup_alpha!r}")
        if knn_backend not in KNN_BACKENDS:
            raise ValueError(f"knn_backend must be one of {KNN_BACKENDS}, got {knn_backend!r}")
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination,
            termination_fn=termination_fn,
            update_every=update_every,
            seed=seed,
            z_observation_columns=z_observation_columns,
            defer_first_fit=defer_first_fit,
            nonfinite=nonfinite,
        )
        self.n_neighbors, self.mixup_alpha, self.knn_backend = (
            int(n_neighbors),
            mixup_alpha,
            knn_backend,
        )
        capacity = self.buffer_size * self.n_envs
        self.neighbors = np.zeros((capacity, self.n_neighbors), dtype=np.int32)
        # a slot is indexed while its content is the one the neighbourhoods were built on
        self.indexed = np.zeros(capacity, dtype=bool)
        self._fitted = False

    @property
    def ready(self) -> bool:
        return self._fitted

    def _on_insert(self, slots: np.ndarray) -> None:
        self.indexed[slots] = False

    def _update_model(self, new_slots: np.ndarray) -> None:
        n = self.n_stored
        if n <= self.n_neighbors:
            return
        self.neighbors[:n] = knn_indices(self.z(np.arange(n)), self.n_neighbors, self.knn_backend)
        self.indexed[:n] = True
        self._fitted = True

    def draw_lambda(self, size: int) -> np.ndarray:
        """NMER's mixup weight, ``lam ~ Beta(alpha, alpha)``."""
        return self.rng.beta(self.mixup_alpha, self.mixup_alpha, size=size).astype(np.float32)

    def _synthesize(self, slots: np.ndarray) -> Transitions:
        pick = self.rng.integers(0, self.n_neighbors, size=len(slots))
        partners = self.neighbors[slots, pick].astype(np.int64)
        valid = self.indexed[slots] & self.indexed[partners]
        partners = np.where(valid, partners, slots)
        # Eq. 2.43: x = lam * x_sample + (1 - lam) * x_neighbor
        return mixup(self.gather(partners), self.gather(slots), self.draw_lambda(len(slots)))
