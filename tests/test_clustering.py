"""Running z-score, nearest-center search, k-means backends, mini-batch k-means, kNN."""

import numpy as np
import pytest
from sklearn.cluster import KMeans, MiniBatchKMeans

from lcer.clustering import (
    KMEANS_BACKENDS,
    RunningZScore,
    SculleyMiniBatchKMeans,
    inertia,
    knn_indices,
    make_kmeans,
    make_minibatch_kmeans,
    nearest_center,
)


def test_running_zscore_matches_whole_data(rng):
    data = rng.normal(loc=[1.0, -3.0, 10.0], scale=[0.5, 2.0, 7.0], size=(1000, 3))
    z = RunningZScore(3)
    for chunk in np.array_split(data, [1, 7, 300, 301, 850]):
        z.update(chunk)
    assert z.count == 1000
    np.testing.assert_allclose(z.mean, data.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(z.std, data.std(axis=0), rtol=1e-10)
    out = z.transform(data)
    np.testing.assert_allclose(out.mean(axis=0), 0, atol=1e-5)
    np.testing.assert_allclose(out.std(axis=0), 1, atol=1e-5)


def test_zscore_constant_dimension_gets_unit_std():
    z = RunningZScore(2)
    z.update(np.array([[1.0, 5.0], [2.0, 5.0]]))
    assert z.std[1] == 1.0


@pytest.mark.parametrize("backend", ["faiss", "numpy"])
def test_nearest_center_against_brute_force(backend, rng):
    x = rng.normal(size=(3000, 6)).astype(np.float32)
    c = rng.normal(size=(37, 6)).astype(np.float32)
    labels, dist = nearest_center(x, c, backend)
    full = ((x[:, None, :] - c[None]) ** 2).sum(-1)
    np.testing.assert_array_equal(labels, full.argmin(axis=1))
    np.testing.assert_allclose(dist, full.min(axis=1), rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("backend", KMEANS_BACKENDS)
def test_kmeans_backends_reach_sklearn_inertia(backend, rng):
    blobs = rng.normal(scale=10, size=(20, 5))
    x = (blobs[rng.integers(20, size=4000)] + rng.normal(size=(4000, 5))).astype(np.float32)
    reference = KMeans(20, n_init=1, random_state=0).fit(x).inertia_
    centers = make_kmeans(backend, 20, max_iter=50).fit(x, None, np.random.default_rng(0))
    assert centers.shape == (20, 5)
    assert inertia(x, centers) <= 1.05 * reference


@pytest.mark.parametrize("backend", KMEANS_BACKENDS)
def test_kmeans_warm_start_does_not_get_worse(backend, rng):
    x = rng.normal(size=(5000, 4)).astype(np.float32)
    init = x[:50].copy()
    before = inertia(x, init)
    after = inertia(x, make_kmeans(backend, 50, max_iter=5).fit(x, init, rng))
    assert after < before


def test_sculley_minibatch_equals_per_sample_algorithm(rng):
    """Vectorized batch update == Algorithm C.7's per-sample steps with cached assignments."""
    x = rng.normal(size=(600, 3)).astype(np.float32)
    model = SculleyMiniBatchKMeans(8, assign_backend="numpy")
    ref_centers, ref_counts = None, np.zeros(8)
    for batch in np.array_split(x, [200, 260, 420]):
        state_rng = np.random.default_rng(5)
        model.partial_fit(batch, state_rng)
        if ref_centers is None:
            ref_centers = batch[np.random.default_rng(5).choice(len(batch), 8, replace=False)]
            ref_centers = ref_centers.astype(np.float64)
        cached = ((batch[:, None] - ref_centers[None]) ** 2).sum(-1).argmin(axis=1)
        for row, cc in zip(batch, cached, strict=True):
            ref_counts[cc] += 1
            eta = 1.0 / ref_counts[cc]
            ref_centers[cc] = (1 - eta) * ref_centers[cc] + eta * row
    np.testing.assert_allclose(model.centers, ref_centers, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(model.counts, ref_counts)


def test_minibatch_first_batch_must_cover_clusters(rng):
    with pytest.raises(ValueError, match="n_clusters"):
        SculleyMiniBatchKMeans(10).partial_fit(rng.normal(size=(5, 2)), rng)


@pytest.mark.parametrize("backend", ["faiss", "sklearn"])
def test_knn_indices_exclude_self_and_match_brute_force(backend, rng):
    x = rng.normal(size=(500, 4)).astype(np.float32)
    idx = knn_indices(x, 7, backend)
    assert idx.shape == (500, 7)
    assert not (idx == np.arange(500)[:, None]).any()
    d = ((x[:, None] - x[None]) ** 2).sum(-1)
    np.fill_diagonal(d, np.inf)
    expected = np.sort(np.argsort(d, axis=1)[:, :7], axis=1)
    np.testing.assert_array_equal(np.sort(idx, axis=1), expected)


def test_bad_backend_names_raise():
    with pytest.raises(ValueError, match="kmeans_backend"):
        make_kmeans("gpu", 3)
    with pytest.raises(ValueError, match="knn_backend"):
        knn_indices(np.zeros((4, 2)), 2, "annoy")
    with pytest.raises(ValueError, match="assign_backend"):
        nearest_center(np.zeros((4, 2)), np.zeros((2, 2)), "cuda")


def test_relocate_weakest_moves_lowest_error_centers_onto_data(rng):
    from lcer.clustering import relocate_weakest

    x = rng.normal(size=(2000, 3)).astype(np.float32)
    centers = x[:50].copy()
    labels, dist = nearest_center(x, centers)
    moved = relocate_weakest(x, centers, labels, dist, 0.1, rng)
    changed = np.flatnonzero((moved != centers).any(axis=1))
    sse = np.bincount(labels, weights=dist, minlength=50)
    assert set(changed) <= set(np.argsort(sse)[:5]) and len(changed) >= 4
    on_data = (np.abs(moved[changed][:, None] - x[None]).max(-1) == 0).any(axis=1)
    assert on_data.all()
    assert relocate_weakest(x, centers, labels, dist, 0.0, rng) is centers


def test_warm_lloyd_with_relocation_follows_drifting_data(rng):
    """Centers fitted on region A; most data now lies in a far region B."""
    a = rng.normal(size=(500, 2)).astype(np.float32)
    b = (rng.normal(size=(4000, 2)) + 30).astype(np.float32)
    init = make_kmeans("lloyd", 20).fit(a, None, rng)
    x = np.concatenate([a, b])
    plain = make_kmeans("lloyd", 20, max_iter=5).fit(x, init, np.random.default_rng(0))
    moved = make_kmeans("lloyd", 20, max_iter=5, relocate_fraction=0.2).fit(
        x, init, np.random.default_rng(0)
    )
    assert inertia(x, moved) < 0.5 * inertia(x, plain)


def test_sklearns_minibatch_kmeans_fits_at_one_openmp_thread_to_the_same_centers():
    from sklearn.utils._openmp_helpers import _openmp_effective_n_threads

    rng = np.random.default_rng(0)
    batches = [rng.normal(size=(n, 6)).astype(np.float32) for n in (200, 50, 50, 50)]
    ours = make_minibatch_kmeans("sklearn", 8)
    threads = []
    for batch in batches:
        ours.partial_fit(batch, np.random.default_rng(1))
        if not threads:  # the model exists after the first batch: watch its later fits
            fit = ours.model.partial_fit

            def watched(x, fit=fit):
                threads.append(_openmp_effective_n_threads())
                return fit(x)

            ours.model.partial_fit = watched
    assert threads == [1, 1, 1]
    plain = MiniBatchKMeans(8, n_init=1, random_state=ours.model.random_state)
    for batch in batches:  # at the machine's own thread count
        plain.partial_fit(batch)
    np.testing.assert_array_equal(ours.centers, plain.cluster_centers_)
