"""AntTruncated-v5, env-id checks, and evaluation statistics against plain env loops."""

import gymnasium as gym
import numpy as np
import pytest

from lcer.envs import make_env
from lcer.evaluation import EvalResult, episode_seeds, evaluate


def test_ant_truncated_is_ant_without_contact_forces():
    truncated, full = make_env("AntTruncated-v5"), gym.make("Ant-v5")
    assert truncated.observation_space.shape == (27,)
    assert truncated.spec.max_episode_steps == 1000
    obs_t, _ = truncated.reset(seed=4)
    obs_f, _ = full.reset(seed=4)
    np.testing.assert_array_equal(obs_t, obs_f[:27])
    rng = np.random.default_rng(0)
    for _ in range(50):
        action = rng.uniform(-1, 1, size=8)
        step_t, step_f = truncated.step(action), full.step(action)
        np.testing.assert_array_equal(step_t[0], step_f[0][:27])
        assert step_t[1:4] == step_f[1:4]


def test_env_errors_name_the_problem():
    with pytest.raises(ValueError, match="unknown environment id 'NoSuchEnv-v0'"):
        make_env("NoSuchEnv-v0")
    with pytest.raises(ValueError, match="'CartPole-v1' has a Discrete action space"):
        make_env("CartPole-v1")


def _linear_policy(obs_dim, act_dim, seed=0):
    weights = np.random.default_rng(seed).normal(scale=0.3, size=(obs_dim, act_dim))
    # an elementwise product and a per-row sum: bit-identical for a batch and a single row
    return lambda obs: np.tanh((np.asarray(obs)[:, :, None] * weights[None]).sum(axis=1))


@pytest.mark.parametrize("env_id", ["InvertedPendulum-v5", "Hopper-v5"])
def test_lockstep_evaluation_equals_sequential_episodes(env_id):
    envs = [make_env(env_id) for _ in range(4)]
    policy = _linear_policy(envs[0].observation_space.shape[0], envs[0].action_space.shape[0])
    seeds = episode_seeds(7, 3000, 4)
    result = evaluate(policy, envs, seeds)
    env = make_env(env_id)
    for seed, expected_return, expected_length in zip(
        seeds, result.returns, result.lengths, strict=True
    ):
        obs, _ = env.reset(seed=seed)
        total, length, done = 0.0, 0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(policy(obs[None])[0])
            total += float(reward)
            length += 1
            done = terminated or truncated
        assert total == expected_return
        assert length == expected_length
    assert result.successes is None


def test_episode_seeds_are_a_function_of_seed_and_step():
    assert episode_seeds(0, 5000, 3) == episode_seeds(0, 5000, 3)
    assert len(set(episode_seeds(0, 5000, 10) + episode_seeds(0, 6000, 10))) == 20
    assert set(episode_seeds(0, 5000, 10)).isdisjoint(episode_seeds(1, 5000, 10))


def test_summary_statistics():
    result = EvalResult(np.array([1.0, 2.0, 3.0, 4.0, 10.0]), np.array([5, 5, 5, 5, 5]), None)
    row = result.summary()
    assert row["eval_mean"] == 4.0
    assert row["eval_median"] == 3.0
    assert (row["eval_q25"], row["eval_q75"], row["eval_iqr"]) == (2.0, 4.0, 2.0)
    assert row["eval_std"] == pytest.approx(np.std([1, 2, 3, 4, 10]))
    assert np.isnan(row["eval_success_rate"])
    with_success = EvalResult(np.zeros(4), np.ones(4), np.array([1.0, 0.0, 1.0, 1.0]))
    assert with_success.summary()["eval_success_rate"] == 0.75
