"""LCER-RM and LCER-CC: what their samples are, label bookkeeping, fallbacks, errors."""

import os
import warnings

import numpy as np
import pytest
from conftest import (
    ACT_SPACE,
    OBS_SPACE,
    as_numpy,
    fill,
    first_coordinate_positive,
    make,
    on_segment,
    sample_features,
    stored_features,
)
from gymnasium import spaces

from lcer import LCERReplayBuffer
from lcer.clustering import nearest_center


def _members_by_cluster(buf):
    n = buf.n_stored
    labels = buf.labels[:n]
    return {c: np.flatnonzero(labels == c) for c in np.unique(labels)}


def test_rm_samples_lie_between_two_members_of_one_cluster():
    buf = make(LCERReplayBuffer, variant="rm", n_clusters=6, buffer_size=300)
    fill(buf, 240, episode_len=40)
    assert buf.ready
    feats = stored_features(buf, np.arange(buf.n_stored))
    x = sample_features(buf.sample(300))
    groups = _members_by_cluster(buf)
    for row in x:
        best = np.inf
        for members in groups.values():
            m = feats[members]
            a = np.repeat(m, len(m), axis=0)
            b = np.tile(m, (len(m), 1))
            lam, resid = on_segment(row[None], a, b)
            ok = (lam >= -1e-6) & (lam <= 1 + 1e-6)
            if ok.any():
                best = min(best, resid[ok].min())
        assert best < 1e-4, "sample is not on a segment inside one cluster"


def test_rm_partners_come_from_the_samples_cluster(rng):
    buf = make(LCERReplayBuffer, variant="rm", n_clusters=5, buffer_size=200)
    fill(buf, 200, episode_len=50)
    labels = rng.integers(0, 5, size=4000)
    drawn = buf.model.draw_members(labels, np.zeros(4000, dtype=np.int64), buf.rng)
    np.testing.assert_array_equal(buf.labels[drawn], labels)
    # uniform over the cluster's members: every member is drawn, none far more than others
    for c in range(5):
        members = np.flatnonzero(buf.labels[: buf.n_stored] == c)
        hits = np.isin(members, drawn[labels == c])
        assert hits.mean() > 0.9


def test_rm_labels_consistent_after_wraparound_and_refit():
    buf = make(LCERReplayBuffer, variant="rm", n_clusters=4, buffer_size=100)
    fill(buf, 330, episode_len=30)  # wraps three times; the last refit ends row 330
    assert buf.full and buf.pos == 30
    z = buf.z(np.arange(buf.n_stored))
    expected, _ = nearest_center(z, buf.model.centers)
    np.testing.assert_array_equal(buf.labels, expected)
    # rows written after the refit get their nearest center's label on insert
    fill(buf, 10, episode_len=1000, seed=9)
    new = np.arange(30, 40)
    recent = nearest_center(buf.z(new), buf.model.centers)[0]
    np.testing.assert_array_equal(buf.labels[new], recent)
    assert buf.model.stale[new].all()
    # partners are current members: never a stale (overwritten) slot of the refit grouping
    labels = np.repeat(np.arange(4), 500)
    drawn = buf.model.draw_members(labels, np.zeros(2000, dtype=np.int64), buf.rng)
    np.testing.assert_array_equal(buf.labels[drawn], labels)


def test_rm_singleton_cluster_returns_its_transition_unchanged():
    buf = make(
        LCERReplayBuffer, variant="rm", n_clusters=2, buffer_size=100, kmeans_backend="lloyd"
    )
    fill(buf, 60, episode_len=1000, n_blobs=1)
    outlier = np.array([[80.0, 80.0, 80.0]])
    buf.add(
        outlier,
        outlier + 0.05,
        np.full((1, 2), 0.5, np.float32),
        np.array([7.0]),
        np.array([True]),
        [{}],
    )
    slot = buf.n_stored - 1
    assert np.sum(buf.labels[: buf.n_stored] == buf.labels[slot]) == 1
    obs, act, rew, nxt, _ = as_numpy(buf.sample(4000))
    far = obs[:, 0] > 40
    assert far.sum() > 20
    np.testing.assert_array_equal(obs[far], np.repeat(outlier, far.sum(), axis=0))
    np.testing.assert_array_equal(nxt[far], np.repeat(outlier + 0.05, far.sum(), axis=0))
    np.testing.assert_array_equal(rew[far], 7.0)
    np.testing.assert_allclose(act[far], 0.5)


@pytest.mark.parametrize("label_mode", ["predict", "stored"])
def test_cc_samples_lie_between_sample_and_cluster_mean_without_noise(label_mode):
    buf = make(
        LCERReplayBuffer,
        variant="cc",
        n_clusters=5,
        alpha=0.0,
        buffer_size=300,
        label_mode=label_mode,
    )
    fill(buf, 100, episode_len=100)  # one update: stats over everything stored
    feats = stored_features(buf, np.arange(buf.n_stored))
    labels = buf.labels[: buf.n_stored]  # the labels the statistics were gathered with
    means = {c: feats[labels == c].mean(axis=0) for c in np.unique(labels)}
    np.testing.assert_allclose(
        np.stack([means[c] for c in sorted(means)]), buf.model.mean[sorted(means)], rtol=1e-9
    )
    # the cluster a sample is moved towards: its stored label, or the k-means' answer now
    # (the update moved the centers after labelling its batch, so some answers differ)
    partner = labels
    if label_mode == "predict":
        partner = buf.model.kmeans.predict(buf.view.z(np.arange(buf.n_stored)))
        assert (partner != labels).any()
    x = sample_features(buf.sample(500))
    for row in x:
        resid = []
        for c, mu in means.items():
            members = feats[partner == c]
            lam, r = on_segment(row[None], members, mu[None])
            ok = (lam >= -1e-6) & (lam <= 1 + 1e-6)
            resid.append(r[ok].min() if ok.any() else np.inf)
        assert min(resid) < 1e-4


def test_cc_partner_is_mean_plus_alpha_gaussian_times_std():
    """With lam forced to 1 a sample *is* its noisy center: (x - mu) / (alpha sigma) ~ N(0, 1)."""
    alpha = 0.05
    buf = make(LCERReplayBuffer, variant="cc", n_clusters=4, alpha=alpha, seed=3)
    fill(buf, 100, episode_len=100)
    buf.draw_lambda = lambda size: np.ones(size)
    x = sample_features(buf.sample(4000))
    x[:, 3:5] = np.nan  # actions are clipped to the bounds; check the other components
    cnt = buf.model.count
    filled = np.flatnonzero(cnt > 0)
    mu = buf.model.mean[filled]
    sigma = np.sqrt(buf.model.m2[filled] / cnt[filled, None])
    nearest = np.nanargmin(np.nansum((x[:, None] - mu[None]) ** 2, axis=-1), axis=1)
    u = (x - mu[nearest]) / (alpha * sigma[nearest])
    cols = [0, 1, 2, 5, 6, 7, 8]
    np.testing.assert_allclose(u[:, cols].mean(axis=0), 0.0, atol=0.1)
    np.testing.assert_allclose(u[:, cols].std(axis=0), 1.0, atol=0.1)


def test_cc_running_cluster_stats_equal_direct_stats_over_updates():
    buf = make(LCERReplayBuffer, variant="cc", n_clusters=4, buffer_size=500)
    fill(buf, 370, episode_len=37)  # ends with an update: every row is in the statistics
    assert buf.n_cluster_updates == 10
    feats = stored_features(buf, np.arange(buf.n_stored))
    labels = buf.labels[: buf.n_stored]
    for c in np.unique(labels):
        rows = feats[labels == c]
        assert buf.model.count[c] == len(rows)
        np.testing.assert_allclose(buf.model.mean[c], rows.mean(axis=0), rtol=1e-9, atol=1e-9)
        var = buf.model.m2[c] / buf.model.count[c]
        np.testing.assert_allclose(var, rows.var(axis=0), rtol=1e-7, atol=1e-9)


def test_cc_actions_are_clipped_to_bounds():
    buf = make(LCERReplayBuffer, variant="cc", n_clusters=3, alpha=50.0)
    fill(buf, 100, episode_len=100)
    _, act, *_ = as_numpy(buf.sample(2000))
    assert act.min() >= -1.0 and act.max() <= 1.0
    assert np.isclose(np.abs(act).max(), 1.0)


@pytest.mark.parametrize("variant", ["rm", "cc"])
def test_synthetic_terminal_flags_equal_termination_fn(variant):
    buf = make(LCERReplayBuffer, variant=variant, n_clusters=4)
    fill(buf, 200, episode_len=20, truncate=True)
    obs, act, _, nxt, dones = as_numpy(buf.sample(3000))
    expected = first_coordinate_positive(obs, act, nxt)
    assert 0 < expected.mean() < 1
    np.testing.assert_array_equal(dones.astype(bool), expected)


@pytest.mark.parametrize("variant", ["rm", "cc"])
def test_uniform_fallback_before_first_fit(variant):
    buf = make(LCERReplayBuffer, variant=variant, n_clusters=50)
    fill(buf, 30, episode_len=10, truncate=True)  # updates ran, but 30 < 50 clusters
    assert not buf.ready
    feats = stored_features(buf, np.arange(buf.n_stored))
    samples = buf.sample(200)
    x = sample_features(samples)
    d = np.abs(x[:, None, :] - feats[None]).max(-1).min(1)
    assert d.max() < 1e-5  # every sample is a stored transition
    assert samples.dones.sum() == 0  # truncations are not terminal (timeout handling)


def test_n_clusters_larger_than_buffer_warns_and_stays_uniform():
    with pytest.warns(UserWarning, match="capacity"):
        buf = make(LCERReplayBuffer, variant="rm", n_clusters=1000, buffer_size=100)
    fill(buf, 150, episode_len=10)
    assert not buf.ready and buf.full
    buf.sample(64)


@pytest.mark.parametrize("variant", ["rm", "cc"])
def test_multiple_envs(variant):
    buf = make(LCERReplayBuffer, variant=variant, n_clusters=6, n_envs=3, buffer_size=300)
    fill(buf, 150, episode_len=25)  # 300 // 3 rows per env: wraps
    assert buf.full and buf.n_stored == 300 and buf.ready
    assert (buf.labels >= 0).all()
    obs, act, _, nxt, dones = as_numpy(buf.sample(1000))
    np.testing.assert_array_equal(dones.astype(bool), first_coordinate_positive(obs, act, nxt))


@pytest.mark.parametrize("variant", ["rm", "cc"])
def test_same_seed_same_samples(variant):
    a = make(LCERReplayBuffer, variant=variant, n_clusters=5, seed=11)
    b = make(LCERReplayBuffer, variant=variant, n_clusters=5, seed=11)
    c = make(LCERReplayBuffer, variant=variant, n_clusters=5, seed=12)
    for buf in (a, b, c):
        fill(buf, 150, episode_len=30)
    sa, sb, sc = (sample_features(buf.sample(256)) for buf in (a, b, c))
    np.testing.assert_array_equal(sa, sb)
    assert not np.array_equal(sa, sc)


@pytest.mark.parametrize(
    "kwargs,name",
    [
        ({"variant": "xx"}, "variant"),
        ({"n_clusters": 0}, "n_clusters"),
        ({"n_clusters": 2.5}, "n_clusters"),
        ({"alpha": -0.1}, "alpha"),
        ({"max_fit_samples": 0}, "max_fit_samples"),
        ({"kmeans_backend": "gpu"}, "kmeans_backend"),
        ({"label_mode": "x"}, "label_mode"),
        ({"relocate_fraction": 1.0}, "relocate_fraction"),
        ({"assign_backend": "gpu"}, "assign_backend"),
        ({"update_every": 0}, "update_every"),
        ({"termination_fn": 3}, "termination_fn"),
        ({"termination_fn": "Pendulum-v1"}, "termination_fn"),
        (
            {"optimize_memory_usage": True, "handle_timeout_termination": False},
            "optimize_memory_usage",
        ),
    ],
)
def test_bad_arguments_name_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=name):
        make(LCERReplayBuffer, **kwargs)


def test_non_box_observation_space_is_rejected():
    with pytest.raises(ValueError, match="observation_space"):
        LCERReplayBuffer(10, spaces.Discrete(4), ACT_SPACE, termination_fn="Hopper-v5")
    with pytest.raises(ValueError, match="action_space"):
        LCERReplayBuffer(10, OBS_SPACE, spaces.Discrete(3), termination_fn="Hopper-v5")


def test_no_termination_fn_outside_an_agent_is_an_error():
    with pytest.raises(ValueError, match="termination_fn"):
        LCERReplayBuffer(10, OBS_SPACE, ACT_SPACE)


def test_update_every_triggers_updates_without_episode_ends():
    buf = make(LCERReplayBuffer, variant="cc", n_clusters=3, update_every=20)
    fill(buf, 100, episode_len=10_000)
    assert buf.n_cluster_updates == 5 and buf.ready


@pytest.mark.skipif("PYTEST_XDIST_WORKER" not in os.environ, reason="only pytest -n pins")
def test_a_pinned_worker_runs_no_more_blas_threads_than_its_cores():
    """The timing tests below read a pinned worker's cost: a BLAS pool wider than the worker's
    cores makes its threads take turns on one core (conftest.py)."""
    import threadpoolctl

    cores = len(os.sched_getaffinity(0))
    pools = threadpoolctl.threadpool_info()
    assert pools and all(pool["num_threads"] <= cores for pool in pools), (cores, pools)


@pytest.mark.parametrize("variant", ["rm", "cc"])
def test_sample_cost_per_transition_does_not_grow_with_call_size(variant):
    import time

    buf = make(LCERReplayBuffer, variant=variant, n_clusters=50, buffer_size=20_000)
    fill(buf, 20_000, episode_len=500)

    def ratio() -> float:
        """Cost per transition of a 5 120 call over a 256 call. The sizes alternate, so a busy
        neighbour slows both alike, and the minimum is kept: load only adds time."""
        times: dict[int, list[float]] = {256: [], 5120: []}
        for _ in range(9):
            for size in times:
                start = time.perf_counter()
                buf.sample(size)
                times[size].append(time.perf_counter() - start)
        return (min(times[5120]) / 5120) / (min(times[256]) / 256)

    # Here the ratio is about 0.2 (rm) and 0.35 for cc, beside a busy core too. Two CI runs
    # read 1.35 and 1.40-1.67 for cc: their pytest workers kept numpy's two OpenBLAS threads on
    # one pinned core (fixed in conftest.py), which read 1.15 here. A step quadratic in the call
    # size, added to sample(), reads 6.1 here; three attempts, and one must pass.
    limit = 2.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ratios = []
        for _ in range(3):
            ratios.append(ratio())
            if ratios[-1] <= limit:
                break
    assert min(ratios) <= limit, ratios


@pytest.mark.parametrize("variant", ["rm", "cc"])
@pytest.mark.parametrize("backend", ["faiss", "lloyd", "sklearn"])
def test_empty_clusters_with_duplicate_data(variant, backend):
    """Three distinct transitions, ten clusters: most clusters stay empty, sampling works."""
    own = {"kmeans_backend": backend} if variant == "rm" else {"minibatch_backend": "sculley"}
    buf = make(LCERReplayBuffer, variant=variant, n_clusters=10, buffer_size=60, **own)
    points = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 3.0, 0.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # scikit-learn warns about duplicate points
        for t in range(60):
            obs = points[t % 3][None]
            buf.add(
                obs,
                obs + 0.01,
                np.zeros((1, 2), np.float32),
                np.array([float(t % 3)]),
                np.array([t % 20 == 19]),
                [{}],
            )
    assert buf.ready
    obs, _, rew, nxt, _ = as_numpy(buf.sample(500))
    assert np.isfinite(obs).all() and np.isfinite(nxt).all()
    if variant == "rm":  # members of one cluster are identical copies: nothing moves
        d = np.abs(obs[:, None] - points[None]).max(-1).min(1)
        np.testing.assert_allclose(d, 0.0, atol=1e-12)
        np.testing.assert_allclose(rew, np.abs(obs[:, None] - points[None]).max(-1).argmin(1))


@pytest.mark.parametrize("variant", ["rm", "cc"])
def test_the_first_fit_waits_for_the_first_sample(variant):
    """No cluster update during the warm-up: one fit over all of it at the first sample()
    (the first gradient step), then the per-episode schedule."""
    buf = make(LCERReplayBuffer, variant=variant, n_clusters=6, defer_first_fit=True)
    fill(buf, 200, episode_len=20)  # ten warm-up episodes
    assert buf.n_cluster_updates == 0 and not buf.ready
    samples = buf.sample(64)
    assert buf.n_cluster_updates == 1 and buf.ready
    assert buf.zscore.count == 200  # the one fit saw every warm-up transition
    obs = as_numpy(samples)[0]
    assert not np.isin(obs[:, 0], buf.observations[:200, 0, 0]).all()  # mixup, not raw rows
    fill(buf, 20, episode_len=20, seed=1)
    assert buf.n_cluster_updates == 2  # the per-episode schedule from then on


def test_the_default_defers_and_an_old_pickle_never_does():
    buf = LCERReplayBuffer(100, OBS_SPACE, ACT_SPACE, termination_fn=first_coordinate_positive)
    assert buf.deferring
    del buf.defer_first_fit, buf.sampled  # a buffer pickled before the option existed
    assert not buf.deferring


@pytest.mark.parametrize(
    "variant,keyword,value",
    [
        ("rm", "alpha", 0.5),
        ("rm", "label_mode", "predict"),
        ("rm", "minibatch_backend", "sklearn"),
        ("cc", "kmeans_backend", "faiss"),
        ("cc", "max_fit_samples", 10),
        ("cc", "relocate_fraction", 0.1),
    ],
)
def test_a_keyword_of_the_other_variant_is_refused_by_name(variant, keyword, value):
    with pytest.raises(ValueError, match=rf"{keyword} applies to variant='\w\w' only"):
        make(LCERReplayBuffer, variant=variant, **{keyword: value})
    make(LCERReplayBuffer, variant="cc" if variant == "rm" else "rm", **{keyword: value})


@pytest.mark.parametrize(
    "variant,kwargs,name",
    [
        ("cc", {"alpha": -0.1}, "alpha"),
        ("cc", {"alpha": float("nan")}, "alpha"),
        ("cc", {"label_mode": "x"}, "label_mode"),
        ("cc", {"minibatch_backend": "gpu"}, "minibatch_backend"),
        ("rm", {"kmeans_max_iter": 0}, "kmeans_max_iter"),
        ("rm", {"max_fit_samples": 2.0}, "max_fit_samples"),
        ("rm", {"relocate_fraction": -0.1}, "relocate_fraction"),
    ],
)
def test_each_variant_validates_its_own_options(variant, kwargs, name):
    with pytest.raises(ValueError, match=rf"^{name} must be"):
        make(LCERReplayBuffer, variant=variant, **kwargs)


def test_the_options_hold_what_was_given_and_the_defaults():
    from lcer.buffers.lcer import CCOptions, RMOptions

    rm = make(LCERReplayBuffer, variant="rm", kmeans_max_iter=3)
    assert rm.options == RMOptions(kmeans_max_iter=3)
    assert rm.model.kmeans.max_iter == 3 and rm.model.max_fit_samples == 100_000
    cc = make(LCERReplayBuffer, variant="cc", alpha=0.2)
    assert cc.options == CCOptions(alpha=0.2) and cc.alpha == 0.2
    assert cc.model.alpha == 0.2 and cc.model.label_mode == "predict"
