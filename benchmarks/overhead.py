"""LCER's overhead per env step on Hopper-v5 at 20 gradient steps per env step.

Both parts of the overhead are measured in one process, on the same 50k real transitions
(``record_streams.py``): the cluster update (cumulative over the stream's own episode ends,
plus labeling on insert, amortized per env step) and the sampling (SBX's ``train`` with the
LCER buffer installed against the same ``train`` with SB3's uniform buffer, 20 gradient
steps of batch 256, 256x256 networks). Overhead = (train_lcer - train_uniform + update per
step) / train_uniform.

    python benchmarks/overhead.py [--framework sbx|sb3] [--repeats 30]
"""

from __future__ import annotations

import argparse
import time

from _common import feed, machine_line, median_time, record_stream
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.logger import configure

from lcer import LCERReplayBuffer


def fill(buf, data, n) -> float:
    """Add the stream (with its episode ends); returns the wall time spent in ``add``."""
    start = time.perf_counter()
    for _ in feed(buf, data, n):
        pass
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--framework", choices=["sbx", "sb3"], default="sbx")
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--gradient-steps", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    print(machine_line())
    data = record_stream("Hopper-v5", 50_000)
    n = args.steps
    if args.framework == "sbx":
        from sbx import SAC
    else:
        from stable_baselines3 import SAC
    model = SAC("MlpPolicy", "Hopper-v5", buffer_size=n, seed=0)
    model.set_logger(configure(None, []))
    uniform = model.replay_buffer
    assert type(uniform) is ReplayBuffer
    add_uniform = fill(uniform, data, n)
    rows = []
    train = lambda: model.train(args.gradient_steps, 256)  # noqa: E731
    for variant in ("rm", "cc"):
        buf = LCERReplayBuffer(
            n,
            model.observation_space,
            model.action_space,
            device="cpu",
            variant=variant,
            n_clusters=1000,
            termination_fn="Hopper-v5",
            seed=0,
            defer_first_fit=False,  # refit at every episode end of the stream, as in a run
        )
        add_lcer = fill(buf, data, n)
        update = (buf.cluster_update_time + buf.insert_time) / n
        model.replay_buffer = uniform
        t_uniform = median_time(train, args.repeats, warmup=3)
        model.replay_buffer = buf
        t_lcer = median_time(train, args.repeats, warmup=3)
        model.replay_buffer = uniform
        t_uniform_again = median_time(train, args.repeats, warmup=1)
        t_uniform = min(t_uniform, t_uniform_again)
        overhead = (t_lcer - t_uniform + update) / t_uniform
        rows.append(
            (
                variant,
                t_uniform,
                t_lcer,
                update,
                (add_lcer - add_uniform) / n,
                overhead,
                buf.n_cluster_updates,
            )
        )
    print(
        f"\n{args.framework.upper()} SAC on Hopper-v5, {args.gradient_steps} gradient steps per "
        f"env step, batch 256, {n} stored transitions; medians of {args.repeats}\n"
    )
    print(
        "| variant | train, uniform: ms | train, LCER: ms | cluster update per env step: ms "
        "| add() wall per step, LCER - uniform: ms | updates | overhead |"
    )
    print("|---|---|---|---|---|---|---|")
    for variant, tu, tl, upd, add, ov, nu in rows:
        print(
            f"| LCER-{variant.upper()} | {tu * 1e3:.2f} | {tl * 1e3:.2f} | {upd * 1e3:.3f} | "
            f"{add * 1e3:.3f} | {nu} | {100 * ov:.1f}% |"
        )
    print(
        "\noverhead per env step (sampling + amortized cluster update) / training time: "
        + ", ".join(f"LCER-{v.upper()} {100 * ov:.1f}%" for v, *_, ov, _ in rows)
    )


if __name__ == "__main__":
    main()
