"""Thesis Table 5.11 / Figure 5.5 on this machine: cumulative cluster-update time.

Replays real transition streams through each buffer, with the streams' own episode ends as
the update schedule, and reports the cumulative time of the cluster (or neighbourhood)
update at 10k ... 50k timesteps. Streams: InvertedPendulum-v5 (z-dim 5) and Hopper-v5
(z-dim 14) from an SBX SAC run (``record_streams.py``, cached), and a 90-dim case of
ShadowHand Reach's size (the first 82 observation dims of Ant-v5 plus its 8 actions, random
policy, fixed 50-step episodes like ShadowHand Reach). A method that passes ``--budget``
seconds stops; its later cells read "> budget".

The ``compute-time`` suite (``lcer suite run compute-time``) measures the same table as a
resumable suite of run directories, on seeded random-policy streams with a fixed update
schedule (every method sees the same one), and adds MBPO's model fit. This script keeps the
recorded SAC streams: their episode ends are those of a learning policy, so the number of
updates grows as the policy improves, as in the thesis' runs.

    python benchmarks/cluster_update_time.py                # all three, 50k steps
    python benchmarks/cluster_update_time.py --steps 20000 --envs ip
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _common import RESULTS, feed, machine_line, record_stream, spaces_for

from lcer import LCERReplayBuffer, NMERReplayBuffer
from lcer.experiments.streams import random_stream

METHODS = {
    "mini-batch k-Means, sklearn partial_fit (LCER-CC, thesis)": (
        LCERReplayBuffer,
        {"variant": "cc", "minibatch_backend": "sklearn", "assign_backend": "faiss"},
    ),
    "mini-batch k-Means, ours (LCER-CC)": (LCERReplayBuffer, {"variant": "cc"}),
    "k-Means refit, sklearn KMeans (LCER-RM)": (
        LCERReplayBuffer,
        {"variant": "rm", "kmeans_backend": "sklearn", "assign_backend": "faiss"},
    ),
    "k-Means refit, ours (LCER-RM)": (LCERReplayBuffer, {"variant": "rm"}),
    "k-NN, sklearn (NMER)": (NMERReplayBuffer, {"knn_backend": "sklearn"}),
    "k-NN, faiss (NMER)": (NMERReplayBuffer, {"knn_backend": "faiss"}),
}
ENVS = {
    "ip": "InvertedPendulum-v5",
    "hopper": "Hopper-v5",
    "shr90": "90-dim (ShadowHand Reach size)",
}


def stream_for(key: str, steps: int) -> dict:
    if key == "shr90":
        data = random_stream("Ant-v5", steps, seed=0)
        data["obs"], data["next_obs"] = data["obs"][:, :82], data["next_obs"][:, :82]
        data["dones"] = (np.arange(steps) + 1) % 50 == 0
        data["truncated"] = data["dones"].copy()
        return data
    return record_stream(ENVS[key], max(steps, 50_000))


def replay(
    cls, kwargs, data, steps, checkpoints, budget, n_clusters: int = 1000
) -> list[float | None]:
    obs_space, act_space = spaces_for(data)
    extra = {"n_clusters": n_clusters} if cls is LCERReplayBuffer else {}
    buf = cls(
        steps,
        obs_space,
        act_space,
        device="cpu",
        termination_fn=_never,
        seed=0,
        defer_first_fit=False,  # never sampled: fit from the first episode end on
        **extra,
        **kwargs,
    )
    out: list[float | None] = []
    for added in feed(buf, data, steps):
        if added in checkpoints:
            out.append(buf.cluster_update_time)
        if buf.cluster_update_time > budget:
            break
    return out + [None] * (len(checkpoints) - len(out))


def _never(obs, action, next_obs):
    return np.zeros(len(obs), dtype=bool)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--envs", nargs="+", choices=list(ENVS), default=list(ENVS))
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--budget", type=float, default=120.0, help="seconds per method")
    parser.add_argument("--methods", nargs="+", default=None, help="substrings of method names")
    args = parser.parse_args()
    checkpoints = list(range(10_000, args.steps + 1, 10_000))
    methods = {
        k: v for k, v in METHODS.items() if not args.methods or any(m in k for m in args.methods)
    }
    print(machine_line())
    header = "| env | method | " + " | ".join(f"{c // 1000}k" for c in checkpoints) + " |"
    lines = [header, "|" + "---|" * (len(checkpoints) + 2)]
    results = {}
    for key in args.envs:
        data = stream_for(key, args.steps)
        n_updates = int(data["dones"][: args.steps].sum())
        for name, (cls, kwargs) in methods.items():
            start = time.perf_counter()
            cum = replay(cls, kwargs, data, args.steps, checkpoints, args.budget)
            results[(key, name)] = cum
            cells = [f"{c:.2f}" if c is not None else f"> {args.budget:.0f}" for c in cum]
            lines.append(
                f"| {ENVS[key]} ({n_updates} updates) | {name} | " + " | ".join(cells) + " |"
            )
            print(lines[-1], f"[{time.perf_counter() - start:.0f} s wall]", flush=True)
    print("\ncumulative cluster-update time in seconds\n")
    print("\n".join(lines))
    if args.methods is None and set(args.envs) == set(ENVS):
        _figure(results, checkpoints, args.budget)
    else:  # the committed figure shows every method on every env
        print("\n(a subset of envs or methods: results/cluster_update_time.png left as it is)")
    if ("hopper", "k-Means refit, ours (LCER-RM)") in results:
        rm = results[("hopper", "k-Means refit, ours (LCER-RM)")][-1]
        knn = results[("hopper", "k-NN, faiss (NMER)")][-1]
        if rm is not None and knn is not None:
            print(
                f"\nHopper {checkpoints[-1] // 1000}k: LCER-RM refit {rm:.2f} s, faiss kNN "
                f"{knn:.2f} s, ratio {rm / knn:.2f}"
            )


def _figure(results, checkpoints, budget) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = sorted({k for k, _ in results}, key=list(ENVS).index)
    fig, axes = plt.subplots(1, len(envs), figsize=(5 * len(envs), 4), squeeze=False)
    for ax, key in zip(axes[0], envs, strict=True):
        for (k, name), cum in results.items():
            if k != key:
                continue
            pts = [(c, v) for c, v in zip(checkpoints, cum, strict=True) if v is not None]
            if pts:
                ax.plot(*zip(*pts, strict=True), marker="o", label=name)
        ax.set_title(ENVS[key])
        ax.set_xlabel("timesteps")
        ax.set_ylabel("cumulative update time [s]")
        ax.set_yscale("log")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    RESULTS.mkdir(exist_ok=True)
    fig.savefig(RESULTS / "cluster_update_time.png", dpi=120)
    print(f"figure: {RESULTS / 'cluster_update_time.png'}")


if __name__ == "__main__":
    main()
