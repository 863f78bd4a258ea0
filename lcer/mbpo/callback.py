"""The MBPO schedule inside SB3's ``learn``: refit the model and roll out every
``model_train_freq`` env steps, and log what the thesis' Table 5.11 reports."""

from __future__ import annotations

import time
from typing import cast

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from lcer.buffers.mbpo import ModelRolloutMixin


class MBPOCallback(BaseCallback):
    """Pass to ``learn`` with an :class:`MBPOReplayBuffer` agent (SB3 or SBX SAC).

    :param start_after: first model update once this many real transitions are stored
        (the agent's ``learning_starts`` is the natural choice).
    """

    model: OffPolicyAlgorithm

    def __init__(self, start_after: int = 1000, verbose: int = 0) -> None:
        super().__init__(verbose)
        if start_after < 2:
            raise ValueError(f"start_after must be at least 2, got {start_after}")
        self.start_after = start_after
        self.fit_time_total = 0.0
        self.rollout_time_total = 0.0  # this process's; not in Table 5.11's fit time

    def _on_training_start(self) -> None:
        if not isinstance(self.model.replay_buffer, ModelRolloutMixin):
            raise ValueError(
                "MBPOCallback needs replay_buffer_class=MBPOReplayBuffer or "
                "HerMBPOReplayBuffer, got "
                f"{type(self.model.replay_buffer).__name__}"
            )

    def _on_step(self) -> bool:
        buffer = cast(ModelRolloutMixin, self.model.replay_buffer)  # _on_training_start checked
        stored = buffer.n_stored
        if stored < self.start_after:
            return True
        due = self.num_timesteps % buffer.model_train_freq == 0
        resumed = buffer.pool.size == 0 and bool(buffer.fits)  # pool not pickled: rebuild it
        if due or resumed:
            self.update(buffer)
        return True

    def rollout_policy(self, obs: np.ndarray | dict) -> np.ndarray:
        """The current stochastic policy on stored (raw) observations, in the buffer's
        action scale: SB3 stores actions rescaled to [-1, 1], ``predict`` returns them in
        the env's bounds (InvertedPendulum: [-3, 3]), so the rollout rescales them back."""
        normalizer = self.model.get_vec_normalize_env()
        seen = normalizer.normalize_obs(obs) if normalizer is not None else obs
        action = self.model.predict(seen, deterministic=False)[0]
        return self.model.policy.scale_action(action)

    def update(self, buffer: ModelRolloutMixin) -> None:
        start = time.perf_counter()
        result = buffer.model_update(self.rollout_policy, self.num_timesteps)
        rollout_seconds = max(0.0, time.perf_counter() - start - result.seconds)
        self.fit_time_total += result.seconds
        self.rollout_time_total += rollout_seconds
        self.logger.record("mbpo/validation_mse", result.validation_mse)
        self.logger.record("mbpo/fit_time_s", result.seconds)
        self.logger.record("mbpo/rollout_time_s", rollout_seconds)
        self.logger.record("mbpo/rollout_time_total_s", self.rollout_time_total)
        self.logger.record("mbpo/fit_epochs", result.epochs)
        self.logger.record("mbpo/rollout_length", buffer.rollout_length)
        self.logger.record("mbpo/virtual_transitions", buffer.pool.size)
