"""How often a goal buffer's training samples are successes, stored against synthesized.

A sparse goal task rewards 0 only when the achieved goal lies within the task's threshold of
the desired one (ShadowHand: 3 cm over the 15-vector; FetchReach: 5 cm), and a HER buffer
holds those successes mostly as relabeled copies whose goal is the achieved goal itself. A
mixup sample's reward is recomputed from its interpolated ``achieved_goal'`` and
``desired_goal``: an interpolation that moves them apart loses success labels, one that pulls
them together (LCER-CC's, towards a cluster mean) makes new ones. This fills
each HER mixup buffer with the same episodes (a uniform-random policy, the relabeling drawn
from the same seed), draws the same slots from each, and prints the share of successes among
the stored transitions at those slots (what a uniform HER buffer trains on) and among the
synthetic transitions built from them, with the median goal distance of each.

    python benchmarks/her_success_share.py [--envs FetchReach-v4,ShadowHandReach-v1,...] \
        [--episodes 200] [--agents her-lcer-cc,her-lcer-rm,her-nmer] [--batches 20]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, machine_line


def record_episodes(env_id: str, episodes: int, seed: int) -> list[list[tuple]]:
    """Steps (obs, next_obs, action, reward, terminated, truncated) of random-policy episodes."""
    from lcer.envs import make_env

    env = make_env(env_id)
    env.action_space.seed(seed)
    recorded = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        steps, done = [], False
        while not done:
            action = env.action_space.sample()
            next_obs, reward, terminated, truncated, _ = env.step(action)
            steps.append((obs, next_obs, action, reward, terminated, truncated))
            obs, done = next_obs, terminated or truncated
        recorded.append(steps)
    env.close()
    return recorded


def filled_buffer(env_id: str, agent: str, recorded: list[list[tuple]], seed: int):
    """The agent's HER buffer as ``lcer train`` builds it, fed the recorded episodes."""
    from lcer.config import resolve_config
    from lcer.envs import make_env
    from lcer.training import buffer_arguments, buffer_capacity

    config = resolve_config(env_id, agent, {"seed": seed})
    if not (config.agent_spec.her and config.agent_spec.mixup):
        raise SystemExit(f"--agents: {agent!r} is not a HER mixup agent (her-lcer-rm, ...)")
    env = make_env(env_id)
    cls, kwargs = buffer_arguments(config, env)
    capacity = buffer_capacity(config)
    space, actions = env.observation_space, env.action_space
    buffer = cls(capacity, space, actions, device="cpu", seed=seed, **kwargs)
    env.close()

    def batched(obs: dict) -> dict:
        return {key: np.asarray(value)[None] for key, value in obs.items()}

    for steps in recorded:
        for obs, next_obs, action, reward, terminated, truncated in steps:
            buffer.add(
                batched(obs),
                batched(next_obs),
                np.asarray(action)[None],
                np.array([reward]),
                np.array([terminated or truncated]),
                [{"TimeLimit.truncated": bool(truncated and not terminated)}],
            )
    buffer.sample(1)  # the first sample runs the fit the buffer defers until training starts
    return buffer


def success_shares(buffer, batch: int, batches: int, seed: int) -> dict[str, float]:
    """Stored against synthetic at the same slots: success share and median goal distance."""
    layout = buffer.goal_layout
    rng = np.random.default_rng(seed)
    stored_success, synthetic_success, stored_dist, synthetic_dist = [], [], [], []
    for _ in range(batches):
        slots = rng.integers(0, buffer.n_stored, size=batch)
        stored = buffer.gather(slots)
        synthetic = buffer._synthesize(slots)
        for rows, success, distance in (
            (stored, stored_success, stored_dist),
            (synthetic, synthetic_success, synthetic_dist),
        ):
            achieved = rows.next_observations[:, layout.achieved]
            desired = rows.observations[:, layout.desired]
            reward = buffer.compute_reward(achieved, desired, [{}] * len(slots))
            success.append(np.mean(reward == 0))
            distance.append(np.linalg.norm(achieved - desired, axis=1))
    return {
        "stored %": 100 * float(np.mean(stored_success)),
        "synthetic %": 100 * float(np.mean(synthetic_success)),
        "stored median distance": float(np.median(np.concatenate(stored_dist))),
        "synthetic median distance": float(np.median(np.concatenate(synthetic_dist))),
    }


def env_section(env_id: str, args: argparse.Namespace) -> list[str]:
    """One env's table: every agent's buffer fed the same recorded episodes."""
    recorded = record_episodes(env_id, args.episodes, args.seed)
    steps = sum(len(episode) for episode in recorded)
    lines = [
        "",
        f"## {env_id}: {args.episodes} random-policy episodes ({steps} steps, each stored "
        f"with its HER copies), {args.batches} batches of {args.batch}",
        "",
        "| agent | stored success % | synthetic success % | stored median distance "
        "| synthetic median distance |",
        "|---|---|---|---|---|",
    ]
    for agent in args.agents.split(","):
        buffer = filled_buffer(env_id, agent, recorded, args.seed)
        if not buffer.ready:
            raise SystemExit(f"{env_id} {agent}: the buffer fitted no clusters from {steps} steps")
        row = success_shares(buffer, args.batch, args.batches, args.seed)
        lines.append(
            f"| {agent} | {row['stored %']:.1f} | {row['synthetic %']:.1f} | "
            f"{row['stored median distance']:.4f} | {row['synthetic median distance']:.4f} |"
        )
        print(env_id, lines[-1], flush=True)
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", default="FetchReach-v4,ShadowHandReach-v1,ShadowHandReachHard-v1")
    parser.add_argument("--agents", default="her-lcer-cc,her-lcer-rm,her-nmer")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--batches", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="markdown file (default: results/...)")
    args = parser.parse_args()

    lines = [machine_line()]
    for env_id in args.envs.split(","):
        lines += env_section(env_id, args)
    lines += [
        "",
        "Stored: the transitions at the drawn slots, as a uniform HER buffer trains on them; "
        "synthetic: what the buffer trains on, built from the same slots (LCER-CC: towards "
        "the slot's noisy cluster mean; LCER-RM and NMER: from members of the slot's cluster "
        "or neighbourhood). Rewards recomputed with the task's compute_reward; distance: "
        "Euclidean norm of achieved_goal' minus desired_goal.",
    ]
    out = Path(args.out) if args.out else RESULTS / "her_success_share.md"
    out.write_text("\n".join(lines) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
