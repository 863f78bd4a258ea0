"""``benchmarks/cc_label_staleness.py`` reads a full buffer oldest first and counts stale labels.

Its table is the evidence that stored labels go stale with age; reading a wrapped buffer in
slot order, or comparing against the wrong centres, would put the stale rows in the wrong
tenth or hide them.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import fill, load_benchmark, make

from lcer import LCERReplayBuffer
from lcer.clustering import nearest_center

staleness = load_benchmark("cc_label_staleness").staleness


def test_the_oldest_tenth_of_a_wrapped_buffer_holds_the_labels_made_stale():
    buf = make(LCERReplayBuffer, variant="cc", n_clusters=4, label_mode="stored")
    fill(buf, 500, episode_len=25)  # 400 slots: wrapped, the oldest row is at buf.pos
    assert buf.full and buf.pos == 100
    strategy = buf.strategy
    slots = np.arange(400)
    nearest = nearest_center(buf.view.z(slots), strategy.kmeans.centers, "numpy")[0]
    strategy.labels[slots] = nearest  # no stale label anywhere
    before = staleness(buf, n_bins=10)["rows"]
    assert all(row["stale_%"] == 0 for row in before)
    oldest = (buf.pos + np.arange(40)) % 400
    strategy.labels[oldest] = (nearest[oldest] + 1) % 4
    rows = staleness(buf, n_bins=10)["rows"]
    assert rows[0]["stale_%"] == 100 and all(row["stale_%"] == 0 for row in rows[1:-1])
    assert rows[-1]["stale_%"] == pytest.approx(10.0)
    assert rows[0]["z_sq_stored"] > rows[0]["z_sq_nearest"] == before[0]["z_sq_nearest"]
    assert rows[0]["target_sq_stored"] > rows[0]["target_sq_nearest"]
    assert rows[5] == before[5]  # rows outside the oldest tenth are untouched
