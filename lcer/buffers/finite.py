"""Non-finite input never enters a buffer.

One NaN in one stored observation spreads: the running z-score, LCER-CC's cluster
statistics, NMER's neighbour index and MBPO's model all absorb it, and from then on a large
share of the synthetic samples is NaN. So every buffer lcer ships checks each ``add`` before
anything is stored, under one of two policies:

- ``"raise"`` (default): a ``ValueError`` that names the field and the env index; the buffer
  is left exactly as it was.
- ``"skip"``: the transition is dropped and counted in ``n_nonfinite_skipped`` (``lcer
  train`` writes the count to ``progress.csv`` and TensorBoard). SB3's storage writes one row
  per step for all envs at once, so with ``n_envs > 1`` the flat buffers drop the whole step,
  valid envs' transitions with it, and count all of them; the goal-conditioned buffers keep
  one episode per env and drop only the bad env's step.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer

from lcer.options import NONFINITE_POLICIES


class NonFiniteTransitionError(ValueError):
    """A transition with NaN or inf reached a buffer whose policy is ``"raise"``."""


def check_policy(nonfinite: str) -> str:
    if nonfinite not in NONFINITE_POLICIES:
        raise ValueError(f"nonfinite must be one of {NONFINITE_POLICIES}, got {nonfinite!r}")
    return nonfinite


def _per_env(value: Any, n_envs: int) -> np.ndarray:
    """Whether each env's part of ``value`` (array or dict of arrays) is all finite."""
    if isinstance(value, dict):
        parts = [_per_env(part, n_envs) for part in value.values()]
        return np.logical_and.reduce(parts) if parts else np.ones(n_envs, bool)
    array = np.asarray(value)
    if not np.issubdtype(array.dtype, np.number) or np.issubdtype(array.dtype, np.integer):
        return np.ones(n_envs, bool)  # integer and bool data cannot be NaN or inf
    return np.isfinite(array.reshape(n_envs, -1)).all(axis=1)


def nonfinite_fields(
    obs: Any, next_obs: Any, action: Any, reward: Any, n_envs: int, unit: str = "env"
) -> tuple[np.ndarray, list[str]]:
    """``(ok, problems)``: per env (or row) whether its transition is all finite, and one
    ``"<field> of <unit> <i>"`` phrase per bad field and env."""
    ok = np.ones(n_envs, bool)
    problems = []
    fields = (("obs", obs), ("next_obs", next_obs), ("action", action), ("reward", reward))
    for name, value in fields:
        finite = _per_env(value, n_envs)
        ok &= finite
        problems += [f"{name} of {unit} {i}" for i in np.flatnonzero(~finite)]
    return ok, problems


if TYPE_CHECKING:  # the mixins' hosts, for the type checker only
    from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

    _FlatHost = ReplayBuffer
    _HerHost = HerReplayBuffer
else:
    _FlatHost = _HerHost = object


class FiniteInputMixin(_FlatHost):
    """``add`` checks for NaN and inf first; see the module docstring for the policies.

    The class attributes are the defaults of buffers pickled before the check existed.
    """

    nonfinite: str = "raise"
    n_nonfinite_skipped: int = 0

    def _finite_envs(
        self, obs: Any, next_obs: Any, action: Any, reward: Any, rows: int | None = None
    ) -> np.ndarray:
        """Per env (or per row of a block of ``rows``) whether its transition may be
        stored; raises under ``"raise"``."""
        n_envs = getattr(self, "agent_n_envs", None) or self.n_envs
        count, unit = (n_envs, "env") if rows is None else (rows, "row")
        ok, problems = nonfinite_fields(obs, next_obs, action, reward, count, unit)
        if len(problems) > 3:
            problems = [*problems[:3], f"{len(problems) - 3} more"]
        if problems and self.nonfinite == "raise":
            raise NonFiniteTransitionError(
                f"{type(self).__name__}.add: non-finite value (NaN or inf) in "
                f"{', '.join(problems)}; nothing was stored. Pass nonfinite='skip' (lcer "
                "train: --nonfinite skip) to drop such transitions and count them"
            )
        return ok

    def _count_skipped(self, n: int) -> None:
        self.n_nonfinite_skipped = self.n_nonfinite_skipped + int(n)

    def _admit_step(self, obs: Any, next_obs: Any, action: Any, reward: Any) -> bool:
        """Whether a flat buffer stores this step (all of its envs, or none of them)."""
        if self._finite_envs(obs, next_obs, action, reward).all():
            return True
        self._count_skipped(self.n_envs)
        return False


class FiniteHerMixin(FiniteInputMixin, _HerHost):
    """The check for SB3's ``HerReplayBuffer``: a skipped step that ended an env's episode
    still ends it, so the next episode is never relabeled with this one's goals."""

    def add(  # type: ignore[override]
        self,
        obs: dict[str, np.ndarray],
        next_obs: dict[str, np.ndarray],
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        if not self._admit_step(obs, next_obs, action, reward):
            for env_index in np.flatnonzero(np.asarray(done).reshape(-1)):
                self._compute_episode_length(int(env_index))
            return
        super().add(obs, next_obs, action, reward, done, infos)


class FiniteReplayBuffer(FiniteInputMixin, ReplayBuffer):
    """SB3's ``ReplayBuffer`` (uniform sampling, unchanged) with the non-finite check.

    :param nonfinite: ``"raise"`` or ``"skip"`` (module docstring).
    """

    def __init__(self, *args: Any, nonfinite: str = "raise", **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.nonfinite = check_policy(nonfinite)

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        if self._admit_step(obs, next_obs, action, reward):
            super().add(obs, next_obs, action, reward, done, infos)


__all__ = [
    "FiniteHerMixin",
    "FiniteInputMixin",
    "FiniteReplayBuffer",
    "NonFiniteTransitionError",
    "check_policy",
    "nonfinite_fields",
]
