"""Cost of PER's batched SumTree update: the library's (one sort, then each level drops
the repeats of an already sorted array) against re-sorting every level with ``np.unique``,
side by side on copies of one tree, with the same batches; the two trees must come out
equal. A per-step PER run (``per-utd20``) makes 20 such updates of 256 leaves per env step.

    python benchmarks/sum_tree_update.py [--batch 256] [--repeats 301]
"""

from __future__ import annotations

import argparse
import copy

import numpy as np
from _common import RESULTS, machine_line, median_time

from lcer.buffers.per import SumTree


def unique_per_level_update(tree: SumTree, indices: np.ndarray, values: np.ndarray) -> None:
    """The reference: the same update with ``np.unique`` at every level."""
    nodes = tree.leaf_start + indices
    tree.sums[nodes] = values
    tree.mins[nodes] = values
    nodes = np.unique(nodes // 2)
    while True:
        left, right = 2 * nodes, 2 * nodes + 1
        tree.sums[nodes] = tree.sums[left] + tree.sums[right]
        tree.mins[nodes] = np.minimum(tree.mins[left], tree.mins[right])
        if nodes[0] == 1:
            return
        nodes = np.unique(nodes // 2)


def timed_row(
    capacity: int, batch: int, repeats: int, rng: np.random.Generator
) -> tuple[str, float]:
    """One table row and its speed-up: both updates' median times on copies of one tree."""
    library = SumTree(capacity)
    library.update(np.arange(capacity), rng.random(capacity))
    reference = copy.deepcopy(library)
    batches = [(rng.integers(0, capacity, batch), rng.random(batch)) for _ in range(repeats)]
    for indices, values in batches:  # same batches, same order: equal trees
        library.update(indices, values)
        unique_per_level_update(reference, indices, values)
    if not (
        np.array_equal(library.sums, reference.sums)
        and np.array_equal(library.mins, reference.mins)
    ):
        raise AssertionError("the two updates disagree")
    indices, values = batches[0]
    ours = median_time(lambda: library.update(indices, values), repeats)
    theirs = median_time(lambda: unique_per_level_update(reference, indices, values), repeats)
    row = f"| {capacity:,} | {theirs * 1e6:.0f} | {ours * 1e6:.0f} | {theirs / ours:.2f} |"
    return row, theirs / ours


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=301)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    capacities = (100_000, 1_000_000)
    rows, speedups = zip(
        *(timed_row(c, args.batch, args.repeats, rng) for c in capacities), strict=True
    )
    lines = [
        machine_line(),
        "",
        f"SumTree.update of {args.batch} random leaves (with repeats); medians of "
        f"{args.repeats}; both trees checked equal after {args.repeats} shared batches",
        "",
        "| capacity | np.unique per level: µs | library: µs | speed-up |",
        "|---|---|---|---|",
        *rows,
        "",
        "library / np.unique per level, speed-up: "
        + ", ".join(f"{x:.2f} ({c:,} leaves)" for x, c in zip(speedups, capacities, strict=True)),
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    (RESULTS / "sum_tree_update.md").write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
