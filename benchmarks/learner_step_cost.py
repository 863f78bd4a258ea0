"""Cost of one Hopper-v5 env step's training under each learner (``--algo``), with SB3's
uniform buffer and with LCER-RM, side by side in one process.

Each pair is built by ``lcer train``'s own code (``resolve_config`` + ``build_model``) at its
pair schedule (CrossQ UTD 1, DroQ 20, TQC and SAC at LCER-RM's Hopper preset of 20), on the
same 50k recorded transitions (``record_streams.py``); a training call of one env step's
gradient steps is timed (median). The ratio LCER / uniform is the replay method's share;
"30k steps" extrapolates the training part of a ``beyond-sac`` run (env steps, evaluation
and the cluster updates come on top: about 10% for SAC, ``step_profile.py``).

    python benchmarks/learner_step_cost.py [--framework sbx|sb3] [--repeats 15] [--out NAME]

The committed tables are ``--out sbx`` and ``--out sb3`` (``results/learner_step_cost_sbx.md``,
``…_sb3.md``); without ``--out`` it only prints, so a spot check leaves them alone.
"""

from __future__ import annotations

import argparse

from _common import feed, machine_line, median_time, print_and_write, record_stream, result_name
from stable_baselines3.common.logger import configure

from lcer.config import resolve_config
from lcer.envs import make_env
from lcer.learners import LEARNERS
from lcer.training import build_model

ENV = "Hopper-v5"
# the uniform agent of each pair (the schedule of lcer-rm's pair; sac = the learner's own)
UNIFORM = {
    "sac": "sac-utd20",
    "td3": "sac-utd20",
    "tqc": "sac-utd20",
    "crossq": "sac",
    "droq": "sac",
}


def timed(algo: str, agent: str, framework: str, data: dict, n: int, repeats: int, **settings):
    """Gradient steps of one env step's training call and its median wall time; ``settings``
    are further ``lcer train`` settings (e.g. ``per_refresh``)."""
    config = resolve_config(
        ENV, agent, {"algo": algo, "framework": framework, "buffer_size": n, "seed": 0, **settings}
    )
    model = build_model(config, make_env(ENV))
    model.set_logger(configure(None, []))
    buffer = model.replay_buffer
    for _ in feed(buffer, data, n, with_dones=False):  # no refit per episode: one below
        pass
    if hasattr(buffer, "cluster_update"):
        buffer.cluster_update()
    train = lambda: model.train(config.gradient_steps, config.batch_size)  # noqa: E731
    return config.gradient_steps, median_time(train, repeats, warmup=2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--framework", choices=["sbx", "sb3"], default="sbx")
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--algos", default=",".join(LEARNERS))
    parser.add_argument(
        "--out", type=result_name, help="also write benchmarks/results/learner_step_cost_OUT.md"
    )
    args = parser.parse_args()
    lines = [machine_line(), ""]
    data = record_stream(ENV, args.steps)
    lines += [
        f"{args.framework}, {ENV}, {args.steps} stored transitions, batch 256, one env step's "
        f"training call; medians of {args.repeats}",
        "",
        "| learner | gradient steps per env step | uniform: ms | LCER-RM: ms | LCER-RM / "
        "uniform | 30k steps, uniform: h | 30k steps, LCER-RM: h |",
        "|---|---|---|---|---|---|---|",
    ]
    ratios: dict[str, float] = {}
    for algo in args.algos.split(","):
        if args.framework not in LEARNERS[algo].classes:
            continue
        utd, uniform = timed(algo, UNIFORM[algo], args.framework, data, args.steps, args.repeats)
        _, lcer = timed(algo, "lcer-rm", args.framework, data, args.steps, args.repeats)
        lines.append(
            f"| {algo} | {utd} | {uniform * 1e3:.1f} | {lcer * 1e3:.1f} | {lcer / uniform:.2f} "
            f"| {uniform * 30_000 / 3600:.2f} | {lcer * 30_000 / 3600:.2f} |"
        )
        print(lines[-1], flush=True)
        ratios[algo] = lcer / uniform
    low, high = min(ratios, key=ratios.__getitem__), max(ratios, key=ratios.__getitem__)
    lines += [
        "",
        f"LCER-RM / uniform per training call, {args.framework}: {ratios[low]:.2f} ({low}) to "
        f"{ratios[high]:.2f} ({high}) over {len(ratios)} learners",
    ]
    print_and_write("\n".join(lines) + "\n", "learner_step_cost", args.out)


if __name__ == "__main__":
    main()
