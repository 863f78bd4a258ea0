"""Sample efficiency at the thesis' checkpoints, printed like Tables 5.3-5.9.

Quick scale (default, fits a 2-core machine): InvertedPendulum-v5, 3 seeds, agents sac,
sac-utd10, lcer-rm, lcer-cc, nmer, 10k steps, evaluated at 5k and 10k. Every run is an
``lcer train`` run directory under ``--out``; rerunning the script resumes unfinished runs and
reuses finished ones, so it can be interrupted at any time.

    python benchmarks/sample_efficiency.py                       # quick scale
    python benchmarks/sample_efficiency.py --env Hopper-v5 --agents sac,sac-utd20,lcer-rm \
        --checkpoints 30000,60000,90000,120000                    # thesis scale, one env
    python benchmarks/sample_efficiency.py --env FetchReach-v4 \
        --agents sac,her-sac,her-sac-nub200,her-lcer-rm,her-lcer-cc,her-nmer   # goal task

Statistics: per seed, the mean return (goal tasks: the success rate, from
``info["is_success"]`` at episode end) of 10 deterministic evaluation episodes at the step;
the table shows the mean over seeds (μ) and the interquartile range over seeds (IQR).
No smoothing (the thesis smooths its figures with an exponential factor of 0.75).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, machine_line

# The thesis' tables at their checkpoints, as anchors next to our figures (v2 / v1 tasks)
THESIS_TABLES: dict[str, tuple[str, tuple[int, ...], dict[str, tuple[float, ...]]]] = {
    "InvertedPendulum": (
        "Table 5.3",
        (5000, 10000, 15000),
        {
            "lcer-cc": (901, 1000, 1000),
            "lcer-rm": (903, 872, 999),
            "nmer": (967, 999, 1000),
            "sac": (92, 77, 948),
            "sac-utd10": (964, 961, 998),
        },
    ),
    "FetchReach": (
        "Table 5.8 (success %)",
        (10000, 20000, 30000),
        {
            "her-lcer-cc": (99, 100, 100),
            "her-lcer-rm": (99, 100, 100),
            "her-nmer": (99, 100, 100),
            "her-sac": (87, 100, 100),
            "her-sac-nub200": (99, 100, 100),
            "sac": (2, 26, 99),
            "sac-nub200": (35, 67, 67),
        },
    ),
    "HandReach": (
        "Table 5.9, ShadowHandReach (success %)",
        (10000, 20000, 30000, 40000, 50000),
        {
            "her-lcer-cc": (98, 100, 100, 100, 100),
            "her-lcer-rm": (99, 100, 100, 100, 100),
            "her-nmer": (91, 93, 91, 93, 93),
            "her-sac": (84, 100, 100, 100, 100),
            "her-sac-nub200": (65, 80, 80, 79, 80),
            "sac": (0, 0, 0, 0, 1),
            "sac-nub200": (0, 0, 0, 0, 0),
        },
    ),
}


def thesis_anchor(env: str) -> tuple[str, tuple[int, ...], dict[str, tuple[float, ...]]] | None:
    for prefix, table in THESIS_TABLES.items():
        if env.startswith(prefix):
            return table
    return None


def summarize(rows_by_seed: list[list[dict]], step: int, column: str) -> tuple[float, float]:
    """Mean over seeds and IQR over seeds of ``column`` at ``step``."""
    import numpy as np

    values = [row[column] for rows in rows_by_seed for row in rows if row["timesteps"] == step]
    if not values:
        return float("nan"), float("nan")
    q25, q75 = np.percentile(values, [25, 75])
    return float(np.mean(values)), float(q75 - q25)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="InvertedPendulum-v5")
    parser.add_argument("--agents", default="sac,sac-utd10,lcer-rm,lcer-cc,nmer")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--checkpoints", default="5000,10000")
    parser.add_argument("--workers", type=int, default=None, help="default: one per core")
    parser.add_argument("--framework", default="sbx", choices=["sbx", "sb3"])
    parser.add_argument("--out", default=str(RESULTS / "runs"))
    args = parser.parse_args(argv)
    from lcer.experiments.runner import Outcome, TrainJob, run_jobs

    agents = [a.strip() for a in args.agents.split(",") if a.strip()]
    seeds = [int(s) for s in args.seeds.split(",")]
    checkpoints = [int(c) for c in args.checkpoints.split(",")]
    out = Path(args.out) / args.framework
    overrides = {"steps": max(checkpoints), "framework": args.framework}
    jobs = [TrainJob(args.env, agent, seed, overrides) for agent in agents for seed in seeds]
    # the slowest (highest UTD) jobs first, so the pool's cores finish together
    jobs.sort(key=lambda job: job.agent == "sac")
    start = time.perf_counter()

    def report(outcome: Outcome) -> None:
        if not outcome.ok:
            print(f"  FAILED {outcome.job.name}: {outcome.error}", flush=True)
            return
        job, last = outcome.job, outcome.rows[-1]
        print(
            f"  done {job.name}: eval {last['eval_mean']:.1f} at {int(last['timesteps'])}, "
            f"{last['wall_time_s']:.0f} s in the run, {time.perf_counter() - start:.0f} s so far",
            flush=True,
        )

    print(machine_line())
    print(f"{len(jobs)} runs of {args.env} to {max(checkpoints)} steps, into {out}", flush=True)
    outcomes = run_jobs(jobs, out, workers=args.workers, on_done=report)
    if not all(o.ok for o in outcomes):
        print("some runs failed; rerun the same command to retry them", file=sys.stderr)
        return 1
    results = [o.rows for o in outcomes]

    goal_task = any(
        row["eval_success_rate"] == row["eval_success_rate"] for rows in results for row in rows
    )
    column, scale, unit = (
        ("eval_success_rate", 100.0, "success %") if goal_task else ("eval_mean", 1.0, "return")
    )
    anchor = thesis_anchor(args.env)
    label = f"thesis {anchor[0]}" if anchor else "thesis"
    lines = [
        f"## Sample efficiency: {args.env}, {unit} ({args.framework}, seeds {args.seeds})",
        "",
        "| agent | "
        + " | ".join(f"{c / 1000:g}k μ | {c / 1000:g}k IQR" for c in checkpoints)
        + f" | {label}: "
        + " / ".join(f"{s / 1000:g}k" for s in checkpoints)
        + " |",
        "|---" * (1 + 2 * len(checkpoints) + 1) + "|",
    ]
    headline = {}
    for agent in agents:
        rows_by_seed = [rows for job, rows in zip(jobs, results, strict=True) if job.agent == agent]
        cells = []
        for step in checkpoints:
            mean, iqr = summarize(rows_by_seed, step, column)
            cells += [f"{scale * mean:.0f}", f"{scale * iqr:.0f}"]
            headline[(agent, step)] = scale * mean
        thesis = "-"
        if anchor is not None and agent in anchor[2]:
            steps, values = anchor[1], anchor[2][agent]
            thesis = " / ".join(
                f"{values[steps.index(s)]:g}" if s in steps else "-" for s in checkpoints
            )
        lines.append(f"| {agent} | " + " | ".join(cells) + f" | {thesis} |")
    lines += [
        "",
        f"μ: mean over seeds of the {unit} of 10 deterministic evaluation episodes; IQR over "
        "seeds. The thesis ran gym's v2 MuJoCo tasks (mujoco-py) and ShadowHand-Gym (PyBullet); "
        "v5 and gymnasium-robotics differ in model and reward details, so the anchors show the "
        "expected shape, not exact targets.",
    ]
    table = "\n".join(lines)
    print()
    print(table)
    RESULTS.mkdir(exist_ok=True)
    name = f"sample_efficiency_{args.env}_{args.framework}.md"
    (RESULTS / name).write_text(machine_line() + "\n\n" + table + "\n")
    first = checkpoints[0]
    summary = ", ".join(f"{a} {headline[(a, first)]:.0f}" for a in agents)
    print(f"\nheadline: mean eval {unit} at {first} steps: {summary}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
