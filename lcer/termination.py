"""Known termination functions of gymnasium's MuJoCo v5 tasks, looked up by env id.

Mixup creates transitions the environment never produced, so their terminal flag must be
recomputed. The thesis assumes a known termination function; these are derived from
gymnasium's v5 sources (default constructor arguments) and tested against the environments
step by step. Each takes batched ``(obs, action, next_obs)`` and returns a bool array ``(B,)``;
only ``next_obs`` matters for these tasks. Time-limit truncation is never termination.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

TerminationFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def never_terminates(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
    """HalfCheetah, Swimmer, Reacher, Pusher, HumanoidStandup: episodes only truncate."""
    return np.zeros(len(next_obs), dtype=bool)


def inverted_pendulum(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
    """``not isfinite(obs).all() or |pole angle| > 0.2`` (inverted_pendulum_v5.step)."""
    finite = np.isfinite(next_obs).all(axis=1)
    return ~finite | (np.abs(next_obs[:, 1]) > 0.2)


def inverted_double_pendulum(
    obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray
) -> np.ndarray:
    """Tip height ``y <= 1``; y is rebuilt from the angles' sin/cos (two 0.6 m poles)."""
    sin1, sin2, cos1, cos2 = next_obs[:, 1], next_obs[:, 2], next_obs[:, 3], next_obs[:, 4]
    tip_height = 0.6 * cos1 + 0.6 * (cos1 * cos2 - sin1 * sin2)
    return tip_height <= 1.0


def hopper(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
    """Unhealthy: state outside (-100, 100), height <= 0.7 or |angle| >= 0.2 (strict bounds).

    The env checks unclipped velocities while the observation clips them to [-10, 10]; the
    state bound of 100 can only be crossed by positions here, which the observation holds.
    """
    z, angle = next_obs[:, 0], next_obs[:, 1]
    state = next_obs[:, 1:]
    healthy_state = np.all((state > -100.0) & (state < 100.0), axis=1)
    healthy = healthy_state & (z > 0.7) & (angle > -0.2) & (angle < 0.2)
    return ~healthy


def walker2d(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
    """Unhealthy: height outside (0.8, 2.0) or angle outside (-1, 1)."""
    z, angle = next_obs[:, 0], next_obs[:, 1]
    healthy = (z > 0.8) & (z < 2.0) & (angle > -1.0) & (angle < 1.0)
    return ~healthy


def ant(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
    """Unhealthy: a non-finite state or torso height outside [0.2, 1.0] (inclusive bounds).

    Works for the default 105-dim observation and the 27-dim AntTruncated one: qpos[2:] and
    qvel come first in both.
    """
    z = next_obs[:, 0]
    finite = np.isfinite(next_obs[:, :27]).all(axis=1)
    return ~(finite & (z >= 0.2) & (z <= 1.0))


def humanoid(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
    """Unhealthy: torso height outside (1.0, 2.0)."""
    z = next_obs[:, 0]
    return ~((z > 1.0) & (z < 2.0))


@dataclass(frozen=True)
class KnownTermination:
    """A termination function and the observation sizes it is valid for."""

    fn: TerminationFn
    obs_dims: tuple[int, ...]


KNOWN_TERMINATIONS: dict[str, KnownTermination] = {
    "InvertedPendulum": KnownTermination(inverted_pendulum, (4,)),
    "InvertedDoublePendulum": KnownTermination(inverted_double_pendulum, (9,)),
    "Hopper": KnownTermination(hopper, (11,)),
    "Walker2d": KnownTermination(walker2d, (17,)),
    "Ant": KnownTermination(ant, (105, 27)),
    "AntTruncated": KnownTermination(ant, (27,)),
    "Humanoid": KnownTermination(humanoid, (348,)),
    "HalfCheetah": KnownTermination(never_terminates, (17,)),
    "Swimmer": KnownTermination(never_terminates, (8,)),
    "Reacher": KnownTermination(never_terminates, (10,)),
    "Pusher": KnownTermination(never_terminates, (23,)),
    "HumanoidStandup": KnownTermination(never_terminates, (348,)),
}
SUPPORTED_VERSION = "v5"


def termination_fn_for(env_id: str, obs_dim: int | None = None) -> TerminationFn:
    """The known termination function of ``env_id`` (e.g. ``"Hopper-v5"``).

    :param env_id: a gymnasium id; the namespace prefix (``"gymnasium/"``) is ignored.
    :param obs_dim: when given, checked against the observation sizes the function expects
        (a task built with non-default observation options has other indices).
    :raises ValueError: unknown task, unsupported version, or mismatching observation size.
    """
    name = env_id.rsplit("/", 1)[-1]
    base, _, version = name.rpartition("-")
    if not base:
        base, version = name, ""
    if base not in KNOWN_TERMINATIONS:
        known = ", ".join(f"{k}-{SUPPORTED_VERSION}" for k in KNOWN_TERMINATIONS)
        raise ValueError(
            f"termination_fn: no known termination function for env id {env_id!r}; "
            f"pass a callable fn(obs, action, next_obs) -> bool array. Known: {known}"
        )
    if version != SUPPORTED_VERSION:
        raise ValueError(
            f"termination_fn: env id {env_id!r} is version {version or '(none)'!r}; the known "
            f"functions are derived from the {SUPPORTED_VERSION} tasks. Pass a callable instead."
        )
    entry = KNOWN_TERMINATIONS[base]
    if obs_dim is not None and obs_dim not in entry.obs_dims:
        raise ValueError(
            f"termination_fn: {env_id!r} with a {obs_dim}-dim observation does not match the "
            f"known function (expects {entry.obs_dims}); non-default observation options "
            "change the indices, so pass a callable."
        )
    return entry.fn
