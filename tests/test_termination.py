"""Known termination functions agree with the environments' own `terminated`, step by step."""

import gymnasium as gym
import numpy as np
import pytest

from lcer.termination import termination_fn_for

TASKS = [
    ("InvertedPendulum-v5", {}),
    ("InvertedDoublePendulum-v5", {}),
    ("Hopper-v5", {}),
    ("Walker2d-v5", {}),
    ("Ant-v5", {}),
    ("AntTruncated-v5", {"include_cfrc_ext_in_observation": False}),
    ("HalfCheetah-v5", {}),
    ("Swimmer-v5", {}),
    ("Humanoid-v5", {}),
]
STEPS = 3000


def _rollout(env_id: str, kwargs: dict, saturated: bool, seed: int):
    """Real transitions with random (or bang-bang saturated) actions; returns arrays."""
    make_id = "Ant-v5" if env_id == "AntTruncated-v5" else env_id
    env = gym.make(make_id, **kwargs)
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    obs, _ = env.reset(seed=seed)
    rows = []
    for _ in range(STEPS):
        if saturated:
            action = np.where(rng.random(low.shape) < 0.5, low, high)
        else:
            action = rng.uniform(low, high)
        next_obs, _, terminated, truncated, _ = env.step(action)
        rows.append((obs, action, next_obs, terminated))
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    o, a, n, t = (np.array(x) for x in zip(*rows, strict=True))
    return o, a, n, t


@pytest.mark.parametrize("env_id,kwargs", TASKS, ids=[t[0] for t in TASKS])
@pytest.mark.parametrize("saturated", [False, True], ids=["random", "saturated"])
def test_zero_mismatches_against_env(env_id, kwargs, saturated):
    obs, act, nxt, terminated = _rollout(env_id, kwargs, saturated, seed=7)
    fn = termination_fn_for(env_id, obs_dim=obs.shape[1])
    predicted = fn(obs, act, nxt)
    assert predicted.dtype == bool and predicted.shape == terminated.shape
    mismatches = int((predicted != terminated).sum())
    assert mismatches == 0, f"{mismatches} mismatches in {len(terminated)} steps"


def test_terminating_tasks_do_terminate():
    """The comparison above is only meaningful if terminal steps occur at all."""
    for env_id in ("Hopper-v5", "Walker2d-v5", "InvertedPendulum-v5", "InvertedDoublePendulum-v5"):
        *_, terminated = _rollout(env_id, {}, saturated=True, seed=1)
        assert terminated.sum() > 10, env_id


@pytest.mark.parametrize(
    "env_id,match",
    [
        ("CartPole-v1", "no known termination"),
        ("Hopper-v4", "version"),
        ("MyEnv", "no known termination"),
    ],
)
def test_unknown_ids_raise(env_id, match):
    with pytest.raises(ValueError, match=match):
        termination_fn_for(env_id)


def test_observation_size_is_checked():
    with pytest.raises(ValueError, match="12-dim"):
        termination_fn_for("Hopper-v5", obs_dim=12)
    assert termination_fn_for("gymnasium/Hopper-v5", obs_dim=11) is not None
