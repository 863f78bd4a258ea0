"""Which k-means backend is LCER-RM's default: the fastest whose inertia stays within 1% of
scikit-learn's on real transitions.

Data: Hopper-v5 transitions of an SBX SAC run (``record_streams.py``; a random-policy
stream when ``--random``), standardized. Reference: scikit-learn ``KMeans`` (k-means++,
n_init=1, up to 300 iterations). Two protocols per backend and iteration budget:
*cold* (the same k-means++ seeds for every backend) and *warm* (the refit LCER-RM runs at
every episode end: centers fitted on the first 98% of the data, refitted on all of it).

    python benchmarks/clustering_backends.py [--n 10000 50000] [--k 1000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _common import machine_line, random_stream, record_stream
from sklearn.cluster import KMeans

from lcer.clustering import KMEANS_BACKENDS, RunningZScore, inertia, initial_centers, make_kmeans


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--n", nargs="+", type=int, default=[10_000, 50_000])
    parser.add_argument("--k", type=int, default=1000)
    parser.add_argument("--iters", nargs="+", type=int, default=[5, 10, 20])
    parser.add_argument("--random", action="store_true", help="random-policy transitions")
    args = parser.parse_args()
    print(machine_line())
    n_max = max(args.n)
    data = random_stream("Hopper-v5", n_max) if args.random else record_stream("Hopper-v5", 50_000)
    raw = np.concatenate([data["obs"], data["actions"]], axis=1)
    rows = []
    winners = {}
    for n in args.n:
        zs = RunningZScore(raw.shape[1])
        zs.update(raw[:n])
        x = zs.transform(raw[:n])
        start = time.perf_counter()
        ref = KMeans(args.k, n_init=1, random_state=0).fit(x)
        ref_time, ref_inertia = time.perf_counter() - start, ref.inertia_
        rows.append((n, "sklearn KMeans (reference)", "cold", ref.n_iter_, ref_time, 1.0))
        seeds = initial_centers(x, args.k, np.random.default_rng(0))
        head = int(0.98 * n)
        warm_init = make_kmeans("faiss", args.k, max_iter=30).fit(
            x[:head], seeds, np.random.default_rng(0)
        )
        for backend in KMEANS_BACKENDS:
            for it in args.iters:
                km = make_kmeans(backend, args.k, max_iter=it)
                for protocol, init in (("cold", seeds), ("warm", warm_init)):
                    start = time.perf_counter()
                    centers = km.fit(x, init, np.random.default_rng(1))
                    spent = time.perf_counter() - start
                    ratio = inertia(x, centers) / ref_inertia
                    rows.append((n, backend, protocol, it, spent, ratio))
                    if protocol == "warm" and ratio <= 1.01:
                        winners.setdefault((n, it), []).append((spent, backend))
        print(
            f"n={n}: reference inertia {ref_inertia:.1f}, {ref.n_iter_} iterations, "
            f"{ref_time:.1f} s",
            flush=True,
        )
    print("\n| n | backend | protocol | max_iter | time: s | inertia / sklearn |")
    print("|---|---|---|---|---|---|")
    for n, backend, protocol, it, spent, ratio in rows:
        print(f"| {n} | {backend} | {protocol} | {it} | {spent:.3f} | {ratio:.4f} |")
    print()
    for (n, it), cands in sorted(winners.items()):
        spent, backend = min(cands)
        print(f"n={n}, max_iter={it}: fastest within 1% (warm refit): {backend} ({spent:.3f} s)")


if __name__ == "__main__":
    main()
