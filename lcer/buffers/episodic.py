"""Transitions that become sampleable when their episode ends, as in the thesis' code.

The thesis' training loop (its author's ``train_sac``) keeps the running episode's
transitions in a list, pushes them into the replay memory when the episode ends, and then
updates the clusters (LCER) or the neighbourhoods (NMER). Every gradient step taken during
an episode therefore trains on the episodes before it only, for every agent, SAC and PER
included. SB3 stores each step as it happens, so the running episode's transitions are
sampled at once (and, in the mixup buffers, mixed with their nearest center's cluster or
returned unmixed until the next update).

:func:`episode_end_insert` turns any flat SB3 replay buffer class into one that holds each
step back and stores the whole episode, in order, at its end: ``add`` is the base class'
``add``, called later. Nothing else of the base class changes, so its samples equal the
base class' once the episodes are in. The staged steps are part of the buffer's pickle, so
a checkpoint taken mid-episode resumes bit for bit.
"""

from __future__ import annotations

import importlib
from typing import Any

import numpy as np
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer

PREFIX = "EpisodeEnd"


class EpisodeEndInsertMixin:
    """Stages every ``add`` and stores the episode when one of its steps has ``done``."""

    _staged: list[tuple[Any, ...]]

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        n_envs = self.n_envs  # type: ignore[attr-defined]
        if n_envs != 1:
            raise ValueError(
                f"{type(self).__name__}: episode-end insertion needs n_envs=1 (SB3's storage "
                f"writes one row for all envs per step, whose episodes end apart), got {n_envs}"
            )
        self._staged = []

    @property
    def n_staged(self) -> int:
        """Steps of the running episode, not sampleable until it ends."""
        return len(self._staged)

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        # copies: SB3 reuses none of these arrays today, but a vector env may
        step = tuple(np.array(part, copy=True) for part in (obs, next_obs, action, reward, done))
        self._staged.append((*step, [dict(info) for info in infos]))
        if np.any(done):
            self.flush_episodes()

    def flush_episodes(self) -> None:
        """Store the staged steps now (at an episode end; and on a resume that starts a new
        episode, where the unfinished one's transitions are kept as they are)."""
        staged, self._staged = self._staged, []
        for step in staged:
            super().add(*step)  # type: ignore[misc]

    def sample(self, batch_size: int, env: Any = None) -> Any:
        if self.size() == 0:  # type: ignore[attr-defined]
            raise ValueError(
                f"sample: {type(self).__name__} holds no transition yet: with episode-end "
                f"insertion none is stored before the first episode ends ({self.n_staged} "
                "steps staged); make the warm-up (learning_starts) longer than an episode"
            )
        return super().sample(batch_size, env)  # type: ignore[misc]

    def __reduce_ex__(self, protocol: Any) -> Any:
        """Pickled as "the episode-end class of <base>", so that any importable base class
        (a user's own too) loads in a new process."""
        base = _base_of(type(self))
        return _rebuild, (base.__module__, base.__qualname__), self.__getstate__()


_CLASSES: dict[type, type] = {}


def episode_end_insert(base: type[ReplayBuffer]) -> type[ReplayBuffer]:
    """The class of ``base`` (a flat SB3 ``ReplayBuffer`` subclass) whose transitions are
    stored when their episode ends.

    >>> from lcer import LCERReplayBuffer
    >>> episode_end_insert(LCERReplayBuffer).__name__
    'EpisodeEndLCERReplayBuffer'
    """
    if not (isinstance(base, type) and issubclass(base, ReplayBuffer)):
        raise ValueError(f"episode_end_insert: needs an SB3 ReplayBuffer subclass, got {base!r}")
    if issubclass(base, EpisodeEndInsertMixin):
        return base
    if issubclass(base, DictReplayBuffer) or hasattr(base, "flush_episodes"):
        raise ValueError(
            f"episode_end_insert: {base.__name__} is a goal-conditioned (HER) buffer, which "
            "only samples episodes that have ended already"
        )
    if base not in _CLASSES:
        name = PREFIX + base.__name__
        doc = f"``{base.__name__}`` storing each episode's transitions when it ends."
        namespace = {"__module__": __name__, "__qualname__": name, "__doc__": doc}
        _CLASSES[base] = type(name, (EpisodeEndInsertMixin, base), namespace)
    return _CLASSES[base]


def _base_of(cls: type) -> type:
    return next(c for c in cls.__mro__[1:] if not issubclass(c, EpisodeEndInsertMixin))


def _rebuild(module: str, qualname: str) -> Any:
    base: Any = importlib.import_module(module)
    for part in qualname.split("."):
        base = getattr(base, part)
    cls = episode_end_insert(base)
    return cls.__new__(cls)


# lcer's flat buffers and SB3's own, by the name of their episode-end class: what lets
# pickle and cloudpickle (SB3's model.zip stores the buffer class) find such a class by name
_KNOWN_BASES = {
    "FiniteReplayBuffer": "lcer.buffers.finite",
    "PrioritizedReplayBuffer": "lcer.buffers.per",
    "LCERReplayBuffer": "lcer.buffers.lcer",
    "NMERReplayBuffer": "lcer.buffers.nmer",
    "MBPOReplayBuffer": "lcer.buffers.mbpo",
    "ReplayBuffer": "stable_baselines3.common.buffers",
}


def __getattr__(name: str) -> type:
    base_name = name.removeprefix(PREFIX)
    for base in _CLASSES:
        if base.__name__ == base_name:
            return _CLASSES[base]
    if name.startswith(PREFIX) and base_name in _KNOWN_BASES:
        module = importlib.import_module(_KNOWN_BASES[base_name])
        return episode_end_insert(getattr(module, base_name))
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["EpisodeEndInsertMixin", "episode_end_insert"]
