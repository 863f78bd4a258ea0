"""MBPO: the dynamics ensemble, rollouts, the real/virtual mix, the rollout schedule."""

import pickle

import numpy as np
import pytest
from gymnasium import spaces

from lcer.buffers.mbpo import MBPOReplayBuffer, RolloutSchedule
from lcer.mbpo.dynamics import GaussianEnsemble

A = np.array([[0.9, 0.1, 0.0], [0.0, 0.8, 0.2], [0.1, 0.0, 0.95]])
B = np.array([[0.5], [0.0], [-0.3]])
C = np.array([1.0, -1.0, 0.5])


def linear_data(n, seed):
    rng = np.random.default_rng(seed)
    s = rng.normal(size=(n, 3))
    a = rng.uniform(-1, 1, size=(n, 1))
    return s, a, s @ A.T + a @ B.T, s @ C


def test_ensemble_fits_a_linear_system():
    model = GaussianEnsemble(3, 1, members=4, n_elites=3, hidden=(64, 64), seed=0)
    result = model.fit(*linear_data(2000, 0), max_epochs=60)
    s, a, s2, r = linear_data(500, 1)
    pred_s2, pred_r = model.mean_prediction(s, a)
    delta = np.abs(s2 - s).mean()
    assert np.abs(pred_s2 - s2).mean() < 0.03 * delta  # Δs within 3% of its own size
    assert np.abs(pred_r - r).mean() < 0.03 * np.abs(r).mean()
    assert result.validation_mse < 1e-3 and result.samples == 2000
    assert sorted(model.elites.tolist()) == sorted(set(model.elites.tolist()))
    assert len(model.elites) == 3
    sampled, _ = model.sample(s, a)  # a Gaussian draw around the mean, not far from it
    assert np.abs(sampled - s2).mean() < 0.2 * delta


def beyond_one(obs, actions, next_obs):
    return next_obs[:, 0] > 1.0


def buffer(real=100, **kwargs):
    obs_space = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
    act_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
    defaults = dict(
        termination_fn=beyond_one,
        seed=0,
        ensemble_kwargs=dict(members=2, n_elites=1, hidden=(8,)),
    )
    buf = MBPOReplayBuffer(1000, obs_space, act_space, device="cpu", **{**defaults, **kwargs})
    rng = np.random.default_rng(0)
    for _ in range(real):
        obs = rng.uniform(0, 0.2, size=(1, 2)).astype(np.float32)
        buf.add(obs, obs, np.zeros((1, 1)), np.zeros(1), np.array([False]), [{}])
    return buf


class StepModel:
    """A stand-in dynamics model: s' = s + 0.5 in every coordinate, reward 1."""

    def sample(self, obs, actions):
        return obs + 0.5, np.ones(len(obs), dtype=np.float32)


def test_rollouts_stop_at_terminal_states():
    buf = buffer(rollout_samples=300, model_train_freq=250, epoch_length=1000)
    buf.ensemble = StepModel()
    buf.pool = buf.pool.resized(buf.pool_capacity(5))
    added = buf.rollout(lambda o: np.zeros((len(o), 1)), length=5)
    # step 1: s in [0, 0.2] -> [0.5, 0.7], alive; step 2: -> [1.0, 1.2], terminal; no step 3
    pool = buf.pool.newest(buf.pool.size)
    done = pool["done"].ravel().astype(bool)
    assert added == buf.pool.size == 2 * 300
    assert np.array_equal(done, pool["next_obs"][:, 0] > 1.0)
    assert done.sum() == 300 and not np.any(pool["obs"][:, 0] > 1.0)
    assert np.all(pool["reward"] == 1.0)


def test_batches_mix_real_and_virtual_at_the_configured_ratio():
    buf = buffer(real=100, rollout_samples=100, real_ratio=0.05)
    batch = buf.sample(200)
    assert float(batch.rewards.sum()) == 0.0  # no pool yet: all real
    buf.pool = buf.pool.resized(5000)
    n = 3000
    buf.pool.add(
        {
            "obs": np.ones((n, 2)),
            "action": np.zeros((n, 1)),
            "reward": np.ones(n),
            "next_obs": np.ones((n, 2)),
            "done": np.zeros(n),
        }
    )
    batch = buf.sample(1000)
    assert batch.rewards.shape == (1000, 1)
    assert int((batch.rewards == 0).sum()) == 50  # real rewards are 0, virtual ones 1


def test_the_pool_keeps_the_newest_rollouts_and_is_not_pickled():
    buf = buffer()
    buf.pool = buf.pool.resized(10)
    for start in range(0, 25, 5):
        block = np.arange(start, start + 5, dtype=np.float32)
        buf.pool.add(
            {
                "obs": np.c_[block, block],
                "action": np.zeros((5, 1)),
                "reward": block,
                "next_obs": np.c_[block, block],
                "done": np.zeros(5),
            }
        )
    assert buf.pool.size == 10
    assert sorted(buf.pool.arrays["reward"].ravel().tolist()) == list(range(15, 25))
    small = buf.pool.resized(4)
    assert small.newest(4)["reward"].ravel().tolist() == [21, 22, 23, 24]
    clone = pickle.loads(pickle.dumps(buf))
    assert clone.pool.size == 0 and clone.pool.capacity == 0 and clone.size() == buf.size()
    assert buf.pool.size == 10  # pickling leaves the live buffer alone


def test_rollout_length_schedule():
    hopper = RolloutSchedule(20, 100, 1, 15)
    assert [hopper.length(e) for e in (0, 20, 60, 100, 500)] == [1, 1, 8, 15, 15]
    assert RolloutSchedule(0, 1, 3, 3).length(0) == 3
    assert RolloutSchedule(1, 15, 1, 1).length(7) == 1


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="real_ratio"):
        buffer(real_ratio=0)
    with pytest.raises(ValueError, match="rollout_samples"):
        buffer(rollout_samples=0)
    with pytest.raises(ValueError, match="n_elites"):
        GaussianEnsemble(2, 1, members=2, n_elites=3)
    with pytest.raises(ValueError, match="at least 2 transitions"):
        GaussianEnsemble(2, 1).fit(
            np.zeros((1, 2)), np.zeros((1, 1)), np.zeros((1, 2)), np.zeros(1)
        )


def test_rollouts_use_the_buffers_action_scale():
    """SB3 stores actions rescaled to [-1, 1]; InvertedPendulum's bounds are [-3, 3]. The
    model is fitted on stored actions, so rollouts must feed it (and store) the same scale."""
    import gymnasium as gym
    from sbx import SAC

    from lcer.mbpo.callback import MBPOCallback

    env = gym.make("InvertedPendulum-v5")
    assert float(env.action_space.high[0]) == 3.0
    model = SAC(
        "MlpPolicy",
        env,
        learning_starts=150,
        gradient_steps=1,
        policy_kwargs=dict(net_arch=[16]),
        replay_buffer_class=MBPOReplayBuffer,
        replay_buffer_kwargs=dict(
            rollout_samples=2000,
            model_train_freq=100,
            termination_fn="InvertedPendulum-v5",
            ensemble_kwargs=dict(members=2, n_elites=1, hidden=(16,)),
        ),
        seed=0,
    )
    callback = MBPOCallback(start_after=150)
    model.learn(200, callback=callback)
    buf = model.replay_buffer
    assert buf.fits and buf.pool.size > 0
    stored = np.abs(buf.actions[: buf.pos]).max()
    virtual = np.abs(buf.pool.newest(buf.pool.size)["action"])
    assert stored <= 1.0 and virtual.max() <= 1.0
    assert virtual.mean() > 0.2  # a spread of actions, not clipped to a sliver
    obs = buf.observations[:5, 0]
    scaled = callback.rollout_policy(obs)
    assert np.all(np.abs(scaled) <= 1.0) and scaled.shape == (5, 1)
