"""MBPO's replay: real transitions, a pool of model rollouts, and mini-batches mixing both.

The buffer owns the dynamics ensemble (so it is saved and resumed with the buffer) and a
pool of virtual transitions. :meth:`model_update` (called every ``model_train_freq`` env
steps by :class:`lcer.mbpo.callback.MBPOCallback`) refits the ensemble on all real data and
replaces the oldest virtual transitions with ``rollout_samples`` short rollouts from real
states under the current policy. ``sample`` draws ``real_ratio`` of a batch from the real
data and the rest from the pool (Janner et al., 2019; the thesis' v-ratio 0.95).

The pool is not pickled (it can be hundreds of MB); after a resume the first model update
rebuilds it, and until then batches are all real.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from lcer.buffers.base import _discover_env_id
from lcer.mbpo.dynamics import FitResult, GaussianEnsemble
from lcer.termination import TerminationFn, termination_fn_for

PolicyFn = Any  # fn(obs batch) -> action batch (stochastic policy)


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


class MBPOReplayBuffer(ReplayBuffer):
    """SB3 ``ReplayBuffer`` of real data plus MBPO's model-rollout pool.

    :param real_ratio: fraction of each mini-batch drawn from real data (0.05).
    :param rollout_samples: start states per model update (100 000).
    :param schedule: the rollout length schedule (:class:`RolloutSchedule`).
    :param epoch_length: env steps per MBPO epoch (1000).
    :param model_train_freq: env steps between model updates (250); sizes the pool so that
        it retains ``retain_epochs`` epochs of rollouts.
    :param termination_fn: stops rollouts at terminal states: a gymnasium id with a known
        function, a callable, or ``None`` (the SB3/SBX agent's env id).
    :param ensemble_kwargs: for :class:`GaussianEnsemble` (members 7, elites 5, [200] x 5).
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
    ) -> None:
        if not 0 < real_ratio <= 1:
            raise ValueError(f"real_ratio must lie in (0, 1], got {real_ratio!r}")
        for name, value in (
            ("rollout_samples", rollout_samples),
            ("epoch_length", epoch_length),
            ("model_train_freq", model_train_freq),
            ("retain_epochs", retain_epochs),
        ):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if optimize_memory_usage:
            raise ValueError("optimize_memory_usage: not supported by MBPOReplayBuffer")
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=False,
            handle_timeout_termination=handle_timeout_termination,
        )
        self.schedule = (
            RolloutSchedule(**schedule)
            if isinstance(schedule, dict)
            else (schedule or RolloutSchedule())
        )
        self.real_ratio, self.rollout_samples = float(real_ratio), rollout_samples
        self.epoch_length, self.model_train_freq = epoch_length, model_train_freq
        self.retain_epochs = retain_epochs
        self.termination_fn = self._termination(termination_fn, observation_space)
        self.seed = int(np.random.randint(2**31 - 1)) if seed is None else int(seed)  # noqa: NPY002
        self.rng = np.random.default_rng(self.seed)
        obs_dim, act_dim = observation_space.shape[0], self.action_dim
        self.ensemble = GaussianEnsemble(
            obs_dim, act_dim, seed=self.seed, **(ensemble_kwargs or {})
        )
        self.fits: list[FitResult] = []
        self.rollout_length = self.schedule.min_length
        self._new_pool(0)

    @staticmethod
    def _termination(fn: str | TerminationFn | None, space: spaces.Box) -> TerminationFn:
        if callable(fn):
            return fn
        env_id = fn if isinstance(fn, str) else _discover_env_id()
        if env_id is None:
            raise ValueError(
                "termination_fn: not given and no SB3/SBX agent env to take it from; pass an "
                "env id such as 'Hopper-v5' or a callable fn(obs, action, next_obs)"
            )
        return termination_fn_for(env_id, obs_dim=space.shape[0])

    # ------------------------------------------------------------------ the virtual pool
    def pool_capacity(self, length: int) -> int:
        updates_per_epoch = max(1, self.epoch_length // self.model_train_freq)
        return self.retain_epochs * updates_per_epoch * self.rollout_samples * max(length, 1)

    def _new_pool(self, capacity: int) -> None:
        obs_dim, act_dim = self.observation_space.shape[0], self.action_dim
        self.v_obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.v_actions = np.zeros((capacity, act_dim), dtype=np.float32)
        self.v_next_obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.v_rewards = np.zeros(capacity, dtype=np.float32)
        self.v_dones = np.zeros(capacity, dtype=np.float32)
        self.v_pos, self.v_size = 0, 0

    def add_virtual(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        dones: np.ndarray,
    ) -> None:
        """Append model transitions to the pool, overwriting the oldest."""
        capacity = len(self.v_obs)
        n = len(obs)
        if n == 0 or capacity == 0:
            return
        keep = slice(max(0, n - capacity), n)
        rows = (self.v_pos + np.arange(n - keep.start)) % capacity
        self.v_obs[rows], self.v_actions[rows] = obs[keep], actions[keep]
        self.v_next_obs[rows], self.v_rewards[rows] = next_obs[keep], rewards[keep]
        self.v_dones[rows] = dones[keep]
        self.v_pos = int((self.v_pos + len(rows)) % capacity)
        self.v_size = min(capacity, self.v_size + len(rows))

    # ------------------------------------------------------------------ model update
    def real_data(self) -> tuple[np.ndarray, ...]:
        upper = self.buffer_size if self.full else self.pos
        obs = self.observations[:upper].reshape(-1, self.observations.shape[-1])
        actions = self.actions[:upper].reshape(-1, self.action_dim)
        next_obs = self.next_observations[:upper].reshape(-1, self.observations.shape[-1])
        rewards = self.rewards[:upper].reshape(-1)
        return obs, actions, next_obs, rewards

    def model_update(self, policy: PolicyFn, timestep: int) -> FitResult:
        """Refit the ensemble on every real transition, then roll the policy out in it."""
        obs, actions, next_obs, rewards = self.real_data()
        result = self.ensemble.fit(obs, actions, next_obs, rewards)
        self.fits.append(result)
        length = self.schedule.length(timestep // self.epoch_length)
        if length != self.rollout_length or len(self.v_obs) != self.pool_capacity(length):
            self._resize_pool(self.pool_capacity(length))
            self.rollout_length = length
        self.rollout(policy, obs, length)
        return result

    def _resize_pool(self, capacity: int) -> None:
        """MBPO keeps the newest rollouts when the rollout length changes the pool's size."""
        newest = (self.v_pos - 1 - np.arange(min(self.v_size, capacity)))[::-1] % max(
            len(self.v_obs), 1
        )
        kept = [a[newest] for a in (self.v_obs, self.v_actions, self.v_rewards, self.v_next_obs)]
        dones = self.v_dones[newest]
        self._new_pool(capacity)
        self.add_virtual(kept[0], kept[1], kept[2], kept[3], dones)

    def rollout(self, policy: PolicyFn, real_obs: np.ndarray, length: int) -> int:
        """``length`` model steps from ``rollout_samples`` random real states; a rollout
        stops at a terminal state. Returns the number of virtual transitions added."""
        start = self.rng.integers(0, len(real_obs), size=self.rollout_samples)
        obs = real_obs[start].astype(np.float32)
        added = 0
        for _ in range(length):
            if len(obs) == 0:
                break
            actions = np.asarray(policy(obs), dtype=np.float32).reshape(len(obs), -1)
            next_obs, rewards = self.ensemble.sample(obs, actions)
            dones = np.asarray(self.termination_fn(obs, actions, next_obs), dtype=bool)
            self.add_virtual(obs, actions, rewards, next_obs, dones.astype(np.float32))
            added += len(obs)
            obs = next_obs[~dones].astype(np.float32)
        return added

    # ------------------------------------------------------------------ sampling
    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        n_real = batch_size if self.v_size == 0 else max(1, round(batch_size * self.real_ratio))
        real = super().sample(n_real, env=env)
        if n_real == batch_size:
            return real
        rows = self.rng.integers(0, self.v_size, size=batch_size - n_real)
        virtual = (
            self._normalize_obs(self.v_obs[rows], env),
            self.v_actions[rows],
            self._normalize_obs(self.v_next_obs[rows], env),
            self.v_dones[rows].reshape(-1, 1),
            self._normalize_reward(self.v_rewards[rows].reshape(-1, 1), env),
        )
        parts = [
            th.cat([getattr(real, name), self.to_torch(part)])
            for name, part in zip(ReplayBufferSamples._fields[:5], virtual, strict=True)
        ]
        return ReplayBufferSamples(*parts)

    # ------------------------------------------------------------------ run statistics
    @property
    def n_cluster_updates(self) -> int:
        """Model fits so far (``progress.csv``'s update column, shared with LCER / NMER)."""
        return len(self.fits)

    @property
    def cluster_update_time(self) -> float:
        """Seconds spent fitting the model (Table 5.11's "fit dynamics model")."""
        return float(sum(fit.seconds for fit in self.fits))

    # ------------------------------------------------------------------ pickling
    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        for name in ("v_obs", "v_actions", "v_next_obs", "v_rewards", "v_dones"):
            state[name] = state[name][:0]
        state["v_pos"], state["v_size"] = 0, 0
        return state
