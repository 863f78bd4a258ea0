"""The critic diagnostics read each SBX learner's critic as the learner's own update does.

``benchmarks/critic_values.py`` computes the TD loss that ``critic_health.py`` reports; a
reading that drifted from the learner's (another target, another key split, CrossQ's batch
norm in the wrong mode) would make its tables findings about the wrong quantity. So its loss
must equal, to float precision, the loss each learner's jitted ``update_critic`` reports on the
same batch with the same key.
"""

from __future__ import annotations

from types import SimpleNamespace

import gymnasium as gym
import jax
import numpy as np
import pytest
import sbx
from conftest import load_benchmark

GAMMA, SEED, BATCH = 0.99, 3, 64


def _critic_values():
    return load_benchmark("critic_values")


critic_values = _critic_values()

LEARNERS = {
    "sac": (sbx.SAC, {}),
    "droq": (sbx.SAC, {"dropout_rate": 0.1, "layer_norm": True}),  # dropout keys matter here
    "td3": (sbx.TD3, {}),
    "crossq": (sbx.CrossQ, {}),
    "tqc": (sbx.TQC, {"n_quantiles": 5}),
}


def _model(name: str):
    cls, extra = LEARNERS[name]
    env = gym.make("Pendulum-v1")
    kwargs = {"net_arch": [32, 32], **extra}
    if name == "crossq":
        kwargs = {"net_arch": {"pi": [32, 32], "qf": [64, 64]}}
    return cls("MlpPolicy", env, seed=0, policy_kwargs=kwargs, learning_starts=0)


def _batch() -> SimpleNamespace:
    rng = np.random.default_rng(0)
    return SimpleNamespace(
        observations=rng.normal(size=(BATCH, 3)).astype(np.float32),
        actions=rng.uniform(-1, 1, size=(BATCH, 1)).astype(np.float32),
        next_observations=rng.normal(size=(BATCH, 3)).astype(np.float32),
        rewards=rng.normal(size=(BATCH, 1)).astype(np.float32),
        dones=(rng.random((BATCH, 1)) < 0.2).astype(np.float32),
    )


def _learners_own_loss(model, name: str, b: SimpleNamespace) -> float:
    p, key = model.policy, jax.random.PRNGKey(SEED)
    data = (b.observations, b.actions, b.next_observations, b.rewards[:, 0], b.dones[:, 0])
    discounts = np.full(BATCH, GAMMA, dtype=np.float32)
    if name == "td3":
        noise = (model.target_policy_noise, model.target_noise_clip)
        _, loss, _ = model.update_critic(p.actor_state, p.qf_state, *data, discounts, *noise, key)
        return float(loss)
    if name == "tqc":
        states = (p.actor_state, p.qf1_state, p.qf2_state, model.ent_coef_state)
        _, (loss_1, loss_2, _), _ = model.update_critic(
            p.n_target_quantiles, *states, *data, discounts, key
        )
        return float(loss_1) + float(loss_2)
    states = (p.actor_state, p.qf_state, model.ent_coef_state)
    _, (loss, _), _ = model.update_critic(*states, *data, discounts, key)
    return float(loss)


@pytest.mark.parametrize("name", sorted(LEARNERS))
def test_td_loss_equals_the_learners_own_update(name):
    model, batch = _model(name), _batch()
    loss, norm = critic_values.td_loss_and_grad_norm(model, batch, GAMMA, SEED)
    assert loss == pytest.approx(_learners_own_loss(model, name, batch), rel=1e-5)
    assert np.isfinite(norm) and norm > 0
    other_seed, _ = critic_values.td_loss_and_grad_norm(model, batch, GAMMA, SEED + 1)
    assert other_seed != loss  # the next actions are sampled from the key: it is used


def _critic_leaves(model) -> list[np.ndarray]:
    names = ("qf_state", "qf1_state", "qf2_state")
    states = [getattr(model.policy, n) for n in names if hasattr(model.policy, n)]
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(states) if hasattr(x, "shape")]


@pytest.mark.parametrize("name", sorted(LEARNERS))
def test_q_values_are_one_estimate_per_row_and_leave_the_critic_unchanged(name):
    model, batch = _model(name), _batch()
    before = _critic_leaves(model)
    q = critic_values.q_values(model, batch.observations, batch.actions)
    assert q.shape == (BATCH,) and np.all(np.isfinite(q))
    after = _critic_leaves(model)
    assert len(before) > 4
    assert all(np.array_equal(x, y) for x, y in zip(before, after, strict=True))


def test_the_tqc_value_is_the_mean_of_the_kept_quantiles():
    model, batch = _model("tqc"), _batch()
    p, rngs = model.policy, {"dropout": jax.random.PRNGKey(0)}
    pooled = np.sort(
        np.concatenate(
            [
                np.asarray(s.apply_fn(s.params, batch.observations, batch.actions, rngs=rngs))
                for s in (p.qf1_state, p.qf2_state)
            ],
            axis=1,
        ),
        axis=1,
    )
    assert pooled.shape[1] == 10 and p.n_target_quantiles == 6  # 2 dropped per net
    q = critic_values.q_values(model, batch.observations, batch.actions)
    np.testing.assert_allclose(q, pooled[:, :6].mean(axis=1), rtol=1e-6)


def test_an_unsupported_learner_is_refused_by_name():
    from sb3_contrib import TQC

    model = TQC("MlpPolicy", gym.make("Pendulum-v1"), policy_kwargs={"net_arch": [8]})
    with pytest.raises(ValueError, match=r"no critic reading for sb3_contrib\..*\.TQC"):
        critic_values.q_values(model, np.zeros((1, 3)), np.zeros((1, 1)))
