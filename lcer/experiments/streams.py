"""Seeded transition streams of a uniform-random policy: the same data for every method
timed by the compute-time suite and by the benchmarks, with no learning in the way."""

from __future__ import annotations

from typing import Any

import numpy as np


def random_stream(
    env_id: str, steps: int, seed: int = 0, **env_kwargs: Any
) -> dict[str, np.ndarray]:
    """``steps`` transitions of a uniform-random policy on ``env_id``, reset at episode ends.

    Keys: ``obs``, ``actions``, ``rewards``, ``next_obs``, ``dones`` (terminated or
    truncated) and ``truncated``. A goal-conditioned task's observation is its
    ``observation`` followed by its ``desired_goal`` (the z = (s, g, a) of the thesis).
    """
    from lcer.envs import is_goal_conditioned, make_env

    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    env = make_env(env_id, **env_kwargs)
    goal = is_goal_conditioned(env)
    env.action_space.seed(seed)

    def flat(o: Any) -> np.ndarray:
        return np.concatenate([o["observation"], o["desired_goal"]]) if goal else o

    obs, _ = env.reset(seed=seed)
    rows = []
    for _ in range(steps):
        action = env.action_space.sample()
        nxt, reward, terminated, truncated, _ = env.step(action)
        rows.append((flat(obs), action, reward, flat(nxt), terminated or truncated, truncated))
        obs = env.reset()[0] if terminated or truncated else nxt
    env.close()
    o, a, r, n, d, t = (np.asarray(column) for column in zip(*rows, strict=True))
    return {
        "obs": o,
        "actions": a,
        "rewards": r,
        "next_obs": n,
        "dones": d.astype(bool),
        "truncated": t.astype(bool),
    }


def episode_length(env_id: str) -> int:
    """The env's time limit (1000 where it has none)."""
    from lcer.envs import check_env_id

    return int(check_env_id(env_id).max_episode_steps or 1000)
