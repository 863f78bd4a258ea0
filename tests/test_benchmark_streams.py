"""The stream benchmarks time and score real cluster updates.

``cluster_update_time.py`` and ``clustering_backends.py`` feed a stream to a buffer without
ever sampling it. Since the buffers defer their first fit to the first sample, a replay that
does not turn that off times nothing: both printed zeros (or failed) until 24 December 2026.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import load_benchmark

from lcer import LCERReplayBuffer, NMERReplayBuffer


def _stream(n: int, episode: int = 50) -> dict:
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(n, 11))  # Hopper-v5-shaped (clustering_backends uses its termination)
    actions = rng.uniform(-1, 1, size=(n, 2)).astype(np.float32)
    dones = (np.arange(n) + 1) % episode == 0
    return {
        "obs": obs,
        "actions": actions,
        "rewards": rng.normal(size=n).astype(np.float32),
        "next_obs": obs + 0.1 * rng.normal(size=(n, 11)),
        "dones": dones,
        "truncated": dones.copy(),
    }


@pytest.mark.parametrize(
    ("cls", "kwargs"),
    [
        (LCERReplayBuffer, {"variant": "cc"}),
        (LCERReplayBuffer, {"variant": "rm"}),
        (NMERReplayBuffer, {"knn_backend": "faiss"}),
    ],
)
def test_the_update_time_replay_times_an_update_per_episode(cls, kwargs, monkeypatch):
    timing = load_benchmark("cluster_update_time")
    counts = []
    real_add = cls.add

    def add(self, *args, **kw):
        real_add(self, *args, **kw)
        counts.append(self.n_cluster_updates)

    monkeypatch.setattr(cls, "add", add)
    cum = timing.replay(cls, kwargs, _stream(1200), 1200, [600, 1200], 60.0, n_clusters=8)
    assert counts[-1] == 1200 // 50  # every episode end updates, the first one too
    assert 0 < cum[0] <= cum[1]


def test_the_backend_stream_protocol_scores_fitted_centres():
    backends = load_benchmark("clustering_backends")
    rows = backends.stream_protocol(_stream(1200), k=8, checkpoints=[600, 1200])
    assert {name for name, *_ in rows} >= {"lloyd", "faiss", "sklearn"}
    for _name, _added, ratio, seconds, updates in rows:
        assert updates > 0 and seconds > 0
        assert 0.9 < ratio < 3.0  # the centres' objective over a converged fit's
