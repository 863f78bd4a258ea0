"""Vectorized rotations for ShadowHandBlock's orientation distance (SPEC.md, "Block").

The original task mixes two conventions, and its relabelled HER goals depend on that mix, so
the distance is reproduced exactly: quaternions ``(x, y, z, w)`` go to Euler angles the way
PyBullet's ``getEulerFromQuaternion`` does, and back the way gymnasium-robotics'
``rotations.euler2quat`` does (which returns ``(w, x, y, z)``). Everything works on batches
(``(..., 4)`` / ``(..., 3)`` arrays), so ``compute_reward`` can score HER's relabelled goals
in one call.
"""

from __future__ import annotations

import numpy as np

_GIMBAL = 0.99999  # PyBullet's threshold on sin(pitch) for its gimbal-lock branch


def euler_from_quaternion(quat_xyzw: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) of unit quaternions ``(x, y, z, w)``, PyBullet's convention."""
    q = np.asarray(quat_xyzw, dtype=np.float64)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    sin_pitch = -2.0 * (x * z - w * y)
    roll = np.arctan2(2.0 * (y * z + w * x), w * w - x * x - y * y + z * z)
    pitch = np.arcsin(np.clip(sin_pitch, -1.0, 1.0))
    yaw = np.arctan2(2.0 * (x * y + w * z), w * w + x * x - y * y - z * z)
    low, high = sin_pitch <= -_GIMBAL, sin_pitch >= _GIMBAL
    roll = np.where(low | high, 0.0, roll)
    pitch = np.where(low, -0.5 * np.pi, np.where(high, 0.5 * np.pi, pitch))
    yaw = np.where(low, 2.0 * np.arctan2(x, -y), np.where(high, 2.0 * np.arctan2(-x, y), yaw))
    return np.stack([roll, pitch, yaw], axis=-1)


def quaternion_from_euler(euler: np.ndarray) -> np.ndarray:
    """Quaternions ``(w, x, y, z)`` of Euler angles (roll, pitch, yaw), gymnasium-robotics'
    ``euler2quat`` convention (static x-y-z axes, with its sign of the pitch half-angle)."""
    e = np.asarray(euler, dtype=np.float64)
    half_roll, half_pitch, half_yaw = e[..., 0] / 2.0, -e[..., 1] / 2.0, e[..., 2] / 2.0
    sin_r, cos_r = np.sin(half_roll), np.cos(half_roll)
    sin_p, cos_p = np.sin(half_pitch), np.cos(half_pitch)
    sin_y, cos_y = np.sin(half_yaw), np.cos(half_yaw)
    w = cos_r * cos_p * cos_y + sin_r * sin_p * sin_y
    x = sin_r * cos_p * cos_y - cos_r * sin_p * sin_y
    y = -(cos_r * sin_p * cos_y + sin_r * cos_p * sin_y)
    z = cos_r * cos_p * sin_y - sin_r * sin_p * cos_y
    return np.stack([w, x, y, z], axis=-1)


def product_w(a_wxyz: np.ndarray, b_wxyz: np.ndarray) -> np.ndarray:
    """The real part of ``a * conjugate(b)`` for quaternions ``(w, x, y, z)``."""
    return np.sum(np.asarray(a_wxyz) * np.asarray(b_wxyz), axis=-1)


def block_angle(achieved_xyzw: np.ndarray, desired_xyzw: np.ndarray) -> np.ndarray:
    """ShadowHandBlock's orientation distance, the original's four steps (SPEC.md):

    1. both quaternions to Euler angles (PyBullet's convention);
    2. the achieved pitch replaced by the desired pitch (the quirk the original has: any
       rotation about the world y axis within ±90° then costs nothing);
    3. both back to quaternions (gymnasium-robotics' ``euler2quat``, ``(w, x, y, z)``);
    4. ``2 * arccos(clip(w(a * conj(b)), -1, 1))``.
    """
    achieved = euler_from_quaternion(achieved_xyzw)
    desired = euler_from_quaternion(desired_xyzw)
    achieved[..., 1] = desired[..., 1]
    w = product_w(quaternion_from_euler(achieved), quaternion_from_euler(desired))
    return 2.0 * np.arccos(np.clip(w, -1.0, 1.0))
