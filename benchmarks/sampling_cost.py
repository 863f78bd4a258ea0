"""Sampling cost at n = 100 000 stored Hopper-v5 transitions: LCER-RM, LCER-CC and NMER
against SB3's uniform ``ReplayBuffer.sample``, per call of 256 and 5 120 transitions.

    python benchmarks/sampling_cost.py [--n 100000] [--repeats 51]
"""

from __future__ import annotations

import argparse

import numpy as np
from _common import feed, machine_line, median_time, spaces_for
from stable_baselines3.common.buffers import ReplayBuffer

from lcer import LCERReplayBuffer, NMERReplayBuffer
from lcer.buffers.mixup import standard_normal
from lcer.experiments.streams import random_stream


def filled(cls, data, n, **kwargs):
    """A buffer holding the first ``n`` transitions; LCER/NMER get one update over all."""
    obs_space, act_space = spaces_for(data)
    if cls is not ReplayBuffer:
        kwargs = {"termination_fn": "Hopper-v5", "seed": 0, **kwargs}
    buf = cls(n, obs_space, act_space, device="cpu", **kwargs)
    for _ in feed(buf, data, n, with_dones=False):
        pass
    buf.dones[:n, 0] = data["dones"][:n]
    if cls is not ReplayBuffer:
        buf.cluster_update()
        assert buf.ready
    return buf


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--n", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=51)
    args = parser.parse_args()
    print(machine_line())
    data = random_stream("Hopper-v5", args.n)
    buffers = {
        "SB3 ReplayBuffer (uniform)": filled(ReplayBuffer, data, args.n),
        "LCER-RM (k=1000)": filled(LCERReplayBuffer, data, args.n, variant="rm"),
        "LCER-CC (k=1000)": filled(LCERReplayBuffer, data, args.n, variant="cc"),
        "NMER (k=10)": filled(NMERReplayBuffer, data, args.n),
    }
    sizes = (256, 5120)
    times = {
        name: {s: median_time(lambda b=buf, s=s: b.sample(s), args.repeats) for s in sizes}
        for name, buf in buffers.items()
    }
    base = times["SB3 ReplayBuffer (uniform)"]
    print(f"\nsample() at n = {args.n}, median of {args.repeats} calls\n")
    print(
        "| buffer | 256: ms | 256: x uniform | 5120: ms | 5120: x uniform "
        "| 5120 vs 256 per transition |"
    )
    print("|---|---|---|---|---|---|")
    for name, t in times.items():
        per = (t[5120] / 5120) / (t[256] / 256)
        print(
            f"| {name} | {t[256] * 1e3:.3f} | {t[256] / base[256]:.2f} | {t[5120] * 1e3:.3f} | "
            f"{t[5120] / base[5120]:.2f} | {per:.2f} |"
        )
    rng = np.random.default_rng(0)
    shape = (5120, 2 * data["obs"].shape[1] + data["actions"].shape[1] + 1)
    numpy_normal = median_time(lambda: rng.standard_normal(shape), args.repeats)
    box_muller = median_time(lambda: standard_normal(rng, shape), args.repeats)
    print(
        f"\nLCER-CC noise {shape}: Generator.standard_normal {numpy_normal * 1e3:.3f} ms, "
        f"float32 Box-Muller {box_muller * 1e3:.3f} ms ({numpy_normal / box_muller:.1f}x)"
    )
    rm, cc = times["LCER-RM (k=1000)"][5120], times["LCER-CC (k=1000)"][5120]
    print(
        f"\nsample(5120) vs SB3 uniform: LCER-RM {rm / base[5120]:.2f}x, "
        f"LCER-CC {cc / base[5120]:.2f}x"
    )


if __name__ == "__main__":
    main()
