"""NMER: Neighborhood Mixup Experience Replay (Sander et al.; thesis §2.4.3, Algorithm C.5)."""

from __future__ import annotations

import numpy as np
import torch as th
from gymnasium import spaces

from lcer.buffers.base import MixupReplayBuffer
from lcer.buffers.mixup import Transitions, mixup
from lcer.buffers.strategy import StorageView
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
        action_cost_weight: float = 0.0,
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
            action_cost_weight=action_cost_weight,
        )
        self.n_neighbors, self.mixup_alpha, self.knn_backend = (
            int(n_neighbors),
            mixup_alpha,
            knn_backend,
        )
        self.model = NeighbourMixup(self.buffer_size * self.n_envs, self.n_neighbors, knn_backend)

    @property
    def neighbors(self) -> np.ndarray:
        """The k neighbours of every slot (valid where ``indexed``)."""
        return self.model.neighbors

    @property
    def indexed(self) -> np.ndarray:
        """Whether a slot holds the transition its neighbourhood was built on."""
        return self.model.indexed

    def draw_lambda(self, size: int) -> np.ndarray:
        """NMER's mixup weight, ``lam ~ Beta(alpha, alpha)``."""
        return self.rng.beta(self.mixup_alpha, self.mixup_alpha, size=size).astype(np.float32)

    def __setstate__(self, state: dict) -> None:
        """Buffers pickled before NMER became a strategy kept its arrays on the buffer."""
        if "model" not in state or state["model"] is None:
            model = NeighbourMixup.__new__(NeighbourMixup)
            model.n_neighbors, model.knn_backend = state["n_neighbors"], state["knn_backend"]
            model.neighbors, model.indexed = state.pop("neighbors"), state.pop("indexed")
            model.fitted = state.pop("_fitted")
            state["model"] = model
        self.__dict__.update(state)


class NeighbourMixup:
    """NMER's strategy: the k nearest neighbours of every stored transition in z-space,
    recomputed (exact search) at every update, and mixup of a sample with one of them."""

    def __init__(self, capacity: int, n_neighbors: int, knn_backend: str) -> None:
        self.n_neighbors, self.knn_backend = n_neighbors, knn_backend
        self.neighbors = np.zeros((capacity, n_neighbors), dtype=np.int32)
        # a slot is indexed while its content is the one the neighbourhoods were built on
        self.indexed = np.zeros(capacity, dtype=bool)
        self.fitted = False

    @property
    def ready(self) -> bool:
        return self.fitted

    def on_insert(self, view: StorageView, slots: np.ndarray) -> None:
        self.indexed[slots] = False

    def update(self, view: StorageView, new_slots: np.ndarray) -> None:
        n = view.n_stored
        if n <= self.n_neighbors:
            return
        self.neighbors[:n] = knn_indices(view.z(np.arange(n)), self.n_neighbors, self.knn_backend)
        self.indexed[:n] = True
        self.fitted = True

    def synthesize(self, view: StorageView, slots: np.ndarray) -> Transitions:
        pick = view.rng.integers(0, self.n_neighbors, size=len(slots))
        partners = self.neighbors[slots, pick].astype(np.int64)
        valid = self.indexed[slots] & self.indexed[partners]
        partners = np.where(valid, partners, slots)
        # Eq. 2.43: x = lam * x_sample + (1 - lam) * x_neighbor
        return mixup(view.gather(partners), view.gather(slots), view.draw_lambda(len(slots)))
