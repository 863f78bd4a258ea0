"""Goal-conditioned agents end to end: every HER agent (and flattened SAC) on FetchReach-v4
with SBX and SB3, and every listed gymnasium-robotics task builds and steps."""

import pickle

import pytest

from lcer.cli import main
from lcer.envs import make_env
from lcer.rundir import RunDirectory

pytest.importorskip("gymnasium_robotics")

ROBOTICS_TASKS = [
    "FetchReach-v4",
    "HandReach-v3",
    "HandManipulateBlock-v1",
    "HandManipulateBlockRotateZ-v1",
    "HandManipulateBlockRotateParallel-v1",
    "HandManipulateBlockRotateXYZ-v1",
    "HandManipulateBlockFull-v1",
]
MBPO = ["--gradient-steps", "5", "--mbpo-rollout-samples", "300", "--mbpo-model-train-freq", "100"]
TINY = [
    "--steps",
    "300",
    "--learning-starts",
    "100",
    "--eval-every",
    "150",
    "--checkpoint-every",
    "150",
    "--eval-episodes",
    "2",
    "--net-arch",
    "32,32",
    "--batch-size",
    "32",
    "--n-clusters",
    "10",
    "--n-neighbors",
    "3",
    "--no-progress",
]


@pytest.mark.parametrize("env_id", ROBOTICS_TASKS)
def test_robotics_task_builds_and_steps(env_id):
    """The mujoco pin keeps gymnasium-robotics' tasks working (1.4.2 asserts on mujoco 4)."""
    env = make_env(env_id)
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
    for _ in range(5):
        obs, reward, _terminated, _truncated, info = env.step(env.action_space.sample())
    assert "is_success" in info
    expected = env.unwrapped.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
    assert reward == expected
    env.close()


@pytest.mark.parametrize("framework", ["sbx", "sb3"])
@pytest.mark.parametrize(
    "agent,extra",
    [
        ("her-sac", ["--gradient-steps", "5"]),
        ("her-sac-nub5", []),
        ("her-lcer-rm", ["--gradient-steps", "5"]),
        ("her-lcer-cc", ["--gradient-steps", "5"]),
        ("her-nmer", ["--gradient-steps", "5"]),
        (
            "her-mbpo",
            MBPO,
        ),
        ("sac", []),
        ("sac-nub5", []),
    ],
)
def test_goal_agents_train_on_fetch_reach(tmp_path, framework, agent, extra):
    args = [
        "train",
        "--env",
        "FetchReach-v4",
        "--agent",
        agent,
        "--framework",
        framework,
        "--out",
        str(tmp_path),
        *TINY,
        *extra,
    ]
    assert main(args) == 0
    run = RunDirectory(tmp_path / f"FetchReach-v4_{agent}_s0")
    rows = run.read_progress()
    assert [r["timesteps"] for r in rows] == [150, 300]
    assert all(0.0 <= r["eval_success_rate"] <= 1.0 for r in rows)  # goal task: reported
    # the 100-step warm-up is not counted: the rows are at env steps 250 and 400. Per
    # episode (50 steps): trained after the episodes ending at env steps 150 ... 350 (the
    # row at 400 is written before that episode's update); plain sac on a goal task trains
    # her_gradient_steps (20) per episode, the thesis' "SAC" row
    assert [r["env_steps"] for r in rows] == [250, 400]
    assert rows[-1]["gradient_steps"] == 5 * (20 if agent == "sac" else 5)
    if agent.startswith("her-") and agent not in ("her-sac", "her-sac-nub5"):
        assert rows[-1]["cluster_updates"] > 0
    if agent == "her-mbpo":  # model fits at env steps 200, 300 and 400
        assert rows[-1]["cluster_updates"] == 3


@pytest.mark.parametrize(
    "env,agent,message",
    [
        ("FetchReach-v4", "lcer-rm", "use 'her-lcer-rm'"),
        ("Hopper-v5", "her-lcer-rm", "is not goal-conditioned"),
    ],
)
def test_agent_and_task_kind_must_match(env, agent, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--env", env, "--agent", agent])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_her_presets_follow_table_b3():
    from lcer.config import resolve_config

    config = resolve_config("FetchReach-v4", "her-sac")
    assert (config.gradient_steps, config.train_every) == (20, "episode")
    config = resolve_config("FetchReach-v4", "her-lcer-rm")
    assert (config.gradient_steps, config.n_clusters, config.n_sampled_goal) == (200, 50, 4)
    assert config.net_arch == [256, 256, 256] and config.gamma == 0.98
    block = resolve_config("HandManipulateBlock-v1", "her-sac-nub400")
    assert (block.gradient_steps, block.train_every) == (400, "episode")
    block = resolve_config("HandManipulateBlock-v1", "her-lcer-rm")  # fixed α 0.01
    assert (block.target_entropy, block.ent_coef_init) == ("fixed", 0.01)


def test_normalized_observations_are_checkpointed_and_resumed(tmp_path, capsys):
    import shutil

    args = [
        "train",
        "--env",
        "FetchReach-v4",
        "--agent",
        "her-lcer-rm",
        "--out",
        str(tmp_path),
        *TINY,
        "--gradient-steps",
        "5",
        "--normalize-observations",
        "true",
    ]
    assert main(args) == 0
    run = RunDirectory(tmp_path / "FetchReach-v4_her-lcer-rm_s0")
    assert run.config().normalize_observations is True
    assert (run.path / "vecnormalize.pkl").is_file()
    assert all((c / "vecnormalize.pkl").is_file() for c in run.checkpoints())
    with (run.path / "vecnormalize.pkl").open("rb") as handle:
        stats = pickle.load(handle).obs_rms  # the goals share one estimate (the presets)
    assert stats["desired_goal"] is stats["achieved_goal"]
    # pretend the process died after the checkpoint at step 150
    for path in (run.final_model_path, run.state_path):
        path.unlink()
    shutil.rmtree(run.latest_checkpoint())
    assert main(["train", "--resume", str(run.path), "--no-progress"]) == 0
    assert "resumed from the checkpoint at step 150" in capsys.readouterr().out
    assert [r["timesteps"] for r in run.read_progress()] == [150, 300]
    assert main(["enjoy", str(run.path), "--episodes", "1"]) == 0
