"""The buffers as one-argument drop-ins for SB3's and SBX's SAC, and SB3's save/load."""

import numpy as np
import pytest
import sbx
import stable_baselines3 as sb3

from lcer import LCERReplayBuffer, NMERReplayBuffer
from lcer.termination import hopper, inverted_pendulum

BUFFERS = [
    ("lcer-rm", LCERReplayBuffer, {"variant": "rm", "n_clusters": 100}),
    ("lcer-cc", LCERReplayBuffer, {"variant": "cc", "n_clusters": 100}),
    ("nmer", NMERReplayBuffer, {}),
]
FRAMEWORKS = {"sb3": sb3.SAC, "sbx": sbx.SAC}


def _agent(framework, cls, kwargs, env="InvertedPendulum-v5", **extra):
    return FRAMEWORKS[framework](
        "MlpPolicy",
        env,
        learning_starts=200,
        batch_size=64,
        policy_kwargs={"net_arch": [64, 64]},
        replay_buffer_class=cls,
        replay_buffer_kwargs=dict(kwargs),
        seed=0,
        **extra,
    )


@pytest.mark.parametrize("framework", FRAMEWORKS)
@pytest.mark.parametrize("name,cls,kwargs", BUFFERS, ids=[b[0] for b in BUFFERS])
def test_learn_1000_steps_on_inverted_pendulum(framework, name, cls, kwargs):
    model = _agent(framework, cls, kwargs, gradient_steps=2)
    model.learn(1_000)
    buf = model.replay_buffer
    assert isinstance(buf, cls)
    assert buf.termination_fn is inverted_pendulum  # discovered from the agent's env
    assert buf.ready and buf.n_cluster_updates > 10
    assert model.num_timesteps == 1_000
    samples = buf.sample(512)
    assert np.isfinite(samples.observations.numpy()).all()
    action, _ = model.predict(np.zeros(4), deterministic=True)
    assert np.isfinite(action).all()


@pytest.mark.parametrize("name,cls,kwargs", BUFFERS, ids=[b[0] for b in BUFFERS])
def test_save_load_round_trip_through_sb3(tmp_path, name, cls, kwargs):
    model = _agent("sb3", cls, kwargs)
    model.learn(600)
    path = tmp_path / "buffer.pkl"
    model.save_replay_buffer(path)
    other = _agent("sb3", cls, kwargs)
    other.load_replay_buffer(path)
    loaded = other.replay_buffer
    assert type(loaded) is cls and loaded.n_stored == model.replay_buffer.n_stored
    a, b = model.replay_buffer.sample(256), loaded.sample(256)
    for x, y in zip(a[:5], b[:5], strict=True):
        np.testing.assert_array_equal(x.numpy(), y.numpy())
    # the loaded buffer keeps learning: adds, updates and samples like the original
    other.learn(300, reset_num_timesteps=False)
    assert loaded.n_stored > model.replay_buffer.n_stored


def test_sbx_load_replay_buffer(tmp_path):
    model = _agent("sbx", *BUFFERS[0][1:])
    model.learn(400)
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    other = _agent("sbx", *BUFFERS[0][1:])
    other.load_replay_buffer(tmp_path / "buffer.pkl")
    assert other.replay_buffer.ready and model.replay_buffer.ready
    np.testing.assert_array_equal(other.replay_buffer.labels, model.replay_buffer.labels)


def test_termination_discovered_for_hopper():
    model = _agent("sbx", LCERReplayBuffer, {"variant": "rm"}, env="Hopper-v5")
    assert model.replay_buffer.termination_fn is hopper


def test_env_without_known_termination_is_an_error():
    with pytest.raises(ValueError, match="termination_fn"):
        _agent("sb3", LCERReplayBuffer, {"variant": "rm"}, env="Pendulum-v1")
    # with an explicit function the same env works
    model = _agent(
        "sb3", LCERReplayBuffer, {"variant": "cc", "termination_fn": _never}, env="Pendulum-v1"
    )
    assert model.replay_buffer.termination_fn is _never


def _never(obs, action, next_obs):
    return np.zeros(len(obs), dtype=bool)


def test_vecnormalize_and_multiple_envs():
    """Synthetic samples pass through VecNormalize like SB3's own; two envs feed one buffer."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    env = VecNormalize(make_vec_env("InvertedPendulum-v5", n_envs=2, seed=0))
    model = _agent("sb3", LCERReplayBuffer, {"variant": "rm", "n_clusters": 50}, env=env)
    model.learn(600)
    buf = model.replay_buffer
    assert buf.n_envs == 2 and buf.ready and buf.n_stored == 600
    state = buf.rng.bit_generator.state
    raw = buf.sample(256)
    buf.rng.bit_generator.state = state  # the same synthetic transitions, normalized
    normed = buf.sample(256, env=env)
    np.testing.assert_allclose(
        normed.observations.numpy(), env.normalize_obs(raw.observations.numpy()), rtol=1e-5
    )
    np.testing.assert_allclose(
        normed.rewards.numpy(), env.normalize_reward(raw.rewards.numpy()), rtol=1e-5
    )
    np.testing.assert_array_equal(normed.dones.numpy(), raw.dones.numpy())
