"""Non-finite input never enters a buffer, and synthesis never makes non-finite values.

The property tests generate random shapes, env counts, capacities below and above
``n_clusters`` (wrap-around included), data scales up to 1e30, constant and all-identical
data, and NaN / inf at random steps, fields and envs; hypothesis runs ``MAX_EXAMPLES``
cases per property and buffer kind: 11 of them, 440 generated cases.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from stable_baselines3.common.vec_env import DummyVecEnv

from lcer.buffers.finite import FiniteReplayBuffer
from lcer.buffers.her import HerLCERReplayBuffer, HerNMERReplayBuffer
from lcer.buffers.lcer import LCERReplayBuffer
from lcer.buffers.mbpo import HerMBPOReplayBuffer, MBPOReplayBuffer, VirtualPool
from lcer.buffers.nmer import NMERReplayBuffer
from lcer.buffers.per import PrioritizedReplayBuffer
from lcer.buffers.shuffled import ShuffledHerReplayBuffer

MAX_EXAMPLES = 40
FIELDS = ("obs", "next_obs", "action", "reward")
BAD_VALUES = (np.nan, np.inf, -np.inf)


def never(obs, action, next_obs):
    return np.zeros(len(obs), dtype=bool)


def goal_reward(achieved, desired, info):
    return -(np.linalg.norm(achieved - desired, axis=-1) > 0.1).astype(np.float32)


class ToyGoalEnv(gym.Env):
    """A goal task with the gymnasium-robotics interface, for SB3's HerReplayBuffer."""

    observation_space = spaces.Dict(
        {
            "observation": spaces.Box(-10, 10, (4,), np.float64),
            "achieved_goal": spaces.Box(-10, 10, (2,), np.float64),
            "desired_goal": spaces.Box(-10, 10, (2,), np.float64),
        }
    )
    action_space = spaces.Box(-1, 1, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        obs = self.observation_space.sample()
        return obs, 0.0, False, False, {}

    def compute_reward(self, achieved, desired, info):
        return goal_reward(achieved, desired, info)


FLAT_KINDS = {
    "uniform": lambda cap, o, a, n, k, p: FiniteReplayBuffer(cap, o, a, "cpu", n, nonfinite=p),
    "lcer-rm": lambda cap, o, a, n, k, p: LCERReplayBuffer(
        cap, o, a, "cpu", n, variant="rm", n_clusters=k, **_mixup(p)
    ),
    "lcer-cc": lambda cap, o, a, n, k, p: LCERReplayBuffer(
        cap, o, a, "cpu", n, variant="cc", n_clusters=k, **_mixup(p)
    ),
    "nmer": lambda cap, o, a, n, k, p: NMERReplayBuffer(
        cap, o, a, "cpu", n, n_neighbors=max(1, k // 2), **_mixup(p)
    ),
    "per": lambda cap, o, a, n, k, p: PrioritizedReplayBuffer(
        cap, o, a, "cpu", n, seed=0, nonfinite=p
    ),
    "mbpo": lambda cap, o, a, n, k, p: MBPOReplayBuffer(
        cap, o, a, "cpu", n, termination_fn=never, seed=0, rollout_samples=10, nonfinite=p
    ),
}


def _mixup(policy: str) -> dict:
    return {"termination_fn": never, "seed": 0, "defer_first_fit": False, "nonfinite": policy}


def spaces_for(obs_dim: int, act_dim: int) -> tuple[spaces.Box, spaces.Box]:
    return (
        spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32),
        spaces.Box(-1.0, 1.0, (act_dim,), np.float32),
    )


def step_data(rng, n_envs, obs_dim, act_dim, scale, constant, identical):
    """One env step of data: scaled normals, some columns constant, or all rows identical."""
    if identical:
        obs = np.full((n_envs, obs_dim), scale, np.float32)
        act = np.full((n_envs, act_dim), 0.5, np.float32)
        return obs, obs.copy(), act, np.full(n_envs, scale, np.float32)
    obs = (rng.normal(size=(n_envs, obs_dim)) * scale).astype(np.float32)
    obs[:, constant[:obs_dim]] = 3.0
    next_obs = (obs + rng.normal(size=obs.shape) * scale).astype(np.float32)
    act = rng.uniform(-1, 1, size=(n_envs, act_dim)).astype(np.float32)
    reward = (rng.normal(size=n_envs) * scale).astype(np.float32)
    return obs, next_obs, act, reward


def poison(data, field: str, env: int, value: float):
    obs, next_obs, act, reward = (np.array(part, copy=True) for part in data)
    target = {"obs": obs, "next_obs": next_obs, "action": act, "reward": reward}[field]
    if target.ndim == 1:
        target[env] = value
    else:
        target[env, target.shape[1] // 2] = value
    return obs, next_obs, act, reward


def all_finite(samples) -> bool:
    parts = []
    for value in samples:
        if value is None:
            continue
        parts += list(value.values()) if isinstance(value, dict) else [value]
    return all(np.isfinite(np.asarray(part)).all() for part in parts)


def model_state_finite(buf) -> bool:
    """Everything the buffer has learned from its data: z-score, clusters, neighbours."""
    arrays = []
    if hasattr(buf, "zscore"):
        arrays += [buf.zscore.mean, buf.zscore.m2]
    model = getattr(buf, "model", None)
    for name in ("centers", "mean", "m2", "mean32", "noise_scale"):
        value = getattr(model, name, None)
        if isinstance(value, np.ndarray):
            arrays.append(value)
    kmeans = getattr(model, "kmeans", None)
    if getattr(kmeans, "centers", None) is not None:
        arrays.append(kmeans.centers)
    return all(np.isfinite(a).all() for a in arrays)


streams = st.fixed_dictionaries(
    {
        "obs_dim": st.integers(1, 5),
        "act_dim": st.integers(1, 3),
        "n_envs": st.integers(1, 3),
        "capacity": st.integers(3, 40),
        "n_clusters": st.integers(1, 12),
        "steps": st.integers(1, 90),
        "episode_len": st.integers(1, 15),
        "scale": st.sampled_from([1.0, 1e-3, 1e30]),
        "constant": st.lists(st.booleans(), min_size=5, max_size=5),
        "identical": st.booleans(),
        "bad": st.lists(
            st.tuples(
                st.integers(0, 89),
                st.sampled_from(FIELDS),
                st.integers(0, 2),
                st.sampled_from(BAD_VALUES),
            ),
            max_size=6,
        ),
        "seed": st.integers(0, 2**16),
    }
)


def play(buf, case, kind_n_envs=None):
    """Stream ``case`` into ``buf``; returns the steps that carried a bad value."""
    rng = np.random.default_rng(case["seed"])
    n_envs = kind_n_envs or case["n_envs"]
    constant = np.array(case["constant"])
    bad_steps = {}
    for step, field, env, value in case["bad"]:
        if step < case["steps"]:
            bad_steps.setdefault(step, []).append((field, env % n_envs, value))
    for t in range(case["steps"]):
        data = step_data(
            rng,
            n_envs,
            case["obs_dim"],
            case["act_dim"],
            case["scale"],
            constant,
            case["identical"],
        )
        for field, env, value in bad_steps.get(t, []):
            data = poison(data, field, env, value)
        done = np.zeros(n_envs, dtype=bool)
        done[0] = (t + 1) % case["episode_len"] == 0
        buf.add(*data, done, [{} for _ in range(n_envs)])
    return bad_steps


@pytest.mark.parametrize("kind", ["lcer-rm", "lcer-cc", "nmer", "per", "mbpo"])
@settings(max_examples=MAX_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=streams)
def test_skip_keeps_every_learned_statistic_and_every_sample_finite(kind, case):
    obs_space, act_space = spaces_for(case["obs_dim"], case["act_dim"])
    buf = FLAT_KINDS[kind](
        case["capacity"], obs_space, act_space, case["n_envs"], case["n_clusters"], "skip"
    )
    bad_steps = play(buf, case)
    good_steps = case["steps"] - len(bad_steps)
    assert buf.n_nonfinite_skipped == len(bad_steps) * case["n_envs"]
    rows = buf.buffer_size  # SB3 splits the capacity over the envs
    assert buf.pos == good_steps % rows
    assert buf.full == (good_steps >= rows)
    stored = min(good_steps, rows) * case["n_envs"]
    if hasattr(buf, "cluster_update") and stored:
        buf.cluster_update()
    assert model_state_finite(buf)
    if stored:
        assert all_finite(buf.sample(64))


@pytest.mark.parametrize("kind", ["lcer-rm", "lcer-cc", "nmer", "uniform"])
@settings(max_examples=MAX_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=streams)
def test_raise_names_the_field_and_env_and_stores_nothing(kind, case):
    obs_space, act_space = spaces_for(case["obs_dim"], case["act_dim"])
    buf = FLAT_KINDS[kind](
        case["capacity"], obs_space, act_space, case["n_envs"], case["n_clusters"], "raise"
    )
    first_bad = min((b for b in case["bad"] if b[0] < case["steps"]), default=None)
    clean = {**case, "steps": first_bad[0] if first_bad else case["steps"], "bad": []}
    play(buf, clean)
    if first_bad is None:
        return
    before = (buf.pos, buf.full, buf.observations.copy(), getattr(buf, "zscore", None))
    count = getattr(getattr(buf, "zscore", None), "count", None)
    _step, field, env, value = first_bad
    rng = np.random.default_rng(0)
    data = step_data(
        rng, case["n_envs"], case["obs_dim"], case["act_dim"], 1.0, np.zeros(5, bool), False
    )
    data = poison(data, field, env % case["n_envs"], value)
    with pytest.raises(ValueError, match=f"{field} of env {env % case['n_envs']}"):
        buf.add(*data, np.zeros(case["n_envs"], bool), [{}] * case["n_envs"])
    assert (buf.pos, buf.full) == before[:2]
    np.testing.assert_array_equal(buf.observations, before[2])
    if count is not None:
        assert buf.zscore.count == count


@pytest.mark.parametrize("variant", ["rm", "cc"])
@settings(max_examples=MAX_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=streams)
def test_synthesis_never_makes_non_finite_values_from_finite_data(variant, case):
    """Constant columns (std 0), magnitudes of 1e30, one-member and empty clusters, an
    all-identical buffer: every synthetic transition stays finite."""
    case = {**case, "bad": []}
    obs_space, act_space = spaces_for(case["obs_dim"], case["act_dim"])
    buf = FLAT_KINDS[f"lcer-{variant}"](
        case["capacity"], obs_space, act_space, case["n_envs"], case["n_clusters"], "raise"
    )
    play(buf, case)
    buf.cluster_update()
    assert model_state_finite(buf)
    assert all_finite(buf.sample(128))


# ------------------------------------------------------------------ the other buffers
def _goal_step(rng, n_envs):
    obs = {
        "observation": rng.normal(size=(n_envs, 4)),
        "achieved_goal": rng.normal(size=(n_envs, 2)),
        "desired_goal": rng.normal(size=(n_envs, 2)),
    }
    return obs


def _her_buffer(name: str, policy: str, n_envs: int = 1):
    space, act = ToyGoalEnv.observation_space, ToyGoalEnv.action_space
    if name in ("her-lcer-rm", "her-lcer-cc"):
        return HerLCERReplayBuffer(
            500,
            space,
            act,
            "cpu",
            n_envs,
            compute_reward=goal_reward,
            variant=name[-2:],
            n_clusters=4,
            seed=0,
            defer_first_fit=False,
            nonfinite=policy,
        )
    if name == "her-nmer":
        return HerNMERReplayBuffer(
            500,
            space,
            act,
            "cpu",
            n_envs,
            compute_reward=goal_reward,
            n_neighbors=2,
            seed=0,
            defer_first_fit=False,
            nonfinite=policy,
        )
    vec = DummyVecEnv([ToyGoalEnv for _ in range(n_envs)])
    if name == "her":
        return ShuffledHerReplayBuffer(500, space, act, env=vec, n_envs=n_envs, nonfinite=policy)
    return HerMBPOReplayBuffer(
        500, space, act, env=vec, n_envs=n_envs, rollout_samples=10, seed=0, nonfinite=policy
    )


GOAL_KINDS = ["her-lcer-rm", "her-lcer-cc", "her-nmer", "her", "her-mbpo"]
SB3_LAYOUT = ("her", "her-mbpo")  # built on SB3's HerReplayBuffer: one row per step


def _play_goal_episodes(buf, n_envs, episodes=6, length=5, bad_at=None, bad_env=0, seed=0):
    """``episodes`` episodes of ``length`` steps; optionally NaN in env ``bad_env``'s
    achieved goal at the steps in ``bad_at`` (step indices over the whole stream)."""
    rng = np.random.default_rng(seed)
    obs = _goal_step(rng, n_envs)
    t = 0
    for _ in range(episodes):
        for i in range(length):
            next_obs = _goal_step(rng, n_envs)
            stored_next = {key: value.copy() for key, value in next_obs.items()}
            if bad_at and t in bad_at:  # this step only: the next one starts from next_obs
                stored_next["achieved_goal"][bad_env, 0] = np.nan
            done = np.full(n_envs, i == length - 1)
            infos = [{"TimeLimit.truncated": bool(d)} for d in done]
            action = rng.uniform(-1, 1, (n_envs, 2))
            buf.add(obs, stored_next, action, np.zeros(n_envs), done, infos)
            obs, t = next_obs, t + 1


@pytest.mark.parametrize("name", GOAL_KINDS)
def test_goal_buffers_raise_on_a_nan_goal_and_store_nothing(name):
    buf = _her_buffer(name, "raise")
    _play_goal_episodes(buf, 1, episodes=2)
    sb3_layout = name in SB3_LAYOUT
    stored = buf.size() if sb3_layout else buf.n_stored
    with pytest.raises(ValueError, match="next_obs of env 0"):
        _play_goal_episodes(buf, 1, episodes=1, bad_at={2})
    # SB3's layout writes steps 0 and 1 as they come; ours stages the episode until its end
    assert (buf.size() if sb3_layout else buf.n_stored) == stored + (2 if sb3_layout else 0)


@pytest.mark.parametrize("name", GOAL_KINDS)
@pytest.mark.parametrize("bad_at", [{2}, {4}, {0, 1, 2, 3, 4}])  # mid-episode, last, all
def test_goal_buffers_skip_a_bad_step_and_keep_the_episodes_apart(name, bad_at):
    """A dropped last step still ends its episode: the next episode starts fresh, and every
    sample stays finite."""
    buf = _her_buffer(name, "skip", n_envs=2)
    _play_goal_episodes(buf, 2, episodes=6, length=5, bad_at=bad_at, bad_env=1)
    # SB3's layout drops the whole step (both envs), ours only env 1's transition
    assert buf.n_nonfinite_skipped == len(bad_at) * (2 if name in SB3_LAYOUT else 1)
    if name in SB3_LAYOUT:  # episodes per env, never longer than 5
        assert buf.ep_length.max() <= 5
        assert all_finite(buf.sample(64))
        return
    # ours: env 1's episodes 1.. stay 5 steps long, episode 0 lost its bad steps
    per_copy = 1 + buf.n_sampled_goal
    assert buf.n_stored == per_copy * (2 * 6 * 5 - len(bad_at))
    buf.cluster_update()
    assert model_state_finite(buf)
    assert all_finite(buf.sample(64))


def test_a_diverged_model_never_enters_the_virtual_pool():
    pool = VirtualPool({"obs": 2, "reward": 1}, capacity=10)
    obs = np.array([[0.0, 1.0], [np.nan, 0.0], [2.0, np.inf], [3.0, 3.0]], np.float32)
    pool.add({"obs": obs, "reward": np.zeros(4, np.float32)})
    assert pool.size == 2 and pool.n_nonfinite == 2
    np.testing.assert_array_equal(pool.newest(2)["obs"], obs[[0, 3]])


def test_extend_drops_or_refuses_non_finite_rows():
    obs_space, act_space = spaces_for(2, 1)
    obs = np.arange(10, dtype=np.float32).reshape(5, 2)
    obs[3, 1] = np.nan
    args = (obs, obs + 1, np.zeros((5, 1), np.float32), np.zeros(5, np.float32))
    flags = (np.zeros(5, np.float32), np.zeros(5, np.float32))
    strict = LCERReplayBuffer(10, obs_space, act_space, "cpu", termination_fn=never)
    with pytest.raises(ValueError, match="obs of row 3"):
        strict.extend(*args, *flags)
    assert strict.n_stored == 0
    lenient = LCERReplayBuffer(
        10, obs_space, act_space, "cpu", termination_fn=never, nonfinite="skip"
    )
    lenient.extend(*args, *flags)
    assert lenient.n_stored == 4 and lenient.n_nonfinite_skipped == 1
    assert np.isfinite(lenient.observations[:4]).all()


@pytest.mark.parametrize("policy", ["ignore", "", None])
def test_an_unknown_policy_is_refused_by_name(policy):
    obs_space, act_space = spaces_for(2, 1)
    with pytest.raises(ValueError, match="nonfinite must be one of"):
        LCERReplayBuffer(10, obs_space, act_space, "cpu", termination_fn=never, nonfinite=policy)
    with pytest.raises(ValueError, match="nonfinite must be one of"):
        PrioritizedReplayBuffer(10, obs_space, act_space, "cpu", nonfinite=policy)


def test_the_nan_report_of_the_issue_no_longer_poisons_lcer_cc():
    """The issue's case: 600 transitions, one NaN observation; with "skip" none of 2 000
    LCER-CC samples (nor LCER-RM's) carries NaN."""
    obs_space, act_space = spaces_for(3, 2)
    for variant in ("cc", "rm"):
        buf = LCERReplayBuffer(
            1000,
            obs_space,
            act_space,
            "cpu",
            variant=variant,
            n_clusters=20,
            seed=0,
            termination_fn=never,
            defer_first_fit=False,
            nonfinite="skip",
        )
        rng = np.random.default_rng(0)
        for t in range(600):
            obs = rng.normal(size=(1, 3)).astype(np.float32)
            if t == 300:
                obs[0, 1] = np.nan
            buf.add(
                obs,
                obs + 0.1,
                rng.uniform(-1, 1, (1, 2)),
                np.ones(1),
                np.array([(t + 1) % 50 == 0]),
                [{}],
            )
        assert buf.n_nonfinite_skipped == 1 and buf.n_stored == 599
        assert all_finite(buf.sample(2000))


# ------------------------------------------------------------------ lcer train, end to end
class NaNEveryFiftySteps(gym.Wrapper):
    """InvertedPendulum whose observation is NaN at every 50th step of the process."""

    steps = 0

    def __init__(self, **kwargs):
        super().__init__(gym.make("InvertedPendulum-v5", **kwargs))

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        NaNEveryFiftySteps.steps += 1
        if NaNEveryFiftySteps.steps % 50 == 0:
            obs = np.full_like(obs, np.nan)
        return obs, reward, terminated, truncated, info


NAN_ENV = "lcer-tests/NaNPendulum-v0"


@pytest.fixture
def nan_env(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo logs the NaN actions to ./MUJOCO_LOG.TXT
    gym.register(NAN_ENV, entry_point=NaNEveryFiftySteps, max_episode_steps=1000)
    NaNEveryFiftySteps.steps = 0
    yield NAN_ENV
    gym.registry.pop(NAN_ENV, None)


@pytest.mark.parametrize("agent", ["sac", "lcer-rm"])
def test_lcer_train_counts_skipped_transitions_in_progress_csv(tmp_path, nan_env, agent):
    from lcer.cli import main
    from lcer.rundir import RunDirectory

    args = [
        "train", "--env", nan_env, "--agent", agent, "--out", str(tmp_path), "--steps", "200",
        "--learning-starts", "100", "--eval-every", "100", "--eval-episodes", "1",
        "--net-arch", "16,16", "--batch-size", "32", "--n-clusters", "5",
        "--termination", "never", "--nonfinite", "skip", "--no-progress",
    ]  # fmt: skip
    assert main(args) == 0
    rows = RunDirectory(tmp_path / f"{nan_env}_{agent}_s0").read_progress()
    # training steps only (evaluation envs count too, but their steps are never stored)
    assert [r["timesteps"] for r in rows] == [100, 200]
    assert rows[-1]["nonfinite_skipped"] >= 1
    assert rows[0]["nonfinite_skipped"] <= rows[-1]["nonfinite_skipped"]


def test_lcer_train_stops_on_nan_by_default_with_a_one_line_error(tmp_path, nan_env, capsys):
    from lcer.cli import main

    args = [
        "train", "--env", nan_env, "--agent", "sac", "--out", str(tmp_path), "--steps", "100",
        "--learning-starts", "60", "--eval-every", "100", "--net-arch", "16,16", "--no-progress",
    ]  # fmt: skip
    assert main(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lcer train: error: FiniteReplayBuffer.add")
    assert "non-finite value" in err[0] and "next_obs of env 0" in err[0]
