"""ShadowHand-Gym's Reach, ReachHard and Block tasks as gymnasium 1.x goal-conditioned envs.

Written from the facts in ``assets/../SPEC.md`` (the spec of the original, checked by running
it): Dict observations, ``compute_reward`` on batches of goals, ``info["is_success"]``, the
5-tuple ``step``; ``reset(seed=...)`` seeds every random draw (goal, cube pose). The env never
terminates; the registered time limit (50 / 100 steps) truncates.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lcer.shadowhand.rotations import block_angle
from lcer.shadowhand.simulation import NEUTRAL_POSE, HandSimulation

REWARD_TYPES = ("sparse", "dense")
# the four whole-hand goal poses as fingertip positions (m, world frame): FF, MF, RF, LF, TH
REACH_POSES = {
    "normal": [
        [0.4151469, -0.00737783, 0.04983524],
        [0.41973359, 0.0160899, 0.0443932],
        [0.40823004, 0.03960472, 0.04899406],
        [0.3939393, 0.06979136, 0.04983475],
        [0.37106937, -0.0163987, 0.04818256],
    ],
    "pistol": [
        [0.43758884, -0.00128918, 0.02065529],
        [0.43820698, 0.02591066, 0.01888607],
        [0.32209741, 0.02534194, 0.04953822],
        [0.3107758, 0.04531284, 0.05274596],
        [0.37454418, -0.03739185, 0.03882779],
    ],
    "hanging": [
        [0.370413, -0.01039512, 0.08245648],
        [0.36341932, 0.00963706, 0.07992665],
        [0.35482527, 0.03092836, 0.07912724],
        [0.35291384, 0.05460698, 0.07967867],
        [0.37061437, -0.02584797, 0.04864619],
    ],
    "rock": [
        [0.42523561, -0.00581391, 0.05646441],
        [0.33373276, 0.00393033, 0.04919242],
        [0.3372073, 0.0257887, 0.049753],
        [0.40934382, 0.06401634, 0.06163007],
        [0.36643599, -0.03822211, 0.05919186],
    ],
}
POSE_TABLE = np.array(list(REACH_POSES.values()))  # (4 poses, 5 fingers, 3)
STAY_PROBABILITY = 0.1  # the goal is where the fingertips are after the reset
REACH_THRESHOLD = 0.03  # m, over the whole 15-vector
BLOCK_THRESHOLD = 0.05  # rad
BLOCK_OFFSET = np.array([0.05, 0.0, 0.075])  # cube spawn point relative to the palm link
IDENTITY_XYZW = np.array([0.0, 0.0, 0.0, 1.0])


class ShadowHandEnv(gym.Env, ABC):
    """What the three tasks share: the simulation, the spaces, the step and the reward."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 24}  # noqa: RUF012 (gymnasium declares an instance attribute)
    goal_size = 0
    robot_size = 40
    threshold: float  # success: goal_distance below it
    with_block = False

    def __init__(self, reward_type: str = "sparse", render_mode: str | None = None) -> None:
        if reward_type not in REWARD_TYPES:
            raise ValueError(f"reward_type must be one of {REWARD_TYPES}, got {reward_type!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.reward_type, self.render_mode = reward_type, render_mode
        self.sim = HandSimulation(with_block=self.with_block)
        goal = spaces.Box(-np.inf, np.inf, shape=(self.goal_size,), dtype=np.float64)
        self.observation_space = spaces.Dict(
            {
                "observation": spaces.Box(
                    -np.inf, np.inf, shape=(self.observation_size,), dtype=np.float64
                ),
                "achieved_goal": goal,
                "desired_goal": goal,
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(20,), dtype=np.float32)
        self.goal = np.zeros(self.goal_size)

    @property
    def observation_size(self) -> int:
        return self.robot_size

    # ------------------------------------------------------------------ goals, reward
    @abstractmethod
    def goal_distance(self, achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        """The task's distance, on one goal or a batch of them."""

    def compute_reward(
        self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any = None
    ) -> np.ndarray:
        """Sparse: 0 within the threshold, else -1; dense: minus the distance. Works on one
        goal or on a batch (HER relabelling)."""
        distance = self.goal_distance(achieved_goal, desired_goal)
        if self.reward_type == "sparse":
            return -(distance >= self.threshold).astype(np.float64)
        return -distance

    # ------------------------------------------------------------------ gymnasium API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        self._reset_world(fresh=seed is not None)
        self.goal = self._sample_goal()
        obs = self._observation()
        return obs, {"is_success": self._success(obs)}

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        self.sim.act(np.asarray(action, dtype=np.float64))
        self.sim.simulate()
        obs = self._observation()
        info = {"is_success": self._success(obs)}
        reward = float(self.compute_reward(obs["achieved_goal"], self.goal, info))
        return obs, reward, False, False, info

    def render(self) -> np.ndarray | None:
        return self.sim.render() if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        self.sim.close()

    # ------------------------------------------------------------------ pieces
    def _reset_world(self, fresh: bool) -> None:
        """Neutral pose, then one settling step with the previous episode's motor targets
        still active (the original's behaviour: start fingertips vary by up to ~3 cm between
        episodes). A seeded reset first sets the targets to the neutral pose, so that the
        same seed gives the same episode, whatever ran before."""
        if fresh:
            self.sim.restart()
        self.sim.set_pose(NEUTRAL_POSE)
        self.sim.simulate()

    def _success(self, obs: dict[str, np.ndarray]) -> float:
        return float(self.goal_distance(obs["achieved_goal"], obs["desired_goal"]) < self.threshold)

    @abstractmethod
    def _achieved(self) -> np.ndarray:
        """The achieved goal now."""

    @abstractmethod
    def _sample_goal(self) -> np.ndarray:
        """A new desired goal, drawn from ``self.np_random`` after the world was reset."""

    def _observation(self) -> dict[str, np.ndarray]:
        return {
            "observation": self.sim.robot_observation(),
            "achieved_goal": self._achieved(),
            "desired_goal": self.goal.copy(),
        }


class ShadowHandReachEnv(ShadowHandEnv):
    """Move the five fingertips to a whole-hand pose (``hard``: each finger's entry from an
    independently chosen pose); 10% of the goals are "stay where you are"."""

    goal_size = 15
    threshold = REACH_THRESHOLD

    def __init__(
        self, hard: bool = False, reward_type: str = "sparse", render_mode: str | None = None
    ) -> None:
        self.hard = bool(hard)
        super().__init__(reward_type=reward_type, render_mode=render_mode)

    def goal_distance(self, achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        return np.linalg.norm(np.asarray(achieved) - np.asarray(desired), axis=-1)

    def _achieved(self) -> np.ndarray:
        return self.sim.fingertips()

    def _sample_goal(self) -> np.ndarray:
        rng = self.np_random
        if self.hard:
            goal = POSE_TABLE[rng.integers(len(POSE_TABLE), size=5), np.arange(5)]
        else:
            goal = POSE_TABLE[rng.integers(len(POSE_TABLE))]
        if rng.random() < STAY_PROBABILITY:
            return self.sim.fingertips()
        return goal.reshape(-1).copy()


class ShadowHandBlockEnv(ShadowHandEnv):
    """Turn a cube on the palm to the identity orientation; the distance is the original's
    (see :func:`lcer.shadowhand.rotations.block_angle`, including its pitch quirk)."""

    goal_size = 7
    with_block = True
    threshold = BLOCK_THRESHOLD

    @property
    def observation_size(self) -> int:
        return self.robot_size + 13  # cube velocity (3), angular velocity (3), pose (7)

    def goal_distance(self, achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        achieved, desired = np.asarray(achieved), np.asarray(desired)
        return block_angle(achieved[..., 3:], desired[..., 3:])

    def _reset_world(self, fresh: bool) -> None:
        # the goal's position part is the cube position before it is re-spawned (unused by
        # the reward, kept as the original reports it); a seeded reset reports the cube's
        # place in a new env, the origin
        self._previous_position = np.zeros(3) if fresh else self.sim.block_state()[0]
        if fresh:
            self.sim.restart()
        self.sim.set_pose(NEUTRAL_POSE)
        axis = self.np_random.uniform(-1.0, 1.0, size=3)  # not normalised, as the original
        angle = self.np_random.uniform(-np.pi, np.pi)
        self.sim.place_block(self.sim.palm_position() + BLOCK_OFFSET, axis, angle)
        self.sim.simulate()

    def _sample_goal(self) -> np.ndarray:
        return np.concatenate([self._previous_position, IDENTITY_XYZW])

    def _achieved(self) -> np.ndarray:
        position, quaternion, _, _ = self.sim.block_state()
        return np.concatenate([position, quaternion])

    def _observation(self) -> dict[str, np.ndarray]:
        position, quaternion, linear, angular = self.sim.block_state()
        robot = self.sim.robot_observation()
        return {
            "observation": np.concatenate([robot, linear, angular, position, quaternion]),
            "achieved_goal": np.concatenate([position, quaternion]),
            "desired_goal": self.goal.copy(),
        }
