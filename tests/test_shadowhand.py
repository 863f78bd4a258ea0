"""The thesis' ShadowHand tasks (PyBullet): the spec's sizes, goals, rewards, the Block
distance and its quirk, reachability of the four poses, seeding and isolation, check_env."""

import sys

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("pybullet")

from lcer.envs import make_env
from lcer.shadowhand import SHADOWHAND_TASKS
from lcer.shadowhand.envs import POSE_TABLE, REACH_POSES
from lcer.shadowhand.rotations import block_angle
from lcer.shadowhand.simulation import NEUTRAL_POSE, HandSimulation

SIZES = {"Reach": (40, 15), "Block": (53, 7)}


@pytest.mark.parametrize("env_id", sorted(SHADOWHAND_TASKS))
def test_sizes_and_episode_lengths(env_id):
    env = make_env(env_id)
    obs_size, goal_size = SIZES["Block" if "Block" in env_id else "Reach"]
    obs, info = env.reset(seed=0)
    assert {k: v.shape for k, v in obs.items()} == {
        "observation": (obs_size,),
        "achieved_goal": (goal_size,),
        "desired_goal": (goal_size,),
    }
    assert env.action_space.shape == (20,) and "is_success" in info
    steps, truncated = 0, False
    while not truncated:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert not terminated  # the task never terminates; the time limit truncates
        steps += 1
    assert steps == (100 if "Block" in env_id else 50)
    expected = env.unwrapped.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
    assert reward == expected
    assert (reward < 0) if "Dense" in env_id else reward in (0.0, -1.0)
    env.close()


def _goals(env_id, n=400):
    """Goals of ``n`` episodes: one seeded reset, then unseeded ones (a seeded reset rebuilds
    the simulation, 0.14 s; the goal draws continue the same generator either way)."""
    env = make_env(env_id)
    goals, tips = [], []
    for episode in range(n):
        obs, _ = env.reset(seed=0 if episode == 0 else None)
        goals.append(obs["desired_goal"])
        tips.append(obs["achieved_goal"])
    env.close()
    return np.array(goals).reshape(n, 5, 3), np.array(tips).reshape(n, 5, 3)


def test_reach_goals_are_the_four_poses_or_stay():
    goals, tips = _goals("ShadowHandReach-v1")
    matches = np.all(np.isclose(goals[:, None], POSE_TABLE[None]), axis=(2, 3))  # (n, 4)
    stay = np.all(np.isclose(goals, tips), axis=(1, 2))
    assert np.all(matches.any(axis=1) | stay)
    share = stay.mean()
    assert abs(share - 0.1) < 3 * np.sqrt(0.09 / len(goals))  # about 10% "stay" goals
    counts = matches[~stay].sum(axis=0)
    assert counts.min() > 0.6 * counts.mean()  # each of the four poses is drawn


def test_reach_hard_mixes_the_poses_finger_by_finger():
    goals, tips = _goals("ShadowHandReachHard-v1")
    stay = np.all(np.isclose(goals, tips), axis=(1, 2))
    assert abs(stay.mean() - 0.1) < 3 * np.sqrt(0.09 / len(goals))
    per_finger = np.all(np.isclose(goals[:, :, None], np.swapaxes(POSE_TABLE, 0, 1)[None]), -1)
    assert np.all(per_finger[~stay].any(axis=2))  # every finger's entry is one pose's
    whole = np.all(np.isclose(goals[:, None], POSE_TABLE[None]), axis=(2, 3)).any(axis=1)
    assert whole[~stay].mean() < 0.05  # a whole pose only by chance: 4 / 4^5 = 0.4%
    choice = per_finger[~stay].argmax(axis=2)  # (n, finger) -> pose
    for finger in range(5):  # independent uniform choices per finger
        counts = np.bincount(choice[:, finger], minlength=4)
        assert counts.min() > 0.6 * counts.mean()
    assert abs(np.corrcoef(choice[:, 0], choice[:, 1])[0, 1]) < 0.15


def test_reach_rewards_on_batches_equal_the_spec():
    env = make_env("ShadowHandReach-v1").unwrapped
    dense = make_env("ShadowHandReachDense-v1").unwrapped
    rng = np.random.default_rng(0)
    desired = rng.normal(0.3, 0.05, size=(64, 15))
    achieved = desired + rng.normal(0, 0.012, size=(64, 15))
    distance = np.linalg.norm(achieved - desired, axis=1)
    assert 0 < (distance < 0.03).mean() < 1  # both outcomes occur
    batch = env.compute_reward(achieved, desired, None)
    np.testing.assert_array_equal(batch, np.where(distance < 0.03, 0.0, -1.0))
    rows = [env.compute_reward(a, d, {}) for a, d in zip(achieved, desired, strict=True)]
    np.testing.assert_array_equal(batch, rows)
    np.testing.assert_allclose(dense.compute_reward(achieved, desired, None), -distance)
    env.close()
    dense.close()


def _spec_angle(achieved_xyzw, desired_xyzw):
    """The spec's four steps, one row at a time, with the libraries it names."""
    import pybullet as p
    from gymnasium_robotics.utils import rotations

    a = np.array(p.getEulerFromQuaternion(list(achieved_xyzw)))
    d = np.array(p.getEulerFromQuaternion(list(desired_xyzw)))
    a[1] = d[1]
    qa, qd = rotations.euler2quat(a), rotations.euler2quat(d)
    w = rotations.quat_mul(qa, rotations.quat_conjugate(qd))[0]
    return 2 * np.arccos(np.clip(w, -1, 1))


def test_block_distance_equals_the_spec_and_keeps_the_pitch_quirk():
    rng = np.random.default_rng(1)
    achieved = rng.normal(size=(300, 4))
    achieved /= np.linalg.norm(achieved, axis=1, keepdims=True)
    desired = rng.normal(size=(300, 4))
    desired /= np.linalg.norm(desired, axis=1, keepdims=True)
    desired[:100] = [0, 0, 0, 1]  # the task's own goal, the identity
    expected = [_spec_angle(a, d) for a, d in zip(achieved, desired, strict=True)]
    np.testing.assert_allclose(block_angle(achieved, desired), expected, atol=1e-9)

    import pybullet as p

    env = make_env("ShadowHandBlock-v1").unwrapped
    identity = np.array([0.3, 0.0, 0.1, 0, 0, 0, 1.0])
    about_y = [p.getQuaternionFromEuler([0, angle, 0]) for angle in (-1.2, 0.5, 1.4)]
    pitched = np.array([[0.3, 0.0, 0.1, *q] for q in about_y])
    assert np.all(env.compute_reward(pitched, np.tile(identity, (3, 1)), None) == 0.0)  # quirk
    about_x = np.array([[0.3, 0.0, 0.1, *p.getQuaternionFromEuler([0.3, 0, 0])]])
    assert env.compute_reward(about_x, identity[None], None)[0] == -1.0
    dense = make_env("ShadowHandBlockDense-v1").unwrapped
    np.testing.assert_allclose(dense.compute_reward(about_x, identity[None], None), [-0.3])
    env.close()
    dense.close()


def _inverse_kinematics(sim, target):
    """Joint angles whose fingertips are at ``target`` (least squares over forward kinematics,
    a few seeded starts): the test's own route from a goal table to joint targets."""
    from scipy.optimize import least_squares

    low, high = sim.center - sim.half_range, sim.center + sim.half_range

    def residual(q):
        sim.set_pose(q)
        states = sim.p.getLinkStates(
            sim.hand, sim.tips, computeForwardKinematics=True, physicsClientId=sim.client
        )
        return np.concatenate([s[4] for s in states]) - target

    rng, best = np.random.default_rng(0), None
    for start in [NEUTRAL_POSE, *(rng.uniform(low, high) for _ in range(8))]:
        fit = least_squares(residual, start, bounds=(low, high), diff_step=1e-3, x_scale="jac")
        if best is None or fit.cost < best.cost:
            best = fit
        if np.linalg.norm(fit.fun) < 1e-3:
            break
    return best.x


@pytest.mark.parametrize("pose", list(REACH_POSES))
def test_a_scripted_controller_reaches_each_pose_within_the_episode(pose):
    target = np.ravel(REACH_POSES[pose])
    env = make_env("ShadowHandReach-v1")
    solver = HandSimulation()
    action = solver.pose_action(_inverse_kinematics(solver, target))
    solver.close()
    env.reset(seed=0)
    env.unwrapped.goal = target.copy()
    for _ in range(50):
        obs, reward, _, _, info = env.step(action)
        if info["is_success"]:
            break
    assert info["is_success"] == 1.0 and reward == 0.0, np.linalg.norm(
        obs["achieved_goal"] - target
    )
    env.close()


def _episode(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    trace = [obs["observation"], obs["desired_goal"]]
    for action in actions:
        obs, reward, *_ = env.step(action)
        trace += [obs["observation"], obs["achieved_goal"], [reward]]
    return np.concatenate(trace)


@pytest.mark.parametrize("env_id", ["ShadowHandReach-v1", "ShadowHandBlock-v1"])
def test_same_seed_same_episode_and_envs_do_not_interfere(env_id):
    actions = np.random.default_rng(0).uniform(-1, 1, size=(30, 20))
    first = make_env(env_id)
    alone = _episode(first, 5, actions)
    _episode(first, 9, actions[::-1])  # another episode in between
    again = _episode(first, 5, actions)
    np.testing.assert_array_equal(alone, again)
    # two envs stepped in turn in one process give what each gives alone
    second = make_env(env_id)
    a_obs, b_obs = first.reset(seed=5)[0], second.reset(seed=7)[0]
    trace_a, trace_b = [a_obs["observation"]], [b_obs["observation"]]
    for action in actions:
        trace_a.append(first.step(action)[0]["observation"])
        trace_b.append(second.step(-action)[0]["observation"])
    solo = make_env(env_id)
    solo_b = [solo.reset(seed=7)[0]["observation"]]
    solo_b += [solo.step(-action)[0]["observation"] for action in actions]
    np.testing.assert_array_equal(np.concatenate(trace_b), np.concatenate(solo_b))
    np.testing.assert_array_equal(
        np.concatenate(trace_a),
        np.concatenate([a_obs["observation"], *_observations_alone(env_id, 5, actions)]),
    )
    for env in (first, second, solo):
        env.close()


def _observations_alone(env_id, seed, actions):
    env = make_env(env_id)
    env.reset(seed=seed)
    for action in actions:
        yield env.step(action)[0]["observation"]
    env.close()


@pytest.mark.parametrize(
    "env_id", ["ShadowHandReach-v1", "ShadowHandReachHard-v1", "ShadowHandBlock-v1"]
)
def test_gymnasium_check_env_passes(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id).unwrapped
    with pytest.warns(UserWarning):  # gymnasium warns about the unbounded observation boxes
        check_env(env, skip_render_check=True)
    env.close()


def test_rgb_rendering_is_headless():
    env = make_env("ShadowHandBlock-v1", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (480, 480, 3) and frame.dtype == np.uint8
    assert frame.std() > 5  # a picture, not a blank image
    env.close()


def test_without_pybullet_the_error_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "pybullet", None)  # import pybullet now fails
    with pytest.raises(ImportError, match=r"pip install 'lcer\[shadowhand\]'"):
        gym.make("ShadowHandReach-v1")


def test_lcer_train_runs_her_lcer_rm_with_the_thesis_presets(tmp_path):
    from lcer.cli import main
    from lcer.rundir import RunDirectory

    args = ["train", "--env", "ShadowHandReach-v1", "--agent", "her-lcer-rm", "--out",
            str(tmp_path), "--steps", "100", "--learning-starts", "100", "--eval-every", "100",
            "--eval-episodes", "2", "--net-arch", "16,16", "--batch-size", "16",
            "--gradient-steps", "2", "--n-clusters", "8", "--no-progress"]  # fmt: skip
    assert main(args) == 0
    run = RunDirectory(tmp_path / "ShadowHandReach-v1_her-lcer-rm_s0")
    config = run.config()
    assert (config.target_entropy, config.ent_coef_init) == ("fixed", 0.01)
    assert config.normalize_observations is True and config.n_clusters == 8
    assert config.goal_statistics == "shared"
    row = run.read_progress()[-1]
    assert (row["timesteps"], row["env_steps"]) == (100, 200)
    # trained after the episode ending at env step 150; the row at 200 precedes that
    # episode's update
    assert row["gradient_steps"] == 2
    assert (run.path / "vecnormalize.pkl").is_file()
