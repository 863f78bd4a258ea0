"""The seeded random-policy streams that the compute-time suite and the benchmarks time."""

import gymnasium as gym
import numpy as np
import pytest

from lcer.envs import make_env
from lcer.experiments.streams import episode_length, random_stream


def test_stream_replays_the_env_exactly():
    stream = random_stream("InvertedPendulum-v5", 120, seed=3)
    env = gym.make("InvertedPendulum-v5")
    env.action_space.seed(3)
    obs, _ = env.reset(seed=3)
    for t in range(120):
        action = env.action_space.sample()
        assert np.array_equal(stream["obs"][t], obs)
        assert np.array_equal(stream["actions"][t], action)
        nxt, reward, terminated, truncated, _ = env.step(action)
        assert np.array_equal(stream["next_obs"][t], nxt)
        assert stream["rewards"][t] == reward
        assert stream["dones"][t] == (terminated or truncated)
        obs = env.reset()[0] if terminated or truncated else nxt
    assert stream["dones"].sum() > 5  # a random policy drops the pole within a few steps
    alive = ~stream["dones"][:-1]
    assert np.array_equal(stream["next_obs"][:-1][alive], stream["obs"][1:][alive])


def test_goal_stream_is_observation_then_desired_goal():
    stream = random_stream("FetchReach-v4", 60, seed=0)
    env = make_env("FetchReach-v4")
    obs, _ = env.reset(seed=0)
    assert stream["obs"].shape == (60, 10 + 3)
    assert np.array_equal(
        stream["obs"][0], np.concatenate([obs["observation"], obs["desired_goal"]])
    )
    assert stream["dones"].sum() == 1 and stream["truncated"][49]  # 50-step episodes
    assert episode_length("FetchReach-v4") == 50


def test_bad_stream_arguments_are_named():
    with pytest.raises(ValueError, match="steps"):
        random_stream("InvertedPendulum-v5", 0)
    with pytest.raises(ValueError, match="InvertedPendulm"):
        random_stream("InvertedPendulm-v5", 10)
