"""``benchmarks/cc_cluster_quality.py`` replays a buffer's stream as the run fed it and
scores centres by hand-checkable figures.

Its table compares our mini-batch k-means with scikit-learn's on the hand runs' own
transitions; a replay cut into other batches than the run's, or a wrong dead-centre count,
would compare something else.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import fill, load_benchmark, make

from lcer import LCERReplayBuffer

quality = load_benchmark("cc_cluster_quality")


def test_coverage_counts_dead_centres_and_the_largest_cluster_by_hand():
    z = np.array([[0, 0], [0, 1], [10, 0]], dtype=np.float32)
    centers = np.array([[0, 0.5], [10, 0], [50, 50]], dtype=np.float32)
    row = quality.coverage(z, centers, reference=0.25)  # objective 0.25 + 0.25 + 0
    assert row["inertia_ratio"] == pytest.approx(2.0)
    assert row["dead_%"] == pytest.approx(100 / 3)
    assert row["largest_%"] == pytest.approx(200 / 3)


def test_the_replay_feeds_the_first_fit_then_one_batch_per_update(monkeypatch):
    buf = make(LCERReplayBuffer, variant="cc", n_clusters=4)
    fill(buf, 300, episode_len=25)  # an update per episode, the first on 25 rows
    assert buf.n_cluster_updates == 12 and not buf.full
    fed = []
    real = quality.make_minibatch_kmeans

    def recording(backend, n_clusters, assign_backend):
        kmeans = real(backend, n_clusters, assign_backend)
        partial_fit = kmeans.partial_fit

        def fit(x, rng):
            fed.append((backend, len(x)))
            return partial_fit(x, rng)

        kmeans.partial_fit = fit
        return kmeans

    monkeypatch.setattr(quality, "make_minibatch_kmeans", recording)
    result = quality.measure(buf, batch=25, replays=1)
    assert result["first"] == 25
    assert fed == [("sculley", 25)] * 12 + [("sklearn", 25)] * 12
    assert list(result["rows"]) == ["the run's own", "sculley replay", "sklearn replay"]
    # four separated blobs (and uniform actions): every set of centres finds them
    assert all(0.9 < row["inertia_ratio"] < 1.1 for row in result["rows"].values())
    with pytest.raises(ValueError, match="do not split into 12 updates of --batch 30"):
        quality.measure(buf, batch=30, replays=1)
