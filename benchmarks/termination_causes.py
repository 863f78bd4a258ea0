"""How a locomotion policy earns its return and why its episodes end.

For each given run directory (its final model, or newest intact checkpoint) or checkpoint
folder (``RUN/checkpoints/step_*``, e.g. copies kept with ``--keep-checkpoints-every``), this
plays ``--episodes`` deterministic episodes and prints their mean return and length, each
reward term of the task's ``info`` per step (forward, control, contact, survive), and what
ended each episode: the time limit, or which of the task's health checks failed (torso height
above or below its healthy range, torso angle, state range, a non-finite state). A policy
whose return is low because it jumps out of the healthy height, or because it pays its forward
reward back in control cost, shows here, where a return alone does not say.

    python benchmarks/termination_causes.py RUN_DIR_OR_CHECKPOINT [...] [--episodes 10]

MuJoCo v5 locomotion tasks with health checks (Hopper, Walker2d, Ant, AntTruncated).
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine_line
from q_bias import load_run


def load(path: Path):
    """(config, model, env, label) of a run directory or one of its checkpoint folders."""
    if not (path / "model.zip").is_file():
        config, model, env, model_path = load_run(path)
        return config, model, env, f"{path.name} ({model_path.parent.name})"
    from lcer.config import RunConfig
    from lcer.training import agent_class, task_env

    config = RunConfig.from_json_file(path.parent.parent / "config.json")
    model = agent_class(config).load(path / "model.zip", env=None, device="cpu")
    return config, model, task_env(config), f"{path.parent.parent.name} ({path.name})"


def failed_check(env) -> str:
    """Which health check of a MuJoCo v5 locomotion task the current state fails."""
    task = env.unwrapped
    state = task.state_vector()
    if not np.isfinite(state).all():
        return "state not finite"
    z_index = 2 if "Ant" in type(task).__name__ else 1  # Ant's root is free: x, y, z
    z = state[z_index]
    low, high = task._healthy_z_range
    if z < low:
        return "torso below healthy height"
    if z > high:
        return "torso above healthy height"
    if hasattr(task, "_healthy_angle_range"):
        angle = state[z_index + 1]
        low, high = task._healthy_angle_range
        if not low < angle < high:
            return "torso angle"
    if hasattr(task, "_healthy_state_range"):
        low, high = task._healthy_state_range
        if not np.all((low < state[2:]) & (state[2:] < high)):
            return "state range"
    return "terminated (no failed check found)"


def play(model, env, seed: int) -> tuple[float, int, dict[str, float], str]:
    """Return, length, summed reward terms and cause of one deterministic episode."""
    obs, _ = env.reset(seed=seed)
    total, length, terms = 0.0, 0, Counter()
    while True:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(action)
        total, length = total + float(reward), length + 1
        terms.update({k: float(v) for k, v in info.items() if k.startswith("reward_")})
        if terminated:
            return total, length, dict(terms), failed_check(env)
        if truncated:
            return total, length, dict(terms), "time limit"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", nargs="+", type=Path)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=10_000, help="reset seed of episode 1")
    args = parser.parse_args()
    print(machine_line())
    print()
    print("| model | return | length | per step: forward, control, contact, survive | ended by |")
    print("|---|---|---|---|---|")
    for path in args.paths:
        _, model, env, label = load(path)
        episodes = [play(model, env, args.seed + i) for i in range(args.episodes)]
        env.close()
        steps = sum(e[1] for e in episodes)
        per_step = [
            sum(e[2].get(f"reward_{term}", 0.0) for e in episodes) / steps
            for term in ("forward", "ctrl", "contact", "survive")
        ]
        causes = Counter(e[3] for e in episodes)
        print(
            f"| {label} | {np.mean([e[0] for e in episodes]):.0f} | "
            f"{np.mean([e[1] for e in episodes]):.0f} | "
            + ", ".join(f"{v:+.2f}" for v in per_step)
            + " | "
            + "; ".join(f"{n} {cause}" for cause, n in causes.most_common())
            + " |"
        )


if __name__ == "__main__":
    main()
