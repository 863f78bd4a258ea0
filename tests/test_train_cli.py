"""``lcer train`` / ``lcer enjoy`` end to end: every agent, resume after a kill, seeding,
bad input. Runs are tiny (a few hundred steps, small networks) to keep the suite fast."""

import contextlib
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import default_sigint

from lcer import training
from lcer.cli import main
from lcer.rundir import RunDirectory

TINY = [
    "--steps",
    "300",
    "--learning-starts",
    "100",
    "--eval-every",
    "100",
    "--checkpoint-every",
    "100",
    "--eval-episodes",
    "2",
    "--net-arch",
    "32,32",
    "--batch-size",
    "32",
    "--no-progress",
]
MBPO = ["--gradient-steps", "2", "--mbpo-rollout-samples", "500", "--mbpo-model-train-freq", "100"]
MIXUP = ["--gradient-steps", "2", "--n-clusters", "10", "--n-neighbors", "3"]
EVAL_COLUMNS = ["eval_mean", "eval_std", "eval_median", "eval_iqr", "eval_length"]


def _train(tmp_path, agent, *extra, env="InvertedPendulum-v5", name=None):
    args = ["train", "--env", env, "--agent", agent, "--out", str(tmp_path), *TINY, *extra]
    if name:
        args += ["--name", name]
    assert main(args) == 0
    return RunDirectory(tmp_path / (name or f"{env}_{agent}_s0"))


@pytest.mark.parametrize(
    "agent,extra",
    [
        ("sac", []),
        ("sac-utd2", []),
        ("sac-nub20", []),
        ("per", []),
        ("per-utd2", ["--framework", "sb3"]),
        ("per-utd2", ["--per-refresh", "call"]),
        (
            "mbpo",
            MBPO,
        ),
        ("lcer-rm", MIXUP),
        ("lcer-cc", MIXUP),
        ("nmer", MIXUP),
    ],
)
def test_every_agent_trains_and_writes_its_run_directory(tmp_path, agent, extra):
    run = _train(tmp_path, agent, *extra)
    rows = run.read_progress()
    # the thesis' protocol: the 100 warm-up steps are played first and not counted
    assert [r["timesteps"] for r in rows] == [100, 200, 300]
    assert [r["env_steps"] for r in rows] == [200, 300, 400]
    assert rows[0]["gradient_steps"] > 0  # every counted step is a policy step
    config = run.config()
    if agent in ("sac-utd2", "per-utd2"):
        assert rows[-1]["gradient_steps"] == 2 * (300 - 1)
    if agent.startswith("per") and "sb3" not in extra:
        # the run's setting reaches the SBX agent and its save; the thesis' per step unless
        # asked for SBX's per call
        from lcer.agents.per_sbx import PERSAC

        refresh = "call" if "--per-refresh" in extra else "step"
        assert config.per_refresh == refresh
        assert PERSAC.load(run.final_model_path).priority_refresh == refresh
    if agent.startswith("per"):  # priorities were written back; the policy plays
        assert main(["enjoy", str(run.path), "--episodes", "1"]) == 0
    if agent == "mbpo":  # model fits at env steps 200, 300 and 400 (after the warm-up), timed
        assert rows[-1]["cluster_updates"] == 3 and rows[-1]["cluster_update_time_s"] > 0
        assert _tensorboard_tags(run.tensorboard_dir) >= {
            "mbpo/fit_time_s", "mbpo/rollout_time_s", "mbpo/rollout_time_total_s"
        }  # fmt: skip
    if agent.startswith("lcer") or agent == "nmer":
        assert rows[-1]["cluster_updates"] > 0 and rows[-1]["cluster_update_time_s"] > 0
        assert config.gradient_steps == 2
    assert run.final_model_path.is_file() and run.finished_state()["finished"]
    assert _tensorboard_tags(run.tensorboard_dir) >= {
        "eval/mean", "eval/iqr", "time/eval_time_s", "time/checkpoint_time_s", "time/cpu_time_s"
    }  # fmt: skip
    assert len(run.checkpoints()) == 2
    assert (run.latest_checkpoint() / "replay_buffer.pkl").is_file()


@pytest.mark.parametrize(
    "agent,flags",
    [
        ("lcer-cc", ["--label-mode", "predict", "--minibatch-backend", "sklearn"]),
        ("lcer-rm", ["--kmeans-backend", "sklearn"]),
    ],
)
def test_the_thesis_clustering_is_a_run_setting(tmp_path, agent, flags):
    """The thesis code's clustering reaches the run's config and the buffer it trains on."""
    from stable_baselines3.common.save_util import load_from_pkl

    from lcer.clustering import SklearnMiniBatchKMeans

    run = _train(tmp_path, agent, *MIXUP, *flags)
    config = run.config()
    buffer = load_from_pkl(run.latest_checkpoint() / "replay_buffer.pkl")
    if agent == "lcer-cc":
        assert (config.label_mode, config.minibatch_backend) == ("predict", "sklearn")
        assert buffer.model.label_mode == "predict"
        assert isinstance(buffer.model.kmeans, SklearnMiniBatchKMeans)
        assert buffer.model.kmeans.centers is not None  # it did fit
    else:
        assert config.kmeans_backend == "sklearn"
        assert buffer.options.kmeans_backend == "sklearn"
    assert run.read_progress()[-1]["cluster_updates"] > 0


def test_sb3_framework_and_ant_truncated(tmp_path):
    run = _train(tmp_path, "lcer-rm", *MIXUP, "--framework", "sb3", env="AntTruncated-v5")
    assert run.config().framework == "sb3"
    assert [r["timesteps"] for r in run.read_progress()] == [100, 200, 300]


def test_same_command_twice_gives_the_same_progress(tmp_path):
    runs = [_train(tmp_path, "lcer-rm", *MIXUP, name=f"twice{i}") for i in range(2)]
    first, second = (run.read_progress() for run in runs)
    for row_a, row_b in zip(first, second, strict=True):
        for column in [*EVAL_COLUMNS, "gradient_steps", "episodes", "cluster_updates"]:
            assert row_a[column] == pytest.approx(row_b[column], rel=1e-6), column


def _tensorboard_tags(folder):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags = set()
    for events in folder.glob("events.out.tfevents.*"):
        accumulator = EventAccumulator(str(events))
        accumulator.Reload()
        tags |= set(accumulator.Tags()["scalars"])
    return tags


def _wait_for_rows(path, n, process, timeout=120):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if path.exists() and len(path.read_text().splitlines()) > n:
            return
        assert process.poll() is None, process.communicate()
        time.sleep(0.2)
    raise AssertionError("the run did not write its rows in time")


def _interrupted_run(tmp_path, how):
    """A 1 200-step run stopped by the signal ``how`` after its second row."""
    args = [
        sys.executable,
        "-m",
        "lcer",
        "train",
        "--env",
        "InvertedPendulum-v5",
        "--agent",
        "lcer-rm",
        "--out",
        str(tmp_path),
        *TINY,
        *MIXUP,
        "--steps",
        "1200",
        "--eval-every",
        "200",
        "--checkpoint-every",
        "200",
    ]
    process = subprocess.Popen(
        args,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_sigint,
    )
    run = RunDirectory(tmp_path / "InvertedPendulum-v5_lcer-rm_s0")
    _wait_for_rows(run.progress_path, 2, process)
    process.send_signal(how)
    _, stderr = process.communicate(timeout=60)
    if how in (signal.SIGTERM, signal.SIGINT):
        assert process.returncode == 130
        assert f"lcer train --resume {run.path}" in stderr
    else:
        assert process.returncode == -signal.SIGKILL
    return run


@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGTERM, signal.SIGINT])
def test_resume_after_a_killed_process(tmp_path, how):
    run = _interrupted_run(tmp_path, how)
    before = run.progress_path.read_text().splitlines()
    assert 3 <= len(before) < 7  # header + at least two rows, unfinished
    assert main(["train", "--resume", str(run.path), "--no-progress"]) == 0
    rows = run.read_progress()
    steps = [r["timesteps"] for r in rows]
    assert steps == [200, 400, 600, 800, 1000, 1200]  # no step twice, none lost
    assert run.progress_path.read_text().splitlines()[: len(before)] == before  # rows stay
    assert np.all(np.diff([r["gradient_steps"] for r in rows]) > 0)
    assert np.all(np.diff([r["wall_time_s"] for r in rows]) > 0)
    assert np.all(np.diff([r["cpu_time_s"] for r in rows]) > 0)  # it carries over too
    # the harness's own time carries over the resume: one evaluation more per row, the
    # checkpoints' total never falls, and both stay a part of the wall time
    assert np.all(np.diff([r["eval_time_s"] for r in rows]) > 0)
    assert np.all(np.diff([r["checkpoint_time_s"] for r in rows]) >= 0)
    assert rows[-1]["checkpoint_time_s"] > 0
    last = rows[-1]
    assert last["eval_time_s"] + last["checkpoint_time_s"] < last["wall_time_s"]
    finished = run.finished_state()
    assert finished["eval_time_s"] >= last["eval_time_s"]
    assert finished["checkpoint_time_s"] > last["checkpoint_time_s"]  # the last checkpoint
    assert finished["cpu_time_s"] > last["cpu_time_s"]


def test_cpu_time_leaves_out_a_pause_the_wall_time_counts(tmp_path):
    """A run on one core, paused (SIGSTOP) for 3 s after its first row: the pause is in the
    wall time of every later row and in none of their CPU times, which never pass the wall
    time."""
    core = min(os.sched_getaffinity(0))
    env, agent = "InvertedPendulum-v5", "sac"
    args = ["train", "--env", env, "--agent", agent, "--out", str(tmp_path), *TINY]
    args += ["--steps", "1200", "--eval-every", "200", "--checkpoint-every", "200"]
    process = subprocess.Popen(
        [sys.executable, "-m", "lcer", *args, "--cores", str(core)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    run = RunDirectory(tmp_path / f"{env}_{agent}_s0")
    _wait_for_rows(run.progress_path, 1, process)
    process.send_signal(signal.SIGSTOP)
    time.sleep(3.0)
    process.send_signal(signal.SIGCONT)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 0, stderr
    rows = run.read_progress()
    assert [r["timesteps"] for r in rows] == [200, 400, 600, 800, 1000, 1200]
    wall, cpu = (np.array([r[key] for r in rows]) for key in ("wall_time_s", "cpu_time_s"))
    assert cpu[0] > 0 and np.all(np.diff(cpu) > 0)
    assert np.all(cpu <= wall + 0.01)  # one core: its threads together never pass the clock
    gap = wall - cpu
    assert gap[1:].min() - gap[0] >= 2.9
    assert run.finished_state()["cpu_time_s"] >= cpu[-1]


def test_resume_from_a_checkpoint_without_the_harness_timers(tmp_path):
    """An older lcer's checkpoint has no timer totals: the resumed rows leave them unknown
    instead of restarting them from zero, and the wall time still carries over."""
    run = _interrupted_run(tmp_path, signal.SIGTERM)
    checkpoint = run.latest_checkpoint()
    state_path = checkpoint / "state.json"
    record = json.loads(state_path.read_text())
    for key in ("eval_time_s", "checkpoint_time_s", "cpu_time_s"):
        assert key in record, record
        del record[key]
    state_path.write_text(json.dumps(record) + "\n")
    kept = len(run.read_progress())
    assert main(["train", "--resume", str(run.path), "--no-progress"]) == 0
    rows = run.read_progress()
    assert [r["timesteps"] for r in rows] == [200, 400, 600, 800, 1000, 1200]
    assert all(r["eval_time_s"] > 0 for r in rows[:kept])
    assert all(np.isnan(r["eval_time_s"]) for r in rows[kept:])
    assert all(np.isnan(r["checkpoint_time_s"]) for r in rows[kept:])
    assert all(r["cpu_time_s"] > 0 for r in rows[:kept])
    assert all(np.isnan(r["cpu_time_s"]) for r in rows[kept:])
    assert np.all(np.diff([r["wall_time_s"] for r in rows]) > 0)
    assert np.isnan(run.finished_state()["eval_time_s"])


def test_resuming_a_finished_run_is_a_no_op(tmp_path, capsys):
    run = _train(tmp_path, "sac")
    before = run.progress_path.read_text()
    assert main(["train", "--resume", str(run.path)]) == 0
    assert "already finished; nothing to do" in capsys.readouterr().out
    assert run.progress_path.read_text() == before


@pytest.mark.parametrize(
    "args,message",
    [
        (["--env", "Hoper-v5", "--agent", "sac"], "unknown environment id 'Hoper-v5'"),
        (["--env", "Hopper-v5", "--agent", "ppo"], "unknown agent 'ppo'"),
        (["--env", "Hopper-v5", "--agent", "sac", "--batch-size", "x"], "--batch-size"),
        (["--env", "Hopper-v5", "--agent", "sac", "--steps", "0"], "steps must be a positive"),
        (
            ["--env", "Hopper-v5", "--agent", "sac", "--steps", "10", "--count-warmup", "true"],
            "must exceed",
        ),
        (["--env", "Hopper-v5", "--agent", "sac", "--count-warmup", "x"], "--count-warmup"),
        (
            ["--env", "Hopper-v5", "--agent", "sac", "--per-refresh", "step"],
            "per_refresh 'step' applies to the PER agents (per, per-utd<N>), not 'sac'",
        ),
        (  # a flag at the value the agent has anyway still changes nothing: refused too
            ["--env", "Hopper-v5", "--agent", "sac", "--per-refresh", "call"],
            "per_refresh 'call' applies to the PER agents (per, per-utd<N>), not 'sac'; given,",
        ),
        (
            ["--env", "Hopper-v5", "--agent", "crossq/lcer-rm", "--label-mode", "stored"],
            "label_mode 'stored' applies to the lcer-cc agents (lcer-cc, her-lcer-cc), not",
        ),
        (
            ["--env", "FetchReach-v4", "--agent", "her-lcer-cc", "--mixup-reward", "faithful"],
            "mixup_reward 'faithful' applies to the mixup agents without HER",
        ),
        (
            ["--env", "Hopper-v5", "--agent", "per", "--framework", "sb3", "--per-refresh", "call"],
            "SB3's PER writes priorities back after every gradient step",
        ),
        (
            ["--env", "Hopper-v5", "--agent", "lcer-rm", "--label-mode", "predict"],
            "label_mode 'predict' applies to the lcer-cc agents (lcer-cc, her-lcer-cc), not",
        ),
        (
            ["--env", "Hopper-v5", "--agent", "her-lcer-cc", "--kmeans-backend", "faiss"],
            "kmeans_backend 'faiss' applies to the lcer-rm agents",
        ),
        (["--env", "Hopper-v5", "--agent", "lcer-cc", "--minibatch-backend", "x"], "invalid"),
        (["--env", "Pendulum-v1", "--agent", "lcer-rm"], "--termination never"),
        (["--env", "CartPole-v1", "--agent", "sac"], "Discrete action space"),
        (["--env", "Hopper-v5"], "--env and --agent are required"),
        (  # checked before anything is pinned: this test process keeps its cores
            ["--env", "Hopper-v5", "--agent", "sac", "--cores", "4096"],
            "--cores: 4096 not usable here; this process may run on cores",
        ),
        (["--env", "Hopper-v5", "--agent", "sac", "--cores", "x"], "expected comma-separated"),
        (["--resume", "/nonexistent/run"], "not a run directory"),
        (["--env", "Hopper-v5", "--agent", "sac", "--config", "/no/file.toml"], "does not exist"),
    ],
)
def test_bad_input_is_a_one_line_error_with_exit_code_2(args, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["train", *args])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("lcer train: error:")
    assert message in err


def test_an_existing_run_directory_is_not_overwritten(tmp_path, capsys):
    run = _train(tmp_path, "sac")
    with pytest.raises(SystemExit) as exit_info:
        main(
            [
                "train",
                "--env",
                "InvertedPendulum-v5",
                "--agent",
                "sac",
                "--out",
                str(tmp_path),
                *TINY,
            ]
        )
    assert exit_info.value.code == 2
    assert "already holds a run" in capsys.readouterr().err
    assert run.finished_state()["finished"]


def test_cli_entry_point_exit_code():
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "lcer",
            "train",
            "--env",
            "Hopper-v5",
            "--agent",
            "sac",
            "--gamma",
            "2",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        "lcer train: error: gamma must lie in (0, 1], got 2.0"
    ]


PINNED_RUN = """
import json, os, pathlib, sys, threadpoolctl, torch
from lcer.cli import main

def threads():
    for task in pathlib.Path("/proc/self/task").iterdir():
        status = (task / "status").read_text().splitlines()
        cpus = next(line.split()[1] for line in status if line.startswith("Cpus_allowed_list"))
        yield task.name, cpus

before, started = sorted(os.sched_getaffinity(0)), dict(threads())
rc = main(sys.argv[1:])
new = sorted({cpus for tid, cpus in threads() if tid not in started})
pools = threadpoolctl.threadpool_info()
blas = sorted({pool["num_threads"] for pool in pools if pool["user_api"] == "blas"})
print(json.dumps({"rc": rc, "before": before, "cores": sorted(os.sched_getaffinity(0)),
                  "new_threads_on": new, "blas_threads": blas,
                  "torch_threads": torch.get_num_threads()}))
"""


def _widen_affinity(cores: set[int]) -> None:
    """A child on more cores than its pinned pytest worker (as far as the machine allows)."""
    with contextlib.suppress(OSError):
        os.sched_setaffinity(0, cores)


@pytest.mark.parametrize("framework", ["sbx", "sb3"])
def test_cores_pins_the_run_and_every_thread_it_starts(tmp_path, framework):
    """Started with every core, ``--cores C`` keeps the run and the threads that JAX, torch and
    the rest start on C, and numpy's BLAS pool (started before the pin) and torch's (the SB3
    learner's) at one thread."""
    core = min(os.sched_getaffinity(0))  # a core this pytest worker may use
    everywhere = set(range(os.cpu_count() or 1))
    if len(everywhere) < 2:
        pytest.skip("one core: a pinned run looks like an unpinned one")
    args = ["train", "--env", "InvertedPendulum-v5", "--agent", "sac", "--out", str(tmp_path)]
    args += [*TINY, "--framework", framework, "--cores", str(core)]
    result = subprocess.run(
        [sys.executable, "-c", PINNED_RUN, *args],
        capture_output=True,
        text=True,
        timeout=300,
        preexec_fn=lambda: _widen_affinity(everywhere),
    )
    assert result.returncode == 0, result.stderr
    seen = json.loads(result.stdout.strip().splitlines()[-1])
    if len(seen["before"]) < 2:
        pytest.skip("the child could not be given a second core")
    assert seen["rc"] == 0
    assert seen["cores"] == [core]
    assert seen["new_threads_on"] == [str(core)]
    assert seen["blas_threads"] == [1]
    assert seen["torch_threads"] == 1


def _can_render():
    code = (
        "from lcer.enjoy import headless_rendering; headless_rendering();"
        "import gymnasium as gym; e = gym.make('InvertedPendulum-v5', render_mode='rgb_array');"
        "e.reset(seed=0); assert e.render().shape[2] == 3; e.close()"
    )
    return subprocess.run([sys.executable, "-c", code], capture_output=True).returncode == 0


def test_enjoy_prints_returns_and_records_video(tmp_path, capsys):
    run = _train(tmp_path, "sac")
    assert main(["enjoy", str(run.path), "--episodes", "2"]) == 0
    out = capsys.readouterr().out
    assert "episode 0: return" in out and "mean return" in out
    with pytest.raises(SystemExit):
        main(["enjoy", str(run.path), "--video", "out.avi"])
    assert "must end in .mp4 or .gif" in capsys.readouterr().err
    if not _can_render():
        pytest.skip("no off-screen OpenGL (EGL) on this machine")
    env = dict(os.environ)
    for suffix in ("gif", "mp4"):
        video = tmp_path / f"play.{suffix}"
        result = subprocess.run(
            [
                sys.executable,
                "-m",
                "lcer",
                "enjoy",
                str(run.path),
                "--episodes",
                "1",
                "--video",
                str(video),
            ],
            capture_output=True,
            text=True,
            timeout=300,
            env=env,
        )
        assert result.returncode == 0, result.stderr
        import imageio.v3 as iio

        frames = iio.imread(video, index=None)
        # InvertedPendulum-v5 pays 1 per step but 0 on the terminating one (a short episode
        # here): length = return + 1, frames = reset frame + one per step
        episode_return = float(result.stdout.split("return ")[1].split()[0])
        assert len(frames) == int(episode_return) + 2
        assert frames[0].shape[2] == 3 and np.asarray(frames[0]).max() > 0


def test_a_run_written_before_the_protocol_resumes_as_what_it_was(tmp_path, capsys):
    """A run directory of an older lcer (no count_warmup in its config, no env_steps in its
    progress.csv and checkpoint) keeps counting the warm-up inside its steps when resumed."""
    import csv
    import json
    import shutil

    from lcer.rundir import PROGRESS_COLUMNS

    run = _train(tmp_path, "sac", "--count-warmup", "true", name="old")
    assert [r["env_steps"] for r in run.read_progress()] == [100, 200, 300]
    config = json.loads(run.config_path.read_text())
    del config["count_warmup"]
    run.config_path.write_text(json.dumps(config))
    old_columns = [c for c in PROGRESS_COLUMNS if c != "env_steps"]
    rows = run.read_progress()
    with run.progress_path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=old_columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    for path in (run.final_model_path, run.state_path):
        path.unlink()
    shutil.rmtree(run.latest_checkpoint())  # the process died after the checkpoint at 200
    state_path = run.latest_checkpoint() / "state.json"
    state = json.loads(state_path.read_text())
    del state["env_steps"], state["row"]["env_steps"]
    state_path.write_text(json.dumps(state))

    assert main(["train", "--resume", str(run.path), "--no-progress"]) == 0
    assert "resumed from the checkpoint at step 200" in capsys.readouterr().out
    assert run.config().count_warmup is True
    rows = run.read_progress()
    assert [r["timesteps"] for r in rows] == [100, 200, 300]
    assert rows[0]["gradient_steps"] == 0  # still the old meaning: step 100 ends the warm-up
    assert rows[-1]["env_steps"] == 300  # not 400: the warm-up stays inside the steps
    assert run.progress_path.read_text().splitlines()[0] == ",".join(PROGRESS_COLUMNS)


@pytest.mark.skipif(not os.path.exists("/proc/self/maps"), reason="Linux's /proc")
def test_runs_in_one_process_free_their_compiled_functions_near_the_map_limit(
    tmp_path, monkeypatch
):
    """Each kept run cost ~500 memory maps (JAX's compiled updates); at about 130 runs a
    process reached vm.max_map_count and XLA's compiler segfaulted (the test suite did).
    Far from the limit they are kept: later runs reuse the small shared ones."""
    _train(tmp_path, "sac", name="first")
    before = training.memory_maps()
    # room for a run's ~500 maps below the threshold, wherever the test process stands now
    room = training.memory_map_share() + 0.05
    monkeypatch.setattr(training, "MAP_SHARE_BEFORE_FREEING", room)
    _train(tmp_path, "sac", name="kept")
    kept = training.memory_maps()
    assert kept - before > 200
    monkeypatch.setattr(training, "MAP_SHARE_BEFORE_FREEING", 0.0)  # as if near the limit
    _train(tmp_path, "sac", name="freed")
    freed = training.memory_maps()
    assert freed < kept - 200
    for i in range(2):
        _train(tmp_path, "sac", name=f"again{i}")
    assert training.memory_maps() - freed < 100
    assert 0 < training.memory_map_share() < 1
