"""Where one env step of a UTD-20 run goes: ``lcer train`` with exclusive timers.

Runs ``lcer train ENV AGENT`` (default Hopper-v5 lcer-rm, the thesis' preset: 5000 random
warm-up steps, then ``--steps`` policy steps at 20 gradient steps each) with wall-clock timers
wrapped around the parts of one env step. A timer's time excludes the timers nested in it,
so the parts add up to the measured total. Counting starts at the first gradient step; the
random warm-up is not profiled. The JAX update is dispatched asynchronously and read back
by the loss ``.item()`` calls inside SBX's ``train``, so "gradient steps" holds the host to
device transfer, the jitted update and that read-back.

    taskset -c 1 python benchmarks/step_profile.py [--env Hopper-v5] [--agent lcer-rm]
        [--steps 2000]

Thread pools are sized to the process' CPU affinity, as in a suite worker (``taskset -c 1``
gives the one-core setting of the suite's pinned workers).
"""

from __future__ import annotations

import argparse
import functools
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, machine_line

GRADIENT = "gradient steps (transfer, update, read-back)"


class ExclusiveTimers:
    """Wall time per label, each excluding the labelled calls nested inside it."""

    def __init__(self) -> None:
        self.totals: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self._stack: list[list[float]] = []  # [start, child time] per open call
        self.active = False
        self.started_at: float | None = None

    def wrap(self, owner: Any, name: str, label: str) -> None:
        original = getattr(owner, name)
        timers = self

        @functools.wraps(original)
        def timed(*args: Any, **kwargs: Any) -> Any:
            if not timers.active:
                return original(*args, **kwargs)
            frame = [time.perf_counter(), 0.0]
            timers._stack.append(frame)
            try:
                return original(*args, **kwargs)
            finally:
                timers._stack.pop()
                elapsed = time.perf_counter() - frame[0]
                timers.totals[label] = timers.totals.get(label, 0.0) + elapsed - frame[1]
                timers.calls[label] = timers.calls.get(label, 0) + 1
                if timers._stack:
                    timers._stack[-1][1] += elapsed

        setattr(owner, name, timed)

    def start(self) -> None:
        if not self.active:
            self.active, self.started_at = True, time.perf_counter()


def instrument(timers: ExclusiveTimers, framework: str) -> None:
    """Wrap the parts of an env step at class level, before the run builds its objects."""
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import DummyVecEnv

    import lcer.training
    from lcer.buffers.base import MixupReplayBuffer
    from lcer.rundir import RunDirectory

    sac = lcer.training.sac_class(framework)
    original_train = sac.train

    def train_and_start(self: Any, *args: Any, **kwargs: Any) -> Any:
        timers.start()
        return original_train(self, *args, **kwargs)

    sac.train = train_and_start
    timers.wrap(sac, "train", GRADIENT)
    timers.wrap(sac, "_sample_action", "policy action")
    timers.wrap(MixupReplayBuffer, "sample", "buffer sample (mixup)")
    timers.wrap(MixupReplayBuffer, "add", "buffer insert")
    timers.wrap(MixupReplayBuffer, "cluster_update", "cluster update")
    timers.wrap(DummyVecEnv, "step_wait", "env step (MuJoCo + wrappers)")
    timers.wrap(lcer.training.RunCallback, "_evaluate", "evaluation (10 episodes)")
    timers.wrap(RunDirectory, "save_checkpoint", "checkpoint (model + buffer)")
    timers.wrap(RunDirectory, "append_progress", "progress.csv")
    timers.wrap(Logger, "dump", "logger dump (TensorBoard, CSV)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--agent", default="lcer-rm")
    parser.add_argument("--framework", choices=["sbx", "sb3"], default="sbx")
    parser.add_argument("--steps", type=int, default=2000, help="policy steps after the warm-up")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    import os

    from lcer.experiments.runner import limit_threads

    limit_threads(len(os.sched_getaffinity(0)))  # as a suite worker: run under `taskset -c 1`
    from lcer.training import train

    timers = ExclusiveTimers()
    instrument(timers, args.framework)
    with tempfile.TemporaryDirectory() as out:
        train(
            args.env,
            args.agent,
            steps=args.steps,
            seed=args.seed,
            out=out,
            progress=False,
            framework=args.framework,
        )
        assert timers.started_at is not None, "no gradient step ran"
        total = time.perf_counter() - timers.started_at  # before the run folder is deleted
    parts = sorted(timers.totals.items(), key=lambda item: -item[1])
    other = total - sum(timers.totals.values())

    lines = [
        machine_line(),
        "",
        f"## Step profile: {args.env} {args.agent} ({args.framework}), {args.steps} policy steps "
        "after the warm-up",
        "",
        f"Total {total:.1f} s, {1000 * total / args.steps:.1f} ms per env step.",
        "",
        "| part | calls | s | ms per env step | share |",
        "|---|---|---|---|---|",
    ]
    for label, seconds in [*parts, ("other (SB3 loop, callback, rest)", other)]:
        calls = timers.calls.get(label, "")
        lines.append(
            f"| {label} | {calls} | {seconds:.2f} | {1000 * seconds / args.steps:.2f} "
            f"| {100 * seconds / total:.1f}% |"
        )
    gradient = timers.totals.get(GRADIENT, 0.0)
    rest = [(label, seconds) for label, seconds in parts if label != GRADIENT]
    label, seconds = rest[0] if rest else ("nothing", 0.0)
    lines += [
        "",
        f"gradient steps {100 * gradient / total:.1f}% of an env step; the largest other part, "
        f"{label}, {100 * seconds / total:.1f}%",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    path = RESULTS / f"step_profile_{args.env}_{args.agent}_{args.framework}.md"
    path.write_text(text)
    print(f"written to {path}")


if __name__ == "__main__":
    main()
