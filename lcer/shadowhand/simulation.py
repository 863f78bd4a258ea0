"""The Shadow hand in PyBullet, as ShadowHand-Gym simulates it (SPEC.md, "Simulation").

One :class:`HandSimulation` owns one PyBullet DIRECT client: every call passes its
``physicsClientId``, so several envs in one process never touch each other's world.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

ASSETS = Path(str(resources.files("lcer.shadowhand").joinpath("assets")))
TIME_STEP = 1.0 / 240.0
SUBSTEPS = 10  # 24 Hz control
POSITION_GAIN, FORCE = 0.02, 150.0
BASE_ORIENTATION = (0.5, -0.5, 0.5, -0.5)  # (x, y, z, w): fingers along +x, palm up

# the 20 movable joints, in the URDF's order; each distal J1 of FF/MF/RF/LF follows its J2
MOVABLE_JOINTS = (
    "WRJ2", "WRJ1",
    "FFJ4", "FFJ3", "FFJ2",
    "MFJ4", "MFJ3", "MFJ2",
    "RFJ4", "RFJ3", "RFJ2",
    "LFJ5", "LFJ4", "LFJ3", "LFJ2",
    "THJ5", "THJ4", "THJ3", "THJ2", "THJ1",
)  # fmt: skip
COUPLED = {"FFJ1": "FFJ2", "MFJ1": "MFJ2", "RFJ1": "RFJ2", "LFJ1": "LFJ2"}
NEUTRAL_POSE = np.array(
    [
        -0.0586672, 0.0859890,
        -0.0592595, 0.0, 0.5306965,
        0.0150514, 0.0, 0.5364635,
        -0.0561380, 0.0, 0.5362351,
        0.0, -0.2162152, 0.0, 0.5428140,
        1.047, 0.4912635, 0.209, -0.0243474, 0.2837255,
    ]
)  # fmt: skip
FINGERTIPS = ("FFtip", "MFtip", "RFtip", "LFtip", "thtip")


def import_pybullet() -> Any:
    """PyBullet, or an error that names the extra that installs it."""
    try:
        import pybullet
    except ImportError:
        raise ImportError(
            "the ShadowHand tasks need PyBullet: pip install 'lcer[shadowhand]'"
        ) from None
    return pybullet


class HandSimulation:
    """The hand (and optionally the cube) in a private DIRECT client."""

    def __init__(self, with_block: bool = False) -> None:
        self.p = import_pybullet()
        self.client = self.p.connect(self.p.DIRECT)
        self.with_block = with_block
        self._build_world()

    def _build_world(self) -> None:
        p = self.p
        kw = {"physicsClientId": self.client}
        p.resetSimulation(**kw)
        p.setAdditionalSearchPath(str(ASSETS), **kw)  # the URDF's package:// meshes
        p.setTimeStep(TIME_STEP, **kw)
        p.setGravity(0.0, 0.0, -9.81, **kw)
        self.hand = p.loadURDF(
            str(ASSETS / "urdf" / "shadow_hand.urdf"),
            [0.0, 0.0, 0.0],
            BASE_ORIENTATION,
            useFixedBase=True,
            flags=p.URDF_USE_SELF_COLLISION,
            **kw,
        )
        index = {}
        for j in range(p.getNumJoints(self.hand, **kw)):
            info = p.getJointInfo(self.hand, j, **kw)
            index[info[1].decode().removeprefix("rh_")] = (j, info)
        self.movable = np.array([index[name][0] for name in MOVABLE_JOINTS])
        low = np.array([index[name][1][8] for name in MOVABLE_JOINTS])
        high = np.array([index[name][1][9] for name in MOVABLE_JOINTS])
        self.center, self.half_range = (high + low) / 2.0, (high - low) / 2.0
        # every driven joint: the 20 movable ones, then the coupled distal joints
        self.coupled_source = np.array([MOVABLE_JOINTS.index(src) for src in COUPLED.values()])
        self.driven = np.concatenate([self.movable, [index[name][0] for name in COUPLED]])
        self.tips = [index[name][0] for name in FINGERTIPS]
        self.palm = index["WRJ1"][0]  # link j is joint j's child: rh_palm
        self.block: int | None = self._load_block() if self.with_block else None
        self.set_pose(NEUTRAL_POSE)
        self.command(NEUTRAL_POSE)  # the first episode settles towards the neutral pose

    def restart(self) -> None:
        """A new simulation in the same client (PyBullet keeps contact and solver state that
        joint resets do not clear), so that a seeded reset gives the same episode whatever
        ran before."""
        self._build_world()

    def _load_block(self) -> int:
        p, kw = self.p, {"physicsClientId": self.client}
        mesh = str(ASSETS / "obj" / "block.obj")
        scale = [0.02, 0.02, 0.02]  # the mesh spans [-1, 1]^3: a 4 cm cube
        collision = p.createCollisionShape(p.GEOM_MESH, fileName=mesh, meshScale=scale, **kw)
        visual = p.createVisualShape(p.GEOM_MESH, fileName=mesh, meshScale=scale, **kw)
        block = p.createMultiBody(0.5, collision, visual, [0.0, 0.0, 0.0], **kw)
        texture = p.loadTexture(str(ASSETS / "materials" / "textures" / "block_2022.png"), **kw)
        p.changeVisualShape(block, -1, textureUniqueId=texture, **kw)
        p.changeDynamics(block, -1, lateralFriction=5.0, **kw)
        return block

    # ------------------------------------------------------------------ hand
    def targets(self, action: np.ndarray) -> np.ndarray:
        """Joint targets of every driven joint for an action in [-1, 1]^20."""
        movable = self.center + self.half_range * np.clip(action, -1.0, 1.0)
        return np.concatenate([movable, movable[self.coupled_source]])

    def pose_action(self, pose: np.ndarray) -> np.ndarray:
        """The action whose targets are the movable joints' ``pose`` (scripted control)."""
        return (np.asarray(pose) - self.center) / self.half_range

    def command(self, movable_targets: np.ndarray) -> None:
        """Position targets of the 20 movable joints (the distal J1s follow their J2)."""
        targets = np.concatenate([movable_targets, movable_targets[self.coupled_source]])
        self._set_motors(targets)

    def _set_motors(self, targets: np.ndarray) -> None:
        n = len(self.driven)
        self.p.setJointMotorControlArray(
            self.hand,
            self.driven.tolist(),
            self.p.POSITION_CONTROL,
            targetPositions=targets.tolist(),
            positionGains=[POSITION_GAIN] * n,
            forces=[FORCE] * n,
            physicsClientId=self.client,
        )

    def act(self, action: np.ndarray) -> None:
        self._set_motors(self.targets(action))

    def simulate(self) -> None:
        """One env step: ``SUBSTEPS`` physics steps."""
        for _ in range(SUBSTEPS):
            self.p.stepSimulation(physicsClientId=self.client)

    def set_pose(self, movable: np.ndarray) -> None:
        """Joint angles (velocities zero); the motor targets stay as they were."""
        angles = np.concatenate([movable, np.asarray(movable)[self.coupled_source]])
        for joint, angle in zip(self.driven, angles, strict=True):
            self.p.resetJointState(
                self.hand, int(joint), float(angle), 0.0, physicsClientId=self.client
            )

    def robot_observation(self) -> np.ndarray:
        """The 20 movable joints' positions, then their velocities (40)."""
        states = self.p.getJointStates(
            self.hand, self.movable.tolist(), physicsClientId=self.client
        )
        return np.array([s[0] for s in states] + [s[1] for s in states])

    def fingertips(self) -> np.ndarray:
        """World positions of the FF, MF, RF, LF and TH tip links (15)."""
        states = self.p.getLinkStates(self.hand, self.tips, physicsClientId=self.client)
        return np.concatenate([s[4] for s in states])

    def palm_position(self) -> np.ndarray:
        state = self.p.getLinkState(self.hand, self.palm, physicsClientId=self.client)
        return np.array(state[4])

    # ------------------------------------------------------------------ block
    def block_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Cube position, quaternion (x, y, z, w), linear and angular velocity."""
        kw = {"physicsClientId": self.client}
        position, quaternion = self.p.getBasePositionAndOrientation(self.block, **kw)
        linear, angular = self.p.getBaseVelocity(self.block, **kw)
        return np.array(position), np.array(quaternion), np.array(linear), np.array(angular)

    def place_block(self, position: np.ndarray, axis: np.ndarray, angle: float) -> None:
        kw = {"physicsClientId": self.client}
        quaternion = self.p.getQuaternionFromAxisAngle(axis.tolist(), float(angle))
        self.p.resetBasePositionAndOrientation(self.block, position.tolist(), quaternion, **kw)
        self.p.resetBaseVelocity(self.block, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], **kw)

    # ------------------------------------------------------------------ render, close
    def render(self, width: int = 480, height: int = 480) -> np.ndarray:
        """An RGB image through PyBullet's TinyRenderer (headless)."""
        p, kw = self.p, {"physicsClientId": self.client}
        view = p.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=[0.3, 0.02, 0.05],
            distance=0.32,
            yaw=180.0,
            pitch=-40.0,
            roll=0.0,
            upAxisIndex=2,
            **kw,
        )
        projection = p.computeProjectionMatrixFOV(60.0, width / height, 0.05, 5.0, **kw)
        _, _, rgba, _, _ = p.getCameraImage(
            width, height, view, projection, renderer=p.ER_TINY_RENDERER, **kw
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[..., :3]

    def close(self) -> None:
        if self.client is not None and self.p.isConnected(self.client):
            self.p.disconnect(self.client)
        self.client = None
