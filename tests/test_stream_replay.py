"""Behaviour pinned bit for bit: 20k Hopper-v5 transitions replayed through LCER-RM, LCER-CC
(in both label modes) and NMER give exactly the samples recorded when this test was written,
for the same seed.
LCER updates at every episode end of the random policy's stream (about 800 updates), NMER
every 1 000 transitions.

A refactor of the buffers must keep these digests; a deliberate change of behaviour updates
them in the same commit and says why. (They depend on the pinned numpy, faiss and
scikit-learn versions and on the CPU's float arithmetic being IEEE: a new BLAS kernel that
reorders sums may change them, which is then a change to look at, not to wave through.)

The kernels are picked at run time, on two axes: the kernel family of OpenBLAS (detected
from the CPU, or forced by ``OPENBLAS_CORETYPE``; ``threadpoolctl`` names it) and the x86-64
level that numpy's own SIMD loops and faiss dispatch on. The k-means of LCER-RM and LCER-CC
then ends on other bits (NMER's exact k-NN does not), so the digests are kept per (family,
level). Seen on three machines: LCER-RM's samples follow the OpenBLAS family, LCER-CC's the
level. An AMD EPYC with AVX-512 gives the Xeon's digests with OpenBLAS' own choice
(SkylakeX), and with ``OPENBLAS_CORETYPE=Haswell`` (set in this workplace's sessions) the
AVX2 EPYC's LCER-RM digest beside the Xeon's LCER-CC one. The digests do not depend on the
thread count. A machine of an unrecorded (family, level) skips the test, saying how to
record its digests.
"""

from __future__ import annotations

import hashlib
import platform
from pathlib import Path

import numpy as np
import pytest
import threadpoolctl
from gymnasium import spaces

from lcer import LCERReplayBuffer, NMERReplayBuffer
from lcer.experiments.streams import random_stream

STEPS, EVERY, BATCH = 20_000, 1_000, 256  # a sample of BATCH after every EVERY adds
NMER = "e8c98a835a3c3141b6512a7434084eb786fd0b4bb26e3632456adf432008c6b9"
RM_XEON = "1fd13d655261654fe2489618ea9e876b3927b372f956d3cc7c8ba4ecc60f83f2"
RM_HASWELL_KERNELS = "e72a932279fca64c14a83b1222e8529b16ae7dea5972a47090499fa583189924"
CC_AVX512 = "9ddc0f9292d92f19acd974249ee01ae15623975725c33b1be0d3d1af2e3ca2d5"
CC_AVX2 = "2d6e952c8d236ddb5c80d70a16d917909ab12bb00214dda54cf32d3435a1abeb"
# label_mode "predict", recorded on 24 December 2026 on the AVX2 EPYC only (with and without
# OPENBLAS_CORETYPE=Haswell, one thread or two); the other machines skip it until recorded
CC_PREDICT_AVX2 = "ebc5720c158b06193acb38ed210482f734a7d6cf61b1567679f7abd147a1912f"
DIGESTS = {
    # Intel Xeon (AVX-512), recorded at commit b666c8e, unchanged by the non-finite checks
    # (its OpenBLAS family was not written down then: SkylakeX is OpenBLAS' AVX-512 kernel)
    ("SkylakeX", "x86-64-v4"): {"lcer-rm": RM_XEON, "lcer-cc": CC_AVX512, "nmer": NMER},
    # AMD EPYC (AVX2, no AVX-512), recorded on 18 December 2026 at the same behaviour
    ("Haswell", "x86-64-v3"): {
        "lcer-rm": RM_HASWELL_KERNELS,
        "lcer-cc": CC_AVX2,
        "lcer-cc-predict": CC_PREDICT_AVX2,
        "nmer": NMER,
    },
    # AMD EPYC with AVX-512 and OPENBLAS_CORETYPE=Haswell, 20 December 2026, same behaviour
    # (without the variable its OpenBLAS picks SkylakeX and it gives the Xeon's digests)
    ("Haswell", "x86-64-v4"): {"lcer-rm": RM_HASWELL_KERNELS, "lcer-cc": CC_AVX512, "nmer": NMER},
}
KINDS = ("lcer-cc", "lcer-cc-predict", "lcer-rm", "nmer")
V4_FLAGS = {"avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl"}
V3_FLAGS = {"avx2", "fma", "bmi2", "movbe"}


def x86_64_level() -> str:
    """The CPU's x86-64 micro-architecture level (from /proc/cpuinfo), or the machine name
    off x86-64."""
    if platform.machine() not in ("x86_64", "AMD64"):
        return platform.machine() or "unknown"
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return "x86-64 (no /proc/cpuinfo)"
    flags = next(
        (set(line.split(":", 1)[1].split()) for line in lines if line.startswith("flags")), set()
    )
    if V4_FLAGS <= flags:
        return "x86-64-v4"
    return "x86-64-v3" if V3_FLAGS <= flags else "x86-64"


def blas_kernels() -> str:
    """The kernel family of numpy's OpenBLAS on this CPU (``threadpoolctl``), or what numpy
    links instead (numpy, imported above, has loaded it)."""
    libraries = threadpoolctl.threadpool_info()
    for library in libraries:
        if library.get("internal_api") == "openblas" and "numpy" in library["filepath"]:
            return str(library.get("architecture") or "openblas (no architecture)")
    blas = sorted({str(lib.get("internal_api")) for lib in libraries if lib["user_api"] == "blas"})
    return "BLAS: " + (", ".join(blas) or "none found")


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
        # "lcer-cc" pins the labels transitions entered the statistics with (the default
        # until 23 December 2026, when its digests were recorded on three machines);
        # "lcer-cc-predict" the label asked per sample, the default now
        own = {"label_mode": "stored"} if kind == "lcer-cc" else {}
        variant = "cc" if kind.startswith("lcer-cc") else "rm"
        buf = LCERReplayBuffer(
            STEPS, obs_space, act_space, "cpu", variant=variant, n_clusters=100, **common, **own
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


@pytest.mark.parametrize("kind", KINDS)
def test_a_stream_replay_gives_the_recorded_samples(stream, kind):
    machine = (blas_kernels(), x86_64_level())
    if machine not in DIGESTS:
        pytest.skip(
            f"no digests recorded for OpenBLAS kernels {machine[0]!r} on an {machine[1]} CPU: "
            "add replay_digest(kind, stream) of each kind under that key of DIGESTS, on a "
            "commit whose digests pass on a recorded machine"
        )
    if kind not in DIGESTS[machine]:
        pytest.skip(f"no {kind} digest recorded for {machine}: add replay_digest(kind, stream)")
    assert replay_digest(kind, stream) == DIGESTS[machine][kind]
