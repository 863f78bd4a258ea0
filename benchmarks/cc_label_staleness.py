"""How stale LCER-CC's stored labels are, and how far that moves the mixup targets.

LCER-CC pairs a sampled transition with the statistics of one cluster. With
``label_mode = "stored"`` that cluster is the one the transition entered the statistics
with; with ``"predict"`` (Algorithm 4.1's line 19) it is the nearest centre at sampling
time. The centres move and the z-space's standardization drifts, so old labels go stale.
This loads LCER-CC checkpoints' replay buffers and prints, per tenth of the buffer by age
(oldest first): the share of transitions whose stored label is not their nearest centre
now; their squared z-distance to the stored and to the nearest centre; the squared
distance, per feature standardized by the buffer's std, of their (s, a, r, s') to the
cluster mean each label points at (the mean Eq. 4.3 draws the partner around); and the
gap between their reward and that mean's reward. Both labels exist in either mode, since
every update stores the labels its mini-batch got.

    python benchmarks/cc_label_staleness.py RUN/checkpoints/step_0000010000 [...] \
        [--bins 10] [--out NAME]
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

from lcer.clustering import nearest_center


def staleness(buffer, n_bins: int) -> dict:
    """Per age bin: stale share, z-distances, target distances, reward gaps (see module)."""
    strategy, view = buffer.strategy, buffer.view
    n = view.n_stored
    if n == 0 or strategy.kmeans.centers is None:
        raise ValueError("the buffer has no fitted clusters yet")
    slots = oldest_first_slots(buffer)
    stored = strategy.labels[slots].astype(np.int64)
    if (stored < 0).any():
        raise ValueError(f"{int((stored < 0).sum())} stored transitions have no label")
    z = view.z(slots)
    centers = strategy.kmeans.centers
    nearest, d_nearest = nearest_center(z, centers, "numpy")
    d_stored = ((z - centers[stored]) ** 2).sum(axis=1)
    x = strategy.features(view.gather(slots))
    scale = x.std(axis=0) + 1e-8
    err_stored = (((x - strategy.mean[stored]) / scale) ** 2).mean(axis=1)
    err_nearest = (((x - strategy.mean[nearest]) / scale) ** 2).mean(axis=1)
    r_col = view.obs_dim + view.action_dim
    gap_stored = np.abs(x[:, r_col] - strategy.mean[stored, r_col])
    gap_nearest = np.abs(x[:, r_col] - strategy.mean[nearest, r_col])
    rows = []
    for part in [*np.array_split(np.arange(n), n_bins), np.arange(n)]:
        rows.append(
            {
                "stale_%": 100 * float(np.mean(stored[part] != nearest[part])),
                "z_sq_stored": float(d_stored[part].mean()),
                "z_sq_nearest": float(d_nearest[part].mean()),
                "target_sq_stored": float(err_stored[part].mean()),
                "target_sq_nearest": float(err_nearest[part].mean()),
                "reward_gap_stored": float(gap_stored[part].mean()),
                "reward_gap_nearest": float(gap_nearest[part].mean()),
            }
        )
    sizes = strategy.count
    return {
        "n_stored": n,
        "label_mode": strategy.label_mode,
        "kmeans": type(strategy.kmeans).__name__,
        "cluster_sizes": (int(sizes.min()), int(np.median(sizes)), int(sizes.max())),
        "rows": rows,
    }


def table(result: dict) -> list[str]:
    head = (
        "| age tenth | stale % | z² stored | z² nearest | target² stored | target² nearest "
        "| reward gap stored | reward gap nearest |"
    )
    lines = [head, "|" + "---|" * 8]
    for i, row in enumerate(result["rows"]):
        name = "all" if i == len(result["rows"]) - 1 else str(i)
        values = " | ".join(f"{v:.3g}" if k != "stale_%" else f"{v:.1f}" for k, v in row.items())
        lines.append(f"| {name} | {values} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoints", nargs="+", type=Path)
    parser.add_argument("--bins", type=int, default=10)
    parser.add_argument(
        "--out", type=result_name, help="write benchmarks/results/cc_label_staleness_OUT.md"
    )
    args = parser.parse_args()
    lines = [f"# LCER-CC label staleness\n\n{machine_line()}\n"]
    for checkpoint in args.checkpoints:
        buffer, config = load_cc_checkpoint(checkpoint)
        result = staleness(buffer, args.bins)
        small, median, large = result["cluster_sizes"]
        lines += [
            f"## {checkpoint}\n",
            f"{config['env']} {config['agent']} seed {config['seed']}; label_mode "
            f"{result['label_mode']}, {result['kmeans']}; {result['n_stored']} stored; "
            f"cluster sizes min / median / max {small} / {median} / {large}\n",
            *table(result),
            "",
        ]
    text = "\n".join(lines)
    print_and_write(text, "cc_label_staleness", args.out)


if __name__ == "__main__":
    main()
