"""How well LCER-CC's online k-means covers the stored transitions: ours (``"sculley"``,
Algorithm C.7) against scikit-learn's ``MiniBatchKMeans.partial_fit`` (the thesis' code).

The two differ in two places beyond the per-centre step they share: scikit-learn seeds its
centres with k-means++ on the first batch (ours: random rows of it), and every
``10 * n_clusters`` samples it moves the centres whose count is below 1% of the largest to
random rows of the batch (ours never moves a centre no sample reaches). In a stream that
drifts (a policy that learns) a centre left where the first episodes were stays there.

For each LCER-CC checkpoint this prints, for the run's own centres and for both backends
replaying the buffer's transitions oldest first in the run's update batches (``--batch``
rows per update, the first batch what is left over: the warm-up, fitted at the first
sample; z taken with the buffer's standardization of now, the run's own having drifted on
the way): the k-means objective on everything stored over that of a
converged scikit-learn ``KMeans`` (k-means++, best of 3); the share of centres that are no
stored transition's nearest; and the largest cluster's share of the transitions.

    python benchmarks/cc_cluster_quality.py RUN/checkpoints/step_0000010000 [...] \
        [--batch 250] [--replays 3] [--out NAME]

``--batch`` defaults to a ShadowHand episode as a HER buffer stores it: 50 steps, each with
its 4 relabelled copies.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import (
    load_cc_checkpoint,
    machine_line,
    oldest_first_slots,
    print_and_write,
    result_name,
)
from sklearn.cluster import KMeans

from lcer.clustering import MINIBATCH_BACKENDS, inertia, make_minibatch_kmeans, nearest_center


def coverage(z: np.ndarray, centers: np.ndarray, reference: float) -> dict:
    """Objective over the converged fit's, dead-centre share and largest-cluster share."""
    labels = nearest_center(z, centers, "numpy")[0]
    sizes = np.bincount(labels, minlength=len(centers))
    return {
        "inertia_ratio": inertia(z, centers) / reference,
        "dead_%": 100 * float(np.mean(sizes == 0)),
        "largest_%": 100 * float(sizes.max() / len(z)),
    }


def replay(z: np.ndarray, first: int, batch: int, backend: str, k: int, seed: int) -> np.ndarray:
    """The centres an online k-means ends with after the stream ``z``: ``first`` rows, then
    ``batch`` rows per update."""
    kmeans = make_minibatch_kmeans(backend, k, "numpy")
    rng = np.random.default_rng(seed)
    kmeans.partial_fit(z[:first], rng)
    for start in range(first, len(z), batch):
        kmeans.partial_fit(z[start : start + batch], rng)
    return kmeans.centers


def measure(buffer, batch: int, replays: int) -> dict:
    strategy, view = buffer.strategy, buffer.view
    if strategy.kmeans.centers is None or buffer.n_cluster_updates == 0:
        raise ValueError("the buffer has no fitted clusters yet")
    z = view.z(oldest_first_slots(buffer))
    k = strategy.n_clusters
    first = len(z) - (buffer.n_cluster_updates - 1) * batch
    if (buffer.full and buffer.pos != 0) or not batch <= first < len(z):
        raise ValueError(
            f"{len(z)} stored rows do not split into {buffer.n_cluster_updates} updates of "
            f"--batch {batch} rows after a first fit of more (a wrapped buffer, or another "
            "batch size)"
        )
    reference = KMeans(k, n_init=3, random_state=0).fit(z).inertia_
    rows = {"the run's own": coverage(z, strategy.kmeans.centers, reference)}
    for backend in MINIBATCH_BACKENDS:
        runs = [
            coverage(z, replay(z, first, batch, backend, k, seed), reference)
            for seed in range(replays)
        ]
        rows[f"{backend} replay"] = {key: float(np.mean([r[key] for r in runs])) for key in runs[0]}
    return {"n": len(z), "k": k, "first": first, "batch": batch, "rows": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoints", nargs="+", type=Path)
    parser.add_argument("--batch", type=int, default=250, help="rows per cluster update")
    parser.add_argument("--replays", type=int, default=3, help="replays (seeds) per backend")
    parser.add_argument(
        "--out", type=result_name, help="write benchmarks/results/cc_cluster_quality_OUT.md"
    )
    args = parser.parse_args()
    lines = [f"# LCER-CC cluster coverage\n\n{machine_line()}\n"]
    for checkpoint in args.checkpoints:
        buffer, config = load_cc_checkpoint(checkpoint)
        try:
            result = measure(buffer, args.batch, args.replays)
        except ValueError as exc:
            sys.exit(f"{checkpoint}: {exc}")
        lines += [
            f"## {checkpoint}\n",
            f"{config['env']} {config['agent']} seed {config['seed']}; the run's "
            f"{type(buffer.strategy.kmeans).__name__}, label_mode {buffer.strategy.label_mode}; "
            f"{result['n']} stored, {result['k']} clusters; replayed as a first fit of "
            f"{result['first']} rows, then batches of {result['batch']} "
            f"({args.replays} replays per backend)\n",
            "| centres | inertia / converged KMeans | dead centres % | largest cluster % |",
            "|---|---|---|---|",
        ]
        for name, row in result["rows"].items():
            lines.append(
                f"| {name} | {row['inertia_ratio']:.3f} | {row['dead_%']:.1f} "
                f"| {row['largest_%']:.1f} |"
            )
        lines.append("")
    text = "\n".join(lines)
    print_and_write(text, "cc_cluster_quality", args.out)


if __name__ == "__main__":
    main()
