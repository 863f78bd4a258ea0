"""The shared interpolation step and the fast Gaussian noise."""

import numpy as np
from scipy import stats

from lcer.buffers.mixup import Transitions, mixup, standard_normal


def _batch(rng, n=500):
    return Transitions(
        rng.normal(size=(n, 4)),
        rng.uniform(-1, 1, size=(n, 2)).astype(np.float32),
        rng.normal(size=n).astype(np.float32),
        rng.normal(size=(n, 4)),
    )


def test_mixup_interpolates_components_and_state_delta(rng):
    a, b = _batch(rng), _batch(rng)
    lam = rng.random(500).astype(np.float32)
    out = mixup(a, b, lam)
    lam64 = lam.astype(np.float64)[:, None]
    np.testing.assert_allclose(
        out.observations, lam64 * b.observations + (1 - lam64) * a.observations
    )
    np.testing.assert_allclose(out.actions, lam64 * b.actions + (1 - lam64) * a.actions, rtol=1e-5)
    np.testing.assert_allclose(out.rewards, lam * b.rewards + (1 - lam) * a.rewards, rtol=1e-5)
    delta_a = a.next_observations - a.observations
    delta_b = b.next_observations - b.observations
    expected_delta = delta_a + lam64 * (delta_b - delta_a)
    np.testing.assert_allclose(out.next_observations - out.observations, expected_delta, atol=1e-12)


def test_mixup_with_itself_is_bit_exact(rng):
    a = _batch(rng)
    out = mixup(a, a, rng.random(500))
    for x, y in zip(out, a, strict=True):
        np.testing.assert_array_equal(x, y)


def test_mixup_endpoints(rng):
    a, b = _batch(rng), _batch(rng)
    np.testing.assert_array_equal(mixup(a, b, np.zeros(500)).observations, a.observations)
    np.testing.assert_allclose(mixup(a, b, np.ones(500)).next_observations, b.next_observations)


def test_standard_normal_is_standard_normal():
    z = standard_normal(np.random.default_rng(0), (5000, 13)).ravel()
    assert z.dtype == np.float32 and z.shape == (65_000,)
    assert abs(z.mean()) < 0.02 and abs(z.std() - 1) < 0.02
    assert abs(stats.kurtosis(z, fisher=False) - 3) < 0.1
    assert stats.kstest(z, "norm").pvalue > 1e-3
    # odd sizes and independence of the two halves
    w = standard_normal(np.random.default_rng(1), (7,))
    assert w.shape == (7,)
    half = len(z) // 2
    assert abs(np.corrcoef(z[:half], z[half : 2 * half])[0, 1]) < 0.02
