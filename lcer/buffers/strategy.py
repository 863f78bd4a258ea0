"""A mixup method as one small object: the strategy protocol and the storage it reads.

Every mixup buffer is storage plus a strategy: the buffer stores transitions, keeps the
z-score and runs the update schedule; its strategy decides what a synthetic transition is.
LCER-RM (:class:`~lcer.buffers.lcer.RandomMemberClusters`), LCER-CC
(:class:`~lcer.buffers.lcer.ClusterCenterStats`) and NMER
(:class:`~lcer.buffers.nmer.NeighbourMixup`) are strategies; a user's own strategy plugs
into :class:`~lcer.buffers.base.MixupReplayBuffer` (``strategy=``) the same way, HER
included (:class:`~lcer.buffers.her.HerMixupReplayBuffer`).

A strategy sees the buffer only through a :class:`StorageView`: read-only access to the
stored transitions, their z-space rows, the count and the buffer's generator. It never
writes the storage, so any strategy works under any storage layout (n_envs, HER relabeling,
wrap-around).
"""

from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from lcer.buffers.mixup import Transitions

if TYPE_CHECKING:  # pragma: no cover
    from lcer.buffers.base import MixupReplayBuffer


class StorageView:
    """What a strategy may read of its buffer (a live view; strategies must not keep it)."""

    __slots__ = ("_buffer",)

    def __init__(self, buffer: "MixupReplayBuffer") -> None:
        self._buffer = buffer

    @property
    def n_stored(self) -> int:
        """Transitions stored; valid slots are ``0 .. n_stored - 1``."""
        return self._buffer.n_stored

    @property
    def rng(self) -> np.random.Generator:
        """The buffer's generator: every random draw of sampling comes from it (seeded)."""
        return self._buffer.rng

    @property
    def obs_dim(self) -> int:
        return self._buffer.obs_dim

    @property
    def action_dim(self) -> int:
        return self._buffer.action_dim

    @property
    def action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self._buffer.action_low, self._buffer.action_high

    @property
    def z_mean(self) -> np.ndarray:
        """The running mean and std that standardize z-space (see :meth:`z`)."""
        return self._buffer.zscore.mean

    @property
    def z_std(self) -> np.ndarray:
        return self._buffer.zscore.std

    def gather(self, slots: np.ndarray) -> Transitions:
        """Raw stored transitions (obs, action, reward, next obs) at ``slots``; the rewards
        without their control cost when the buffer has an ``action_cost_weight``."""
        return self._buffer.gather_for_mixup(slots)

    def z(self, slots: np.ndarray) -> np.ndarray:
        """Standardized (obs, action) rows of ``slots``: the space clusters live in."""
        return self._buffer.z(slots)

    def draw_lambda(self, size: int) -> np.ndarray:
        """The buffer's mixup weights (LCER: U[0, 1); NMER: Beta(α, α))."""
        return self._buffer.draw_lambda(size)


@runtime_checkable
class MixupStrategy(Protocol):
    """What makes synthetic transitions. The buffer calls, with a :class:`StorageView`:

    - ``on_insert(view, slots)`` after every write (label the new slots, mark stale ones);
    - ``update(view, new_slots)`` on the update schedule (episode ends, ``update_every``),
      with the slots written since the last update;
    - ``synthesize(view, slots)`` for the uniformly drawn ``slots`` of a ``sample`` call,
      once ``ready``: one synthetic transition per slot;

    and samples uniformly stored transitions while ``ready`` is false. A strategy is
    pickled with its buffer (``save_replay_buffer``): keep it to plain attributes.
    """

    @property
    def ready(self) -> bool: ...

    def on_insert(self, view: StorageView, slots: np.ndarray) -> None: ...

    def update(self, view: StorageView, new_slots: np.ndarray) -> None: ...

    def synthesize(self, view: StorageView, slots: np.ndarray) -> Transitions: ...


__all__ = ["MixupStrategy", "StorageView"]
