"""Clustering and neighbourhoods in the standardized state-action space ("z-space").

One small interface: :class:`RunningZScore` standardizes, :func:`nearest_center` labels,
:func:`make_kmeans` returns a full k-means backend (``fit(x, init) -> centers``) used by
LCER-RM's refits, :func:`make_minibatch_kmeans` an online one (``partial_fit(x) -> labels``)
used by LCER-CC, and :func:`knn_indices` the neighbourhoods of NMER. Arrays are float32 rows.
"""

from __future__ import annotations

import contextlib
import functools
from typing import Protocol

import faiss
import numpy as np
import scipy.sparse as sp
from sklearn.cluster import KMeans, MiniBatchKMeans, kmeans_plusplus
from sklearn.neighbors import NearestNeighbors
from threadpoolctl import ThreadpoolController

from lcer.options import KMEANS_BACKENDS, MINIBATCH_BACKENDS
from lcer.seeding import child_seed

KNN_BACKENDS = ("faiss", "sklearn")
ASSIGN_BACKENDS = ("auto", "faiss", "numpy")
# below this many query rows numpy's matmul beats faiss' search (benchmarks/refit_scale.py)
_AUTO_FAISS_MIN_ROWS = 16_384
# distance matrices are computed in row chunks of about this many float32 entries
_CHUNK_ENTRIES = 1 << 22


def merge_moments(
    count: np.ndarray | np.integer,
    mean: np.ndarray,
    m2: np.ndarray,
    n_b: np.ndarray | np.integer,
    mean_b: np.ndarray,
    m2_b: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Chan et al.'s parallel merge of running (count, mean, M2) with a batch's.

    Vectorized over a leading axis: ``count`` and ``n_b`` are scalars (one stream, the
    z-score) or one per row of ``mean`` (LCER-CC's clusters); a row whose batch is empty
    keeps its statistics. SB3's ``RunningMeanStd`` merges one stream only.
    """
    n = count + n_b
    hit = n_b > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        w_new = np.where(hit, n_b / np.maximum(n, 1), 0.0)
        w_cross = np.where(hit, count * n_b / np.maximum(n, 1), 0.0)
    if np.ndim(w_new):
        w_new, w_cross = w_new[:, None], w_cross[:, None]
    delta = mean_b - mean
    return n, mean + delta * w_new, m2 + (m2_b + delta**2 * w_cross)


class RunningZScore:
    """Running mean and std, merged batch by batch (Chan et al.'s parallel update).

    A cluster update feeds only the transitions added since the last one, so the statistics
    never need a pass over the whole buffer. Dimensions with zero variance get std 1.
    """

    def __init__(self, dim: int, eps: float = 1e-8) -> None:
        self.count = 0
        self.mean = np.zeros(dim, dtype=np.float64)
        self.m2 = np.zeros(dim, dtype=np.float64)
        self.eps = eps

    def update(self, x: np.ndarray) -> None:
        n_b = len(x)
        if n_b == 0:
            return
        x = np.asarray(x, dtype=np.float64).reshape(n_b, -1)
        mean_b = x.mean(axis=0)
        m2_b = ((x - mean_b) ** 2).sum(axis=0)
        count, self.mean, self.m2 = merge_moments(
            np.int64(self.count), self.mean, self.m2, np.int64(n_b), mean_b, m2_b
        )
        self.count = int(count)

    @property
    def std(self) -> np.ndarray:
        if self.count == 0:
            return np.ones_like(self.mean)
        std = np.sqrt(self.m2 / self.count)
        return np.where(std > self.eps, std, 1.0)

    def transform(self, x: np.ndarray) -> np.ndarray:
        return ((x - self.mean) / self.std).astype(np.float32)


def _as_rows(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.float32)


def _nearest_numpy(x: np.ndarray, centers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Chunked ``|x|^2 - 2 x.c + |c|^2`` with a matmul; returns labels and squared distances."""
    c_sq = (centers * centers).sum(axis=1)
    chunk = max(1, _CHUNK_ENTRIES // max(1, len(centers)))
    labels = np.empty(len(x), dtype=np.int64)
    dist = np.empty(len(x), dtype=np.float32)
    for start in range(0, len(x), chunk):
        xs = x[start : start + chunk]
        d = xs @ centers.T
        d *= -2.0
        d += c_sq
        lab = d.argmin(axis=1)
        labels[start : start + chunk] = lab
        dist[start : start + chunk] = d[np.arange(len(xs)), lab] + (xs * xs).sum(axis=1)
    return labels, np.maximum(dist, 0.0)


def _nearest_faiss(x: np.ndarray, centers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    index = faiss.IndexFlatL2(centers.shape[1])
    index.add(centers)
    dist, idx = index.search(x, 1)
    return idx[:, 0].astype(np.int64), dist[:, 0]


def nearest_center(
    x: np.ndarray, centers: np.ndarray, backend: str = "auto"
) -> tuple[np.ndarray, np.ndarray]:
    """Label of the nearest center for each row of ``x`` and its squared distance.

    ``"auto"`` takes numpy for fewer than 16 384 rows and faiss above (measured crossover).
    """
    x, centers = _as_rows(x), _as_rows(centers)
    if len(x) == 0:
        return np.empty(0, dtype=np.int64), np.empty(0, dtype=np.float32)
    if backend == "auto":
        backend = "faiss" if len(x) >= _AUTO_FAISS_MIN_ROWS else "numpy"
    if backend == "faiss":
        return _nearest_faiss(x, centers)
    if backend == "numpy":
        return _nearest_numpy(x, centers)
    raise ValueError(f"assign_backend must be one of {ASSIGN_BACKENDS}, got {backend!r}")


def inertia(x: np.ndarray, centers: np.ndarray) -> float:
    """Sum of squared distances to the nearest center (the k-means objective)."""
    return float(nearest_center(x, centers)[1].astype(np.float64).sum())


def cluster_sums(x: np.ndarray, labels: np.ndarray, n_clusters: int) -> np.ndarray:
    """Per-cluster sums of the rows of ``x`` (one sparse one-hot product, O(n d))."""
    one_hot = sp.csr_matrix(
        (np.ones(len(labels), dtype=x.dtype), (labels, np.arange(len(labels)))),
        shape=(n_clusters, len(labels)),
    )
    return np.asarray(one_hot @ x)


def initial_centers(x: np.ndarray, n_clusters: int, rng: np.random.Generator) -> np.ndarray:
    """Greedy k-means++ seeding (scikit-learn's) on a subsample of 20 points per cluster.

    Used once, for the cold first fit; later refits are warm-started, so the seeding decides
    the local minimum a run stays in (``benchmarks/clustering_backends.py``).
    """
    n_seed = min(len(x), 20 * n_clusters)
    sub = x[rng.choice(len(x), size=n_seed, replace=False)] if n_seed < len(x) else x
    centers, _ = kmeans_plusplus(sub, n_clusters, random_state=child_seed(rng))
    return _as_rows(centers)


def relocate_weakest(
    x: np.ndarray,
    centers: np.ndarray,
    labels: np.ndarray,
    dist: np.ndarray,
    fraction: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """Move the ``fraction`` of centers that explain the least error to data points drawn with
    probability proportional to their squared distance (k-means++'s D^2 rule).

    Lloyd iterations only move centers locally, so warm-started refits cannot follow data
    that drifts into regions the centers never covered (a learning policy's states do);
    on a replayed Hopper-v5 stream, 5% per refit brings the warm refits from 21-39% above a
    converged fit to within about 1% (``benchmarks/clustering_backends.py``).
    """
    n_move = int(fraction * len(centers))
    if n_move == 0 or np.count_nonzero(dist) < n_move:
        return centers
    sse = np.bincount(labels, weights=dist, minlength=len(centers))
    weakest = np.argpartition(sse, n_move)[:n_move]
    p = dist.astype(np.float64)
    p /= p.sum()
    centers = centers.copy()
    centers[weakest] = x[rng.choice(len(x), size=n_move, replace=False, p=p)]
    return centers


class KMeansBackend(Protocol):
    """Full k-means: returns the centers fitted to ``x``, warm-started from ``init``.

    After ``fit``, ``labels_`` holds the nearest-center labels of ``x`` for the returned
    centers when the backend has them for free, else ``None``.
    """

    labels_: np.ndarray | None

    def fit(
        self, x: np.ndarray, init: np.ndarray | None, rng: np.random.Generator
    ) -> np.ndarray: ...


class LloydKMeans:
    """Warm-started Lloyd iterations: nearest centers, then per-cluster means (sparse sums).

    With ``relocate_fraction`` a warm start first moves its weakest centers
    (:func:`relocate_weakest`).

    The nearest-center step is :func:`nearest_center` (chunked numpy matmul or faiss search).
    Stops when the squared center shift falls below ``tol`` times the mean feature variance
    (scikit-learn's convention) or after ``max_iter`` iterations: a warm start from nearly
    converged centers costs one or two passes. Every pass assigns against the current
    centers, so ``labels_`` are exact for the returned centers. Empty clusters move to the
    points farthest from their centers.
    """

    def __init__(
        self,
        n_clusters: int,
        max_iter: int = 20,
        tol: float = 1e-4,
        assign_backend: str = "auto",
        relocate_fraction: float = 0.0,
    ) -> None:
        self.n_clusters, self.max_iter, self.tol = n_clusters, max_iter, tol
        self.assign_backend = assign_backend
        self.relocate_fraction = relocate_fraction
        self.n_iter = 0
        self.labels_: np.ndarray | None = None

    def fit(self, x: np.ndarray, init: np.ndarray | None, rng: np.random.Generator) -> np.ndarray:
        x = _as_rows(x)
        if init is None:
            init = initial_centers(x, self.n_clusters, rng)
        centers = _as_rows(init).copy()
        tol = self.tol * float(x.var(axis=0).mean())
        labels, dist = nearest_center(x, centers, self.assign_backend)
        if self.relocate_fraction:
            centers = relocate_weakest(x, centers, labels, dist, self.relocate_fraction, rng)
            labels, dist = nearest_center(x, centers, self.assign_backend)
        self.n_iter = 0
        while self.n_iter < self.max_iter:
            self.n_iter += 1
            counts = np.bincount(labels, minlength=self.n_clusters)
            new = cluster_sums(x, labels, self.n_clusters)
            filled = counts > 0
            new[filled] /= counts[filled, None]
            empty = np.flatnonzero(~filled)
            if len(empty):
                far = np.argpartition(dist, -len(empty))[-len(empty) :]
                new[empty] = x[far]
            new = new.astype(np.float32)
            shift = float(((new - centers) ** 2).sum())
            centers = new
            labels, dist = nearest_center(x, centers, self.assign_backend)
            if shift <= tol and not len(empty):
                break
        self.labels_ = labels
        return centers


class FaissKMeans:
    """faiss' k-means (``niter`` fixed iterations, no sub-sampling), warm-started."""

    labels_: np.ndarray | None = None

    def __init__(self, n_clusters: int, max_iter: int = 20) -> None:
        self.n_clusters, self.max_iter = n_clusters, max_iter

    def fit(self, x: np.ndarray, init: np.ndarray | None, rng: np.random.Generator) -> np.ndarray:
        x = _as_rows(x)
        init = _as_rows(init) if init is not None else initial_centers(x, self.n_clusters, rng)
        km = faiss.Kmeans(
            x.shape[1],
            self.n_clusters,
            niter=self.max_iter,
            seed=child_seed(rng),
            max_points_per_centroid=len(x) // self.n_clusters + 1,
            min_points_per_centroid=1,
            verbose=False,
        )
        km.train(x, init_centroids=init)
        if km.centroids is None:
            raise RuntimeError("faiss k-means returned no centroids")
        return _as_rows(km.centroids)


class SklearnKMeans:
    """scikit-learn's ``KMeans`` (Lloyd, one init), warm-started from the previous centers."""

    def __init__(self, n_clusters: int, max_iter: int = 20, tol: float = 1e-4) -> None:
        self.n_clusters, self.max_iter, self.tol = n_clusters, max_iter, tol
        self.labels_: np.ndarray | None = None

    def fit(self, x: np.ndarray, init: np.ndarray | None, rng: np.random.Generator) -> np.ndarray:
        x = _as_rows(x)
        km = KMeans(
            self.n_clusters,
            init=_as_rows(init) if init is not None else "k-means++",
            n_init=1,
            max_iter=self.max_iter,
            tol=self.tol,
            random_state=child_seed(rng),
        )
        km.fit(x)
        self.labels_ = km.labels_.astype(np.int64)
        return _as_rows(km.cluster_centers_)


def make_kmeans(
    backend: str,
    n_clusters: int,
    max_iter: int = 20,
    tol: float = 1e-4,
    assign_backend: str = "auto",
    relocate_fraction: float = 0.0,
) -> KMeansBackend:
    """A :class:`KMeansBackend` by name: ``"lloyd"`` (ours; its nearest-center step uses
    ``assign_backend``), ``"faiss"`` (faiss' k-means, fixed iterations) or ``"sklearn"``.

    ``relocate_fraction`` (warm starts only) is built into ours; the others get it as an
    extra nearest-center pass before their fit.
    """
    if backend == "lloyd":
        return LloydKMeans(
            n_clusters,
            max_iter,
            tol,
            assign_backend=assign_backend,
            relocate_fraction=relocate_fraction,
        )
    inner = _make_library_kmeans(backend, n_clusters, max_iter, tol)
    if relocate_fraction:
        return _RelocatingKMeans(inner, relocate_fraction, assign_backend)
    return inner


class _RelocatingKMeans:
    """A library k-means whose warm starts first move the weakest centers."""

    labels_: np.ndarray | None = None  # the inner fit's, after each fit

    def __init__(self, inner: KMeansBackend, fraction: float, assign_backend: str) -> None:
        self.inner, self.fraction, self.assign_backend = inner, fraction, assign_backend

    def fit(self, x: np.ndarray, init: np.ndarray | None, rng: np.random.Generator) -> np.ndarray:
        if init is not None:
            x, init = _as_rows(x), _as_rows(init)
            labels, dist = nearest_center(x, init, self.assign_backend)
            init = relocate_weakest(x, init, labels, dist, self.fraction, rng)
        centers = self.inner.fit(x, init, rng)
        self.labels_ = self.inner.labels_
        return centers


def _make_library_kmeans(
    backend: str, n_clusters: int, max_iter: int, tol: float
) -> FaissKMeans | SklearnKMeans:
    if backend == "faiss":
        return FaissKMeans(n_clusters, max_iter=max_iter)
    if backend == "sklearn":
        return SklearnKMeans(n_clusters, max_iter=max_iter, tol=tol)
    raise ValueError(f"kmeans_backend must be one of {KMEANS_BACKENDS}, got {backend!r}")


class _OnlineKMeans:
    """What both online k-means share: the first-batch check and nearest-center labels."""

    n_clusters: int
    assign_backend: str
    centers: np.ndarray | None

    def _check_first_batch(self, x: np.ndarray) -> None:
        if len(x) < self.n_clusters:
            raise ValueError(
                f"the first mini-batch needs at least n_clusters={self.n_clusters} rows, "
                f"got {len(x)}"
            )

    def predict(self, x: np.ndarray) -> np.ndarray:
        if self.centers is None:
            raise ValueError("predict: the mini-batch k-means has not seen a batch yet")
        return nearest_center(x, self.centers, self.assign_backend)[0]


class SculleyMiniBatchKMeans(_OnlineKMeans):
    """Mini-batch k-means of Sculley (thesis Algorithm C.7), one batch per cluster update.

    Centers start at randomly picked rows of the first batch with zero counts. For a batch,
    the nearest centers are cached first, then every center takes the per-sample steps
    ``c <- (1 - 1/v) c + x / v``; with cached assignments those steps collapse exactly to
    ``c <- (v_old c + sum x) / (v_old + m)``, which is what this vectorized version computes.
    """

    def __init__(self, n_clusters: int, assign_backend: str = "auto") -> None:
        self.n_clusters = n_clusters
        self.assign_backend = assign_backend
        self.centers: np.ndarray | None = None
        self.counts = np.zeros(n_clusters, dtype=np.int64)

    def partial_fit(self, x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        x = _as_rows(x)
        if self.centers is None:
            self._check_first_batch(x)
            self.centers = x[rng.choice(len(x), size=self.n_clusters, replace=False)].copy()
        labels, _ = nearest_center(x, self.centers, self.assign_backend)
        m = np.bincount(labels, minlength=self.n_clusters)
        hit = m > 0
        v = self.counts + m
        sums = cluster_sums(x, labels, self.n_clusters)
        old = self.centers.astype(np.float64) * self.counts[:, None]
        self.centers[hit] = ((old[hit] + sums[hit]) / v[hit, None]).astype(np.float32)
        self.counts = v
        return labels


class SklearnMiniBatchKMeans(_OnlineKMeans):
    """scikit-learn's ``MiniBatchKMeans.partial_fit`` (the thesis' LCER-CC implementation),
    at one OpenMP thread.

    The model takes its thread count at its first ``partial_fit`` and keeps it. At two
    threads, a ShadowHand-sized update (250 rows, 50 clusters) followed by numpy's
    two-thread OpenBLAS cost 10 ms instead of 2 ms on a 2-core machine, the threads of
    either library waiting on the other's (``benchmarks/sklearn_blas_threads.py``), and
    HER+LCER-CC's update on FetchReach beside three other runs 34.5 ms instead of 6.2 ms
    (alone, 5.6 and 6.0 ms). The same centers come out at one thread: the runs' evaluations
    were equal to the digit.
    """

    def __init__(self, n_clusters: int, assign_backend: str = "auto") -> None:
        self.n_clusters = n_clusters
        self.assign_backend = assign_backend
        self.model: MiniBatchKMeans | None = None

    @property  # read from the model; an attribute would break pickles of older runs
    def centers(self) -> np.ndarray | None:  # type: ignore[override]
        return None if self.model is None else _as_rows(self.model.cluster_centers_)

    def partial_fit(self, x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        x = _as_rows(x)
        if self.model is None:
            self._check_first_batch(x)
            self.model = MiniBatchKMeans(self.n_clusters, n_init=1, random_state=child_seed(rng))
        with _one_openmp_thread():  # see the class docstring
            self.model.partial_fit(x)
        return self.predict(x)


@functools.cache
def _thread_pools() -> ThreadpoolController:
    """The process' thread pools, found once (scikit-learn's OpenMP is loaded by then)."""
    return ThreadpoolController()


def _one_openmp_thread() -> contextlib.AbstractContextManager:
    """OpenMP at one thread for a fit of a few hundred rows (see SklearnMiniBatchKMeans)."""
    return _thread_pools().limit(limits=1, user_api="openmp")


def make_minibatch_kmeans(backend: str, n_clusters: int, assign_backend: str = "auto"):
    """An online k-means by name: ``"sculley"`` (ours, vectorized) or ``"sklearn"``."""
    classes = {"sculley": SculleyMiniBatchKMeans, "sklearn": SklearnMiniBatchKMeans}
    if backend not in classes:
        raise ValueError(f"minibatch_backend must be one of {MINIBATCH_BACKENDS}, got {backend!r}")
    return classes[backend](n_clusters, assign_backend=assign_backend)


def knn_indices(x: np.ndarray, n_neighbors: int, backend: str = "faiss") -> np.ndarray:
    """The ``n_neighbors`` nearest other rows of every row of ``x`` (exact L2), ``(n, k)``.

    The row itself is excluded; when duplicates push it out of the first ``k + 1`` results
    the farthest of them is dropped instead.
    """
    x = _as_rows(x)
    n = len(x)
    k = min(n_neighbors + 1, n)
    if backend == "faiss":
        index = faiss.IndexFlatL2(x.shape[1])
        index.add(x)
        _, idx = index.search(x, k)
    elif backend == "sklearn":
        idx = NearestNeighbors(n_neighbors=k).fit(x).kneighbors(x, return_distance=False)
    else:
        raise ValueError(f"knn_backend must be one of {KNN_BACKENDS}, got {backend!r}")
    is_self = idx == np.arange(n)[:, None]
    # move the self-match (or, if absent, the last column) to the end, then drop it
    drop = np.where(is_self.any(axis=1), is_self.argmax(axis=1), k - 1)
    keep = np.ones_like(idx, dtype=bool)
    keep[np.arange(n), drop] = False
    return idx[keep].reshape(n, k - 1).astype(np.int64)
