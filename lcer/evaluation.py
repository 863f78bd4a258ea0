"""Deterministic evaluation on a separate env: the thesis' statistics of episode returns."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

Policy = Callable[[np.ndarray | dict[str, np.ndarray]], np.ndarray]


@dataclass(frozen=True)
class EvalResult:
    """Returns (and, for goal tasks, final-step successes) of one evaluation."""

    returns: np.ndarray
    lengths: np.ndarray
    successes: np.ndarray | None

    def summary(self) -> dict[str, float]:
        """Mean, std, median, quartiles and IQR of the returns, mean length, success rate."""
        q25, median, q75 = np.percentile(self.returns, [25, 50, 75])
        row = {
            "eval_mean": float(np.mean(self.returns)),
            "eval_std": float(np.std(self.returns)),
            "eval_median": float(median),
            "eval_q25": float(q25),
            "eval_q75": float(q75),
            "eval_iqr": float(q75 - q25),
            "eval_length": float(np.mean(self.lengths)),
        }
        row["eval_success_rate"] = (
            float(np.mean(self.successes)) if self.successes is not None else float("nan")
        )
        return row


def episode_seeds(base_seed: int, timestep: int, n_episodes: int) -> list[int]:
    """Reset seeds of one evaluation: a pure function of (run seed, step), so a resumed run
    evaluates exactly as the uninterrupted one would."""
    start = 1_000_003 * (base_seed + 1) + 1009 * timestep
    return [start + i for i in range(n_episodes)]


def evaluate(policy: Policy, envs: list[gym.Env], seeds: list[int]) -> EvalResult:
    """Play one episode per env in lockstep; ``policy`` maps a batch of observations to actions.

    Batching the policy over the still-running episodes costs one forward pass per step
    instead of one per episode and step; the episodes are those a sequential loop with the same
    seeds plays (bit for bit when the policy's batched output equals its row-wise one).
    """
    if len(envs) != len(seeds):
        raise ValueError(f"evaluate: {len(envs)} envs but {len(seeds)} seeds")
    obs = [env.reset(seed=int(seed))[0] for env, seed in zip(envs, seeds, strict=True)]
    n = len(envs)
    returns, lengths = np.zeros(n), np.zeros(n, dtype=np.int64)
    successes: list[float | None] = [None] * n
    active = list(range(n))
    while active:
        actions = policy(_stack([obs[i] for i in active]))
        still = []
        for row, i in enumerate(active):
            obs[i], reward, terminated, truncated, info = envs[i].step(actions[row])
            returns[i] += float(reward)
            lengths[i] += 1
            if terminated or truncated:
                successes[i] = info.get("is_success")
            else:
                still.append(i)
        active = still
    has_success = all(s is not None for s in successes)
    return EvalResult(returns, lengths, np.asarray(successes, dtype=float) if has_success else None)


def _stack(observations: list) -> np.ndarray | dict[str, np.ndarray]:
    if isinstance(observations[0], dict):
        return {key: np.stack([o[key] for o in observations]) for key in observations[0]}
    return np.stack(observations)
