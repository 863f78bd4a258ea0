"""Environment factory: thesis task ids, AntTruncated, and checks with clear errors."""

from __future__ import annotations

import contextlib
import difflib
import io
import sys
from typing import Any

import gymnasium as gym
from gymnasium import spaces

ANT_TRUNCATED_ID = "AntTruncated-v5"


def register_envs() -> None:
    """Register the thesis' ShadowHand tasks (:mod:`lcer.shadowhand`) and ``AntTruncated-v5``:
    Ant-v5 without the 84 contact forces (27-dim obs).

    The thesis' AntTruncated-v2 drops ``cfrc_ext`` from the observation; v5 has a constructor
    flag for exactly that, so the task is Ant-v5 with ``include_cfrc_ext_in_observation=False``.
    """
    from lcer.shadowhand import register_shadowhand_envs

    register_shadowhand_envs()
    if ANT_TRUNCATED_ID in gym.registry:
        return
    ant = gym.spec("Ant-v5")
    gym.register(
        ANT_TRUNCATED_ID,
        entry_point=ant.entry_point,
        max_episode_steps=ant.max_episode_steps,
        kwargs={**ant.kwargs, "include_cfrc_ext_in_observation": False},
    )


def register_robotics_envs() -> bool:
    """Register gymnasium-robotics' tasks (Fetch, Hand, ...); False when it is not installed.

    Imported only when an id is not found otherwise, so locomotion runs never load it. Its
    import prints a notice about the Adroit tasks' rewards (which lcer does not use) to
    stderr; that notice is dropped so that an error stays one line, anything else passes.
    """
    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            import gymnasium_robotics
    except ImportError:
        return False
    finally:
        rest = [line for line in captured.getvalue().splitlines(True) if "AdroitHand" not in line]
        sys.stderr.write("".join(rest))
    gym.register_envs(gymnasium_robotics)
    return True


def check_env_id(env_id: str) -> gym.envs.registration.EnvSpec:
    """The registered spec of ``env_id``, or a ``ValueError`` that suggests close ids."""
    register_envs()
    try:
        return gym.spec(env_id)
    except gym.error.Error:
        if register_robotics_envs():
            try:
                return gym.spec(env_id)
            except gym.error.Error:
                pass
    try:
        return gym.spec(env_id)
    except gym.error.Error as exc:
        close = difflib.get_close_matches(env_id, list(gym.registry), n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise ValueError(f"unknown environment id {env_id!r} ({exc}){hint}") from None


def make_env(
    env_id: str, render_mode: str | None = None, flatten_goals: bool = False, **kwargs: Any
) -> gym.Env:
    """``gym.make`` with lcer's ids registered and the action space checked.

    :param flatten_goals: a goal-conditioned task's Dict observation is concatenated into one
        Box (plain SAC on a robotics task, as the thesis' "SAC" baseline).
    :raises ValueError: unknown id, or an action space SAC cannot act in (not a ``Box``).
    """
    check_env_id(env_id)
    env = gym.make(env_id, render_mode=render_mode, **kwargs)
    if flatten_goals and is_goal_conditioned(env):
        env = gym.wrappers.FlattenObservation(env)
    if not isinstance(env.action_space, spaces.Box):
        env.close()
        raise ValueError(
            f"environment {env_id!r} has a {type(env.action_space).__name__} action space; "
            "SAC and lcer need a continuous Box action space"
        )
    return env


def is_goal_conditioned(env: Any) -> bool:
    """A Dict observation with observation / achieved_goal / desired_goal (gymnasium-robotics);
    ``env`` is a gymnasium env or an SB3 ``VecEnv``."""
    space = env.observation_space
    return isinstance(space, spaces.Dict) and {"achieved_goal", "desired_goal"} <= set(space)


def control_cost_weight(env_id: str) -> float:
    """``w`` of the task's control cost ``-w * |a|^2`` (MuJoCo locomotion's
    ``ctrl_cost_weight``), for ``mixup_reward = "action-cost"``.

    :raises ValueError: the task has none (no ``_ctrl_cost_weight``, e.g. InvertedPendulum).
    """
    env = make_env(env_id)
    try:
        weight = getattr(env.unwrapped, "_ctrl_cost_weight", None)
    finally:
        env.close()
    if not isinstance(weight, int | float):
        raise ValueError(
            f"mixup_reward 'action-cost': environment {env_id!r} has no control cost "
            "(ctrl_cost_weight) to take out of its mixed rewards; use 'faithful'"
        )
    return float(weight)
