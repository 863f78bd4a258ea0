"""LCER-RM refit time at n = 10k, 100k and 1M stored transitions (k = 1000).

A refit is what runs at every episode end: z-score update, k-means on a subsample of at
most ``max_fit_samples`` (100 000), warm-started from the previous centers, then the label
of every stored transition and the grouping by label. Data: real transitions of ``--env``
(random policy, 100k; Hopper-v5's z-space has d = 14, AntTruncated-v5's 35), repeated with
small jitter beyond that. The cold first fit (k-means++ seeding) is reported separately.
``--backend lloyd`` is what ``lcer train`` runs; the default, faiss, is what the first
results were measured with.

    python benchmarks/refit_scale.py [--sizes 10000 100000 1000000] [--backend faiss]
        [--env Hopper-v5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _common import machine_line, median_time
from gymnasium import spaces

from lcer import LCERReplayBuffer
from lcer.clustering import nearest_center
from lcer.experiments.streams import random_stream


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sizes", nargs="+", type=int, default=[10_000, 100_000, 1_000_000])
    parser.add_argument("--backend", default="faiss")
    parser.add_argument("--env", default="Hopper-v5", help="whose random-policy transitions")
    parser.add_argument("--episode", type=int, default=1000, help="rows added between refits")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(machine_line())
    base = random_stream(args.env, 100_000)
    rng = np.random.default_rng(0)
    obs_dim, act_dim = base["obs"].shape[1], base["actions"].shape[1]
    obs_space = spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float64)
    act_space = spaces.Box(-1.0, 1.0, shape=(act_dim,), dtype=np.float32)
    print(f"\n{args.env}, z-space d = {obs_dim + act_dim}, k-means backend {args.backend}")
    print("\n| n stored | cold first fit: s | warm refit: s (median) | of which k-means: s |")
    print("|---|---|---|---|")
    result = {}
    for n in args.sizes:
        buf = LCERReplayBuffer(
            n + args.episode,
            obs_space,
            act_space,
            device="cpu",
            variant="rm",
            n_clusters=1000,
            kmeans_backend=args.backend,
            termination_fn=args.env,
            seed=0,
        )
        reps = -(-n // len(base["obs"]))
        # the recorded stream tiled to n rows, jittered so that no two rows coincide
        obs, next_obs = (
            tiled + rng.normal(scale=1e-3, size=tiled.shape)
            for tiled in (np.tile(base[key], (reps, 1))[:n] for key in ("obs", "next_obs"))
        )
        no_ends = np.zeros(n, dtype=bool)
        buf.extend(
            obs,
            next_obs,
            np.tile(base["actions"], (reps, 1))[:n],
            np.tile(base["rewards"], reps)[:n],
            no_ends,
            no_ends,
        )
        start = time.perf_counter()
        buf.cluster_update()
        cold = time.perf_counter() - start
        warm, kmeans = [], []
        for r in range(args.repeats):
            src = slice(r * args.episode, (r + 1) * args.episode)
            for t in range(args.episode):
                i = src.start + t
                buf.add(
                    base["obs"][i : i + 1],
                    base["next_obs"][i : i + 1],
                    base["actions"][i : i + 1],
                    base["rewards"][i : i + 1],
                    np.zeros(1, dtype=bool),
                    [{}],
                )
            fit = buf.model.kmeans.fit
            spent = []

            def timed_fit(x, init, g, fit=fit, spent=spent):
                s = time.perf_counter()
                out = fit(x, init, g)
                spent.append(time.perf_counter() - s)
                return out

            buf.model.kmeans.fit = timed_fit
            start = time.perf_counter()
            buf.cluster_update()
            warm.append(time.perf_counter() - start)
            kmeans.append(spent[0])
            buf.model.kmeans.fit = fit
            buf.pos = n  # keep n stored for the next repeat
        result[n] = float(np.median(warm))
        print(
            f"| {n:,} | {cold:.2f} | {np.median(warm):.3f} | {np.median(kmeans):.3f} |", flush=True
        )
    print(
        "\nnearest-center search, k = 1000 centers (the crossover behind assign_backend='auto')\n"
    )
    print("| rows | d | numpy matmul: ms | faiss: ms |")
    print("|---|---|---|---|")
    for d in (5, 14, 90):
        centers = rng.normal(size=(1000, d)).astype(np.float32)
        for rows in (1_000, 5_000, 20_000, 100_000):
            x = rng.normal(size=(rows, d)).astype(np.float32)
            t_np = median_time(lambda x=x, c=centers: nearest_center(x, c, "numpy"), 5)
            t_fa = median_time(lambda x=x, c=centers: nearest_center(x, c, "faiss"), 5)
            print(f"| {rows:,} | {d} | {t_np * 1e3:.2f} | {t_fa * 1e3:.2f} |", flush=True)
    largest = max(result)
    print(
        f"\none warm LCER-RM refit at n = {largest:,}, d = {obs_dim + act_dim}, k = 1000 "
        f"({args.env}, {args.backend}): {result[largest]:.2f} s"
    )


if __name__ == "__main__":
    main()
