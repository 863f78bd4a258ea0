"""Cost of SBX PER's faithful priority refresh: ``per-utd20`` on Hopper-v5 with
``per_refresh = "call"`` (all 20 mini-batches drawn at once, one jitted loop, priorities
written back after the call) against ``"step"`` (one draw, one jitted step and one
write-back per gradient step, as SB3 and the thesis), side by side in one process on the
same recorded transitions; "30k steps" extrapolates the training part of a Hopper run.

    python benchmarks/per_refresh_cost.py [--steps 20000] [--repeats 15]
"""

from __future__ import annotations

import argparse

from _common import RESULTS, machine_line, record_stream
from learner_step_cost import ENV, timed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=20_000, help="stored transitions")
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    data = record_stream(ENV, args.steps)
    times = {}
    for refresh in ("call", "step"):
        utd, times[refresh] = timed(
            "sac", "per-utd20", "sbx", data, args.steps, args.repeats, per_refresh=refresh
        )
    lines = [
        machine_line(),
        "",
        f"sbx, {ENV}, per-utd20 ({utd} gradient steps per env step), {args.steps} stored "
        f"transitions, batch 256, one env step's training call; medians of {args.repeats}",
        "",
        "| per_refresh | ms per env step | 30k steps: h |",
        "|---|---|---|",
        *(
            f"| {refresh} | {seconds * 1e3:.1f} | {seconds * 30_000 / 3600:.2f} |"
            for refresh, seconds in times.items()
        ),
        "",
        f"step / call: {times['step'] / times['call']:.2f}",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    (RESULTS / "per_refresh_cost_sbx.md").write_text(text, encoding="utf-8")


if __name__ == "__main__":
    main()
