"""How much faithful mixup overstates a task's control cost, on a run's own replay buffer.

A locomotion reward holds a control cost ``-w |a|^2``, convex in the action: mixing the
rewards of two transitions charges ``lam w |a_1|^2 + (1 - lam) w |a_2|^2`` where the mixed
action ``a_mix`` costs only ``w |a_mix|^2``; the difference is ``w lam (1 - lam)
|a_1 - a_2|^2``. This loads a checkpoint's mixup buffer (LCER-RM, LCER-CC or NMER) and
samples it twice from the same generator state, faithfully and with ``action_cost_weight =
w`` (``mixup_reward = "action-cost"``): the same synthetic transitions, whose rewards differ
by exactly that overstatement. It prints, per checkpoint, the mean stored control cost,
the overstatement of the buffer's own (cluster) pairs (mean, 90th percentile, share of the
stored cost) and that of uniformly random pairs for comparison.

    python benchmarks/mixup_reward_gap.py RUN/checkpoints/step_0000075000 [...] \
        [--batch 4096] [--repeats 10] [--weight W]

``W`` defaults to the task's ``ctrl_cost_weight``, read from the run's ``config.json``.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine_line


def load_buffer(checkpoint: Path):
    from stable_baselines3.common.save_util import load_from_pkl

    from lcer.buffers.base import MixupReplayBuffer

    buffer = load_from_pkl(checkpoint / "replay_buffer.pkl")
    if not isinstance(buffer, MixupReplayBuffer):
        raise SystemExit(f"{checkpoint}: {type(buffer).__name__} is not a mixup buffer")
    if getattr(buffer, "goal_layout", None) is not None:
        raise SystemExit(f"{checkpoint}: a goal-conditioned buffer recomputes its rewards")
    return buffer


def task_weight(checkpoint: Path) -> float:
    from lcer.envs import control_cost_weight

    config = checkpoint.parent.parent / "config.json"
    if not config.is_file():
        raise SystemExit(f"{checkpoint}: no config.json two folders up; pass --weight")
    return control_cost_weight(json.loads(config.read_text())["env"])


def overstatement(buffer, weight: float, batch: int, repeats: int) -> np.ndarray:
    """Per synthetic transition: faithful minus action-cost control cost (>= 0)."""
    faithful_weight = getattr(buffer, "action_cost_weight", 0.0)
    if faithful_weight:
        raise SystemExit("the buffer already mixes without its control cost")
    gaps = []
    for _ in range(repeats):
        state = copy.deepcopy(buffer.rng.bit_generator.state)
        faithful = buffer.sample(batch).rewards.numpy()[:, 0]
        buffer.rng.bit_generator.state = state
        buffer.action_cost_weight = weight
        corrected = buffer.sample(batch).rewards.numpy()[:, 0]
        buffer.action_cost_weight = 0.0
        gaps.append(corrected - faithful)
    return np.concatenate(gaps)


def uniform_pair_overstatement(buffer, weight: float, n: int, seed: int = 0) -> np.ndarray:
    """``w lam (1 - lam) |a_1 - a_2|^2`` of uniformly random stored pairs, lam ~ U[0, 1)."""
    rng = np.random.default_rng(seed)
    actions = buffer._flat(buffer.actions)[: buffer.n_stored].astype(np.float64)
    first, second = rng.integers(0, len(actions), size=(2, n))
    lam = rng.random(n)
    diff = actions[first] - actions[second]
    return weight * lam * (1 - lam) * np.einsum("ij,ij->i", diff, diff)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="+", type=Path)
    parser.add_argument("--batch", type=int, default=4096)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--weight", type=float, help="w of -w|a|^2 (default: the task's)")
    args = parser.parse_args()
    print(machine_line())
    print()
    print(
        "| checkpoint | w | stored control cost / step | cluster pairs: overstated "
        "(mean, p90) | share of stored cost | uniform pairs: overstated (mean) |"
    )
    print("|---|---|---|---|---|---|")
    for checkpoint in args.checkpoints:
        buffer = load_buffer(checkpoint)
        weight = args.weight if args.weight is not None else task_weight(checkpoint)
        actions = buffer._flat(buffer.actions)[: buffer.n_stored].astype(np.float64)
        stored_cost = float(weight * np.mean(np.einsum("ij,ij->i", actions, actions)))
        gap = overstatement(buffer, weight, args.batch, args.repeats)
        uniform = uniform_pair_overstatement(buffer, weight, args.batch * args.repeats)
        name = f"{checkpoint.parent.parent.name}/{checkpoint.name}"
        share = gap.mean() / stored_cost if stored_cost else float("nan")
        print(
            f"| {name} | {weight:g} | {stored_cost:.4f} | {gap.mean():.4f}, "
            f"{np.percentile(gap, 90):.4f} | {100 * share:.0f}% | {uniform.mean():.4f} |"
        )


if __name__ == "__main__":
    main()
