"""Goal-conditioned LCER and NMER: Hindsight Experience Replay relabeling at store time.

The thesis' Algorithm C.6 and its code relabel an episode when it ends: the buffer holds the
original transitions and ``n_sampled_goal`` relabeled copies of each, and LCER clusters them
like any others. We do the same, for three reasons: the clusters then see exactly the data
they are sampled from (a mixup partner always carries a goal consistent with its z-space);
the reward of every stored transition is computed once, by the env; and sampling needs no
per-sample episode bookkeeping. The price is that an episode's transitions become sampleable
when it ends, as in the thesis.

Storage is the flat Box ``[observation | achieved_goal | desired_goal]`` of the mixup buffers
(single-env rows; any number of agent envs). z-space is (observation, desired goal, action),
standardized (Section 4.3). The reward of every sampled transition is recomputed with the
env's vectorized ``compute_reward(achieved_goal', desired_goal, info)``; the terminal flag is
the task's (these tasks only truncate: ``never_terminates`` by default).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.type_aliases import DictReplayBufferSamples
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from stable_baselines3.her.goal_selection_strategy import GoalSelectionStrategy

from lcer.buffers.base import MixupReplayBuffer, discover_agent_env_spec
from lcer.buffers.lcer import LCERReplayBuffer
from lcer.buffers.mixup import Transitions
from lcer.buffers.nmer import NMERReplayBuffer
from lcer.termination import TerminationFn, never_terminates

GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")
STRATEGIES = ("future", "final", "episode")
RewardFn = Callable[[np.ndarray, np.ndarray, Any], np.ndarray]


@dataclass(frozen=True)
class GoalLayout:
    """Where observation, achieved goal and desired goal sit in the flat storage row."""

    obs_dim: int
    goal_dim: int

    @classmethod
    def from_space(cls, space: spaces.Space) -> GoalLayout:
        if not isinstance(space, spaces.Dict) or set(space.spaces) != set(GOAL_KEYS):
            raise ValueError(
                "observation_space: a goal-conditioned buffer needs a Dict space with exactly "
                f"the keys {GOAL_KEYS} (gymnasium-robotics GoalEnv), got {space!r}"
            )
        width: dict[str, int] = {}
        for key in GOAL_KEYS:
            sub = space[key]
            if not isinstance(sub, spaces.Box) or len(sub.shape) != 1:
                raise ValueError(f"observation_space[{key!r}] must be a 1-D Box, got {sub!r}")
            width[key] = sub.shape[0]
        if width["achieved_goal"] != width["desired_goal"]:
            raise ValueError("observation_space: achieved_goal and desired_goal differ in shape")
        return cls(width["observation"], width["desired_goal"])

    @property
    def width(self) -> int:
        return self.obs_dim + 2 * self.goal_dim

    @property
    def achieved(self) -> slice:
        return slice(self.obs_dim, self.obs_dim + self.goal_dim)

    @property
    def desired(self) -> slice:
        return slice(self.obs_dim + self.goal_dim, self.width)

    @property
    def z_columns(self) -> np.ndarray:
        """Observation and desired goal: the state part of z = (s, g, a)."""
        return np.r_[np.arange(self.obs_dim), np.arange(self.desired.start, self.width)]

    def flat_space(self) -> spaces.Box:
        return spaces.Box(-np.inf, np.inf, shape=(self.width,), dtype=np.float32)

    def flatten(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return np.concatenate([np.asarray(obs[key], np.float32) for key in GOAL_KEYS], axis=-1)

    def split(self, flat: np.ndarray) -> dict[str, np.ndarray]:
        return {
            "observation": flat[:, : self.obs_dim],
            "achieved_goal": flat[:, self.achieved],
            "desired_goal": flat[:, self.desired],
        }


@dataclass
class _Episode:
    """One agent env's transitions since its last episode end."""

    obs: list[np.ndarray] = field(default_factory=list)
    next_obs: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    dones: list[bool] = field(default_factory=list)
    timeouts: list[bool] = field(default_factory=list)
    infos: list[dict[str, Any]] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.obs)


def _spec_of(env: Any) -> Any:
    if isinstance(env, str):
        from lcer.envs import check_env_id

        return check_env_id(env)
    if isinstance(env, VecEnv):
        return env.get_attr("spec", indices=[0])[0]
    return getattr(env, "spec", None)


if TYPE_CHECKING:  # the mixin's host, for the type checker only
    _MixupHost = MixupReplayBuffer
else:
    _MixupHost = object


class GoalConditionedMixin(_MixupHost):
    """HER relabeling at episode end + dict samples with recomputed rewards.

    Mixed into :class:`LCERReplayBuffer` / :class:`NMERReplayBuffer`; the keywords not listed
    here go to them.

    :param env: the env (gymnasium, VecEnv, or id) whose ``compute_reward`` labels relabeled
        and synthetic transitions; ``None`` takes the env of the SB3/SBX agent that builds the
        buffer. A private copy of the env is made from its spec, so the buffer pickles.
    :param compute_reward: a vectorized ``fn(achieved_goal, desired_goal, info)`` to use
        instead (module-level, to pickle).
    :param n_sampled_goal: relabeled copies stored per transition (Table B.3: 4); the
        fraction of relabeled transitions is ``k / (k + 1)``, SB3's ``her_ratio``.
    :param goal_selection_strategy: ``"future"`` (Table B.3), ``"final"`` or ``"episode"``.
    :param copy_info_dict: pass each transition's ``info`` to ``compute_reward`` when
        relabeling (SB3's keyword; the gymnasium-robotics tasks do not need it).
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
        env: Any = None,
        compute_reward: RewardFn | None = None,
        n_sampled_goal: int = 4,
        goal_selection_strategy: str | GoalSelectionStrategy = "future",
        copy_info_dict: bool = False,
        termination_fn: str | TerminationFn | None = None,
        **kwargs: Any,
    ) -> None:
        if kwargs.get("action_cost_weight"):
            raise ValueError(
                f"action_cost_weight: {type(self).__name__} takes none (a goal task's reward "
                "is recomputed by its compute_reward after mixup and holds no control cost)"
            )
        layout = GoalLayout.from_space(observation_space)
        if isinstance(goal_selection_strategy, GoalSelectionStrategy):
            goal_selection_strategy = goal_selection_strategy.name.lower()
        if goal_selection_strategy not in STRATEGIES:
            raise ValueError(
                f"goal_selection_strategy must be one of {STRATEGIES}, "
                f"got {goal_selection_strategy!r}"
            )
        if not isinstance(n_sampled_goal, int | np.integer) or n_sampled_goal < 0:
            raise ValueError(f"n_sampled_goal must be an integer >= 0, got {n_sampled_goal!r}")
        spec = None
        if compute_reward is None:
            spec = _spec_of(env) if env is not None else discover_agent_env_spec()
            if spec is None:
                raise ValueError(
                    "env: a goal-conditioned buffer needs the task's compute_reward; pass env= "
                    "(an env or env id), compute_reward=, or build it through an SB3/SBX agent"
                )
        super().__init__(
            buffer_size * n_envs,
            layout.flat_space(),
            action_space,
            device=device,
            n_envs=1,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination,
            termination_fn=never_terminates if termination_fn is None else termination_fn,
            z_observation_columns=layout.z_columns,
            **kwargs,
        )
        self.goal_layout = layout
        self.goal_observation_space = observation_space
        self.agent_n_envs = n_envs
        self.n_sampled_goal = int(n_sampled_goal)
        self.goal_selection_strategy = goal_selection_strategy
        self.copy_info_dict = copy_info_dict
        self.reward_spec = spec
        self._custom_reward = compute_reward
        self._reward_env: gym.Env | None = None
        self._episodes = [_Episode() for _ in range(n_envs)]
        self.n_relabeled = 0

    # ------------------------------------------------------------------ reward
    def compute_reward(self, achieved: np.ndarray, desired: np.ndarray, infos: Any) -> np.ndarray:
        """The task's vectorized reward of reaching ``achieved`` when ``desired`` is the goal."""
        if self._custom_reward is not None:
            fn = self._custom_reward
        else:
            if self._reward_env is None:  # the task alone: SB3's Monitor cannot be remade
                assert self.reward_spec is not None  # __init__ needs a spec without a function
                self._reward_env = gym.make(replace(self.reward_spec, additional_wrappers=()))
            fn = getattr(self._reward_env.unwrapped, "compute_reward")  # noqa: B009 (GoalEnv)
        return np.asarray(fn(achieved, desired, infos), dtype=np.float32).reshape(len(achieved))

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_reward_env"] = None  # rebuilt from the spec on first use after loading
        return state

    # ------------------------------------------------------------------ add
    def add(  # type: ignore[override]
        self,
        obs: dict[str, np.ndarray],
        next_obs: dict[str, np.ndarray],
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """Stage the step of every env; an env's episode is relabeled and stored at its end."""
        flat_obs = self.goal_layout.flatten(obs).reshape(self.agent_n_envs, -1)
        flat_next = self.goal_layout.flatten(next_obs).reshape(self.agent_n_envs, -1)
        actions = np.asarray(action).reshape(self.agent_n_envs, -1)
        rewards = np.asarray(reward, dtype=np.float32).reshape(-1)
        dones = np.asarray(done).reshape(-1)
        finite = self._finite_envs(flat_obs, flat_next, actions, rewards)
        stored = False
        for i, episode in enumerate(self._episodes):
            if not finite[i]:  # dropped; a step that ended the episode still ends it
                self._count_skipped(1)
                if dones[i]:
                    stored = self._close_episode(i) or stored
                continue
            episode.obs.append(flat_obs[i])
            episode.next_obs.append(flat_next[i])
            episode.actions.append(actions[i])
            episode.rewards.append(float(rewards[i]))
            episode.dones.append(bool(dones[i]))
            episode.timeouts.append(bool(infos[i].get("TimeLimit.truncated", False)))
            episode.infos.append(dict(infos[i]) if self.copy_info_dict else {})
            if dones[i]:
                self._store_episode(i)
                stored = True
        self.update_if_due(episode_end=stored)

    def flush_episodes(self) -> None:
        """Store the unfinished episodes as truncated (before the env restarts, e.g. on
        resume: their steps must not be relabeled with goals of the next episode)."""
        flushed = [self._close_episode(i) for i in range(len(self._episodes))]
        if any(flushed):
            self.update_if_due(episode_end=True)

    def _close_episode(self, env_index: int) -> bool:
        """Store env ``env_index``'s unfinished episode as truncated; whether it had steps."""
        episode = self._episodes[env_index]
        if not len(episode):
            return False
        episode.dones[-1], episode.timeouts[-1] = True, True
        self._store_episode(env_index)
        return True

    truncate_last_trajectory = flush_episodes  # SB3's name for it

    def _store_episode(self, env_index: int) -> None:
        episode = self._episodes[env_index]
        obs, next_obs = np.stack(episode.obs), np.stack(episode.next_obs)
        actions = np.stack(episode.actions)
        rewards = np.asarray(episode.rewards, np.float32)
        dones = np.asarray(episode.dones, np.float32)
        timeouts = np.asarray(episode.timeouts, np.float32)
        blocks: list[tuple[np.ndarray, ...]] = [(obs, next_obs, actions, rewards, dones, timeouts)]
        if self.n_sampled_goal:
            blocks.append(self._relabel(obs, next_obs, actions, dones, timeouts, episode.infos))
        self.extend(*(np.concatenate(parts) for parts in zip(*blocks, strict=True)))
        self._episodes[env_index] = _Episode()

    def _relabel(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        actions: np.ndarray,
        dones: np.ndarray,
        timeouts: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> tuple[np.ndarray, ...]:
        """``n_sampled_goal`` copies of each step with goals achieved later in the episode."""
        length, k = len(obs), self.n_sampled_goal
        steps = np.arange(length)
        if self.goal_selection_strategy == "future":  # an index in [t, T)
            offsets = (self.rng.random((length, k)) * (length - steps)[:, None]).astype(np.int64)
            goal_steps = steps[:, None] + offsets
        elif self.goal_selection_strategy == "final":
            goal_steps = np.full((length, k), length - 1)
        else:
            goal_steps = self.rng.integers(0, length, size=(length, k))
        layout = self.goal_layout
        goals = next_obs[goal_steps.ravel(), layout.achieved]
        source = np.repeat(steps, k)
        new_obs, new_next = obs[source], next_obs[source]
        new_obs[:, layout.desired] = goals
        new_next[:, layout.desired] = goals
        info = [infos[i] for i in source] if self.copy_info_dict else [{}] * len(source)
        rewards = self.compute_reward(new_next[:, layout.achieved], goals, info)
        self.n_relabeled += len(source)
        return new_obs, new_next, actions[source], rewards, dones[source], timeouts[source]

    # ------------------------------------------------------------------ sample
    def _to_samples(  # type: ignore[override]
        self, batch: Transitions, dones: np.ndarray, env: VecNormalize | None
    ) -> DictReplayBufferSamples:
        layout = self.goal_layout
        obs = layout.split(batch.observations.astype(np.float32, copy=False))
        next_obs = layout.split(batch.next_observations.astype(np.float32, copy=False))
        next_obs["desired_goal"] = obs["desired_goal"]  # g' = g, also for CC's noisy means
        rewards = self.compute_reward(
            next_obs["achieved_goal"], obs["desired_goal"], [{}] * len(dones)
        )
        obs_n = cast(dict[str, np.ndarray], self._normalize_obs(obs, env))
        next_n = cast(dict[str, np.ndarray], self._normalize_obs(next_obs, env))
        return DictReplayBufferSamples(
            observations={key: self.to_torch(value) for key, value in obs_n.items()},
            actions=self.to_torch(batch.actions.astype(self.actions.dtype, copy=False)),
            next_observations={key: self.to_torch(value) for key, value in next_n.items()},
            dones=self.to_torch(dones.astype(np.float32, copy=False).reshape(-1, 1)),
            rewards=self.to_torch(self._normalize_reward(rewards.reshape(-1, 1), env)),
        )


class HerLCERReplayBuffer(GoalConditionedMixin, LCERReplayBuffer):
    """HER + LCER (``variant="rm"`` or ``"cc"``) for goal-conditioned tasks (Dict obs).

    ``SAC("MultiInputPolicy", env, replay_buffer_class=HerLCERReplayBuffer,
    replay_buffer_kwargs=dict(variant="rm", n_clusters=50))``. Keywords: those of
    :class:`GoalConditionedMixin` and :class:`LCERReplayBuffer`.
    """


class HerNMERReplayBuffer(GoalConditionedMixin, NMERReplayBuffer):
    """HER + NMER for goal-conditioned tasks (Dict obs); see :class:`HerLCERReplayBuffer`."""


class HerMixupReplayBuffer(GoalConditionedMixin, MixupReplayBuffer):
    """HER + a user's own mixup strategy (``strategy=``, :mod:`lcer.buffers.strategy`):
    the same mixin that makes the HER forms of LCER and NMER, over any strategy."""


__all__ = [
    "GoalConditionedMixin",
    "GoalLayout",
    "HerLCERReplayBuffer",
    "HerMixupReplayBuffer",
    "HerNMERReplayBuffer",
]
