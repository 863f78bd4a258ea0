"""Each learner's critic, read the way the learner itself reads it: value estimates and TD loss.

The critic diagnostics (``q_bias.py``, ``critic_health.py``) compare a run's critic with the
returns its policy earns and measure its TD loss on chosen batches. The learners of issue 18
differ in what their critic is, so each gets its own reading here:

- SAC and DroQ (``sbx.SAC``, SB3's ``SAC``): twin critics with target networks; the value is
  the minimum over the critics, the loss ½ Σ_critics mean(δ²) against the entropy-regularized
  target built from that minimum.
- TD3 (``sbx.TD3``): the same critics, a deterministic target actor with clipped noise and no
  entropy term.
- CrossQ (``sbx.CrossQ``): batch-normalized critics without target networks; values are read in
  evaluation mode (running statistics), the loss with CrossQ's joint forward pass of (s, a) and
  (s', a') in training mode, as its update computes it.
- TQC (``sbx.TQC``): two quantile critics; the value is the mean of the pooled quantiles after
  dropping the top ones (the truncated mixture its targets are built from), the loss the
  quantile Huber loss of its update, summed over both critics.

Others (SB3's TD3, TQC and CrossQ) are refused by name: their runs are not among the reported
ones, and a wrong reading would look like a finding.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def learner_kind(model: Any) -> str:
    """'sbx-sac', 'sbx-td3', 'sbx-crossq', 'sbx-tqc' or 'sb3-sac'; a clear error otherwise."""
    import sbx
    from stable_baselines3 import SAC

    # isinstance: DroQ is sbx.SAC, and lcer's PER agents subclass SBX's and SB3's SAC
    kinds = {sbx.SAC: "sbx-sac", sbx.TD3: "sbx-td3", sbx.CrossQ: "sbx-crossq"}
    kinds.update({sbx.TQC: "sbx-tqc", SAC: "sb3-sac"})
    for cls, kind in kinds.items():
        if isinstance(model, cls):
            return kind
    raise ValueError(
        f"no critic reading for {type(model).__module__}.{type(model).__name__}: supported are "
        "SBX's SAC (and DroQ), TD3, CrossQ and TQC, and SB3's SAC"
    )


def q_values(model: Any, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """The learner's own estimate of Q(obs, actions), one value per row."""
    kind = learner_kind(model)
    if kind == "sb3-sac":
        import torch as th

        with th.no_grad():
            values = model.critic(th.as_tensor(obs).float(), th.as_tensor(actions).float())
        return th.stack(values).min(dim=0).values.numpy().reshape(-1)
    import jax

    key = jax.random.key(0)
    if kind == "sbx-tqc":
        kept = _tqc_kept_quantiles(model, obs, actions, jax.random.split(key), target=False)
        return np.asarray(kept).mean(axis=1)
    state = model.policy.qf_state
    if kind == "sbx-crossq":
        variables = {"params": state.params, "batch_stats": state.batch_stats}
        values = state.apply_fn(variables, obs, actions, rngs={"dropout": key}, train=False)
    else:
        values = state.apply_fn(state.params, obs, actions, rngs={"dropout": key})
    return np.asarray(values).min(axis=0).reshape(-1)


def _tqc_kept_quantiles(model: Any, obs: Any, actions: Any, keys: Any, target: bool) -> Any:
    """TQC's pooled quantiles of both critics, sorted, the top ``drop`` per net removed."""
    import jax.numpy as jnp

    policy = model.policy
    quantiles = []
    for state, dropout_key in zip((policy.qf1_state, policy.qf2_state), keys, strict=True):
        params = state.target_params if target else state.params
        quantiles.append(state.apply_fn(params, obs, actions, rngs={"dropout": dropout_key}))
    pooled = jnp.sort(jnp.concatenate(quantiles, axis=1), axis=1)
    return pooled[:, : policy.n_target_quantiles]


def td_loss_and_grad_norm(model: Any, batch: Any, gamma: float, seed: int) -> tuple[float, float]:
    """The learner's critic loss on ``batch`` and the global L2 norm of its gradient.

    The random draws (next actions, dropout) use ``seed``'s key split as the learner's own
    ``update_critic`` splits it, so the loss equals what that update reports for the same key.
    """
    obs, actions = np.asarray(batch.observations), np.asarray(batch.actions)
    next_obs = np.asarray(batch.next_observations)
    rewards = np.asarray(batch.rewards).reshape(-1)
    dones = np.asarray(batch.dones).reshape(-1)
    data = (obs, actions, next_obs, rewards, dones, gamma, seed)
    return {
        "sb3-sac": _sb3_sac,
        "sbx-sac": _sbx_sac,
        "sbx-td3": _sbx_td3,
        "sbx-crossq": _sbx_crossq,
        "sbx-tqc": _sbx_tqc,
    }[learner_kind(model)](model, *data)


def _loss_and_norm(loss: Any, params: Any) -> tuple[float, float]:
    import jax
    import jax.numpy as jnp

    value, grads = jax.value_and_grad(loss)(params)
    norm = jnp.sqrt(sum(jnp.sum(g**2) for g in jax.tree_util.tree_leaves(grads)))
    return float(value), float(norm)


def _twin_critic_mse(qf: Any, obs: Any, actions: Any, target: Any, dropout_key: Any) -> Any:
    """½ Σ_critics mean(δ²) against a fixed ``target``: SAC's, DroQ's and TD3's critic loss."""

    def loss(params: Any) -> Any:
        q = qf.apply_fn(params, obs, actions, rngs={"dropout": dropout_key})
        return 0.5 * ((target - q) ** 2).mean(axis=1).sum()

    return _loss_and_norm(loss, qf.params)


def _sbx_sac(model, obs, actions, next_obs, rewards, dones, gamma, seed) -> tuple[float, float]:
    import jax
    import jax.numpy as jnp

    qf, actor, ent = model.policy.qf_state, model.policy.actor_state, model.ent_coef_state
    _, noise_key, dropout_target, dropout_current = jax.random.split(jax.random.PRNGKey(seed), 4)
    dist = actor.apply_fn(actor.params, next_obs)
    next_actions = dist.sample(seed=noise_key)
    alpha = ent.apply_fn({"params": ent.params})
    next_q = qf.apply_fn(qf.target_params, next_obs, next_actions, rngs={"dropout": dropout_target})
    target = rewards[:, None] + (1 - dones[:, None]) * gamma * (
        jnp.min(next_q, axis=0) - alpha * dist.log_prob(next_actions)[:, None]
    )
    return _twin_critic_mse(qf, obs, actions, target, dropout_current)


def _sbx_td3(model, obs, actions, next_obs, rewards, dones, gamma, seed) -> tuple[float, float]:
    import jax
    import jax.numpy as jnp

    qf, actor = model.policy.qf_state, model.policy.actor_state
    _, noise_key, dropout_target, dropout_current = jax.random.split(jax.random.PRNGKey(seed), 4)
    noise = jax.random.normal(noise_key, actions.shape) * model.target_policy_noise
    noise = jnp.clip(noise, -model.target_noise_clip, model.target_noise_clip)
    next_actions = jnp.clip(actor.apply_fn(actor.target_params, next_obs) + noise, -1.0, 1.0)
    next_q = qf.apply_fn(qf.target_params, next_obs, next_actions, rngs={"dropout": dropout_target})
    target = rewards[:, None] + (1 - dones[:, None]) * gamma * jnp.min(next_q, axis=0)
    return _twin_critic_mse(qf, obs, actions, target, dropout_current)


def _sbx_crossq(model, obs, actions, next_obs, rewards, dones, gamma, seed) -> tuple[float, float]:
    import jax
    import jax.numpy as jnp

    qf, actor, ent = model.policy.qf_state, model.policy.actor_state, model.ent_coef_state
    _, noise_key, dropout_key = jax.random.split(jax.random.PRNGKey(seed), 3)
    actor_variables = {"params": actor.params, "batch_stats": actor.batch_stats}
    dist = actor.apply_fn(actor_variables, next_obs, train=False)
    next_actions = dist.sample(seed=noise_key)
    alpha = ent.apply_fn({"params": ent.params})
    both_obs = jnp.concatenate([obs, next_obs], axis=0)
    both_actions = jnp.concatenate([actions, next_actions], axis=0)

    def loss(params: Any) -> Any:
        q, _ = qf.apply_fn(
            {"params": params, "batch_stats": qf.batch_stats},
            both_obs,
            both_actions,
            rngs={"dropout": dropout_key},
            mutable=["batch_stats"],
            train=True,
        )
        current, following = jnp.split(q, 2, axis=1)
        next_q = jnp.min(following, axis=0) - alpha * dist.log_prob(next_actions)[:, None]
        target = jax.lax.stop_gradient(rewards[:, None] + (1 - dones[:, None]) * gamma * next_q)
        return 0.5 * ((target - current) ** 2).mean(axis=1).sum()

    return _loss_and_norm(loss, qf.params)


def _sbx_tqc(model, obs, actions, next_obs, rewards, dones, gamma, seed) -> tuple[float, float]:
    import jax
    import jax.numpy as jnp

    policy, ent = model.policy, model.ent_coef_state
    actor = policy.actor_state
    key, noise_key, target_key_1, target_key_2 = jax.random.split(jax.random.PRNGKey(seed), 4)
    _, key_1, key_2 = jax.random.split(key, 3)
    dist = actor.apply_fn(actor.params, next_obs)
    next_actions = dist.sample(seed=noise_key)
    alpha = ent.apply_fn({"params": ent.params})
    kept = _tqc_kept_quantiles(
        model, next_obs, next_actions, (target_key_1, target_key_2), target=True
    )
    kept = kept - alpha * dist.log_prob(next_actions)[:, None]
    target = (rewards[:, None] + (1 - dones[:, None]) * gamma * kept)[:, None, :]

    def huber_quantile(state: Any, dropout_key: Any) -> Any:
        def loss(params: Any) -> Any:
            current = state.apply_fn(params, obs, actions, rngs={"dropout": dropout_key})[..., None]
            n = current.shape[1]
            tau = ((jnp.arange(n, dtype=jnp.float32) + 0.5) / n)[None, :, None]
            delta = target - current
            huber = jnp.where(jnp.abs(delta) > 1, jnp.abs(delta) - 0.5, 0.5 * delta**2)
            return (jnp.abs(tau - (delta < 0).astype(jnp.float32)) * huber).mean()

        return _loss_and_norm(loss, state.params)

    (loss_1, norm_1), (loss_2, norm_2) = (
        huber_quantile(policy.qf1_state, key_1),
        huber_quantile(policy.qf2_state, key_2),
    )
    return loss_1 + loss_2, float(np.hypot(norm_1, norm_2))


def _sb3_sac(model, obs, actions, next_obs, rewards, dones, gamma, seed) -> tuple[float, float]:
    import torch as th

    th.manual_seed(seed)
    as_tensor = lambda x: th.as_tensor(x, dtype=th.float32)  # noqa: E731
    obs, actions, next_obs = as_tensor(obs), as_tensor(actions), as_tensor(next_obs)
    rewards, dones = as_tensor(rewards)[:, None], as_tensor(dones)[:, None]
    learned = model.ent_coef_optimizer is not None
    alpha = th.exp(model.log_ent_coef.detach()) if learned else model.ent_coef_tensor
    with th.no_grad():
        next_actions, next_log_prob = model.actor.action_log_prob(next_obs)
        next_q = th.cat(model.critic_target(next_obs, next_actions), dim=1)
        next_q = next_q.min(dim=1, keepdim=True).values
        target = rewards + (1 - dones) * gamma * (next_q - alpha * next_log_prob.reshape(-1, 1))
    model.critic.zero_grad()
    q_values = model.critic(obs, actions)
    loss = 0.5 * sum(((q - target) ** 2).mean() for q in q_values)
    loss.backward()
    norm = th.sqrt(sum((p.grad**2).sum() for p in model.critic.parameters() if p.grad is not None))
    return float(loss), float(norm)
