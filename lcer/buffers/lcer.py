"""LCER replay buffers: LCER-RM (random members) and LCER-CC (noisy cluster centers).

Thesis Algorithms 4.1 and 4.2. Both cluster (obs, action) in the running-standardized
z-space at every episode end and train on transitions interpolated inside a cluster.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces

from lcer.buffers.base import MixupReplayBuffer
from lcer.buffers.mixup import Transitions, mixup, standard_normal
from lcer.buffers.strategy import StorageView
from lcer.clustering import (
    ASSIGN_BACKENDS,
    cluster_sums,
    make_kmeans,
    make_minibatch_kmeans,
    merge_moments,
    nearest_center,
)
from lcer.options import KMEANS_BACKENDS, LABEL_MODES, MINIBATCH_BACKENDS
from lcer.termination import TerminationFn

VARIANTS = ("rm", "cc")
# the default full k-means backend, chosen by benchmarks/clustering_backends.py
DEFAULT_KMEANS_BACKEND = "lloyd"
_PARTNER_RETRIES = 8


def _grouped(labels: np.ndarray, n_clusters: int) -> tuple[np.ndarray, np.ndarray]:
    """Positions sorted by label and the ``(k + 1,)`` offsets of each label's run."""
    key = labels.astype(np.int16) if n_clusters < np.iinfo(np.int16).max else labels
    order = np.argsort(key, kind="stable")  # radix sort for 16-bit keys: O(n)
    counts = np.bincount(labels, minlength=n_clusters)
    offsets = np.zeros(n_clusters + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    return order, offsets


class RandomMemberClusters:
    """LCER-RM's strategy: a full k-means refit per update and the members of every cluster.

    After a refit every stored slot has a label and the slots are grouped by label. Slots
    written until the next refit get their nearest center's label on insert and form a
    small second group; the refit group's slots that were overwritten since (ring-buffer
    wrap-around) are marked stale and redrawn. Partners are thus drawn uniformly from the
    current members of the sample's cluster, without re-sorting the buffer per call.
    """

    def __init__(
        self,
        n_clusters: int,
        capacity: int,
        kmeans_backend: str,
        max_iter: int,
        max_fit_samples: int,
        assign_backend: str,
        relocate_fraction: float,
    ) -> None:
        self.n_clusters = n_clusters
        self.kmeans = make_kmeans(
            kmeans_backend,
            n_clusters,
            max_iter=max_iter,
            assign_backend=assign_backend,
            relocate_fraction=relocate_fraction,
        )
        # the cold first fit starts from k-means++ seeds and gets more iterations, once
        self.kmeans_cold = make_kmeans(
            kmeans_backend, n_clusters, max_iter=max(max_iter, 20), assign_backend=assign_backend
        )
        self.max_fit_samples = max_fit_samples
        self.assign_backend = assign_backend
        self.centers: np.ndarray | None = None
        self.center_mean: np.ndarray | None = None
        self.center_std: np.ndarray | None = None
        self.labels = np.full(capacity, -1, dtype=np.int32)
        self.stale = np.zeros(capacity, dtype=bool)
        self.members = np.empty(0, dtype=np.int64)
        self.offsets = np.zeros(n_clusters + 1, dtype=np.int64)
        self.recent: list[np.ndarray] = []
        self._recent_groups: tuple[int, np.ndarray, np.ndarray] | None = None

    @property
    def ready(self) -> bool:
        return self.centers is not None

    def on_insert(self, view: StorageView, slots: np.ndarray) -> None:
        if self.centers is None:
            return
        self.labels[slots] = nearest_center(view.z(slots), self.centers, "numpy")[0]
        self.stale[slots] = True
        self.recent.append(slots)

    def update(self, view: StorageView, new_slots: np.ndarray) -> None:
        n = view.n_stored
        if n < self.n_clusters:
            return
        fit_slots = (
            np.sort(view.rng.choice(n, size=self.max_fit_samples, replace=False))
            if n > self.max_fit_samples
            else np.arange(n)
        )
        if self.centers is None:
            kmeans, init = self.kmeans_cold, None
        else:
            # previous centers, carried into the updated standardization
            raw = self.centers * self.center_std + self.center_mean
            kmeans, init = self.kmeans, ((raw - view.z_mean) / view.z_std)
        self.centers = kmeans.fit(view.z(fit_slots), init, view.rng)
        self.center_mean, self.center_std = view.z_mean.copy(), view.z_std.copy()
        if kmeans.labels_ is not None and len(fit_slots) == n:
            labels = kmeans.labels_  # the fit saw every stored transition
        else:
            labels, _ = nearest_center(view.z(np.arange(n)), self.centers, self.assign_backend)
        self.labels[:n] = labels
        self.members, self.offsets = _grouped(labels, self.n_clusters)
        self.stale[:n] = False
        self.recent.clear()
        self._recent_groups = None

    def _recent(self) -> tuple[np.ndarray, np.ndarray]:
        """Slots labeled since the refit, grouped by label (cached until the next insert)."""
        if self._recent_groups is None or self._recent_groups[0] != len(self.recent):
            slots = np.unique(np.concatenate(self.recent)) if self.recent else np.empty(0, int)
            order, offsets = _grouped(self.labels[slots], self.n_clusters)
            self._recent_groups = (len(self.recent), slots[order], offsets)
        return self._recent_groups[1], self._recent_groups[2]

    def draw_members(
        self, labels: np.ndarray, fallback: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray:
        """One uniformly drawn current member of each label's cluster (vectorized)."""
        recent, recent_offsets = self._recent()
        n_old = self.offsets[labels + 1] - self.offsets[labels]
        n_new = recent_offsets[labels + 1] - recent_offsets[labels]
        out = fallback.copy()
        todo = np.arange(len(labels))
        for _ in range(_PARTNER_RETRIES):
            u = (rng.random(len(todo)) * (n_old[todo] + n_new[todo])).astype(np.int64)
            lab = labels[todo]
            from_old = u < n_old[todo]
            old_pos = np.minimum(self.offsets[lab] + u, max(len(self.members) - 1, 0))
            new_pos = np.clip(recent_offsets[lab] + u - n_old[todo], 0, max(len(recent) - 1, 0))
            slot = np.where(
                from_old,
                self.members[old_pos] if len(self.members) else 0,
                recent[new_pos] if len(recent) else 0,
            )
            valid = ~(from_old & self.stale[slot])
            out[todo[valid]] = slot[valid]
            todo = todo[~valid]
            if not len(todo):
                break
        return out  # rows still in ``todo`` keep the sample itself as partner

    def synthesize(self, view: StorageView, slots: np.ndarray) -> Transitions:
        labels = self.labels[slots].astype(np.int64)
        unlabeled = labels < 0
        labels[unlabeled] = 0
        first = self.draw_members(labels, slots, view.rng)
        second = self.draw_members(labels, slots, view.rng)
        if unlabeled.any():  # not labeled yet: the transition itself
            first[unlabeled], second[unlabeled] = slots[unlabeled], slots[unlabeled]
        # Eq. 4.6: x = lam * x_cm2 + (1 - lam) * x_cm1
        return mixup(view.gather(first), view.gather(second), view.draw_lambda(len(slots)))


class ClusterCenterStats:
    """LCER-CC's strategy: online mini-batch k-means and per-cluster stats of (s, a, r, s').

    Each update feeds the new transitions to the mini-batch k-means (all stored ones at the
    first update) and merges their per-cluster mean and variance (Eq. 4.1) with Chan's
    update. A sampled transition's cluster is asked of the k-means at sampling time
    (``label_mode="predict"``, Algorithm 4.1's line 19 and the thesis' code); ``"stored"``
    keeps the label it entered the statistics with, lcer's default until 23 December 2026,
    which learns the ShadowHand tasks more slowly (docs/measured-figures.md).
    """

    def __init__(
        self,
        n_clusters: int,
        capacity: int,
        feature_dim: int,
        alpha: float,
        minibatch_backend: str,
        assign_backend: str,
        label_mode: str,
    ) -> None:
        self.n_clusters, self.alpha, self.label_mode = n_clusters, alpha, label_mode
        self.kmeans = make_minibatch_kmeans(minibatch_backend, n_clusters, assign_backend)
        self.labels = np.full(capacity, -1, dtype=np.int32)
        self.count = np.zeros(n_clusters, dtype=np.int64)
        self.mean = np.zeros((n_clusters, feature_dim), dtype=np.float64)
        self.m2 = np.zeros((n_clusters, feature_dim), dtype=np.float64)
        self.mean32 = np.zeros((n_clusters, feature_dim), dtype=np.float32)
        self.noise_scale = np.zeros((n_clusters, feature_dim), dtype=np.float32)

    @property
    def ready(self) -> bool:
        return self.kmeans.centers is not None

    @staticmethod
    def features(batch: Transitions) -> np.ndarray:
        """(s, a, r, s') rows, the components whose cluster mean and std are kept."""
        return np.concatenate(
            [batch.observations, batch.actions, batch.rewards[:, None], batch.next_observations],
            axis=1,
        ).astype(np.float64)

    def on_insert(self, view: StorageView, slots: np.ndarray) -> None:
        if self.ready:
            self.labels[slots] = nearest_center(view.z(slots), self.kmeans.centers, "numpy")[0]

    def update(self, view: StorageView, new_slots: np.ndarray) -> None:
        if not self.ready:
            if view.n_stored < self.n_clusters:
                return
            new_slots = np.arange(view.n_stored)  # first fit: everything stored so far
        labels = self.kmeans.partial_fit(view.z(new_slots), view.rng)
        self.labels[new_slots] = labels
        x = self.features(view.gather(new_slots))
        m = np.bincount(labels, minlength=self.n_clusters)
        hit = m > 0
        mean_b = np.zeros_like(self.mean)
        mean_b[hit] = cluster_sums(x, labels, self.n_clusters)[hit] / m[hit, None]
        m2_b = cluster_sums((x - mean_b[labels]) ** 2, labels, self.n_clusters)
        self.count, self.mean, self.m2 = merge_moments(
            self.count, self.mean, self.m2, m, mean_b, m2_b
        )
        n = self.count
        # float32 sampling tables: mean and alpha * sigma per cluster (Eq. 4.3)
        self.mean32 = self.mean.astype(np.float32)
        self.noise_scale = (self.alpha * np.sqrt(self.m2 / np.maximum(n, 1)[:, None])).astype(
            np.float32
        )

    def synthesize(self, view: StorageView, slots: np.ndarray) -> Transitions:
        sample = view.gather(slots)
        if self.label_mode == "predict":
            labels = self.kmeans.predict(view.z(slots))
        else:
            labels = self.labels.take(slots)
        has_stats = (labels >= 0) & (self.count.take(np.maximum(labels, 0)) > 0)
        labels = np.maximum(labels, 0)
        # Eq. 4.3: x_cc = mu + alpha * N(0, 1) * sigma, per component
        x_cc = standard_normal(view.rng, (len(labels), self.mean32.shape[1]))
        x_cc *= self.noise_scale.take(labels, axis=0)
        x_cc += self.mean32.take(labels, axis=0)
        d_obs, d_act = view.obs_dim, view.action_dim
        parts = np.split(x_cc, [d_obs, d_obs + d_act, d_obs + d_act + 1], axis=1)
        obs_cc, act_cc, rew_cc, next_cc = (np.ascontiguousarray(p) for p in parts)
        center = Transitions(obs_cc, act_cc, rew_cc[:, 0], next_cc)
        # Eq. 4.4: x = lam * x_cc + (1 - lam) * x_s; no partner without cluster stats
        lam = view.draw_lambda(len(slots))
        if not has_stats.all():
            lam = np.where(has_stats, lam, np.float32(0.0))
        out = mixup(sample, center, lam)
        actions = np.clip(out.actions, *view.action_bounds)
        return out._replace(actions=actions)


def _check(ok: bool, name: str, expected: str, value: object) -> None:
    if not ok:
        raise ValueError(f"{name} must be {expected}, got {value!r}")


def _is_int(value: object) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


@dataclasses.dataclass(frozen=True)
class RMOptions:
    """LCER-RM's own settings (see :class:`LCERReplayBuffer`); validated on creation."""

    max_fit_samples: int = 100_000
    kmeans_backend: str = DEFAULT_KMEANS_BACKEND
    kmeans_max_iter: int = 5
    relocate_fraction: float = 0.05

    def __post_init__(self) -> None:
        n, it = self.max_fit_samples, self.kmeans_max_iter
        _check(_is_int(n) and n >= 1, "max_fit_samples", "an integer >= 1", n)
        _check(_is_int(it) and it >= 1, "kmeans_max_iter", "an integer >= 1", it)
        backend = self.kmeans_backend
        _check(backend in KMEANS_BACKENDS, "kmeans_backend", f"one of {KMEANS_BACKENDS}", backend)
        f = self.relocate_fraction
        ok = isinstance(f, int | float | np.floating) and bool(np.isfinite(f)) and 0 <= f < 1
        _check(ok, "relocate_fraction", "a number in [0, 1)", f)


@dataclasses.dataclass(frozen=True)
class CCOptions:
    """LCER-CC's own settings (see :class:`LCERReplayBuffer`); validated on creation."""

    alpha: float = 0.01
    minibatch_backend: str = "sculley"
    label_mode: str = "predict"

    def __post_init__(self) -> None:
        a = self.alpha
        ok = isinstance(a, int | float | np.floating) and bool(np.isfinite(a)) and a >= 0
        _check(ok, "alpha", "a finite number >= 0", a)
        mb = self.minibatch_backend
        _check(mb in MINIBATCH_BACKENDS, "minibatch_backend", f"one of {MINIBATCH_BACKENDS}", mb)
        lm = self.label_mode
        _check(lm in LABEL_MODES, "label_mode", f"one of {LABEL_MODES}", lm)


# each variant's options; a keyword of the other variant is a ValueError that names it
VARIANT_OPTIONS: dict[str, type[RMOptions] | type[CCOptions]] = {"rm": RMOptions, "cc": CCOptions}


def variant_options(variant: str, given: dict[str, Any]) -> RMOptions | CCOptions:
    """The chosen variant's options from the keywords a caller set (``None``: default)."""
    if variant not in VARIANT_OPTIONS:
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
    own = VARIANT_OPTIONS[variant]
    fields = {f.name for f in dataclasses.fields(own)}
    for name, value in given.items():
        if value is not None and name not in fields:
            other = next(
                v
                for v, o in VARIANT_OPTIONS.items()
                if name in {f.name for f in dataclasses.fields(o)}
            )
            raise ValueError(
                f"{name} applies to variant={other!r} only, and variant={variant!r} was "
                f"chosen; leave {name} out"
            )
    return own(**{k: v for k, v in given.items() if v is not None and k in fields})


class LCERReplayBuffer(MixupReplayBuffer):
    """Local Cluster Experience Replay for SB3 and SBX off-policy agents.

    ``SAC(..., replay_buffer_class=LCERReplayBuffer, replay_buffer_kwargs=dict(variant="rm"))``

    :param variant: ``"rm"`` (LCER-RM: full k-means refit per update, interpolate two random
        members of the sample's cluster) or ``"cc"`` (LCER-CC: mini-batch k-means,
        interpolate towards the sample's noisy cluster mean).
    :param n_clusters: k, the number of clusters (thesis: 1000 locomotion, 50/100 robotics).
    :param alpha: LCER-CC's noise weight on the cluster std (Eq. 4.3).
    :param max_fit_samples: LCER-RM fits k-means on a uniform subsample of at most this many
        stored transitions, then labels all of them.
    :param kmeans_backend: LCER-RM's k-means: ``"lloyd"`` (ours), ``"faiss"``, ``"sklearn"``.
    :param kmeans_max_iter: iterations per LCER-RM refit, warm-started from the last centers
        (5: within 0.2% of a converged scikit-learn fit, ``benchmarks/clustering_backends.py``).
    :param relocate_fraction: LCER-RM: fraction of centers a warm refit first moves from where
        they explain the least error to poorly covered data (D^2 sampling), so that the
        clusters follow the policy's drifting state distribution; 0 disables it.
    :param minibatch_backend: LCER-CC's online k-means, ``"sculley"`` (default) or ``"sklearn"``.
    :param label_mode: LCER-CC: ``"predict"`` (default) the label per sample, or ``"stored"``
        the label a transition entered the statistics with.
    :param assign_backend: nearest-center search: ``"auto"`` (numpy matmul for small batches,
        faiss above 16 384 rows), ``"faiss"`` or ``"numpy"``.

    A keyword of the other variant (``variant="rm", alpha=0.5``) is a ``ValueError`` that
    names it; left out, each takes the default above. Until the first fit, and while fewer
    transitions than clusters are stored, ``sample`` is uniform, like SB3's
    ``ReplayBuffer``. See :class:`MixupReplayBuffer` for the rest.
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
        variant: str = "rm",
        n_clusters: int = 1000,
        alpha: float | None = None,
        max_fit_samples: int | None = None,
        update_every: int | None = None,
        termination_fn: str | TerminationFn | None = None,
        seed: int | None = None,
        z_observation_columns: np.ndarray | None = None,
        defer_first_fit: bool = True,
        nonfinite: str = "raise",
        kmeans_backend: str | None = None,
        kmeans_max_iter: int | None = None,
        relocate_fraction: float | None = None,
        minibatch_backend: str | None = None,
        label_mode: str | None = None,
        assign_backend: str = "auto",
        action_cost_weight: float = 0.0,
    ) -> None:
        options = variant_options(
            variant,
            {
                "alpha": alpha,
                "max_fit_samples": max_fit_samples,
                "kmeans_backend": kmeans_backend,
                "kmeans_max_iter": kmeans_max_iter,
                "relocate_fraction": relocate_fraction,
                "minibatch_backend": minibatch_backend,
                "label_mode": label_mode,
            },
        )
        _check(_is_int(n_clusters) and n_clusters >= 1, "n_clusters", "an integer >= 1", n_clusters)
        _check(
            assign_backend in ASSIGN_BACKENDS,
            "assign_backend",
            f"one of {ASSIGN_BACKENDS}",
            assign_backend,
        )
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
        self.variant, self.n_clusters, self.options = variant, int(n_clusters), options
        capacity = self.buffer_size * self.n_envs
        if self.n_clusters > capacity:
            warnings.warn(
                f"n_clusters={n_clusters} exceeds the buffer's capacity ({capacity} transitions):"
                " no cluster can be fitted and sampling stays uniform",
                stacklevel=2,
            )
        self.model: RandomMemberClusters | ClusterCenterStats
        if isinstance(options, RMOptions):
            self.alpha = CCOptions.alpha  # unused by RM; kept so that ``buffer.alpha`` reads
            self.model = RandomMemberClusters(
                self.n_clusters,
                capacity,
                options.kmeans_backend,
                options.kmeans_max_iter,
                options.max_fit_samples,
                assign_backend,
                options.relocate_fraction,
            )
        else:
            self.alpha = float(options.alpha)
            feature_dim = 2 * self.obs_dim + self.action_dim + 1
            self.model = ClusterCenterStats(
                self.n_clusters,
                capacity,
                feature_dim,
                self.alpha,
                options.minibatch_backend,
                assign_backend,
                options.label_mode,
            )

    @property
    def labels(self) -> np.ndarray:
        """Cluster label of every slot (``-1``: not labeled yet)."""
        return self.model.labels
