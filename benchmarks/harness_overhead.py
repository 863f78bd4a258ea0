"""Harness overhead: ``lcer train`` against a bare SBX ``SAC.learn`` doing the same work.

Hopper-v5 with ``sac-utd20`` (Table B.2's UTD), the preset's 5000 warm-up steps, then
``--after`` steps of training (default 2000, i.e. 40 000 gradient steps): ``SAC.learn(5000 +
after)`` against ``lcer train --steps after`` (today's protocol plays the warm-up first and
does not count it), and the script checks that both made the same number of gradient steps.
``lcer train`` adds its evaluations (every 1000 steps, 10 episodes), the checkpoint of model
and replay buffer at the end, TensorBoard logging and ``progress.csv``. Both runs are timed
in this process, one after the other (the order alternates between repeats), with the same
seed and hyperparameters, after a warm-up run that compiles the JAX training step once.
Each run is timed in wall and in CPU seconds of this process: beside other work, the wall
time of one run varies by 10% from repeat to repeat, and where the process has its core to
itself its CPU time varies with it (a slower core, not a shared one). The run's own timers
(``eval_time_s``, ``checkpoint_time_s`` of its finished state) give the share of ``lcer
train``'s wall time spent in evaluations and checkpoints.

    python benchmarks/harness_overhead.py [--after 2000] [--repeats 1]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, machine_line

ENV, AGENT = "Hopper-v5", "sac-utd20"


def clocks() -> tuple[float, float]:
    """(wall, CPU) seconds: the two differ where another process takes time from this
    one's core, and agree where the core is only slowed by the work beside it."""
    return time.perf_counter(), time.process_time()


def since(start: tuple[float, float]) -> tuple[float, float]:
    now = clocks()
    return now[0] - start[0], now[1] - start[1]


def bare_run(steps: int, seed: int) -> tuple[tuple[float, float], int]:
    """SBX SAC with the resolved lcer config, ``steps`` env steps with the warm-up among
    them, no callback, no evaluation, no files: ((wall, CPU) seconds, gradient steps)."""
    from lcer.config import resolve_config
    from lcer.envs import make_env
    from lcer.training import build_model

    config = resolve_config(ENV, AGENT, {"steps": steps, "seed": seed})
    start = clocks()
    model = build_model(config, make_env(ENV))
    model.learn(steps)
    return since(start), int(model._n_updates)


def harness_run(after: int, seed: int, out: Path) -> tuple[tuple[float, float], dict, dict]:
    """``lcer train`` for ``after`` policy steps, its warm-up played first and not counted:
    ((wall, CPU) seconds, its last progress row, its finished state with the evaluations'
    and the checkpoints' total wall time)."""
    from lcer.rundir import RunDirectory
    from lcer.training import train

    start = clocks()
    result = train(ENV, AGENT, steps=after, seed=seed, out=out, progress=False)
    seconds = since(start)
    return seconds, result.rows[-1], RunDirectory(result.run_dir).finished_state() or {}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--after", type=int, default=2000, help="steps after learning starts")
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args(argv)
    from lcer.presets import env_preset

    steps = env_preset(ENV)["learning_starts"] + args.after
    print(machine_line())
    print(f"{ENV} {AGENT}: {steps} steps ({args.after} after learning starts)", flush=True)
    bare_times: list[tuple[float, float]] = []  # (wall, CPU) per run
    harness_times: list[tuple[float, float]] = []
    spent: list[tuple[float, float]] = []  # per lcer run: (evaluations, checkpoints) in s
    bare_updates: set[int] = set()
    harness_updates: set[int] = set()
    # XLA caches compiled programs in-process: compile once before timing, so that neither
    # run pays it (otherwise the first one is ~5% slower)
    warmup, _ = bare_run(env_preset(ENV)["learning_starts"] + 50, seed=99)
    print(f"  warm-up (JIT compile): {warmup[0]:.1f} s", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for repeat in range(args.repeats):
            order = ("bare", "lcer") if repeat % 2 == 0 else ("lcer", "bare")
            for which in order:
                if which == "bare":
                    seconds, n_updates = bare_run(steps, seed=repeat)
                    bare_times.append(seconds)
                    bare_updates.add(n_updates)
                    print(
                        f"  bare SAC.learn: {seconds[0]:.1f} s, CPU {seconds[1]:.1f} s "
                        f"({n_updates} gradient steps)",
                        flush=True,
                    )
                    continue
                seconds, last, state = harness_run(args.after, repeat, Path(tmp) / f"r{repeat}")
                harness_times.append(seconds)
                harness_updates.add(int(last["gradient_steps"]))
                spent.append((float(state["eval_time_s"]), float(state["checkpoint_time_s"])))
                print(
                    f"  lcer train:     {seconds[0]:.1f} s, CPU {seconds[1]:.1f} s "
                    f"({int(last['gradient_steps'])} gradient "
                    f"steps, eval {last['eval_mean']:.0f}; evaluations {spent[-1][0]:.1f} s, "
                    f"checkpoints {spent[-1][1]:.1f} s)",
                    flush=True,
                )
    # lcer train's last row is written in its last step's callback, before that step's
    # training call: its count lags the bare run's by one call's gradient steps
    from lcer.config import resolve_config

    per_call = resolve_config(ENV, AGENT, {"steps": args.after}).gradient_steps
    lags = {b - h for b in bare_updates for h in harness_updates}
    if not lags <= {0, per_call}:
        raise SystemExit(
            f"the two runs did different work: bare {sorted(bare_updates)}, lcer train "
            f"{sorted(harness_updates)} gradient steps"
        )
    best = int(np.argmin([wall for wall, _ in harness_times]))  # its timers are wall time
    evaluations, checkpoints = spent[best]
    share = (evaluations + checkpoints) / harness_times[best][0]
    (bare_wall, bare_cpu), (lcer_wall, lcer_cpu) = (
        tuple(min(clock) for clock in zip(*times, strict=True))
        for times in (bare_times, harness_times)
    )
    table = "\n".join(
        [
            f"## Harness overhead: {ENV} {AGENT}, {steps} steps ({args.after} after warm-up)",
            "",
            f"| run (best of {args.repeats}) | wall: s | CPU: s |",
            "|---|---|---|",
            f"| bare SBX `SAC.learn` | {bare_wall:.1f} | {bare_cpu:.1f} |",
            f"| `lcer train` (eval, checkpoints, logs) | {lcer_wall:.1f} | {lcer_cpu:.1f} |",
            f"| ratio | {lcer_wall / bare_wall:.3f} | {lcer_cpu / bare_cpu:.3f} |",
            "",
            f"Of `lcer train`'s fastest run: evaluations (every 1000 steps, 10 episodes) "
            f"{evaluations:.1f} s, checkpoints (model and replay buffer) {checkpoints:.1f} s: "
            f"{100 * share:.1f}% of its wall time.",
        ]
    )
    headline = (
        f"lcer train / bare SAC.learn: CPU time {lcer_cpu / bare_cpu:.3f}, wall "
        f"{lcer_wall / bare_wall:.3f} (target <= 1.10); evaluations and checkpoints "
        f"{100 * share:.1f}% of its wall time"
    )
    print()
    print(table)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "harness_overhead.md").write_text(
        machine_line() + "\n\n" + table + "\n\n" + headline + "\n"
    )
    print(f"\n{headline}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
