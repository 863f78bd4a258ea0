"""The thesis' hand benchmarks: ShadowHand-Gym's PyBullet Reach, ReachHard and Block tasks.

Registered with gymnasium when lcer registers its ids; PyBullet is imported only when one
is made (``pip install 'lcer[shadowhand]'``). The hand model files in ``assets/`` are
ShadowHand-Gym's (MIT, see ``assets/NOTICE.md`` and ``assets/LICENSE.md``).
"""

from __future__ import annotations

import gymnasium as gym

REACH_STEPS, BLOCK_STEPS = 50, 100
# id -> (entry point, keyword arguments, time limit)
SHADOWHAND_TASKS = {
    "ShadowHandReach-v1": ("ShadowHandReachEnv", {"hard": False}, REACH_STEPS),
    "ShadowHandReachHard-v1": ("ShadowHandReachEnv", {"hard": True}, REACH_STEPS),
    "ShadowHandBlock-v1": ("ShadowHandBlockEnv", {}, BLOCK_STEPS),
    "ShadowHandReachDense-v1": ("ShadowHandReachEnv", {"hard": False}, REACH_STEPS),
    "ShadowHandReachDenseHard-v1": ("ShadowHandReachEnv", {"hard": True}, REACH_STEPS),
    "ShadowHandBlockDense-v1": ("ShadowHandBlockEnv", {}, BLOCK_STEPS),
}


def register_shadowhand_envs() -> None:
    """Register the six ids (sparse and dense rewards); idempotent."""
    for env_id, (cls, kwargs, steps) in SHADOWHAND_TASKS.items():
        if env_id in gym.registry:
            continue
        reward = "dense" if "Dense" in env_id else "sparse"
        gym.register(
            env_id,
            entry_point=f"lcer.shadowhand.envs:{cls}",
            max_episode_steps=steps,
            kwargs={**kwargs, "reward_type": reward},
        )
