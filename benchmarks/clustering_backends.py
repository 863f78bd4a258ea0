"""Which k-means backend is LCER-RM's default: the fastest whose inertia stays within 1% of
scikit-learn's on real transitions.

Data: Hopper-v5 transitions of an SBX SAC run (``record_streams.py``; a random-policy
stream when ``--random``), standardized. Reference: scikit-learn ``KMeans`` (k-means++,
n_init=1, up to 300 iterations). Two protocols per backend and iteration budget:
*cold* (the same greedy k-means++ seeds for every backend, all data) and *warm* (what LCER-RM
runs: a fit on the first 80% of the stream, then ten refits warm-started from the previous
centers as the stream grows by 2% each; the inertia is that of the last refit on all data,
the time the median of the ten refits). The decision comes from a third protocol,
*stream*: LCER-RM itself replays the 50k-step stream with a refit at each of its episode
ends; at 10k, 30k and 50k steps its centers' inertia on everything stored is compared with
a converged scikit-learn fit of the same data, and the cumulative refit time is reported.

    python benchmarks/clustering_backends.py [--n 10000 50000] [--k 1000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _common import feed, machine_line, record_stream, spaces_for
from sklearn.cluster import KMeans

from lcer import LCERReplayBuffer
from lcer.clustering import KMEANS_BACKENDS, RunningZScore, inertia, initial_centers, make_kmeans
from lcer.experiments.streams import random_stream


def stream_protocol(data: dict, k: int, checkpoints: list[int]) -> list[tuple]:
    """Per backend: (checkpoint, inertia / converged sklearn, cumulative refit seconds)."""
    obs_space, act_space = spaces_for(data)
    refs: dict[int, float] = {}
    out = []
    for backend, relocate in [(b, 0.05) for b in KMEANS_BACKENDS] + [("lloyd", 0.0)]:
        name = backend if relocate else f"{backend}, no relocation"
        buf = LCERReplayBuffer(
            checkpoints[-1],
            obs_space,
            act_space,
            device="cpu",
            variant="rm",
            n_clusters=k,
            kmeans_backend=backend,
            relocate_fraction=relocate,
            termination_fn="Hopper-v5",
            seed=0,
            defer_first_fit=False,  # never sampled: refit at every episode end from the first
        )
        for added in feed(buf, data, checkpoints[-1]):
            if added in checkpoints:
                z = buf.z(np.arange(buf.n_stored))
                if added not in refs:
                    refs[added] = KMeans(k, n_init=1, random_state=0).fit(z).inertia_
                ratio = inertia(z, buf.model.centers) / refs[added]
                out.append((name, added, ratio, buf.cluster_update_time, buf.n_cluster_updates))
        print(f"stream protocol, {name}: done", flush=True)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--n", nargs="+", type=int, default=[10_000, 50_000])
    parser.add_argument("--k", type=int, default=1000)
    parser.add_argument("--iters", nargs="+", type=int, default=[3, 5, 10, 20])
    parser.add_argument("--random", action="store_true", help="random-policy transitions")
    parser.add_argument("--stream-only", action="store_true", help="only the deciding protocol")
    args = parser.parse_args()
    print(machine_line())
    n_max = max(args.n)
    data = random_stream("Hopper-v5", n_max) if args.random else record_stream("Hopper-v5", 50_000)
    raw = np.concatenate([data["obs"], data["actions"]], axis=1)
    rows = []
    winners = {}
    for n in [] if args.stream_only else args.n:
        zs = RunningZScore(raw.shape[1])
        zs.update(raw[:n])
        x = zs.transform(raw[:n])
        start = time.perf_counter()
        ref = KMeans(args.k, n_init=1, random_state=0).fit(x)
        ref_time, ref_inertia = time.perf_counter() - start, ref.inertia_
        rows.append((n, "sklearn KMeans (reference)", "cold", ref.n_iter_, ref_time, 1.0))
        seeds = initial_centers(x, args.k, np.random.default_rng(0))
        for backend in KMEANS_BACKENDS:
            for it in args.iters:
                km = make_kmeans(backend, args.k, max_iter=it)
                start = time.perf_counter()
                centers = km.fit(x, seeds, np.random.default_rng(1))
                spent = time.perf_counter() - start
                rows.append((n, backend, "cold", it, spent, inertia(x, centers) / ref_inertia))
                centers = km.fit(x[: int(0.8 * n)], seeds, np.random.default_rng(1))
                spent_warm = []
                for step in range(1, 11):
                    upto = int((0.8 + 0.02 * step) * n)
                    start = time.perf_counter()
                    centers = km.fit(x[:upto], centers, np.random.default_rng(step))
                    spent_warm.append(time.perf_counter() - start)
                spent = float(np.median(spent_warm))
                ratio = inertia(x, centers) / ref_inertia
                rows.append((n, backend, "warm", it, spent, ratio))
        print(
            f"n={n}: reference inertia {ref_inertia:.1f}, {ref.n_iter_} iterations, "
            f"{ref_time:.1f} s",
            flush=True,
        )
    # the decision: against scikit-learn's KMeans run under the same protocol and budget
    same = {(n, p, it): r for n, b, p, it, _, r in rows if b == "sklearn"}
    print(
        "\n| n | backend | protocol | max_iter | time: s | inertia / converged sklearn "
        "| inertia / sklearn, same protocol |"
    )
    print("|---|---|---|---|---|---|---|")
    for n, backend, protocol, it, spent, ratio in rows:
        rel = ratio / same[(n, protocol, it)] if (n, protocol, it) in same else 1.0
        print(f"| {n} | {backend} | {protocol} | {it} | {spent:.3f} | {ratio:.4f} | {rel:.4f} |")
        if protocol == "warm" and rel <= 1.01:
            winners.setdefault((n, it), []).append((spent, backend))
    print()
    for (n, it), cands in sorted(winners.items()):
        spent, backend = min(cands)
        print(f"n={n}, max_iter={it}: fastest within 1% (warm refit): {backend} ({spent:.3f} s)")
    checkpoints = [10_000, 30_000, 50_000]
    stream = stream_protocol(data, args.k, checkpoints)
    print(
        "\nstream protocol: LCER-RM (default kmeans_max_iter) replaying Hopper-v5, refit per "
        "episode\n"
    )
    print("| backend | step | updates | inertia / converged sklearn | cumulative refit: s |")
    print("|---|---|---|---|---|")
    for backend, step, ratio, spent, n_up in stream:
        print(f"| {backend} | {step} | {n_up} | {ratio:.4f} | {spent:.2f} |")
    # decision: within 1% of the scikit-learn backend under the same protocol, everywhere
    sk = {step: r for b, step, r, _, _ in stream if b == "sklearn"}
    ok = {}
    for backend in [*KMEANS_BACKENDS, "lloyd, no relocation"]:
        mine = [(step, r, spent) for b, step, r, spent, _ in stream if b == backend]
        worst = max(r / sk[step] for step, r, _ in mine)
        print(
            f"{backend}: worst inertia vs the scikit-learn backend {worst:.4f}, vs a converged "
            f"fit {max(r for _, r, _ in mine):.4f}; cumulative refit {mine[-1][2]:.1f} s"
        )
        if worst <= 1.01:
            ok[backend] = mine[-1][2]
    best = min(ok, key=ok.get) if ok else "none"
    print(f"\ndefault: fastest backend within 1% of scikit-learn's inertia: {best}")


if __name__ == "__main__":
    main()
