"""Prioritized Experience Replay: the sum tree, sampling frequencies, importance weights,
priority write-back by the SBX and SB3 agents."""

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium import spaces
from scipy.stats import chisquare

from lcer.buffers.per import PrioritizedReplayBuffer, SumTree
from lcer.presets import parse_agent


def filled_buffer(n=8, capacity=16, seed=0, **kwargs):
    obs_space = spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float32)
    act_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    buffer = PrioritizedReplayBuffer(
        capacity, obs_space, act_space, device="cpu", seed=seed, **kwargs
    )
    for i in range(n):
        obs = np.full((1, 3), i, dtype=np.float32)
        buffer.add(obs, obs + 1, np.zeros((1, 2)), np.array([float(i)]), np.array([False]), [{}])
    return buffer


def test_sum_tree_sums_minima_and_prefix_search():
    rng = np.random.default_rng(0)
    tree = SumTree(13)  # not a power of two
    values = rng.random(13)
    tree.update(np.arange(13), values)
    assert tree.total == pytest.approx(values.sum())
    assert tree.min == pytest.approx(values.min())
    prefixes = rng.random(1000) * values.sum()
    expected = np.searchsorted(np.cumsum(values), prefixes, side="right")
    np.testing.assert_array_equal(tree.find(prefixes), expected)
    tree.update(np.array([4, 4, 7]), np.array([5.0, 2.0, 0.0]))  # a repeat keeps the last value
    values[4], values[7] = 2.0, 0.0
    assert tree.total == pytest.approx(values.sum())
    assert tree.min == 0.0
    assert 7 not in tree.find(rng.random(2000) * values.sum())  # zero priority: never drawn
    # a value at (or, by rounding, past) the total lands on the last non-empty leaf
    partial = SumTree(16)
    partial.update(np.arange(5), np.array([0.1, 0.2, 0.3, 0.0, 0.4]))
    assert partial.find(np.array([partial.total, partial.total * (1 + 1e-12)])).tolist() == [4, 4]
    with pytest.raises(IndexError):
        tree.update(np.array([13]), np.array([1.0]))
    with pytest.raises(ValueError, match="non-negative"):
        tree.update(np.array([0]), np.array([-1.0]))


def test_sum_tree_batched_updates_equal_a_tree_built_from_its_leaves():
    """Each inner node after many batched updates (with repeats) is exactly the sum and
    minimum of its children, as in a tree built once from the final leaves."""
    rng = np.random.default_rng(3)
    tree = SumTree(1000)
    leaves = np.zeros(1000)
    for _ in range(50):
        indices = rng.integers(0, 1000, 256)
        values = rng.random(256)
        tree.update(indices, values)
        for index, value in zip(indices, values, strict=True):  # a repeat keeps its last value
            leaves[index] = value
    # the expected tree, built bottom-up from the leaves without SumTree.update
    sums = np.zeros(2 * tree.leaf_start)
    mins = np.full(2 * tree.leaf_start, np.inf)
    stored = slice(tree.leaf_start, tree.leaf_start + 1000)  # every leaf was drawn (seeded)
    sums[stored] = mins[stored] = leaves
    for node in range(tree.leaf_start - 1, 0, -1):
        sums[node] = sums[2 * node] + sums[2 * node + 1]
        mins[node] = min(mins[2 * node], mins[2 * node + 1])
    np.testing.assert_array_equal(tree.sums, sums)
    np.testing.assert_array_equal(tree.mins, mins)


def test_sampling_frequencies_match_priorities():
    buffer = filled_buffer(alpha=0.4)
    td = np.array([0.1, 0.5, 1.0, 2.0, 4.0, 0.0, 3.0, 8.0])
    buffer.update_priorities(np.arange(8), td)
    counts = np.zeros(8)
    for _ in range(200):
        buffer.sample(256)
        counts += np.bincount(buffer.last_indices, minlength=8)
    priorities = (np.abs(td) + 1e-6) ** 0.4
    expected = priorities / priorities.sum() * counts.sum()
    assert chisquare(counts, expected).pvalue > 1e-3
    # stratified draws: every stratum of the total contributes one sample
    assert counts.sum() == 200 * 256


def test_importance_weights_follow_the_formula():
    buffer = filled_buffer(alpha=0.5, beta=0.6)
    td = np.array([0.1, 0.5, 1.0, 2.0, 4.0, 0.2, 3.0, 8.0])
    buffer.update_priorities(np.arange(8), td)
    samples = buffer.sample(64)
    p = (np.abs(td) + 1e-6) ** 0.5
    probability = p / p.sum()
    weights = (8 * probability) ** -0.6 / (8 * probability.min()) ** -0.6
    np.testing.assert_allclose(buffer.last_weights, weights[buffer.last_indices], rtol=1e-6)
    # the sampled rows are the transitions at those slots (reward i at slot i)
    np.testing.assert_array_equal(samples.rewards.numpy().ravel(), buffer.last_indices)


def test_new_transitions_enter_at_the_largest_priority():
    buffer = filled_buffer(n=4, alpha=0.4)
    np.testing.assert_allclose(buffer.tree.leaves(np.arange(4)), 1.0)
    buffer.update_priorities(np.array([0, 1]), np.array([9.0, 0.5]))
    obs = np.zeros((1, 3), dtype=np.float32)
    buffer.add(obs, obs, np.zeros((1, 2)), np.zeros(1), np.array([False]), [{}])
    assert buffer.tree.leaves(np.array([4]))[0] == pytest.approx((9.0 + 1e-6) ** 0.4)


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="alpha"):
        filled_buffer(alpha=-1)
    with pytest.raises(ValueError, match="epsilon"):
        filled_buffer(epsilon=0)
    buffer = filled_buffer()
    with pytest.raises(ValueError, match="2 indices but 3 TD errors"):
        buffer.update_priorities(np.array([0, 1]), np.ones(3))
    with pytest.raises(ValueError, match="finite"):
        buffer.update_priorities(np.array([0]), np.array([np.nan]))


def test_per_agent_names():
    assert parse_agent("per").buffer == "per"
    assert (parse_agent("per").gradient_steps, parse_agent("per").train_every) == (1, "step")
    assert parse_agent("per-utd10").gradient_steps == 10
    assert not parse_agent("per").mixup


def test_sbx_weighted_critic_loss_equals_sbx_with_unit_weights():
    from sbx import SAC

    from lcer.agents.per_sbx import PERSAC

    env = gym.make("Pendulum-v1")
    model = PERSAC(
        "MlpPolicy",
        env,
        replay_buffer_class=PrioritizedReplayBuffer,
        learning_starts=0,
        batch_size=32,
        policy_kwargs={"net_arch": [16, 16]},
        seed=0,
    )
    rng = np.random.default_rng(0)
    args = (
        jnp.asarray(rng.normal(size=(32, 3)), dtype=jnp.float32),
        jnp.asarray(rng.uniform(-1, 1, size=(32, 1)), dtype=jnp.float32),
        jnp.asarray(rng.normal(size=(32, 3)), dtype=jnp.float32),
        jnp.asarray(rng.normal(size=32), dtype=jnp.float32),
        jnp.zeros(32),
        jnp.full(32, 0.99),
    )
    states = (model.policy.actor_state, model.policy.qf_state, model.ent_coef_state)
    key = jax.random.PRNGKey(3)
    plain, (plain_loss, _), _ = SAC.update_critic(*states, *args, key)
    ones, (ones_loss, _), td, _ = PERSAC.update_critic_weighted(*states, *args, jnp.ones(32), key)
    assert float(ones_loss) == pytest.approx(float(plain_loss), rel=1e-6)
    for a, b in zip(jax.tree.leaves(plain.params), jax.tree.leaves(ones.params), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
    _, (double_loss, _), _, _ = PERSAC.update_critic_weighted(
        *states, *args, jnp.full(32, 2.0), key
    )
    assert float(double_loss) == pytest.approx(2 * float(plain_loss), rel=1e-5)
    assert td.shape == (32,) and bool(jnp.all(td >= 0))


def _pendulum_agent(agent_class, **kwargs):
    """A small PER SAC on Pendulum-v1, batch 32, 16x16 networks, seed 0."""
    return agent_class(
        "MlpPolicy",
        gym.make("Pendulum-v1"),
        replay_buffer_class=PrioritizedReplayBuffer,
        batch_size=32,
        policy_kwargs={"net_arch": [16, 16]},
        seed=0,
        **kwargs,
    )


@pytest.mark.parametrize("framework", ["sbx", "sb3"])
def test_priorities_change_after_training(framework):
    if framework == "sbx":
        from lcer.agents.per_sbx import PERSAC as Agent
    else:
        from lcer.agents.per_sb3 import TorchPERSAC as Agent
    model = _pendulum_agent(Agent, learning_starts=100, gradient_steps=2)
    model.learn(300)
    leaves = model.replay_buffer.tree.leaves(np.arange(300))
    assert np.unique(leaves).size > 50  # priorities no longer all at the initial maximum
    assert leaves.max() <= model.replay_buffer.max_priority**0.4 + 1e-12
    assert np.all(leaves > 0)


def _filled_per_agent(priority_refresh: str):
    from lcer.agents.per_sbx import PERSAC

    model = _pendulum_agent(PERSAC, learning_starts=200, priority_refresh=priority_refresh)
    model.learn(200)  # the warm-up only: 200 stored transitions, no gradient step yet
    return model


def _state(model) -> list[np.ndarray]:
    leaves = jax.tree.leaves(model.policy.qf_state.params) + jax.tree.leaves(
        model.policy.actor_state.params
    )
    return [np.asarray(leaf) for leaf in leaves] + [model.replay_buffer.tree.leaves(np.arange(200))]


def test_sbx_per_step_refresh_is_one_call_per_gradient_step():
    """'step': each gradient step draws under the priorities the previous step wrote, exactly
    as G calls of one gradient step; 'call' draws all G mini-batches under the old ones."""
    per_step, per_call, singles = (_filled_per_agent(r) for r in ("step", "call", "call"))
    per_step.train(gradient_steps=3, batch_size=32)
    per_call.train(gradient_steps=3, batch_size=32)
    for _ in range(3):
        singles.train(gradient_steps=1, batch_size=32)
    for a, b in zip(_state(per_step), _state(singles), strict=True):
        np.testing.assert_array_equal(a, b)
    assert per_step._n_updates == per_call._n_updates == 3
    assert not all(
        np.array_equal(a, b) for a, b in zip(_state(per_step), _state(per_call), strict=True)
    )
    with pytest.raises(ValueError, match="priority_refresh must be one of"):
        _filled_per_agent("episode")


def test_per_agents_need_the_prioritized_buffer():
    from lcer.agents.per_sbx import PERSAC

    with pytest.raises(ValueError, match="PrioritizedReplayBuffer"):
        PERSAC("MlpPolicy", gym.make("Pendulum-v1"))
