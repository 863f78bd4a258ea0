"""HER + LCER / NMER: store-time relabeling, goal-consistent rewards, z-space with the goal."""

import pickle

import numpy as np
import pytest
from gymnasium import spaces

from lcer.buffers.her import HerLCERReplayBuffer, HerNMERReplayBuffer

OBS, GOAL, ACT = 4, 2, 2
SPACE = spaces.Dict(
    {
        "observation": spaces.Box(-np.inf, np.inf, (OBS,), np.float64),
        "achieved_goal": spaces.Box(-np.inf, np.inf, (GOAL,), np.float64),
        "desired_goal": spaces.Box(-np.inf, np.inf, (GOAL,), np.float64),
    }
)
ACTIONS = spaces.Box(-1.0, 1.0, (ACT,), np.float32)


def sparse_reward(achieved, desired, info):
    """FetchReach's rule: 0 within 0.5 of the goal, else -1 (module-level: picklable)."""
    return -(np.linalg.norm(achieved - desired, axis=-1) > 0.5).astype(np.float32)


def make(cls=HerLCERReplayBuffer, n_envs=1, buffer_size=2000, **kwargs):
    kwargs.setdefault("compute_reward", sparse_reward)
    kwargs.setdefault("seed", 0)
    kwargs.setdefault("defer_first_fit", False)  # inspect clusters right after play()
    if cls is HerLCERReplayBuffer:
        kwargs.setdefault("n_clusters", 8)
    return cls(buffer_size, SPACE, ACTIONS, device="cpu", n_envs=n_envs, **kwargs)


def play(buf, n_steps, episode_len=10, seed=0, stagger=3):
    """Random walks of the achieved goal; env i ends its episodes ``i * stagger`` steps later."""
    rng = np.random.default_rng(seed)
    n = buf.agent_n_envs
    goal = rng.normal(size=(n, GOAL))
    ag = rng.normal(size=(n, GOAL))
    t_env = np.arange(n) * stagger
    for _ in range(n_steps):
        obs = {"observation": np.c_[ag, ag * 2], "achieved_goal": ag.copy(), "desired_goal": goal}
        action = rng.uniform(-1, 1, size=(n, ACT)).astype(np.float32)
        ag = ag + 0.3 * action
        nxt = {"observation": np.c_[ag, ag * 2], "achieved_goal": ag.copy(), "desired_goal": goal}
        reward = sparse_reward(ag, goal, None)
        t_env += 1
        done = t_env % episode_len == 0
        infos = [{"TimeLimit.truncated": bool(d)} for d in done]
        buf.add(obs, nxt, action, reward, done, infos)
        goal = np.where(done[:, None], rng.normal(size=(n, GOAL)), goal)


def stored(buf):
    n = buf.n_stored
    obs = buf.observations[:n, 0]
    nxt = buf.next_observations[:n, 0]
    return obs, nxt, buf.rewards[:n, 0], buf.actions[:n, 0]


@pytest.mark.parametrize("k", [0, 1, 4])
def test_her_ratio_matches_n_sampled_goal(k):
    buf = make(n_sampled_goal=k)
    play(buf, 200)
    assert buf.n_stored == 200 * (k + 1)
    assert buf.n_relabeled == 200 * k
    assert buf.n_relabeled / buf.n_stored == pytest.approx(k / (k + 1))


def test_stored_rewards_are_compute_reward_of_the_stored_goals():
    buf = make()
    play(buf, 300)
    obs, nxt, rewards, _ = stored(buf)
    layout = buf.goal_layout
    np.testing.assert_array_equal(
        rewards, sparse_reward(nxt[:, layout.achieved], obs[:, layout.desired], None)
    )
    # relabeling makes successes: the originals almost never reach a random goal
    relabeled = rewards.reshape(-1, 50)  # episodes of 10 steps: 10 originals + 40 relabeled
    assert (relabeled[:, 10:] == 0).mean() > 5 * (relabeled[:, :10] == 0).mean()
    np.testing.assert_array_equal(obs[:, layout.desired], nxt[:, layout.desired])


def test_future_goals_come_from_later_in_the_same_episode():
    buf = make(n_envs=2, n_sampled_goal=4)
    play(buf, 100, episode_len=10, stagger=3)
    obs, nxt, _, _ = stored(buf)
    layout = buf.goal_layout
    dones = buf.dones[: buf.n_stored, 0]
    # each stored block: an episode's L originals (the last one done), then its 4L relabeled
    start, blocks = 0, 0
    while start < buf.n_stored:
        length = int(np.argmax(dones[start:] == 1)) + 1
        original = slice(start, start + length)
        relabeled = slice(start + length, start + 5 * length)
        achieved_later = nxt[original, layout.achieved]
        goals = obs[relabeled, layout.desired].reshape(length, 4, GOAL)
        for t in range(length):
            for goal in goals[t]:
                assert any(np.array_equal(goal, a) for a in achieved_later[t:])
        np.testing.assert_array_equal(
            obs[relabeled, : layout.desired.start],
            np.repeat(obs[original, : layout.desired.start], 4, axis=0),
        )
        start, blocks = start + 5 * length, blocks + 1
    assert blocks == 20  # env 0: 10 episodes of 10 steps; env 1: one of 7, then 9 of 10


def test_z_space_is_observation_goal_action():
    buf = make()
    play(buf, 100)
    obs, _, _, actions = stored(buf)
    slots = np.arange(buf.n_stored)
    layout = buf.goal_layout
    expected = np.c_[obs[:, :OBS], obs[:, layout.desired], actions]
    np.testing.assert_array_equal(buf.raw_z(slots), expected)
    assert buf.z_dim == OBS + GOAL + ACT


@pytest.mark.parametrize(
    "cls,kwargs",
    [
        (HerLCERReplayBuffer, {"variant": "rm"}),
        (HerLCERReplayBuffer, {"variant": "cc"}),
        (HerNMERReplayBuffer, {"n_neighbors": 5}),
    ],
    ids=["rm", "cc", "nmer"],
)
def test_synthetic_samples_are_goal_consistent(cls, kwargs):
    buf = make(cls, n_envs=2, **kwargs)
    play(buf, 400)
    assert buf.ready
    batch = buf.sample(4096)
    obs = {k: v.numpy() for k, v in batch.observations.items()}
    nxt = {k: v.numpy() for k, v in batch.next_observations.items()}
    assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
    np.testing.assert_array_equal(
        batch.rewards.numpy().ravel(),
        sparse_reward(nxt["achieved_goal"], obs["desired_goal"], None),
    )
    np.testing.assert_array_equal(obs["desired_goal"], nxt["desired_goal"])
    assert batch.dones.sum() == 0  # these tasks only truncate
    flat = np.c_[obs["observation"], obs["achieved_goal"], obs["desired_goal"]]
    stored_obs = stored(buf)[0]
    synthetic = ~(flat[:, None, :] == stored_obs[None]).all(axis=2).any(axis=1)
    assert synthetic.mean() > 0.75  # interpolated, not stored rows
    assert 0 < (batch.rewards == 0).float().mean() < 1


def test_unfinished_episodes_are_flushed_as_truncated():
    buf = make(n_sampled_goal=2)
    play(buf, 15)  # one episode of 10 and 5 staged steps
    assert buf.n_stored == 30
    buf.flush_episodes()
    assert buf.n_stored == 45
    assert buf.timeouts[44, 0] == 1 and buf.dones[44, 0] == 1


def test_pickle_round_trip_keeps_sampling():
    buf = make(variant="rm")
    play(buf, 200)
    clone = pickle.loads(pickle.dumps(buf))
    np.testing.assert_array_equal(clone.labels, buf.labels)
    a, b = buf.sample(64), clone.sample(64)
    np.testing.assert_array_equal(a.rewards.numpy(), b.rewards.numpy())


def test_env_reward_through_a_gymnasium_robotics_task():
    pytest.importorskip("gymnasium_robotics")
    from lcer.envs import make_env

    env = make_env("FetchReach-v4")
    buf = HerLCERReplayBuffer(
        5000,
        env.observation_space,
        env.action_space,
        device="cpu",
        env="FetchReach-v4",
        n_clusters=10,
        seed=0,
    )
    obs, _ = env.reset(seed=0)
    for _ in range(100):
        action = env.action_space.sample()
        nxt, reward, terminated, truncated, _info = env.step(action)
        buf.add(
            obs,
            nxt,
            action[None],
            np.array([reward]),
            np.array([terminated or truncated]),
            [{"TimeLimit.truncated": truncated}],
        )
        obs = nxt if not (terminated or truncated) else env.reset()[0]
    batch = buf.sample(1000)
    expected = env.unwrapped.compute_reward(
        batch.next_observations["achieved_goal"].numpy(),
        batch.observations["desired_goal"].numpy(),
        None,
    )
    np.testing.assert_array_equal(batch.rewards.numpy().ravel(), expected)
    clone = pickle.loads(pickle.dumps(buf))  # the private reward env is rebuilt on use
    assert clone.sample(10).rewards.shape == (10, 1)


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="Dict space with exactly the keys"):
        HerLCERReplayBuffer(100, ACTIONS, ACTIONS, compute_reward=sparse_reward)
    with pytest.raises(ValueError, match="needs the task's compute_reward"):
        HerLCERReplayBuffer(100, SPACE, ACTIONS)
    with pytest.raises(ValueError, match="goal_selection_strategy"):
        make(goal_selection_strategy="past")
    with pytest.raises(ValueError, match="n_sampled_goal"):
        make(n_sampled_goal=-1)


@pytest.mark.parametrize("variant", ["rm", "cc"])
def test_wrap_around_keeps_rewards_and_samples_consistent(variant):
    buf = make(buffer_size=330, variant=variant)  # 200 steps x 5 stored rows wrap three times
    play(buf, 200)
    assert buf.full and buf.n_stored == 330
    obs, nxt, rewards, _ = stored(buf)
    layout = buf.goal_layout
    np.testing.assert_array_equal(
        rewards, sparse_reward(nxt[:, layout.achieved], obs[:, layout.desired], None)
    )
    batch = buf.sample(2048)
    np.testing.assert_array_equal(
        batch.rewards.numpy().ravel(),
        sparse_reward(
            batch.next_observations["achieved_goal"].numpy(),
            batch.observations["desired_goal"].numpy(),
            None,
        ),
    )
    if variant == "rm":
        assert (buf.labels[:330] >= 0).all()


def test_same_seed_same_samples():
    a, b = make(seed=3), make(seed=3)
    play(a, 150)
    play(b, 150)
    x, y = a.sample(256), b.sample(256)
    for key in x.observations:
        np.testing.assert_array_equal(x.observations[key].numpy(), y.observations[key].numpy())
    np.testing.assert_array_equal(x.actions.numpy(), y.actions.numpy())
    other = make(seed=4)
    play(other, 150)
    assert not np.array_equal(other.sample(256).actions.numpy(), x.actions.numpy())
