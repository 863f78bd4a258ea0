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
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, machine_line


def thesis_table(env: str) -> str | None:
    """The thesis table (5.3-5.10) that has ``env``, from the shipped thesis data."""
    from lcer.reporting.thesis import THESIS_ENV, thesis_cells

    name = THESIS_ENV.get(env, env)
    tables = sorted({key[0] for key in thesis_cells() if key[1] == name and key[0] != "5.11"})
    return tables[0] if tables else None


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
    from lcer.reporting.stats import mean_iqr
    from lcer.reporting.thesis import thesis_value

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
    table_id = thesis_table(args.env)
    label = f"thesis Table {table_id}" if table_id else "thesis"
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
        rows = [rows for job, rows in zip(jobs, results, strict=True) if job.agent == agent]
        cells, thesis = [], []
        for step in checkpoints:
            values = [row[column] for run in rows for row in run if row["timesteps"] == step]
            mean, iqr = mean_iqr(values)
            cells += [f"{scale * mean:.0f}", f"{scale * iqr:.0f}"]
            headline[(agent, step)] = scale * mean
            value = thesis_value(table_id, args.env, agent, step)[0] if table_id else math.nan
            thesis.append("-" if math.isnan(value) else f"{value:g}")
        lines.append(f"| {agent} | " + " | ".join(cells) + f" | {' / '.join(thesis)} |")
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
