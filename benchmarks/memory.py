"""Memory of the buffers: bytes per stored transition at capacity 1M, and a long soak.

``bytes``: each buffer at capacity 1 000 000 with Hopper-v5's sizes (11-dim float64
observations as SB3 stores them, 3-dim actions), filled with 1M transitions and given one
cluster update, each in a fresh process: the bytes of every numpy array the buffer holds
(each counted once) per transition, and the process' resident memory after the update and
at its peak, against SB3's ``ReplayBuffer``.

``soak``: ``--soak-steps`` transitions streamed through LCER-RM, LCER-CC and NMER with
``--soak-capacity`` slots (so the buffer wraps many times), a cluster update every 1 000
transitions and a sample of 5 120 after each; resident memory is sampled every 10 000
transitions. Once the buffer is full it must stay flat.

    python benchmarks/memory.py bytes [--capacity 1000000]
    python benchmarks/memory.py soak [--soak-steps 500000] [--soak-capacity 50000]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, machine_line

OBS_DIM, ACT_DIM = 11, 3
KINDS = ("sb3", "lcer-rm", "lcer-cc", "nmer", "per", "mbpo")


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def array_bytes(root: object) -> int:
    """Bytes of every numpy array reachable from ``root``'s attributes (each once)."""
    seen: set[int] = set()
    total = 0
    stack = [root]
    while stack:
        obj = stack.pop()
        if id(obj) in seen:
            continue
        seen.add(id(obj))
        if isinstance(obj, np.ndarray):
            base = obj if obj.base is None else obj.base
            if id(base) not in seen or base is obj:
                seen.add(id(base))
                total += base.nbytes if isinstance(base, np.ndarray) else obj.nbytes
            continue
        if isinstance(obj, dict):
            stack.extend(obj.values())
        elif isinstance(obj, list | tuple | set):
            stack.extend(obj)
        elif hasattr(obj, "__dict__") and type(obj).__module__.startswith(("lcer", "stable")):
            stack.extend(vars(obj).values())
    return total


def make_buffer(kind: str, capacity: int, update_every: int | None = None):
    from gymnasium import spaces
    from stable_baselines3.common.buffers import ReplayBuffer

    from lcer import LCERReplayBuffer, NMERReplayBuffer
    from lcer.buffers.mbpo import MBPOReplayBuffer
    from lcer.buffers.per import PrioritizedReplayBuffer

    obs = spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float64)  # Hopper's space dtype
    act = spaces.Box(-1.0, 1.0, (ACT_DIM,), np.float32)
    common = {"termination_fn": "Hopper-v5", "seed": 0, "defer_first_fit": False}
    if kind == "sb3":
        return ReplayBuffer(capacity, obs, act, "cpu")
    if kind in ("lcer-rm", "lcer-cc"):
        return LCERReplayBuffer(
            capacity, obs, act, "cpu", variant=kind[-2:], update_every=update_every, **common
        )
    if kind == "nmer":
        return NMERReplayBuffer(capacity, obs, act, "cpu", update_every=update_every, **common)
    if kind == "per":
        return PrioritizedReplayBuffer(capacity, obs, act, "cpu", seed=0)
    return MBPOReplayBuffer(capacity, obs, act, "cpu", termination_fn="Hopper-v5", seed=0)


def fill_directly(buf, n: int, seed: int = 0) -> None:
    """``n`` Hopper-like transitions written in place (the add loop is not what is measured)."""
    rng = np.random.default_rng(seed)
    chunk = 100_000
    for start in range(0, n, chunk):
        rows = slice(start, min(n, start + chunk))
        size = rows.stop - rows.start
        buf.observations[rows, 0] = rng.normal(size=(size, OBS_DIM))
        buf.next_observations[rows, 0] = rng.normal(size=(size, OBS_DIM))
        buf.actions[rows, 0] = rng.uniform(-1, 1, size=(size, ACT_DIM))
        buf.rewards[rows, 0] = rng.normal(size=size)
    buf.pos, buf.full = n % buf.buffer_size, n >= buf.buffer_size
    if hasattr(buf, "_pending_rows"):
        buf._pending_rows = list(range(n))
    if hasattr(buf, "tree"):
        buf.tree.update(np.arange(n), np.ones(n))


def one_kind(kind: str, capacity: int, update: bool = True) -> dict:
    """Child process: build, fill, update (unless ``update`` is false: the arrays are
    allocated at construction, so their bytes do not depend on it); its figures."""
    make_buffer(kind, 10)  # the imports, so that the baseline holds the libraries
    base = rss_mb()
    buf = make_buffer(kind, capacity)
    fill_directly(buf, capacity)
    start = time.perf_counter()
    if update and hasattr(buf, "cluster_update"):
        buf.cluster_update()
    update_s = time.perf_counter() - start if update else float("nan")
    buf.sample(5120)
    arrays = array_bytes(buf)
    return {
        "kind": kind,
        "bytes_per_transition": arrays / capacity,
        "arrays_mb": arrays / 2**20,
        "rss_mb": rss_mb() - base,
        "peak_rss_mb": peak_rss_mb() - base,
        "update_s": update_s,
    }


def bytes_table(capacity: int) -> str:
    results = []
    for kind in KINDS:
        out = subprocess.run(
            [sys.executable, __file__, "_one", kind, "--capacity", str(capacity)],
            capture_output=True,
            text=True,
            check=True,
        )
        results.append(json.loads(out.stdout.strip().splitlines()[-1]))
        print(results[-1], flush=True)
    base = results[0]["bytes_per_transition"]
    lines = [
        f"## Bytes per stored transition at capacity {capacity:,} (Hopper-v5 sizes)",
        "",
        "| buffer | bytes / transition | x SB3 | arrays (MiB) | RSS after update (MiB) "
        "| peak RSS (MiB) | update (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    names = {"sb3": "SB3 ReplayBuffer", "mbpo": "MBPO (real data; pool not counted)"}
    for r in results:
        lines.append(
            f"| {names.get(r['kind'], r['kind'])} | {r['bytes_per_transition']:.0f} "
            f"| {r['bytes_per_transition'] / base:.2f} | {r['arrays_mb']:.0f} "
            f"| {r['rss_mb']:.0f} | {r['peak_rss_mb']:.0f} | {r['update_s']:.1f} |"
        )
    largest = max(results[1:], key=lambda r: r["bytes_per_transition"], default=results[0])
    lines += [
        "",
        f"the largest buffer per stored transition: {names.get(largest['kind'], largest['kind'])}"
        f", {largest['bytes_per_transition'] / base:.2f}x SB3's ReplayBuffer",
    ]
    return "\n".join(lines) + "\n"


def soak(kind: str, steps: int, capacity: int) -> list[tuple[int, float]]:
    buf = make_buffer(kind, capacity, update_every=1000)
    rng = np.random.default_rng(0)
    samples = [(0, rss_mb())]
    block = 1000
    for start in range(0, steps, block):
        obs = rng.normal(size=(block, OBS_DIM))
        nxt = rng.normal(size=(block, OBS_DIM))
        act = rng.uniform(-1, 1, size=(block, ACT_DIM)).astype(np.float32)
        rew = rng.normal(size=block)
        for t in range(block):
            done = np.array([(start + t + 1) % 1000 == 0])
            buf.add(obs[t : t + 1], nxt[t : t + 1], act[t : t + 1], rew[t : t + 1], done, [{}])
        buf.sample(5120)
        if (start + block) % 10_000 == 0:
            samples.append((start + block, rss_mb()))
    return samples


def soak_table(steps: int, capacity: int) -> str:
    lines = [
        f"## Soak: {steps:,} transitions through {capacity:,} slots, update every 1 000",
        "",
        "| buffer | RSS when first full (MiB) | RSS at the end (MiB) | min / max once full "
        "| growth once full | wall (s) |",
        "|---|---|---|---|---|---|",
    ]
    growths: dict[str, float] = {}
    for kind in ("lcer-rm", "lcer-cc", "nmer"):
        start = time.perf_counter()
        out = subprocess.run(
            [sys.executable, __file__, "_soak", kind, "--soak-steps", str(steps),
             "--soak-capacity", str(capacity)],
            capture_output=True, text=True, check=True,
        )  # fmt: skip
        samples = json.loads(out.stdout.strip().splitlines()[-1])
        full = [rss for step, rss in samples if step >= capacity]
        growth = (full[-1] - full[0]) / full[0]
        lines.append(
            f"| {kind} | {full[0]:.0f} | {full[-1]:.0f} | {min(full):.0f} / {max(full):.0f} "
            f"| {100 * growth:+.1f}% | {time.perf_counter() - start:.0f} |"
        )
        print(lines[-1], flush=True)
        growths[kind] = growth
    worst = max(growths, key=growths.__getitem__)
    lines += ["", f"largest growth once full: {worst}, {100 * growths[worst]:+.1f}%"]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("mode", choices=["bytes", "soak", "_one", "_soak"])
    parser.add_argument("kind", nargs="?")
    parser.add_argument("--capacity", type=int, default=1_000_000)
    parser.add_argument("--soak-steps", type=int, default=500_000)
    parser.add_argument("--soak-capacity", type=int, default=50_000)
    parser.add_argument("--no-update", action="store_true", help="_one: skip the update")
    args = parser.parse_args()
    if args.mode == "_one":
        print(json.dumps(one_kind(args.kind, args.capacity, update=not args.no_update)))
        return
    if args.mode == "_soak":
        print(json.dumps(soak(args.kind, args.soak_steps, args.soak_capacity)))
        return
    text = machine_line() + "\n\n"
    if args.mode == "bytes":
        text += bytes_table(args.capacity)
    else:
        text += soak_table(args.soak_steps, args.soak_capacity)
    print(text)
    path = RESULTS / f"memory_{args.mode}.md"
    path.write_text(text)
    print(f"written to {path}")


if __name__ == "__main__":
    main()
