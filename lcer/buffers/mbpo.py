"""MBPO's replay: real transitions, a pool of model rollouts, and mini-batches mixing both.

The buffer owns the dynamics ensemble (so it is saved and resumed with the buffer) and a
pool of virtual transitions. :meth:`model_update` (called every ``model_train_freq`` env
steps by :class:`lcer.mbpo.callback.MBPOCallback`) refits the ensemble on all real data and
replaces the oldest virtual transitions with ``rollout_samples`` short rollouts from real
states under the current policy. ``sample`` draws ``real_ratio`` of a batch from the real
data and the rest from the pool (Janner et al., 2019; the thesis' v-ratio 0.95).

``MBPOReplayBuffer`` is the flat-observation version (rewards and terminal flags of the
rollouts from the model and the task's termination function); ``HerMBPOReplayBuffer`` the
goal-conditioned one (SB3's ``HerReplayBuffer`` for the real part; the model predicts the
next observation and achieved goal, the reward comes from the env's ``compute_reward``).

The pool is not pickled (it can be hundreds of MB); after a resume the first model update
rebuilds it, and until then batches are all real.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import DictReplayBufferSamples, ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from lcer.buffers.base import resolve_termination
from lcer.buffers.finite import FiniteHerMixin, FiniteInputMixin, check_policy
from lcer.buffers.shuffled import permute_rows
from lcer.mbpo.dynamics import FitResult, GaussianEnsemble
from lcer.seeding import buffer_seed
from lcer.termination import TerminationFn

PolicyFn = Any  # fn(obs batch) -> action batch (the current stochastic policy)


@dataclass(frozen=True)
class RolloutSchedule:
    """Rollout length growing linearly from ``min_length`` at epoch ``min_epoch`` to
    ``max_length`` at ``max_epoch`` (MBPO's [a, b, x, y] schedule)."""

    min_epoch: int = 1
    max_epoch: int = 15
    min_length: int = 1
    max_length: int = 1

    def length(self, epoch: int) -> int:
        if self.max_epoch <= self.min_epoch:
            return self.max_length if epoch >= self.max_epoch else self.min_length
        frac = np.clip((epoch - self.min_epoch) / (self.max_epoch - self.min_epoch), 0.0, 1.0)
        return int(self.min_length + frac * (self.max_length - self.min_length))


class VirtualPool:
    """A ring of model transitions: one float32 array per field, the oldest overwritten."""

    def __init__(self, fields: dict[str, int], capacity: int = 0) -> None:
        self.fields = dict(fields)
        self.arrays = {name: np.zeros((capacity, dim), np.float32) for name, dim in fields.items()}
        self.capacity, self.pos, self.size = capacity, 0, 0
        self.n_nonfinite = 0  # model rows dropped for NaN or inf

    def add(self, batch: dict[str, np.ndarray]) -> None:
        """Store a batch of model rows; rows with NaN or inf (a diverged model) are dropped
        and counted in ``n_nonfinite``."""
        n = len(next(iter(batch.values())))
        if n == 0 or self.capacity == 0:
            return
        finite = np.ones(n, bool)
        for name in self.fields:
            finite &= np.isfinite(np.reshape(batch[name], (n, -1))).all(axis=1)
        if not finite.all():
            self.n_nonfinite = getattr(self, "n_nonfinite", 0) + int((~finite).sum())
            batch = {name: np.reshape(batch[name], (n, -1))[finite] for name in self.fields}
            n = int(finite.sum())
        keep = slice(max(0, n - self.capacity), n)
        rows = (self.pos + np.arange(n - keep.start)) % self.capacity
        for name, array in self.arrays.items():
            array[rows] = np.reshape(batch[name], (n, -1))[keep]
        self.pos = int((self.pos + len(rows)) % self.capacity)
        self.size = min(self.capacity, self.size + len(rows))

    def newest(self, n: int) -> dict[str, np.ndarray]:
        """The ``n`` newest rows, oldest first."""
        n = min(n, self.size)
        rows = (self.pos - n + np.arange(n)) % max(self.capacity, 1)
        return {name: array[rows] for name, array in self.arrays.items()}

    def resized(self, capacity: int) -> VirtualPool:
        """A pool of ``capacity`` holding the newest rows that fit (MBPO's pool resize)."""
        pool = VirtualPool(self.fields, capacity)
        pool.add(self.newest(capacity))
        return pool

    def rows(self, index: np.ndarray) -> dict[str, np.ndarray]:
        return {name: array[index] for name, array in self.arrays.items()}


class ModelRolloutMixin(ABC):
    """What both MBPO buffers share: the ensemble, its refits, the schedule, the pool."""

    def _setup_model_rollouts(
        self,
        state_dim: int,
        act_dim: int,
        pool_fields: dict[str, int],
        *,
        real_ratio: float,
        rollout_samples: int,
        schedule: RolloutSchedule | dict | None,
        epoch_length: int,
        model_train_freq: int,
        retain_epochs: int,
        ensemble_kwargs: dict | None,
        seed: int | None,
    ) -> None:
        if not isinstance(real_ratio, int | float) or not 0 < real_ratio <= 1:
            raise ValueError(f"real_ratio must lie in (0, 1], got {real_ratio!r}")
        for name, value in (
            ("rollout_samples", rollout_samples),
            ("epoch_length", epoch_length),
            ("model_train_freq", model_train_freq),
            ("retain_epochs", retain_epochs),
        ):
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if isinstance(schedule, dict):
            schedule = RolloutSchedule(**schedule)
        self.schedule = schedule or RolloutSchedule()
        self.real_ratio, self.rollout_samples = float(real_ratio), rollout_samples
        self.epoch_length, self.model_train_freq = epoch_length, model_train_freq
        self.retain_epochs = retain_epochs
        self.seed = buffer_seed(seed)
        self.rng = np.random.default_rng(self.seed)
        self.ensemble = GaussianEnsemble(
            state_dim, act_dim, seed=self.seed, **(ensemble_kwargs or {})
        )
        self.fits: list[FitResult] = []
        self.rollout_length = self.schedule.min_length
        self.pool = VirtualPool(pool_fields)

    def pool_capacity(self, length: int) -> int:
        updates_per_epoch = max(1, self.epoch_length // self.model_train_freq)
        return self.retain_epochs * updates_per_epoch * self.rollout_samples * max(length, 1)

    def model_update(self, policy: PolicyFn, timestep: int) -> FitResult:
        """Refit the ensemble on every real transition, then roll the policy out in it."""
        result = self.ensemble.fit(*self.model_training_data())
        self.fits.append(result)
        length = self.schedule.length(timestep // self.epoch_length)
        if self.pool.capacity != self.pool_capacity(length):
            self.pool = self.pool.resized(self.pool_capacity(length))
        self.rollout_length = length
        self.rollout(policy, length)
        return result

    def split_batch(self, batch_size: int) -> int:
        """How many of ``batch_size`` samples are real (all, while the pool is empty)."""
        if self.pool.size == 0:
            return batch_size
        return max(1, round(batch_size * self.real_ratio))

    @property
    def n_stored(self) -> int:
        """Number of real transitions (all envs) currently stored."""
        return self.size() * self.n_envs  # type: ignore[attr-defined]

    @property
    def n_cluster_updates(self) -> int:
        """Model fits so far (``progress.csv``'s update column, shared with LCER / NMER)."""
        return len(self.fits)

    @property
    def cluster_update_time(self) -> float:
        """Seconds spent fitting the model (Table 5.11's "fit dynamics model")."""
        return float(sum(fit.seconds for fit in self.fits))

    def _without_pool(self, state: dict[str, Any]) -> dict[str, Any]:
        state["pool"] = VirtualPool(self.pool.fields)
        return state

    # subclasses ------------------------------------------------------------------
    @abstractmethod
    def model_training_data(self) -> tuple[np.ndarray, ...]:
        """(states, actions, next states, rewards) of every real transition."""

    @abstractmethod
    def rollout(self, policy: PolicyFn, length: int) -> int:
        """Add ``length``-step model rollouts to the pool; the number of rows added."""


class MBPOReplayBuffer(ModelRolloutMixin, FiniteInputMixin, ReplayBuffer):
    """SB3 ``ReplayBuffer`` of real data plus MBPO's model-rollout pool.

    :param real_ratio: fraction of each mini-batch drawn from real data (0.05).
    :param rollout_samples: start states per model update (100 000).
    :param schedule: the rollout length schedule (:class:`RolloutSchedule` or its fields).
    :param epoch_length: env steps per MBPO epoch (1000).
    :param model_train_freq: env steps between model updates (250); with
        ``retain_epochs`` it sizes the pool.
    :param termination_fn: stops rollouts at terminal states: a gymnasium id with a known
        function, a callable, or ``None`` (the SB3/SBX agent's env id).
    :param ensemble_kwargs: for :class:`GaussianEnsemble` (members 7, elites 5, [200] x 5).
    :param nonfinite: ``"raise"`` or ``"skip"`` a transition with NaN or inf
        (:mod:`lcer.buffers.finite`).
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
        real_ratio: float = 0.05,
        rollout_samples: int = 100_000,
        schedule: RolloutSchedule | dict | None = None,
        epoch_length: int = 1000,
        model_train_freq: int = 250,
        retain_epochs: int = 1,
        termination_fn: str | TerminationFn | None = None,
        ensemble_kwargs: dict | None = None,
        seed: int | None = None,
        nonfinite: str = "raise",
    ) -> None:
        if optimize_memory_usage:
            raise ValueError("optimize_memory_usage: not supported by MBPOReplayBuffer")
        if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
            raise ValueError(
                "observation_space: MBPOReplayBuffer needs a 1-D gymnasium Box (goal tasks: "
                f"HerMBPOReplayBuffer), got {observation_space!r}"
            )
        self.nonfinite = check_policy(nonfinite)
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=False,
            handle_timeout_termination=handle_timeout_termination,
        )
        obs_dim, act_dim = observation_space.shape[0], self.action_dim
        fields = {"obs": obs_dim, "action": act_dim, "reward": 1, "next_obs": obs_dim, "done": 1}
        self._setup_model_rollouts(
            obs_dim,
            act_dim,
            fields,
            real_ratio=real_ratio,
            rollout_samples=rollout_samples,
            schedule=schedule,
            epoch_length=epoch_length,
            model_train_freq=model_train_freq,
            retain_epochs=retain_epochs,
            ensemble_kwargs=ensemble_kwargs,
            seed=seed,
        )
        self.termination_fn = resolve_termination(termination_fn, observation_space)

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

    def model_training_data(self) -> tuple[np.ndarray, ...]:
        upper = self.buffer_size if self.full else self.pos
        obs_dim = self.observations.shape[-1]
        return (
            self.observations[:upper].reshape(-1, obs_dim),
            self.actions[:upper].reshape(-1, self.action_dim),
            self.next_observations[:upper].reshape(-1, obs_dim),
            self.rewards[:upper].reshape(-1),
        )

    def rollout(self, policy: PolicyFn, length: int) -> int:
        """``length`` model steps from ``rollout_samples`` random real states; a rollout
        stops at a terminal state. Returns the number of virtual transitions added."""
        real_obs = self.model_training_data()[0]
        obs = real_obs[self.rng.integers(0, len(real_obs), size=self.rollout_samples)]
        obs = obs.astype(np.float32)
        added = 0
        for _ in range(length):
            if len(obs) == 0:
                break
            actions = np.asarray(policy(obs), dtype=np.float32).reshape(len(obs), -1)
            next_obs, rewards = self.ensemble.sample(obs, actions)
            dones = np.asarray(self.termination_fn(obs, actions, next_obs), dtype=bool)
            self.pool.add(
                {
                    "obs": obs,
                    "action": actions,
                    "reward": rewards,
                    "next_obs": next_obs,
                    "done": dones.astype(np.float32),
                }
            )
            added += len(obs)
            obs = next_obs[~dones].astype(np.float32)
        return added

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        n_real = self.split_batch(batch_size)
        real = super().sample(n_real, env=env)
        if n_real == batch_size:
            return real
        v = self.pool.rows(self.rng.integers(0, self.pool.size, size=batch_size - n_real))
        normalize = cast(
            Callable[[np.ndarray, VecNormalize | None], np.ndarray], self._normalize_obs
        )
        virtual = (
            normalize(v["obs"], env),
            v["action"],
            normalize(v["next_obs"], env),
            v["done"],
            self._normalize_reward(v["reward"], env),
        )
        mixed = ReplayBufferSamples(
            *(
                th.cat([getattr(real, name), self.to_torch(part)])
                for name, part in zip(ReplayBufferSamples._fields[:5], virtual, strict=True)
            )
        )
        return permute_rows(mixed, self.rng.permutation(batch_size))  # real rows not first

    def __getstate__(self) -> dict[str, Any]:
        return self._without_pool(self.__dict__.copy())


class HerMBPOReplayBuffer(ModelRolloutMixin, FiniteHerMixin, HerReplayBuffer):
    """SB3's ``HerReplayBuffer`` (real data, relabeled with ``n_sampled_goal`` as usual)
    plus MBPO rollouts: the model maps (observation, achieved goal, action) to their next
    values, the desired goal is carried along, the reward is ``compute_reward(ag', g)``,
    and rollouts never terminate (these tasks only truncate). Start states are real
    transitions, a ``her_ratio`` share of them with hindsight goals. ``nonfinite``: as for
    :class:`MBPOReplayBuffer`."""

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Dict,
        action_space: spaces.Space,
        env: Any = None,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        n_sampled_goal: int = 4,
        goal_selection_strategy: str = "future",
        copy_info_dict: bool = False,
        *,
        real_ratio: float = 0.05,
        rollout_samples: int = 100_000,
        schedule: RolloutSchedule | dict | None = None,
        epoch_length: int = 1000,
        model_train_freq: int = 250,
        retain_epochs: int = 1,
        ensemble_kwargs: dict | None = None,
        seed: int | None = None,
        nonfinite: str = "raise",
    ) -> None:
        self.nonfinite = check_policy(nonfinite)
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            env=env,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination,
            n_sampled_goal=n_sampled_goal,
            goal_selection_strategy=goal_selection_strategy,
            copy_info_dict=copy_info_dict,
        )
        dims = {key: cast(spaces.Box, sub).shape[0] for key, sub in observation_space.items()}
        self.state_keys = ("observation", "achieved_goal")
        state_dim = dims["observation"] + dims["achieved_goal"]
        act_dim = self.action_dim
        fields = {
            **{key: dim for key, dim in dims.items()},
            **{f"next_{key}": dim for key, dim in dims.items()},
            "action": act_dim,
            "reward": 1,
        }
        self._setup_model_rollouts(
            state_dim,
            act_dim,
            fields,
            real_ratio=real_ratio,
            rollout_samples=rollout_samples,
            schedule=schedule,
            epoch_length=epoch_length,
            model_train_freq=model_train_freq,
            retain_epochs=retain_epochs,
            ensemble_kwargs=ensemble_kwargs,
            seed=seed,
        )

    def _stored(self) -> tuple[np.ndarray, np.ndarray]:
        """Row and env indices of every transition of a complete episode."""
        rows, envs = np.nonzero(self.ep_length > 0)
        return rows, envs

    def _state(self, arrays: dict[str, np.ndarray], rows: Any) -> np.ndarray:
        return np.concatenate([arrays[key][rows] for key in self.state_keys], axis=-1)

    def model_training_data(self) -> tuple[np.ndarray, ...]:
        rows = self._stored()
        state = self._state(self.observations, rows)
        next_state = self._state(self.next_observations, rows)
        return state, self.actions[rows], next_state, self.rewards[rows]

    def rollout(self, policy: PolicyFn, length: int) -> int:
        rows, envs = self._stored()
        pick = self.rng.integers(0, len(rows), size=self.rollout_samples)
        rows, envs = rows[pick], envs[pick]
        obs = {
            key: self.observations[key][rows, envs].astype(np.float32) for key in self.observations
        }
        n_her = int(self.her_ratio * len(rows))
        if n_her:
            obs["desired_goal"][:n_her] = self._sample_goals(rows[:n_her], envs[:n_her])
        split = self.observations["observation"].shape[-1]
        added = 0
        for _ in range(length):
            actions = np.asarray(policy(obs), dtype=np.float32).reshape(len(rows), -1)
            state = np.concatenate([obs[key] for key in self.state_keys], axis=-1)
            next_state, _ = self.ensemble.sample(state, actions)
            next_obs = {
                "observation": next_state[:, :split],
                "achieved_goal": next_state[:, split:],
                "desired_goal": obs["desired_goal"],
            }
            rewards = self.compute_reward(next_obs["achieved_goal"], obs["desired_goal"])
            self.pool.add(
                {
                    **obs,
                    **{f"next_{k}": v for k, v in next_obs.items()},
                    "action": actions,
                    "reward": rewards,
                }
            )
            added += len(actions)
            obs = {key: value.astype(np.float32) for key, value in next_obs.items()}
        return added

    def compute_reward(self, achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        if self.env is None:
            raise ValueError("HerMBPOReplayBuffer needs the env (set_env) to compute rewards")
        infos: list[dict[str, Any]] = [{} for _ in range(len(achieved))]
        rewards = self.env.env_method("compute_reward", achieved, desired, infos, indices=[0])
        return np.asarray(rewards[0], dtype=np.float32)

    def sample(  # type: ignore[override]  # as SB3's DictReplayBuffer's
        self, batch_size: int, env: VecNormalize | None = None
    ) -> DictReplayBufferSamples:
        n_real = self.split_batch(batch_size)
        real = super().sample(n_real, env=env)
        if n_real == batch_size:
            return real
        v = self.pool.rows(self.rng.integers(0, self.pool.size, size=batch_size - n_real))
        keys = list(self.observations)
        obs = self._normalize_obs({k: v[k] for k in keys}, env)
        next_obs = self._normalize_obs({k: v[f"next_{k}"] for k in keys}, env)
        zeros = np.zeros((batch_size - n_real, 1), dtype=np.float32)
        mixed = DictReplayBufferSamples(
            observations={k: th.cat([real.observations[k], self.to_torch(obs[k])]) for k in keys},
            actions=th.cat([real.actions, self.to_torch(v["action"])]),
            next_observations={
                k: th.cat([real.next_observations[k], self.to_torch(next_obs[k])]) for k in keys
            },
            dones=th.cat([real.dones, self.to_torch(zeros)]),
            rewards=th.cat([real.rewards, self.to_torch(self._normalize_reward(v["reward"], env))]),
        )
        return permute_rows(mixed, self.rng.permutation(batch_size))  # real rows not first

    def __getstate__(self) -> dict[str, Any]:
        return self._without_pool(super().__getstate__())
