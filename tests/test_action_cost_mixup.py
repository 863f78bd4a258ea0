"""``mixup_reward = "action-cost"``: mixup of rewards without the task's control cost.

A reward ``r = f(s) - w |a|^2`` with ``f`` linear is what the mixed transition would really
earn only if its control cost is paid for its own mixed action: that is what the option
gives, to float precision; the thesis' faithful mixing overstates the cost (it is convex).
"""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from lcer import LCERReplayBuffer, NMERReplayBuffer
from lcer.buffers.her import HerLCERReplayBuffer
from lcer.config import resolve_config
from lcer.envs import control_cost_weight, make_env
from lcer.training import buffer_arguments, check_runnable

W, N, OBS, ACT = 0.5, 600, 3, 2
OBS_SPACE = spaces.Box(-np.inf, np.inf, (OBS,), np.float32)
ACT_SPACE = spaces.Box(-1.0, 1.0, (ACT,), np.float32)


def never(obs, action, next_obs):
    return np.zeros(len(obs), dtype=bool)


def task_reward(obs, actions):
    """``f(s) - w |a|^2`` with a linear ``f``, computed in float64."""
    obs, actions = np.asarray(obs, np.float64), np.asarray(actions, np.float64)
    return 2.0 * obs[:, 0] - obs[:, 1] - W * np.sum(actions**2, axis=1)


def _buffer(kind, weight):
    common = {"termination_fn": never, "seed": 3, "defer_first_fit": False}
    common["action_cost_weight"] = weight
    if kind == "nmer":
        return NMERReplayBuffer(N, OBS_SPACE, ACT_SPACE, "cpu", n_neighbors=5, **common)
    extra = {"alpha": 0.0} if kind == "cc" else {}  # the exact cluster mean as partner
    return LCERReplayBuffer(
        N, OBS_SPACE, ACT_SPACE, "cpu", variant=kind, n_clusters=8, **extra, **common
    )


def _filled(kind, weight, steps=N):
    rng = np.random.default_rng(0)
    buffer = _buffer(kind, weight)
    for t in range(steps):
        obs = rng.normal(size=(1, OBS)).astype(np.float32)
        action = rng.uniform(-1, 1, size=(1, ACT)).astype(np.float32)
        reward = task_reward(obs, action).astype(np.float32)
        done = np.array([(t + 1) % 50 == 0])
        buffer.add(obs, obs + 0.1, action, reward, done, [{}])
    return buffer


@pytest.mark.parametrize("kind", ["rm", "cc", "nmer"])
def test_the_synthetic_reward_is_what_the_mixed_transition_earns(kind):
    buffer = _filled(kind, W)
    assert buffer.ready
    batch = buffer.sample(4096)
    obs, actions = batch.observations.numpy(), batch.actions.numpy()
    rewards = batch.rewards.numpy()[:, 0]
    np.testing.assert_allclose(rewards, task_reward(obs, actions), atol=2e-5)

    faithful = _filled(kind, 0.0).sample(4096)  # the same seed: the same slots and lambdas
    np.testing.assert_array_equal(faithful.observations.numpy(), obs)
    np.testing.assert_array_equal(faithful.actions.numpy(), actions)
    gap = rewards - faithful.rewards.numpy()[:, 0]  # the control cost mixup overstates
    assert gap.min() > -2e-5 and gap.mean() > 1e-3  # NMER's near neighbours: the smallest
    assert np.abs(faithful.rewards.numpy()[:, 0] - task_reward(obs, actions)).max() > 0.02


def test_uniform_samples_before_the_first_fit_keep_their_stored_rewards():
    buffer = _filled("rm", W, steps=5)  # fewer than n_clusters: no fit yet
    assert not buffer.ready
    stored = set(buffer.rewards[:5, 0].tolist())
    assert set(buffer.sample(64).rewards.numpy()[:, 0].tolist()) <= stored


@pytest.mark.parametrize("env_id", ["Hopper-v5", "AntTruncated-v5"])
def test_the_weight_is_the_tasks_own_control_cost(env_id):
    weight = control_cost_weight(env_id)
    env = make_env(env_id)
    env.reset(seed=0)
    try:
        for _ in range(5):
            action = env.action_space.sample()
            *_, info = env.step(action)
            cost = weight * np.sum(np.square(action))
            assert info["reward_ctrl"] == pytest.approx(-cost, rel=1e-12, abs=1e-15)
    finally:
        env.close()


def test_a_run_passes_the_weight_to_its_buffer_and_bad_combinations_are_named():
    config = resolve_config("Hopper-v5", "lcer-rm", {"mixup_reward": "action-cost"})
    check_runnable(config)
    env = gym.make("Hopper-v5")
    _, kwargs = buffer_arguments(config, env)
    env.close()
    assert kwargs["action_cost_weight"] == pytest.approx(1e-3)
    assert (
        "action_cost_weight"
        not in buffer_arguments(resolve_config("Hopper-v5", "lcer-rm"), gym.make("Hopper-v5"))[1]
    )

    ip = resolve_config("InvertedPendulum-v5", "nmer", {"mixup_reward": "action-cost"})
    with pytest.raises(ValueError, match="'InvertedPendulum-v5' has no control cost"):
        check_runnable(ip)
    with pytest.raises(ValueError, match=r"applies to the mixup agents without HER.*'sac-utd20'"):
        resolve_config("Hopper-v5", "sac-utd20", {"mixup_reward": "action-cost"})
    with pytest.raises(ValueError, match="'her-lcer-rm'"):
        resolve_config("FetchReach-v4", "her-lcer-rm", {"mixup_reward": "action-cost"})
    with pytest.raises(ValueError, match="mixup_reward must be one of"):
        resolve_config("Hopper-v5", "lcer-rm", {"mixup_reward": "linear"})


def test_buffers_refuse_a_bad_weight_and_her_buffers_refuse_any():
    with pytest.raises(ValueError, match="action_cost_weight must be a finite number >= 0"):
        _buffer("rm", -1.0)
    with pytest.raises(ValueError, match="action_cost_weight must be a finite number >= 0"):
        _buffer("rm", float("nan"))
    goal_space = spaces.Dict(
        {
            "observation": spaces.Box(-np.inf, np.inf, (4,), np.float32),
            "achieved_goal": spaces.Box(-np.inf, np.inf, (3,), np.float32),
            "desired_goal": spaces.Box(-np.inf, np.inf, (3,), np.float32),
        }
    )
    with pytest.raises(ValueError, match="HerLCERReplayBuffer takes none"):
        HerLCERReplayBuffer(
            100, goal_space, ACT_SPACE, "cpu", env="FetchReach-v4", action_cost_weight=0.1
        )
