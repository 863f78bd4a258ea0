"""How often the transitions LCER-RM trains on end an episode, against the stored ones.

A synthetic transition's terminal flag is the task's termination function of its mixed
(obs, action, next_obs). Hopper's and Walker2d's healthy sets are boxes in (height, angle),
so mixing two healthy next states stays healthy, and mixing a fall with a healthy one
often lands inside the box: mixup can make falling look rarer than the stored data says,
which would leave a critic too kind to a gait that falls. This loads checkpoints' replay
buffers and prints, per checkpoint: the stored terminal share (``done`` and not a time-limit
truncation); the terminal share of LCER-RM's synthetic batches (the run's own buffer, or,
for a uniform run's buffer, an LCER-RM buffer fitted once on the same transitions with
k = 1000 and the same seed); and, for comparison, the share for uniformly random pairs
mixed with lambda ~ U[0, 1), beside the share of those pairs with a terminal source.

    python benchmarks/mixup_terminal_share.py RUN/checkpoints/step_0000025000 [...] \
        [--batch 4096] [--repeats 10]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine_line


def stored(buffer) -> dict[str, np.ndarray]:
    """The stored transitions as flat rows, terminal meaning ``done`` and not truncated."""
    n = buffer.buffer_size if buffer.full else buffer.pos
    timeouts = getattr(buffer, "timeouts", np.zeros_like(buffer.dones))[:n, 0]
    return {
        "obs": buffer.observations[:n, 0].astype(np.float64),
        "actions": buffer.actions[:n, 0].astype(np.float64),
        "next_obs": buffer.next_observations[:n, 0].astype(np.float64),
        "rewards": buffer.rewards[:n, 0],
        "terminal": (buffer.dones[:n, 0] > 0) & ~(timeouts > 0),
        "timeouts": timeouts,
        "dones": buffer.dones[:n, 0],
    }


def lcer_rm_over(buffer, data: dict, env_id: str):
    """An LCER-RM buffer holding ``data``, fitted once (for a uniform run's checkpoint)."""
    from lcer import LCERReplayBuffer

    n = len(data["obs"])
    lcer = LCERReplayBuffer(
        n,
        buffer.observation_space,
        buffer.action_space,
        device="cpu",
        variant="rm",
        n_clusters=1000,
        termination_fn=env_id,
        seed=0,
    )
    lcer.extend(
        data["obs"],
        data["next_obs"],
        data["actions"],
        data["rewards"],
        data["dones"],
        data["timeouts"],
    )
    lcer.cluster_update()
    return lcer


def uniform_pairs(data: dict, termination_fn, n: int, seed: int = 0) -> tuple[float, float]:
    """Terminal share of uniformly random stored pairs mixed with lambda ~ U[0, 1), and the
    share of those pairs with at least one terminal source."""
    rng = np.random.default_rng(seed)
    first, second = rng.integers(0, len(data["obs"]), size=(2, n))
    lam = rng.random((n, 1))

    def mix(key: str) -> np.ndarray:
        return lam * data[key][second] + (1 - lam) * data[key][first]

    mixed = termination_fn(mix("obs"), mix("actions"), mix("next_obs"))
    either = data["terminal"][first] | data["terminal"][second]
    return float(np.mean(mixed)), float(np.mean(either))


def main() -> None:
    from stable_baselines3.common.save_util import load_from_pkl

    from lcer.buffers.base import MixupReplayBuffer
    from lcer.termination import termination_fn_for

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="+", type=Path)
    parser.add_argument("--batch", type=int, default=4096)
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    print(machine_line())
    print()
    print(
        "| checkpoint | stored transitions | stored terminal | LCER-RM synthetic terminal "
        "| uniform pairs mixed: terminal | uniform pairs: a terminal source |"
    )
    print("|---|---|---|---|---|---|")
    ratios = []
    for checkpoint in args.checkpoints:
        config = checkpoint.parent.parent / "config.json"
        if not config.is_file():
            raise SystemExit(f"{checkpoint}: no config.json two folders up")
        env_id = json.loads(config.read_text())["env"]
        buffer = load_from_pkl(checkpoint / "replay_buffer.pkl")
        data = stored(buffer)
        if not isinstance(buffer, MixupReplayBuffer):
            buffer = lcer_rm_over(buffer, data, env_id)
        synthetic = np.concatenate(
            [buffer.sample(args.batch).dones.numpy()[:, 0] for _ in range(args.repeats)]
        )
        termination_fn = termination_fn_for(env_id, data["obs"].shape[1])
        mixed, either = uniform_pairs(data, termination_fn, args.batch * args.repeats)
        share = float(np.mean(data["terminal"]))
        ratios.append(
            (f"{checkpoint.parent.parent.name}/{checkpoint.name}", synthetic.mean() / share)
        )
        print(
            f"| {ratios[-1][0]} | {len(data['obs'])} | {100 * share:.2f}% "
            f"| {100 * synthetic.mean():.2f}% | {100 * mixed:.2f}% | {100 * either:.2f}% |",
            flush=True,
        )
    print()
    print(
        "LCER-RM synthetic / stored terminal share: "
        + ", ".join(f"{name} {ratio:.2f}" for name, ratio in ratios)
    )


if __name__ == "__main__":
    main()
