"""The cost of one env step: the PyBullet ShadowHand tasks beside gymnasium-robotics' MuJoCo
hand tasks, measured side by side (interleaved rounds, median per env) in one process.

    python benchmarks/env_step_cost.py [--steps 500] [--rounds 7]

Prints a table and, last, the headline ratio ShadowHandReach-v1 / HandReach-v3.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _common import RESULTS, machine_line

from lcer.envs import make_env

PAIRS = [("ShadowHandReach-v1", "HandReach-v3"), ("ShadowHandBlock-v1", "HandManipulateBlock-v1")]


def seconds_per_step(env, actions: np.ndarray) -> float:
    env.reset(seed=0)
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return (time.perf_counter() - start) / len(actions)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()
    ids = [env_id for pair in PAIRS for env_id in pair]
    envs = {env_id: make_env(env_id) for env_id in ids}
    rng = np.random.default_rng(0)
    actions = {i: rng.uniform(-1, 1, (args.steps, *envs[i].action_space.shape)) for i in ids}
    times: dict[str, list[float]] = {env_id: [] for env_id in ids}
    for _ in range(args.rounds):  # interleaved: a load spike hits every env alike
        for env_id in ids:
            times[env_id].append(seconds_per_step(envs[env_id], actions[env_id]))
    median = {env_id: float(np.median(values)) for env_id, values in times.items()}
    lines = [
        "# Env step cost: PyBullet ShadowHand vs MuJoCo hand tasks",
        "",
        machine_line(),
        f"{args.steps} random-action steps per round, {args.rounds} interleaved rounds, median.",
        "",
        "| PyBullet task | ms/step | MuJoCo task | ms/step | ratio |",
        "|---|---|---|---|---|",
    ]
    for ours, theirs in PAIRS:
        ratio = median[ours] / median[theirs]
        lines.append(
            f"| {ours} | {1e3 * median[ours]:.2f} | {theirs} | {1e3 * median[theirs]:.2f} "
            f"| {ratio:.2f} |"
        )
    headline = median["ShadowHandReach-v1"] / median["HandReach-v3"]
    lines += ["", f"ShadowHandReach-v1 / HandReach-v3 step time: {headline:.2f}x"]
    text = "\n".join(lines)
    print(text)
    (RESULTS / "env_step_cost.md").write_text(text + "\n", encoding="utf-8")
    for env in envs.values():
        env.close()


if __name__ == "__main__":
    main()
