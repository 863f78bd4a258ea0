"""SB3 (PyTorch) SAC with Prioritized Experience Replay.

SB3 samples one mini-batch per gradient step, so each step's |TD error| is written back
before the next step samples: no delay (unlike the SBX variant).
"""

from __future__ import annotations

from typing import cast

import numpy as np
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.utils import polyak_update

from lcer.buffers.per import PrioritizedReplayBuffer


class TorchPERSAC(SAC):
    """``stable_baselines3.SAC`` for a :class:`PrioritizedReplayBuffer`: the critic loss is
    ½ Σ_critics mean(w · δ²) with the buffer's importance weights w."""

    def _setup_model(self) -> None:
        super()._setup_model()
        if not isinstance(self.replay_buffer, PrioritizedReplayBuffer):
            raise ValueError(
                "TorchPERSAC needs replay_buffer_class=PrioritizedReplayBuffer, got "
                f"{type(self.replay_buffer).__name__}"
            )

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers.append(self.ent_coef_optimizer)
        self._update_learning_rate(optimizers)
        logs: dict[str, list[float]] = {"actor": [], "critic": [], "ent": [], "ent_loss": []}
        logs["td"] = []
        buffer = cast(PrioritizedReplayBuffer, self.replay_buffer)  # _setup_model checked it
        for step in range(gradient_steps):
            data = buffer.sample(batch_size, env=self._vec_normalize_env)
            indices = buffer.last_indices.copy()
            weights = th.as_tensor(buffer.last_weights, device=self.device).reshape(-1, 1)
            actions_pi, log_prob = self.actor.action_log_prob(data.observations)
            log_prob = log_prob.reshape(-1, 1)
            ent_coef = self._entropy_step(log_prob, logs)
            with th.no_grad():
                next_actions, next_log_prob = self.actor.action_log_prob(data.next_observations)
                next_q = th.cat(self.critic_target(data.next_observations, next_actions), dim=1)
                next_q = th.min(next_q, dim=1, keepdim=True).values
                next_q = next_q - ent_coef * next_log_prob.reshape(-1, 1)
                target = data.rewards + (1 - data.dones) * self.gamma * next_q
            errors = [q - target for q in self.critic(data.observations, data.actions)]
            critic_loss = 0.5 * sum((weights * e**2).mean() for e in errors)
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()
            td = th.stack([e.detach().abs() for e in errors]).mean(dim=0).cpu().numpy().ravel()
            buffer.update_priorities(indices, td)
            q_pi = th.cat(self.critic(data.observations, actions_pi), dim=1)
            actor_loss = (ent_coef * log_prob - th.min(q_pi, dim=1, keepdim=True).values).mean()
            self.actor.optimizer.zero_grad()
            actor_loss.backward()
            self.actor.optimizer.step()
            if step % self.target_update_interval == 0:
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
            logs["critic"].append(critic_loss.item())
            logs["actor"].append(actor_loss.item())
            logs["td"].append(float(td.mean()))
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/ent_coef", np.mean(logs["ent"]))
        self.logger.record("train/actor_loss", np.mean(logs["actor"]))
        self.logger.record("train/critic_loss", np.mean(logs["critic"]))
        self.logger.record("train/mean_abs_td_error", np.mean(logs["td"]))
        if logs["ent_loss"]:
            self.logger.record("train/ent_coef_loss", np.mean(logs["ent_loss"]))

    def _entropy_step(self, log_prob: th.Tensor, logs: dict[str, list[float]]) -> th.Tensor:
        """SAC's temperature update (learned α) or the fixed α."""
        if self.ent_coef_optimizer is None or self.log_ent_coef is None:
            logs["ent"].append(self.ent_coef_tensor.item())
            return self.ent_coef_tensor
        ent_coef = th.exp(self.log_ent_coef.detach())
        loss = -(self.log_ent_coef * (log_prob + float(self.target_entropy)).detach()).mean()
        self.ent_coef_optimizer.zero_grad()
        loss.backward()
        self.ent_coef_optimizer.step()
        logs["ent"].append(ent_coef.item())
        logs["ent_loss"].append(loss.item())
        return ent_coef
