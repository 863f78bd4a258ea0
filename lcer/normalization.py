"""Observation and goal standardization for goal-conditioned tasks (Table B.3's "normalizing
states and goals").

SB3's ``VecNormalize`` keeps one running mean/std per key of a Dict observation. Under HER
that is wrong for the goals: a transition's desired goal is, four times in five, an achieved
goal relabelled by HER, but it is standardized with the statistics of the env's desired goals.
On the ShadowHand tasks those come from four fixed poses and are narrow (the thumb's std is a
third of its achieved one), so relabelled goals land several standard deviations off, and
HER+SAC at 20 gradient steps per episode learns ShadowHandReachHard in 1 seed of 3
(``benchmarks/results/her_sac_gap_ShadowHandReachHard-v1.md``). The HER reference code the
thesis' HER agents derive from fits one goal normalizer on HER-relabelled goals; here achieved
and desired goals share one running mean/std, fed by both.
"""

from __future__ import annotations

from typing import Any

from stable_baselines3.common.vec_env import VecNormalize

from lcer.options import GOAL_STATISTICS


class SharedGoalVecNormalize(VecNormalize):
    """``VecNormalize`` whose ``achieved_goal`` and ``desired_goal`` share one running
    mean/std (the same object, so every update feeds both and a pickle keeps them one)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if not isinstance(self.obs_rms, dict) or not {"achieved_goal", "desired_goal"} <= set(
            self.obs_rms
        ):
            raise ValueError(
                "SharedGoalVecNormalize needs a Dict observation with achieved_goal and "
                f"desired_goal; got {self.observation_space}"
            )
        self.obs_rms["desired_goal"] = self.obs_rms["achieved_goal"]


def normalizer_class(goal_statistics: str, goal_conditioned: bool) -> type[VecNormalize]:
    """The run's normalizer: shared goal statistics on goal tasks unless ``per-key`` (lcer's
    behaviour before, kept to reproduce older runs)."""
    if goal_statistics not in GOAL_STATISTICS:
        raise ValueError(
            f"goal_statistics must be one of {GOAL_STATISTICS}, got {goal_statistics!r}"
        )
    if goal_conditioned and goal_statistics == "shared":
        return SharedGoalVecNormalize
    return VecNormalize
