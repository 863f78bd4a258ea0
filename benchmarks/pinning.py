"""What `lcer train --cores` buys a run that shares the machine with busy processes.

JAX starts one thread per usable core, and a step's threads wait on each other; next to
processes that keep every core busy, an unpinned run's second thread takes turns from them,
and its own steps wait for the thread that lost its turn. `--cores N` keeps the run on one
core with one thread.

Two neighbours (UTD-20 Hopper-v5 runs, `--cores 0` and `--cores 1`) train throughout, and a
short measured run (UTD-20 Hopper-v5 by default) trains beside them, unpinned and with
`--cores 0` in turn (the order alternates per repeat). Each process runs in its own session,
as runs started from separate shells do, so the kernel's autogroups share the CPU between
them. Reported per variant: the measured run's training time per 100 policy steps (its
progress rows, so imports, JIT compilation and the warm-up are not in it) and the neighbours'
policy steps per minute while it ran. The machine's other work stays in the figures: run it
on an otherwise idle machine.

    python benchmarks/pinning.py [--steps 200] [--repeats 2] [--env ID --agent NAME] [--out NAME]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine_line, print_and_write, result_name

from lcer.rundir import RunDirectory

ENV, AGENT = "Hopper-v5", "sac-utd20"
ROW_EVERY = 25  # progress rows this often: the resolution of both timings


def _train_args(out: Path, name: str, steps: int, env: str = ENV, agent: str = AGENT) -> list[str]:
    return [
        sys.executable,
        "-m",
        "lcer",
        "train",
        "--env",
        env,
        "--agent",
        agent,
        "--out",
        str(out),
        "--name",
        name,
        "--steps",
        str(steps),
        "--learning-starts",
        "100",
        "--eval-every",
        str(ROW_EVERY),
        "--eval-episodes",
        "1",
        "--checkpoint-every",
        str(10 * steps),
        "--checkpoint-minutes",
        "0",
        "--no-progress",
    ]


def _rows(run: RunDirectory) -> list[tuple[float, float]]:
    """(policy steps, training seconds) of each progress row written so far."""
    return [(row["timesteps"], row["wall_time_s"]) for row in run.read_progress()]


def _wait_for_rows(run: RunDirectory, n: int, process: subprocess.Popen, timeout: float) -> None:
    deadline = time.time() + timeout
    while len(_rows(run)) < n:
        if process.poll() is not None:
            sys.exit(f"{run.path}: the run ended early ({process.returncode})")
        if time.time() > deadline:
            sys.exit(f"{run.path}: no {n} progress rows in {timeout:.0f} s")
        time.sleep(1)


def _neighbour_steps(neighbours: list[RunDirectory]) -> list[float]:
    return [rows[-1][0] if (rows := _rows(run)) else 0.0 for run in neighbours]


def measure(
    out: Path, name: str, run: argparse.Namespace, cores: str | None, neighbours: list[RunDirectory]
):
    """(training seconds per 100 steps, the neighbours' mean steps per minute meanwhile)."""
    args = _train_args(out, name, run.steps, run.env, run.agent)
    args += ["--cores", cores] if cores else []
    before, start = _neighbour_steps(neighbours), time.time()
    done = subprocess.run(args, capture_output=True, text=True, start_new_session=True)
    if done.returncode != 0:
        sys.exit(f"the measured run {name} failed ({done.returncode}): {done.stderr[-2000:]}")
    after, minutes = _neighbour_steps(neighbours), (time.time() - start) / 60
    rows = _rows(RunDirectory(out / name))
    (s0, t0), (s1, t1) = rows[0], rows[-1]  # from the first row on: JIT compiled by then
    rate = float(np.mean([(a - b) / minutes for a, b in zip(after, before, strict=True)]))
    return 100 * (t1 - t0) / (s1 - s0), rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200, help="policy steps per measured run")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--env", default=ENV, help=f"the measured run's (default {ENV})")
    parser.add_argument("--agent", default=AGENT, help=f"the measured run's (default {AGENT})")
    parser.add_argument("--out", type=result_name, help="also write results/pinning_OUT.md")
    args = parser.parse_args()
    if args.steps < 2 * ROW_EVERY or args.repeats < 1:
        parser.error(f"--steps must be at least {2 * ROW_EVERY} and --repeats at least 1")
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        sys.exit("pinning.py needs two usable cores (one neighbour on each)")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        neighbours = [
            subprocess.Popen(
                [*_train_args(out, f"neighbour{core}", 100_000), "--cores", str(core)],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                start_new_session=True,  # each its own session (and scheduler group)
            )
            for core in cores[:2]
        ]
        runs = [RunDirectory(out / f"neighbour{core}") for core in cores[:2]]
        try:
            for run, process in zip(runs, neighbours, strict=True):
                _wait_for_rows(run, 2, process, timeout=600)  # both past their JIT
            times: dict[str, list[tuple[float, float]]] = {"unpinned": [], "--cores": []}
            for repeat in range(args.repeats):
                order = ["unpinned", "--cores"] if repeat % 2 == 0 else ["--cores", "unpinned"]
                for variant in order:
                    core = str(cores[0]) if variant == "--cores" else None
                    name = f"measured_{variant.strip('-')}_{repeat}"
                    times[variant].append(measure(out, name, args, core, runs))
        finally:
            for process in neighbours:
                process.kill()
                process.wait()
    medians = {k: np.median(np.array(v), axis=0) for k, v in times.items()}
    lines = [
        f"# {args.env} {args.agent} beside two pinned UTD-20 {ENV} runs "
        f"({args.steps} policy steps, {args.repeats} repeats, medians)",
        "",
        machine_line(),
        "",
        "| measured run | training s per 100 steps | neighbours' steps per min |",
        "|---|---|---|",
    ]
    for variant, label in (("unpinned", "unpinned"), ("--cores", f"`--cores {cores[0]}`")):
        per_100, rate = medians[variant]
        lines.append(f"| {label} | {per_100:.1f} | {rate:.1f} |")
    ratio = medians["unpinned"][0] / medians["--cores"][0]
    neighbours_ratio = medians["--cores"][1] / max(medians["unpinned"][1], 1e-9)
    lines += [
        "",
        f"unpinned / pinned training time: {ratio:.2f}; the neighbours' pace beside the pinned "
        f"run / beside the unpinned one: {neighbours_ratio:.2f}",
    ]
    print_and_write("\n".join(lines) + "\n", "pinning", args.out)


if __name__ == "__main__":
    main()
