"""What scikit-learn's mini-batch k-means costs per LCER-CC update beside numpy's BLAS.

``MiniBatchKMeans`` takes its OpenMP thread count at its first ``partial_fit`` and keeps
it. On a 2-core machine, at two threads, each small fit (a ShadowHand run's update: 250 rows,
50 clusters, 75 z-dimensions) followed by numpy's two-thread OpenBLAS (the buffer's next
matmul) cost about 10 ms instead of about 2 ms on 24 December 2026: the threads of either
library wait on the other's. lcer's ``SklearnMiniBatchKMeans`` therefore fits at one OpenMP
thread (the same centers, ``tests/test_clustering.py``). In a training run the change
shows under load: ``lcer train --env FetchReach-v4 --agent her-lcer-cc --minibatch-backend
sklearn --steps 1500`` spent 34.5 ms per cluster update before and 6.2 ms after beside
three other runs, 5.6 and 6.0 ms alone, with equal evaluations (progress.csv).

Per case this times, in one process, repeated and alternated (the median kept), an update
plus one small matmul: our mini-batch k-means, scikit-learn's as it comes, and lcer's
wrapper of it; each with numpy's BLAS at its own thread count and at one thread.

    python benchmarks/sklearn_blas_threads.py [--updates 60] [--repeats 3]
"""

from __future__ import annotations

import argparse
import sys
import time
from contextlib import nullcontext
from pathlib import Path

import numpy as np
from sklearn.cluster import MiniBatchKMeans
from threadpoolctl import threadpool_info, threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, machine_line

from lcer.clustering import make_minibatch_kmeans

FIRST, BATCH, K = 2750, 250, 50  # a ShadowHand run's first fit, its per-episode batch


def per_update_ms(z: np.ndarray, kind: str, updates: int) -> float:
    """Mean milliseconds of one update plus one small matmul, as a training step has."""
    rng = np.random.default_rng(0)
    if kind == "scikit-learn as it comes":
        model = MiniBatchKMeans(K, n_init=1, random_state=0)

        def fit(rows: np.ndarray) -> None:
            model.partial_fit(rows)

    else:
        kmeans = make_minibatch_kmeans("sculley" if kind == "sculley" else "sklearn", K, "numpy")

        def fit(rows: np.ndarray) -> None:
            kmeans.partial_fit(rows, rng)

    fit(z[:FIRST])
    start = time.perf_counter()
    for i in range(updates):
        rows = z[FIRST + i * BATCH : FIRST + (i + 1) * BATCH]
        fit(rows)
        rows @ rows.T  # numpy's BLAS, as the buffer's next z-scoring or sampling calls it
    return 1000 * (time.perf_counter() - start) / updates


KINDS = ("sculley", "scikit-learn as it comes", "lcer's SklearnMiniBatchKMeans")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--updates", type=int, default=60)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    z = np.random.default_rng(0).normal(size=(FIRST + BATCH * args.updates, 75))
    z = z.astype(np.float32)
    blas = sorted({lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"})
    cases = [(kind, one) for kind in KINDS for one in (False, True)]
    times: dict[tuple[str, bool], list[float]] = {case: [] for case in cases}
    for _ in range(args.repeats):  # alternated, so that load hits every case alike
        for kind, one in cases:
            limit = threadpool_limits(limits=1, user_api="blas") if one else nullcontext()
            with limit:
                times[(kind, one)].append(per_update_ms(z, kind, args.updates))
    ours = float(np.median(times[(KINDS[2], False)]))
    lines = [
        f"# scikit-learn's mini-batch k-means beside numpy's BLAS\n\n{machine_line()}; BLAS "
        f"threads {blas}\n",
        "| k-means | numpy's BLAS | ms per update + matmul | over lcer's at its BLAS |",
        "|---|---|---|---|",
    ]
    for (kind, one), values in times.items():
        ms = float(np.median(values))
        blas_text = "1 thread" if one else "its threads"
        lines.append(f"| {kind} | {blas_text} | {ms:.2f} | {ms / ours:.1f}x |")
    text = "\n".join(lines) + "\n"
    print(text)
    (RESULTS / "sklearn_blas_threads.md").write_text(text)


if __name__ == "__main__":
    main()
