"""NMER: samples on the segment to a z-space neighbour, Beta-distributed weights, staleness."""

import numpy as np
import pytest
from conftest import (
    as_numpy,
    fill,
    first_coordinate_positive,
    make,
    on_segment,
    sample_features,
    stored_features,
)

from lcer import NMERReplayBuffer


def _brute_force_neighbours(buf, k):
    z = buf.z(np.arange(buf.n_stored)).astype(np.float64)
    d = ((z[:, None] - z[None]) ** 2).sum(-1)
    np.fill_diagonal(d, np.inf)
    return np.argsort(d, axis=1)[:, :k]


def _recover(buf, x, k):
    """For each sample: (lam, residual) of the best (sample, neighbour) segment."""
    feats = stored_features(buf, np.arange(buf.n_stored))
    nbrs = _brute_force_neighbours(buf, k)
    neighbour_rows = feats[nbrs]  # (n, k, D)
    lams, resids = [], []
    for row in x:
        # x = lam * x_s + (1 - lam) x_n  =>  x = x_n + lam (x_s - x_n)
        lam, r = on_segment(row[None, None], neighbour_rows, feats[:, None, :])
        best = np.unravel_index(
            np.argmin(np.where((lam > -1e-6) & (lam < 1 + 1e-6), r, np.inf)), r.shape
        )
        lams.append(lam[best])
        resids.append(r[best])
    return np.array(lams), np.array(resids)


def test_samples_lie_between_a_transition_and_one_of_its_neighbours():
    buf = make(NMERReplayBuffer, n_neighbors=5, buffer_size=200)
    fill(buf, 200, episode_len=50)
    assert buf.ready
    _, resid = _recover(buf, sample_features(buf.sample(300)), 5)
    assert resid.max() < 1e-4


@pytest.mark.parametrize("alpha", [0.4, 2.0])
def test_mixup_weight_follows_beta(alpha):
    buf = make(NMERReplayBuffer, n_neighbors=3, mixup_alpha=alpha, buffer_size=150, seed=4)
    fill(buf, 150, episode_len=50, n_blobs=2)
    lam, resid = _recover(buf, sample_features(buf.sample(1500)), 3)
    lam = lam[resid < 1e-5]
    assert len(lam) > 1000
    expected_var = 1.0 / (4 * (2 * alpha + 1))
    assert abs(lam.mean() - 0.5) < 0.04
    assert abs(lam.var() - expected_var) < 0.25 * expected_var


def test_terminal_flags_recomputed():
    buf = make(NMERReplayBuffer, n_neighbors=4)
    fill(buf, 200, episode_len=20, truncate=True)
    obs, act, _, nxt, dones = as_numpy(buf.sample(2000))
    np.testing.assert_array_equal(dones.astype(bool), first_coordinate_positive(obs, act, nxt))


def test_transitions_since_last_update_are_returned_unchanged():
    buf = make(NMERReplayBuffer, n_neighbors=4, buffer_size=100)
    fill(buf, 100, episode_len=100)  # one update over a full buffer
    fill(buf, 100, episode_len=1000, seed=5)  # overwrite everything, no update
    assert not buf.indexed.any()
    feats = stored_features(buf, np.arange(buf.n_stored))
    x = sample_features(buf.sample(300))
    d = np.abs(x[:, None] - feats[None]).max(-1).min(1)
    assert d.max() < 1e-9


def test_same_seed_same_samples():
    a, b = make(NMERReplayBuffer, seed=1), make(NMERReplayBuffer, seed=1)
    for buf in (a, b):
        fill(buf, 120, episode_len=30)
    np.testing.assert_array_equal(sample_features(a.sample(128)), sample_features(b.sample(128)))


@pytest.mark.parametrize(
    "kwargs,name",
    [
        ({"n_neighbors": 0}, "n_neighbors"),
        ({"mixup_alpha": 0.0}, "mixup_alpha"),
        ({"knn_backend": "annoy"}, "knn_backend"),
    ],
)
def test_bad_arguments(kwargs, name):
    with pytest.raises(ValueError, match=name):
        make(NMERReplayBuffer, **kwargs)


def test_sklearn_backend_matches_faiss():
    a = make(NMERReplayBuffer, knn_backend="faiss", seed=2)
    b = make(NMERReplayBuffer, knn_backend="sklearn", seed=2)
    for buf in (a, b):
        fill(buf, 120, episode_len=40)
    np.testing.assert_array_equal(np.sort(a.neighbors[:120], 1), np.sort(b.neighbors[:120], 1))
