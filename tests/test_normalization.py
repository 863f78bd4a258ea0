"""Goal standardization: achieved and desired goals share one running mean/std (HER's
relabelled goals are achieved goals), pickles keep the sharing, and older runs keep theirs."""

import json
import pickle

import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from lcer.config import RunConfig, resolve_config
from lcer.envs import make_env
from lcer.normalization import SharedGoalVecNormalize, normalizer_class


def stepped(cls: type[VecNormalize], steps: int = 60) -> VecNormalize:
    venv = cls(DummyVecEnv([lambda: make_env("FetchReach-v4")]), norm_reward=False)
    venv.seed(0)
    venv.reset()
    rng = np.random.default_rng(0)
    for _ in range(steps):
        venv.step(rng.uniform(-1, 1, size=(1, 4)).astype(np.float32))
    return venv


def test_achieved_and_desired_goals_share_statistics_fed_by_both():
    shared, per_key = stepped(SharedGoalVecNormalize), stepped(VecNormalize)
    goals = shared.obs_rms["achieved_goal"]
    assert shared.obs_rms["desired_goal"] is goals
    # every reset and step fed both keys into the one estimate
    assert goals.count == pytest.approx(2 * per_key.obs_rms["achieved_goal"].count)
    achieved, desired = per_key.obs_rms["achieved_goal"], per_key.obs_rms["desired_goal"]
    mean = (achieved.mean + desired.mean) / 2  # equal counts: the pooled mean
    np.testing.assert_allclose(goals.mean, mean, rtol=1e-6, atol=1e-9)
    # a goal is standardized the same way under either key (HER's relabelled desired goals)
    goal = np.array([[1.3, 0.75, 0.6]])
    obs = {"observation": np.zeros((1, 10)), "achieved_goal": goal, "desired_goal": goal}
    out = shared.normalize_obs(obs)
    np.testing.assert_array_equal(out["achieved_goal"], out["desired_goal"])
    out = per_key.normalize_obs(obs)
    assert not np.allclose(out["achieved_goal"], out["desired_goal"])


def test_a_pickle_round_trip_keeps_one_estimate_and_the_same_outputs(tmp_path):
    venv = stepped(SharedGoalVecNormalize)
    path = tmp_path / "vecnormalize.pkl"
    venv.save(str(path))
    loaded = VecNormalize.load(str(path), DummyVecEnv([lambda: make_env("FetchReach-v4")]))
    assert type(loaded) is SharedGoalVecNormalize
    assert loaded.obs_rms["desired_goal"] is loaded.obs_rms["achieved_goal"]
    obs = {k: np.full((1, v.shape[0]), 0.5) for k, v in venv.observation_space.spaces.items()}
    for key, value in venv.normalize_obs(obs).items():
        np.testing.assert_array_equal(loaded.normalize_obs(obs)[key], value)
    with path.open("rb") as handle:  # lcer enjoy reads it without an env
        assert pickle.load(handle).obs_rms["desired_goal"] is not None


def test_the_normalizer_class_follows_the_setting_and_the_task():
    assert normalizer_class("shared", goal_conditioned=True) is SharedGoalVecNormalize
    assert normalizer_class("per-key", goal_conditioned=True) is VecNormalize
    assert normalizer_class("shared", goal_conditioned=False) is VecNormalize
    with pytest.raises(ValueError, match="goal_statistics must be one of"):
        normalizer_class("pooled", goal_conditioned=True)
    with pytest.raises(ValueError, match="needs a Dict observation with achieved_goal"):
        SharedGoalVecNormalize(DummyVecEnv([lambda: make_env("InvertedPendulum-v5")]))


def test_presets_share_goal_statistics_and_older_runs_read_per_key(tmp_path):
    config = resolve_config("ShadowHandReach-v1", "her-sac", {})
    assert (config.normalize_observations, config.goal_statistics) == (True, "shared")
    assert resolve_config("ShadowHandReach-v1", "her-sac", {"goal_statistics": "per-key"})
    with pytest.raises(ValueError, match="goal_statistics must be one of"):
        resolve_config("ShadowHandReach-v1", "her-sac", {"goal_statistics": "both"})
    older = {k: v for k, v in json.loads(config.to_json()).items() if k != "goal_statistics"}
    path = tmp_path / "config.json"
    path.write_text(json.dumps(older))
    assert RunConfig.from_json_file(path).goal_statistics == "per-key"
