"""One MBPO model fit against one LCER-RM refit, on the same Hopper-v5 data, at 10k ... 50k.

Thesis Table 5.11 compares the cumulative cost of MBPO's dynamics-model fit with the cluster
update; this measures the single update both agents run on a schedule: MBPO's ensemble fit
(7 members, [200] x 5, early stopping on a 20% hold-out, fresh ensemble per size) and
LCER-RM's refit (warm-started k-means with k = 1000 plus labeling, after a cold first fit),
on the first n transitions of a recorded SBX SAC stream of Hopper-v5 (``record_streams.py``).
Both run in this process, alternating, so the ratio is measured side by side.

    python benchmarks/model_fit_vs_refit.py [--sizes 10000 20000 30000 40000 50000]
"""

from __future__ import annotations

import argparse
import time

from _common import RESULTS, feed, machine_line, record_stream, spaces_for

from lcer import LCERReplayBuffer
from lcer.mbpo.dynamics import GaussianEnsemble
from lcer.termination import never_terminates


def lcer_rm_refit(data: dict, n: int) -> float:
    """Seconds of one warm refit with n stored transitions (the cold first fit excluded)."""
    obs_space, act_space = spaces_for(data)
    buffer = LCERReplayBuffer(
        n,
        obs_space,
        act_space,
        device="cpu",
        termination_fn=never_terminates,
        seed=0,
        variant="rm",
        n_clusters=1000,
    )
    for _ in feed(buffer, data, n - 1000, with_dones=False):
        pass
    buffer.cluster_update()  # cold: k-means++ seeding on n - 1000 rows
    for _ in feed_tail(buffer, data, n - 1000, n):
        pass
    start = buffer.cluster_update_time
    buffer.cluster_update()  # warm, with the last 1000 rows new: what an episode end costs
    return buffer.cluster_update_time - start


def feed_tail(buffer, data: dict, lo: int, hi: int):
    tail = {key: value[lo:hi] for key, value in data.items()}
    yield from feed(buffer, tail, hi - lo, with_dones=False)


def mbpo_fit(data: dict, n: int) -> tuple[float, int]:
    model = GaussianEnsemble(data["obs"].shape[1], data["actions"].shape[1], seed=0)
    result = model.fit(
        data["obs"][:n], data["actions"][:n], data["next_obs"][:n], data["rewards"][:n]
    )
    return result.seconds, result.epochs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--sizes", nargs="+", type=int, default=[10_000, 20_000, 30_000, 40_000, 50_000]
    )
    args = parser.parse_args()
    data = record_stream("Hopper-v5", 50_000)
    lines = [
        "| n stored | LCER-RM refit: s | MBPO model fit: s (epochs) | ratio MBPO / LCER-RM |",
        "|---|---|---|---|",
    ]
    print(machine_line())
    lcer_rm_refit(data, 2000)  # first-call costs (faiss threads, allocations) out of the table
    ratios = []
    for n in args.sizes:
        start = time.perf_counter()
        refit = lcer_rm_refit(data, n)
        fit, epochs = mbpo_fit(data, n)
        lines.append(f"| {n} | {refit:.2f} | {fit:.1f} ({epochs}) | {fit / refit:.0f}x |")
        print(lines[-1], f"[{time.perf_counter() - start:.0f} s wall]", flush=True)
        ratios.append(fit / refit)
    lines += [
        "",
        f"one MBPO model fit costs {min(ratios):.0f}x to {max(ratios):.0f}x one LCER-RM refit "
        f"at n = {min(args.sizes):,} ... {max(args.sizes):,}",
    ]
    table = "\n".join(lines)
    print("\n" + table)
    (RESULTS / "model_fit_vs_refit.md").write_text(machine_line() + "\n\n" + table + "\n")


if __name__ == "__main__":
    main()
