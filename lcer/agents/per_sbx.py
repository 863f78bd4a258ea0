"""SBX (JAX) SAC with Prioritized Experience Replay: an importance-weighted critic loss and
|TD error| written back as priorities.

Two ways to write priorities back (``priority_refresh``):

- ``"step"`` (default, faithful): one draw, one jitted gradient step and one write-back per
  gradient step, as SB3's PER and the thesis' PyTorch code; it costs a Python round trip per
  step (about 1.3x the time of a UTD-20 training call, ``benchmarks/per_refresh_cost.py``).
- ``"call"`` (fast): SBX's way. All ``gradient_steps`` mini-batches of a training call are
  drawn at once and run in one jitted loop, so a call's samples see the priorities of the
  end of the previous call, and the |δ| each mini-batch yields (under the critic of its own
  gradient step) is written back after the call: a delay of at most one call. What it
  costs PER's return on Hopper-v5 at UTD 20: ``docs/results/locomotion-first-findings.md``.
"""

from __future__ import annotations

from functools import partial
from typing import Any, Literal, cast

import flax
import jax
import jax.numpy as jnp
import numpy as np
from sbx import SAC
from sbx.common.type_aliases import ReplayBufferSamplesNp

from lcer.buffers.per import PrioritizedReplayBuffer
from lcer.options import PRIORITY_REFRESH


class PERSAC(SAC):
    """``sbx.SAC`` for a :class:`PrioritizedReplayBuffer` (give it as
    ``replay_buffer_class``); everything else is SBX's SAC. ``priority_refresh``: see the
    module docstring."""

    def __init__(
        self, *args: Any, priority_refresh: Literal["call", "step"] = "step", **kwargs: Any
    ) -> None:
        if priority_refresh not in PRIORITY_REFRESH:
            raise ValueError(
                f"priority_refresh must be one of {PRIORITY_REFRESH}, got {priority_refresh!r}"
            )
        self.priority_refresh = priority_refresh
        super().__init__(*args, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        if not isinstance(self.replay_buffer, PrioritizedReplayBuffer):
            raise ValueError(
                "PERSAC needs replay_buffer_class=PrioritizedReplayBuffer, got "
                f"{type(self.replay_buffer).__name__}"
            )

    def train(self, gradient_steps: int, batch_size: int) -> None:
        self._update_learning_rate(
            self.policy.actor_state.opt_state,
            learning_rate=self.lr_schedule(self._current_progress_remaining),
            name="learning_rate_actor",
        )
        self._update_learning_rate(
            self.policy.qf_state.opt_state,
            learning_rate=self.initial_qf_learning_rate
            or self.lr_schedule(self._current_progress_remaining),
            name="learning_rate_critic",
        )
        self._maybe_reset_params()
        if self.priority_refresh == "call":
            info, td_errors = self._train_and_write_back(gradient_steps, batch_size)
        else:
            steps = [self._train_and_write_back(1, batch_size) for _ in range(gradient_steps)]
            info = steps[-1][0]  # the last step's losses, as the call mode logs
            td_errors = np.concatenate([td for _, td in steps])
        actor_loss, qf_loss, ent_coef_loss, ent_coef = info
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/actor_loss", actor_loss.item())
        self.logger.record("train/critic_loss", qf_loss.item())
        self.logger.record("train/ent_coef_loss", ent_coef_loss.item())
        self.logger.record("train/ent_coef", ent_coef.item())
        self.logger.record("train/mean_abs_td_error", float(np.mean(td_errors)))

    def _train_and_write_back(
        self, gradient_steps: int, batch_size: int
    ) -> tuple[tuple[jax.Array, ...], np.ndarray]:
        """Draw ``gradient_steps`` mini-batches at once, run them in one jitted loop and
        write their |δ| back as priorities; the last step's losses and the |δ|."""
        buffer = cast(PrioritizedReplayBuffer, self.replay_buffer)  # _setup_model checked it
        samples = buffer.sample(batch_size * gradient_steps, env=self._vec_normalize_env)
        indices, weights = buffer.last_indices.copy(), buffer.last_weights.copy()
        data = ReplayBufferSamplesNp(
            samples.observations.numpy(),
            samples.actions.numpy(),
            samples.next_observations.numpy(),
            samples.dones.numpy().ravel(),
            samples.rewards.numpy().ravel(),
            np.full(len(indices), self.gamma, dtype=np.float32),
        )
        (
            self.policy.qf_state,
            self.policy.actor_state,
            self.ent_coef_state,
            self.key,
            info,
            td_errors,
        ) = self._train_weighted(
            self.tau,
            self.target_entropy,
            gradient_steps,
            data,
            jnp.asarray(weights),
            self.policy_delay,
            (self._n_updates + 1) % self.policy_delay,
            self.policy.qf_state,
            self.policy.actor_state,
            self.ent_coef_state,
            self.key,
        )
        td_errors = np.asarray(td_errors)
        buffer.update_priorities(indices, td_errors)
        self._n_updates += gradient_steps
        return info, td_errors

    @staticmethod
    @jax.jit
    def update_critic_weighted(
        actor_state: Any,
        qf_state: Any,
        ent_coef_state: Any,
        observations: jax.Array,
        actions: jax.Array,
        next_observations: jax.Array,
        rewards: jax.Array,
        dones: jax.Array,
        discounts: jax.Array,
        weights: jax.Array,
        key: jax.Array,
    ):
        """SAC's soft TD target; the loss weights each sample's squared error by its
        importance weight. Returns |δ| per sample (mean over the critics)."""
        key, noise_key, dropout_target, dropout_current = jax.random.split(key, 4)
        dist = actor_state.apply_fn(actor_state.params, next_observations)
        next_actions = dist.sample(seed=noise_key)
        next_log_prob = dist.log_prob(next_actions)
        ent_coef = ent_coef_state.apply_fn({"params": ent_coef_state.params})
        next_q = qf_state.apply_fn(
            qf_state.target_params,
            next_observations,
            next_actions,
            rngs={"dropout": dropout_target},
        )
        next_q = jnp.min(next_q, axis=0) - ent_coef * next_log_prob[:, None]
        target = rewards[:, None] + (1 - dones[:, None]) * discounts[:, None] * next_q

        def loss(params: flax.core.FrozenDict) -> tuple[jax.Array, jax.Array]:
            q = qf_state.apply_fn(params, observations, actions, rngs={"dropout": dropout_current})
            error = target - q  # (n_critics, batch, 1)
            weighted = 0.5 * (weights[None, :, None] * error**2).mean(axis=1).sum()
            return weighted, jnp.abs(error).mean(axis=0)[:, 0]

        (value, td), grads = jax.value_and_grad(loss, has_aux=True)(qf_state.params)
        qf_state = qf_state.apply_gradients(grads=grads)
        return qf_state, (value, ent_coef), jax.lax.stop_gradient(td), key

    @classmethod
    @partial(
        jax.jit, static_argnames=["cls", "gradient_steps", "policy_delay", "policy_delay_offset"]
    )
    def _train_weighted(
        cls,
        tau: float,
        target_entropy: Any,
        gradient_steps: int,
        data: ReplayBufferSamplesNp,
        weights: jax.Array,
        policy_delay: int,
        policy_delay_offset: int,
        qf_state: Any,
        actor_state: Any,
        ent_coef_state: Any,
        key: jax.Array,
    ):
        batch = data.observations.shape[0] // gradient_steps
        zero = jnp.array(0.0)
        carry = {
            "actor": actor_state,
            "qf": qf_state,
            "ent": ent_coef_state,
            "key": key,
            "info": (zero, zero, zero, zero),
            "td": jnp.zeros(data.observations.shape[0]),
        }

        def step(i: int, carry: dict[str, Any]) -> dict[str, Any]:
            def part(array: jax.Array | np.ndarray) -> jax.Array:
                return jax.lax.dynamic_slice_in_dim(array, i * batch, batch)

            observations = part(data.observations)
            qf, (qf_loss, ent_coef), td, key = cls.update_critic_weighted(
                carry["actor"],
                carry["qf"],
                carry["ent"],
                observations,
                part(data.actions),
                part(data.next_observations),
                part(data.rewards),
                part(data.dones),
                part(data.discounts),
                part(weights),
                carry["key"],
            )
            qf = cls.soft_update(tau, qf)
            actor_loss, ent_loss = carry["info"][0], carry["info"][2]
            actor, qf, ent, actor_loss, ent_loss, key = jax.lax.cond(
                (policy_delay_offset + i) % policy_delay == 0,
                cls.update_actor_and_temperature,
                lambda *_: (carry["actor"], qf, carry["ent"], actor_loss, ent_loss, key),
                carry["actor"],
                qf,
                carry["ent"],
                observations,
                target_entropy,
                key,
            )
            return {
                "actor": actor,
                "qf": qf,
                "ent": ent,
                "key": key,
                "info": (actor_loss, qf_loss, ent_loss, ent_coef),
                "td": jax.lax.dynamic_update_slice_in_dim(carry["td"], td, i * batch, axis=0),
            }

        out = jax.lax.fori_loop(0, gradient_steps, step, carry)
        return out["qf"], out["actor"], out["ent"], out["key"], out["info"], out["td"]
