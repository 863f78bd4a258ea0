"""Behaviour pinned bit for bit: 20k Hopper-v5 transitions replayed through LCER-RM, LCER-CC
and NMER give exactly the samples recorded when this test was written, for the same seed.
LCER updates at every episode end of the random policy's stream (about 800 updates), NMER
every 1 000 transitions.

A refactor of the buffers must keep these digests; a deliberate change of behaviour updates
them in the same commit and says why. (They depend on the pinned numpy, faiss and
scikit-learn versions and on the CPU's float arithmetic being IEEE: a new BLAS kernel that
reorders sums may change them, which is then a change to look at, not to wave through.)
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from gymnasium import spaces

from lcer import LCERReplayBuffer, NMERReplayBuffer
from lcer.experiments.streams import random_stream

STEPS, EVERY, BATCH = 20_000, 1_000, 256  # a sample of BATCH after every EVERY adds
DIGESTS = {  # recorded at commit b666c8e (and unchanged by the non-finite checks after it)
    "lcer-rm": "1fd13d655261654fe2489618ea9e876b3927b372f956d3cc7c8ba4ecc60f83f2",
    "lcer-cc": "9ddc0f9292d92f19acd974249ee01ae15623975725c33b1be0d3d1af2e3ca2d5",
    "nmer": "e8c98a835a3c3141b6512a7434084eb786fd0b4bb26e3632456adf432008c6b9",
}


@pytest.fixture(scope="module")
def stream():
    return random_stream("Hopper-v5", STEPS, seed=0)


def replay_digest(kind: str, data: dict) -> str:
    obs_space = spaces.Box(-np.inf, np.inf, (11,), np.float64)
    act_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
    common = {"termination_fn": "Hopper-v5", "seed": 0, "defer_first_fit": False}
    if kind == "nmer":
        buf = NMERReplayBuffer(STEPS, obs_space, act_space, "cpu", **common)
    else:
        buf = LCERReplayBuffer(
            STEPS, obs_space, act_space, "cpu", variant=kind[-2:], n_clusters=100, **common
        )
    digest = hashlib.sha256()
    dones = data["dones"].copy()
    if kind == "nmer":  # its update (exact k-NN of every stored transition) every 1000 only
        dones[:] = (np.arange(STEPS) + 1) % EVERY == 0
    for t in range(STEPS):
        buf.add(
            data["obs"][t : t + 1],
            data["next_obs"][t : t + 1],
            data["actions"][t : t + 1],
            data["rewards"][t : t + 1],
            dones[t : t + 1],
            [{"TimeLimit.truncated": bool(data["truncated"][t]) and bool(dones[t])}],
        )
        if (t + 1) % EVERY == 0:
            for part in buf.sample(BATCH)[:5]:  # obs, actions, next_obs, dones, rewards
                digest.update(np.ascontiguousarray(part.numpy()).tobytes())
    return digest.hexdigest()


@pytest.mark.parametrize("kind", sorted(DIGESTS))
def test_a_stream_replay_gives_the_recorded_samples(stream, kind):
    assert replay_digest(kind, stream) == DIGESTS[kind]
