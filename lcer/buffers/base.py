"""Shared machinery of the mixup buffers: SB3 ``ReplayBuffer`` storage, update schedule,
z-space statistics, synthetic-sample assembly and termination recompute.

Subclasses implement two hooks: ``_update_model(new_slots)`` (the cluster or neighbourhood
update) and ``_synthesize(slots)`` (the mixup partners). Everything else, including the
uniform fallback before the first fit, lives here once.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from types import FrameType
from typing import Any, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from lcer.buffers.finite import FiniteInputMixin, check_policy
from lcer.buffers.mixup import Transitions
from lcer.buffers.strategy import MixupStrategy, StorageView
from lcer.clustering import RunningZScore
from lcer.seeding import buffer_seed
from lcer.termination import TerminationFn, termination_fn_for


def discover_agent_env_spec(max_depth: int = 12) -> Any:
    """The ``EnvSpec`` of the SB3/SBX agent that is constructing this buffer, if any.

    SB3 and SBX build the buffer inside ``_setup_model`` without passing the env; walking up
    to that frame lets ``replay_buffer_class=`` alone pick what the buffer needs from the task
    (its known termination function, its ``compute_reward``).
    """
    from stable_baselines3.common.base_class import BaseAlgorithm

    frame: FrameType | None = sys._getframe(1)
    for _ in range(max_depth):
        if frame is None:
            return None
        owner = frame.f_locals.get("self")
        if isinstance(owner, BaseAlgorithm) and owner.env is not None:
            return owner.env.get_attr("spec", indices=[0])[0]
        frame = frame.f_back
    return None


def _discover_env_id() -> str | None:
    spec = discover_agent_env_spec()
    return None if spec is None else spec.id


def resolve_termination(
    termination_fn: str | TerminationFn | None, observation_space: spaces.Box
) -> TerminationFn:
    """The termination function of a buffer's ``termination_fn`` argument: a callable as
    given, an env id's known function, or (``None``) that of the SB3/SBX agent's env."""
    obs_dim = observation_space.shape[0]
    if termination_fn is None:
        env_id = _discover_env_id()
        if env_id is None:
            raise ValueError(
                "termination_fn: not given and no SB3/SBX agent env to take it from; pass an "
                "env id such as 'Hopper-v5' or a callable fn(obs, action, next_obs)"
            )
        return termination_fn_for(env_id, obs_dim=obs_dim)
    if isinstance(termination_fn, str):
        return termination_fn_for(termination_fn, obs_dim=obs_dim)
    if not callable(termination_fn):
        raise ValueError(
            f"termination_fn must be an env id or a callable, got {type(termination_fn)}"
        )
    return termination_fn


class MixupReplayBuffer(FiniteInputMixin, ReplayBuffer):
    """An SB3 ``ReplayBuffer`` whose ``sample`` returns mixup-interpolated transitions.

    :param termination_fn: ``fn(obs, action, next_obs) -> bool array``, or a gymnasium env id
        whose known function is used (see :mod:`lcer.termination`). ``None`` takes the id of
        the SB3/SBX agent that builds the buffer; without one it is a ``ValueError``.
    :param update_every: also run the cluster update every this many stored transitions
        (all envs counted); ``None`` updates only at episode ends, as in the thesis.
    :param seed: seed of the buffer's own generator (sampling, mixup, subsampling). ``None``
        draws it from numpy's global state, which SB3's ``seed=`` has already seeded.
    :param z_observation_columns: the observation columns that enter z-space with the
        action (``None``: all of them).
    :param defer_first_fit: no cluster update before the first ``sample`` (the first
        gradient step, at the end of the random warm-up); that call fits once over all the
        warm-up data, as the thesis' code does, and the schedule above runs from then on.
        ``False`` also updates at every warm-up episode end (work nothing samples from).
    :param nonfinite: ``"raise"`` (default) or ``"skip"`` a transition with NaN or inf
        (:mod:`lcer.buffers.finite`).
    :param strategy: what makes the synthetic transitions (:mod:`lcer.buffers.strategy`):
        a user's own mixup method; LCER and NMER buffers build theirs.
    :param action_cost_weight: ``w`` of a task whose reward holds a control cost
        ``-w * |a|^2`` (MuJoCo locomotion's ``ctrl_cost_weight``). ``0`` (the thesis) mixes
        rewards as stored. Above 0, mixup interpolates the reward *without* its control cost
        and the synthetic transition pays ``-w * |a_mix|^2`` for its own action: the
        control cost is convex, so mixing it overstates it by ``w * lam * (1 - lam) *
        |a_1 - a_2|^2`` (large on AntTruncated, ``w = 0.5``; ``benchmarks/mixup_reward_gap.py``).
        Not the thesis; uniform samples keep their stored rewards.
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        *,
        termination_fn: str | TerminationFn | None = None,
        update_every: int | None = None,
        seed: int | None = None,
        z_observation_columns: np.ndarray | None = None,
        defer_first_fit: bool = True,
        nonfinite: str = "raise",
        strategy: MixupStrategy | None = None,
        action_cost_weight: float = 0.0,
    ) -> None:
        check_policy(nonfinite)
        if not (isinstance(action_cost_weight, int | float) and 0 <= action_cost_weight < np.inf):
            raise ValueError(
                f"action_cost_weight must be a finite number >= 0, got {action_cost_weight!r}"
            )
        if strategy is None and type(self) is MixupReplayBuffer:
            raise ValueError(
                "strategy: MixupReplayBuffer needs a mixup strategy (an object with ready, "
                "on_insert, update and synthesize; see lcer.buffers.strategy)"
            )
        if strategy is not None and not isinstance(strategy, MixupStrategy):
            missing = [
                name
                for name in ("ready", "on_insert", "update", "synthesize")
                if not hasattr(strategy, name)
            ]
            raise ValueError(
                f"strategy: {type(strategy).__name__} is not a mixup strategy (it lacks "
                f"{', '.join(missing)}; see lcer.buffers.strategy)"
            )
        obs_box = self._box_1d("observation_space", observation_space)
        action_box = self._box_1d("action_space", action_space)
        if optimize_memory_usage:
            raise ValueError(
                f"optimize_memory_usage: not supported by {type(self).__name__} "
                "(synthetic next states need the stored next_observations)"
            )
        if update_every is not None and update_every < 1:
            raise ValueError(f"update_every must be a positive integer or None, got {update_every}")
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=False,
            handle_timeout_termination=handle_timeout_termination,
        )
        self.termination_fn = resolve_termination(termination_fn, obs_box)
        self.update_every = update_every
        # SB3 seeds numpy's global state before building the buffer: inherit it
        self.seed = buffer_seed(seed)
        self.rng = np.random.default_rng(self.seed)
        obs_dim, act_dim = obs_box.shape[0], self.action_dim
        # the observation columns of z-space (all; the goal-conditioned buffers leave out the
        # achieved goal, z = (s, g, a) as in the thesis' Section 4.3)
        self.z_columns = (
            None if z_observation_columns is None else np.asarray(z_observation_columns, int)
        )
        z_obs_dim = obs_dim if self.z_columns is None else len(self.z_columns)
        self.obs_dim, self.z_dim = obs_dim, z_obs_dim + act_dim
        self.zscore = RunningZScore(self.z_dim)
        self.action_low = action_box.low.astype(self.actions.dtype)
        self.action_high = action_box.high.astype(self.actions.dtype)
        self._pending_rows: list[int] = []
        self._since_update = 0
        self.defer_first_fit = bool(defer_first_fit)
        self.nonfinite = nonfinite
        self.action_cost_weight = float(action_cost_weight)
        self.model: Any = strategy  # the subclasses set their own after this
        self.sampled = False  # whether sample() has been called (ends the deferral)
        self.n_cluster_updates = 0
        # seconds spent in cluster updates, and in labeling transitions as they are added
        self.cluster_update_time = 0.0
        self.insert_time = 0.0

    # ----------------------------------------------------------------- storage views
    @property
    def n_stored(self) -> int:
        """Number of transitions (all envs) currently stored."""
        return (self.buffer_size if self.full else self.pos) * self.n_envs

    def _flat(self, array: np.ndarray) -> np.ndarray:
        """``(buffer_size, n_envs, ...)`` storage viewed as one row per transition slot."""
        return array.reshape(self.buffer_size * self.n_envs, *array.shape[2:])

    def gather(self, slots: np.ndarray) -> Transitions:
        """Raw stored transitions at flat slots (``slot = row * n_envs + env``)."""
        # ``take`` along axis 0 is several times faster than fancy indexing here
        return Transitions(
            self._flat(self.observations).take(slots, axis=0),
            self._flat(self.actions).take(slots, axis=0),
            self._flat(self.rewards).take(slots, axis=0),
            self._flat(self.next_observations).take(slots, axis=0),
        )

    def control_cost(self, actions: np.ndarray) -> np.ndarray:
        """``action_cost_weight * |a|^2`` per row (float32)."""
        weight = np.float32(getattr(self, "action_cost_weight", 0.0))  # older pickles: none
        return weight * np.einsum("ij,ij->i", actions, actions, dtype=np.float32)

    def gather_for_mixup(self, slots: np.ndarray) -> Transitions:
        """What strategies mix: :meth:`gather`, with each reward's control cost added back
        when ``action_cost_weight`` is set (see the class docstring)."""
        batch = self.gather(slots)
        if not getattr(self, "action_cost_weight", 0.0):
            return batch
        return batch._replace(rewards=batch.rewards + self.control_cost(batch.actions))

    def raw_z(self, slots: np.ndarray) -> np.ndarray:
        """Unstandardized (obs, action) rows of the given slots."""
        obs = self._flat(self.observations).take(slots, axis=0)
        if self.z_columns is not None:
            obs = obs.take(self.z_columns, axis=1)
        return np.concatenate([obs, self._flat(self.actions).take(slots, axis=0)], axis=1)

    def z(self, slots: np.ndarray) -> np.ndarray:
        """Standardized (obs, action) rows: the z-space the clusters live in."""
        return self.zscore.transform(self.raw_z(slots))

    def _row_slots(self, rows: np.ndarray) -> np.ndarray:
        return (rows[:, None] * self.n_envs + np.arange(self.n_envs)).ravel()

    # ------------------------------------------------------------------ add / update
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
            row = self.pos
            super().add(obs, next_obs, action, reward, done, infos)
            self._record_insert(np.array([row]))
        self.update_if_due(episode_end=bool(np.any(done)))

    def _record_insert(self, rows: np.ndarray) -> None:
        """Bookkeeping of freshly written rows: pending for the next update, labeled now."""
        self._pending_rows.extend(rows.tolist())
        self._since_update += len(rows) * self.n_envs
        start = time.perf_counter()
        self._on_insert(self._row_slots(rows))
        self.insert_time += time.perf_counter() - start

    def update_if_due(self, episode_end: bool) -> None:
        """The update schedule: at any episode end, and every ``update_every`` transitions."""
        if self.deferring:
            return
        due = self.update_every is not None and self._since_update >= self.update_every
        if episode_end or due:
            self.cluster_update()

    @property
    def deferring(self) -> bool:
        """Whether updates wait for the first ``sample`` (buffers pickled before this option
        existed have neither attribute and never defer)."""
        return getattr(self, "defer_first_fit", False) and not getattr(self, "sampled", True)

    def extend(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        dones: np.ndarray,
        timeouts: np.ndarray,
    ) -> None:
        """Write a block of ``len(obs)`` transitions at once (single-env storage only).

        The goal-conditioned buffers store a whole relabeled episode this way; the caller
        runs :meth:`cluster_update` afterwards. A block longer than the capacity keeps its
        last ``buffer_size`` rows, as ring-buffer adds would.
        """
        if self.n_envs != 1:
            raise ValueError("extend: only single-env storage can take a block of transitions")
        finite = self._finite_envs(obs, next_obs, actions, rewards, rows=len(obs))
        if not finite.all():
            self._count_skipped(int((~finite).sum()))
            obs, next_obs, actions = obs[finite], next_obs[finite], actions[finite]
            rewards, dones, timeouts = rewards[finite], dones[finite], timeouts[finite]
        n = len(obs)
        if n == 0:
            return
        keep = slice(max(0, n - self.buffer_size), n)
        start = self.pos + keep.start
        rows = (start + np.arange(n - keep.start)) % self.buffer_size
        self.observations[rows, 0] = obs[keep]
        self.next_observations[rows, 0] = next_obs[keep]
        self.actions[rows, 0] = actions[keep].reshape(len(rows), -1)
        self.rewards[rows, 0] = rewards[keep]
        self.dones[rows, 0] = dones[keep]
        if self.handle_timeout_termination:
            self.timeouts[rows, 0] = timeouts[keep]
        self.full = self.full or self.pos + n >= self.buffer_size
        self.pos = (self.pos + n) % self.buffer_size
        self._record_insert(rows)

    def cluster_update(self) -> None:
        """Feed the transitions stored since the last update to the z-score and the model."""
        start = time.perf_counter()
        new_slots = self.pending_slots()
        self.zscore.update(self.raw_z(new_slots))
        self._update_model(new_slots)
        self._pending_rows.clear()
        self._since_update = 0
        self.n_cluster_updates += 1
        self.cluster_update_time += time.perf_counter() - start

    def pending_slots(self) -> np.ndarray:
        """Slots written since the last cluster update (each once)."""
        return self._row_slots(np.unique(np.array(self._pending_rows, dtype=np.int64)))

    # ------------------------------------------------------------------------ sample
    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        """Synthetic transitions, or uniform stored ones until the model is ready.

        The terminal flag of a synthetic transition is ``termination_fn`` of its
        (obs, action, next_obs): a time-limit truncation never makes it terminal.
        """
        if self.n_stored == 0:
            raise ValueError("sample: the buffer is empty")
        if self.deferring:
            self.sampled = True
            self.cluster_update()  # the one fit over all warm-up data
        slots = self.rng.integers(0, self.n_stored, size=batch_size)
        if not self.ready:
            batch = self.gather(slots)
            dones = self._flat(self.dones)[slots] * (1.0 - self._flat(self.timeouts)[slots])
        else:
            batch = self._synthesize(slots)
            if getattr(self, "action_cost_weight", 0.0):  # each pays for its own action
                batch = batch._replace(rewards=batch.rewards - self.control_cost(batch.actions))
            dones = np.asarray(
                self.termination_fn(batch.observations, batch.actions, batch.next_observations)
            )
        return self._to_samples(batch, dones, env)

    def _to_samples(
        self, batch: Transitions, dones: np.ndarray, env: VecNormalize | None
    ) -> ReplayBufferSamples:
        obs_dtype = self.observations.dtype
        normalize = cast(
            Callable[[np.ndarray, VecNormalize | None], np.ndarray], self._normalize_obs
        )
        data = (
            normalize(batch.observations.astype(obs_dtype, copy=False), env),
            batch.actions.astype(self.actions.dtype, copy=False),
            normalize(batch.next_observations.astype(obs_dtype, copy=False), env),
            dones.astype(np.float32, copy=False).reshape(-1, 1),
            self._normalize_reward(
                batch.rewards.astype(np.float32, copy=False).reshape(-1, 1), env
            ),
        )
        return ReplayBufferSamples(*(self.to_torch(part) for part in data))

    def _box_1d(self, name: str, space: spaces.Space) -> spaces.Box:
        if not isinstance(space, spaces.Box) or len(space.shape) != 1:
            raise ValueError(
                f"{name}: {type(self).__name__} needs a 1-D gymnasium Box, got {space!r}"
            )
        return space

    def draw_lambda(self, size: int) -> np.ndarray:
        """LCER's mixup weight, ``lam ~ U[0, 1)``, one per synthetic transition."""
        return self.rng.random(size, dtype=np.float32)

    # ------------------------------------------------------------------ the strategy
    @property
    def strategy(self) -> MixupStrategy:
        """What makes this buffer's synthetic transitions (:mod:`lcer.buffers.strategy`)."""
        return self.model

    @property
    def view(self) -> StorageView:
        """The read-only storage its strategy sees."""
        return StorageView(self)

    @property
    def ready(self) -> bool:
        """Whether the strategy has been fitted; before that, sampling is uniform."""
        return self.model.ready

    def _on_insert(self, slots: np.ndarray) -> None:
        self.model.on_insert(self.view, slots)

    def _update_model(self, new_slots: np.ndarray) -> None:
        self.model.update(self.view, new_slots)

    def _synthesize(self, slots: np.ndarray) -> Transitions:
        return self.model.synthesize(self.view, slots)
