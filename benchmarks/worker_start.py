"""What a suite's worker costs to start: a fresh interpreter per run against a fork of one
server that imported the training stack once (``lcer.experiments.runner.worker_context``).

Each run of a suite has a process of its own, so no thread pool is shared. Started as a fresh
interpreter, each paid the imports of torch, SB3 and scikit-learn (and JAX, flax and TFP for
SBX), longer than a short run trains. The runner now forks its workers from a server that
imported them once, at the first pool's start.

Measured: the wall time of ``run_jobs`` on ``--jobs`` jobs over 2 workers, each job importing
what a ``TrainJob`` of its framework imports (``TrainJob.imports``) and training nothing. Each
repeat is a new process, which runs two pools one after the other: ``spawn`` (a fresh
interpreter per job, the runner before) or ``forkserver`` (the runner now; its first pool
starts the server, the second finds it running). Variants alternate over repeats; medians.

    python benchmarks/worker_start.py [--jobs 4] [--repeats 2] [--out NAME]
"""

from __future__ import annotations

import argparse
import importlib
import json
import multiprocessing as mp
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine_line, print_and_write, result_name

from lcer.experiments import runner
from lcer.experiments.jobs import Job, Rows, TrainJob

FRAMEWORKS = ("sb3", "sbx")
VARIANTS = ("spawn", "forkserver")


@dataclass(frozen=True)
class ImportJob(Job):
    """Imports what a training run of ``framework`` imports, and trains nothing."""

    framework: str = "sb3"
    env: str = "imports"
    agent: str = "only"
    seed: int = 0

    @property
    def imports(self) -> tuple[str, ...]:
        return TrainJob("InvertedPendulum-v5", "sac", 0, {"framework": self.framework}).imports

    def check(self) -> None:
        pass

    def run(self, out: str | Path) -> Rows:
        for name in self.imports:
            importlib.import_module(name)
        return []

    def mismatch(self, out: str | Path) -> str | None:
        return None


def _pools(variant: str, framework: str, n_jobs: int) -> list[float]:
    """Wall times of two pools of ``n_jobs`` jobs, in this (new) process."""
    if variant == "spawn":
        runner.worker_context = lambda imports: mp.get_context("spawn")  # the runner before
    times = []
    for pool in range(2):
        jobs = [ImportJob(framework, seed=100 * pool + seed) for seed in range(n_jobs)]
        start = time.perf_counter()
        outcomes = runner.run_jobs(jobs, tempfile.mkdtemp(), workers=2)
        times.append(time.perf_counter() - start)
        errors = [o.error for o in outcomes if not o.ok]
        if errors:
            sys.exit(f"{variant} {framework}: {errors[0]}")
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--jobs", type=int, default=4, help="jobs per pool (2 workers)")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--out", type=result_name, help="also write results/worker_start_NAME.md")
    parser.add_argument("--one", nargs=2, metavar=("VARIANT", "FRAMEWORK"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:  # a repeat: this process's two pools, as JSON
        print(json.dumps(_pools(*args.one, args.jobs)))
        return
    times: dict[tuple[str, str], list[list[float]]] = {}
    for repeat in range(args.repeats):
        for framework in FRAMEWORKS:
            order = VARIANTS if repeat % 2 == 0 else VARIANTS[::-1]
            for variant in order:
                command = [sys.executable, __file__, "--one", variant, framework]
                done = subprocess.run(
                    [*command, "--jobs", str(args.jobs)], capture_output=True, text=True
                )
                if done.returncode:
                    sys.exit(done.stderr.strip().splitlines()[-1])
                pools = json.loads(done.stdout.strip().splitlines()[-1])
                times.setdefault((variant, framework), []).append(pools)
    medians = {key: np.median(np.array(value), axis=0) for key, value in times.items()}
    lines = [
        f"# Starting {args.jobs} suite jobs on 2 workers, twice per process "
        f"({args.repeats} repeats, medians, s)",
        "",
        machine_line(),
        "",
        "| framework | spawn: 1st pool | spawn: 2nd pool | forkserver: 1st pool "
        "| forkserver: 2nd pool | spawn / forkserver, 2nd pool |",
        "|---|---|---|---|---|---|",
    ]
    for framework in FRAMEWORKS:
        spawn, fork = medians[("spawn", framework)], medians[("forkserver", framework)]
        lines.append(
            f"| {framework} | {spawn[0]:.1f} | {spawn[1]:.1f} | {fork[0]:.1f} | {fork[1]:.1f} "
            f"| {spawn[1] / fork[1]:.1f} |"
        )
    first = {f: medians[("spawn", f)][0] / medians[("forkserver", f)][0] for f in FRAMEWORKS}
    lines += [
        "",
        "spawn / forkserver, first pool (server start included): "
        + ", ".join(f"{f} {ratio:.2f}" for f, ratio in first.items()),
    ]
    print_and_write("\n".join(lines) + "\n", "worker_start", args.out)


if __name__ == "__main__":
    main()
