"""How close the trained goal policies get: final goal distance of each run's final policy.

A success rate of 0 says nothing about progress; the distance between achieved and desired
goal at episode end does. For every finished run of ``--env`` under ``--runs`` (the
``sample_efficiency.py`` layout), 20 deterministic episodes of its final policy, next to a
uniform-random and an all-zero-action policy on the same reset seeds.

    python benchmarks/goal_distance.py --env ShadowHandReach-v1
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, machine_line


def final_distances(env, act, seeds) -> tuple[float, float, float]:
    """Mean goal distance at reset and at episode end, and the success rate."""
    start, end, success = [], [], []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        start.append(np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]))
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(act(obs))
            done = terminated or truncated
        end.append(np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]))
        success.append(float(info["is_success"]))
    return float(np.mean(start)), float(np.mean(end)), float(np.mean(success))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="ShadowHandReach-v1")
    parser.add_argument("--runs", default=str(RESULTS / "runs" / "sbx"))
    parser.add_argument("--episodes", type=int, default=20)
    args = parser.parse_args()
    import gymnasium as gym

    from lcer.envs import make_env
    from lcer.training import open_run, sac_class, task_env

    seeds = list(range(10_000, 10_000 + args.episodes))
    env = make_env(args.env)
    env.action_space.seed(0)
    lines = [
        f"## Final goal distance: {args.env} ({args.episodes} episodes per policy)",
        "",
        "| policy | distance at reset | distance at episode end | success % |",
        "|---|---|---|---|",
    ]
    baselines = {
        "uniform random": lambda obs: env.action_space.sample(),
        "zero action": lambda obs: np.zeros(env.action_space.shape, dtype=np.float32),
    }
    for name, act in baselines.items():
        d0, d1, ok = final_distances(env, act, seeds)
        lines.append(f"| {name} | {d0:.3f} | {d1:.3f} | {100 * ok:.0f} |")
    no_buffer = {"replay_buffer_class": None, "replay_buffer_kwargs": {}, "buffer_size": 1}
    for run_dir in sorted(Path(args.runs).glob(f"{args.env}_*")):
        if not (run_dir / "model.zip").is_file():
            continue
        config, run = open_run(run_dir)
        if config.normalize_observations:
            continue  # would need the run's VecNormalize; not used on these tasks
        model = sac_class(config.framework).load(run.model_path(), custom_objects=no_buffer)
        policy_env = task_env(config)
        flat = not isinstance(policy_env.observation_space, type(env.observation_space))

        def act(obs, model=model, flat=flat):
            seen = gym.spaces.flatten(env.observation_space, obs) if flat else obs
            return model.predict(seen, deterministic=True)[0]

        d0, d1, ok = final_distances(env, act, seeds)
        lines.append(
            f"| {run_dir.name} ({config.steps} steps) | {d0:.3f} | {d1:.3f} | {100 * ok:.0f} |"
        )
    lines += [
        "",
        "Distance: Euclidean norm of achieved minus desired goal (HandReach: 15-dim, "
        "5 fingertips; success below 0.01).",
    ]
    table = "\n".join(lines)
    print(machine_line())
    print(table)
    (RESULTS / f"goal_distance_{args.env}.md").write_text(machine_line() + "\n\n" + table + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
