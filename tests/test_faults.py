"""Faults a long suite must survive: a worker killed with SIGKILL, an env that raises
mid-episode, a full disk during a checkpoint, and two suites started on one folder."""

from __future__ import annotations

import errno
import os
import signal
import subprocess
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import pytest
from conftest import TINY_RUN
from test_rundir import _row

from lcer.config import resolve_config
from lcer.experiments.runner import ERROR_FILE, TrainJob, run_jobs
from lcer.rundir import CheckpointWriteError, RunDirectory

FAULTS = "LCER_TEST_FAULTS"  # set: the faulty envs fail at their FAULT_STEP-th step
FAULT_STEP = 260  # after the checkpoint at policy step 100 (env step 200)
TINY = {**TINY_RUN, "steps": 300, "framework": "sb3"}


class FaultyPendulum(gym.Wrapper):
    """InvertedPendulum that, while ``LCER_TEST_FAULTS`` is set, fails at its process'
    ``FAULT_STEP``-th training step (``mode``: raise, or SIGKILL its own process)."""

    steps = 0

    def __init__(self, mode: str, **kwargs):
        super().__init__(gym.make("InvertedPendulum-v5", **kwargs))
        self.mode = mode

    def step(self, action):
        FaultyPendulum.steps += 1
        if os.environ.get(FAULTS) and FaultyPendulum.steps == FAULT_STEP:
            if self.mode == "kill":
                os.kill(os.getpid(), signal.SIGKILL)
            raise RuntimeError(f"the simulator diverged at step {FAULT_STEP}")
        return self.env.step(action)


for _mode in ("raise", "kill"):
    gym.register(
        f"lcer-faults/Pendulum-{_mode}-v0",
        entry_point=FaultyPendulum,
        kwargs={"mode": _mode},
        max_episode_steps=1000,
    )


@dataclass(frozen=True)
class FaultyEnvJob(TrainJob):
    """A TrainJob defined here, so that the worker that unpickles it imports this module
    and with it the registrations above."""


def test_a_killed_worker_and_a_raising_env_fail_alone_and_a_rerun_resumes_them(
    tmp_path, monkeypatch
):
    jobs = [
        FaultyEnvJob("lcer-faults/Pendulum-raise-v0", "sac", 0, TINY),
        FaultyEnvJob("lcer-faults/Pendulum-kill-v0", "sac", 0, TINY),
        TrainJob("InvertedPendulum-v5", "sac", 0, TINY),
    ]
    monkeypatch.setenv(FAULTS, "1")
    first = run_jobs(jobs, tmp_path, workers=2)
    assert [o.ok for o in first] == [False, False, True]
    assert "RuntimeError: the simulator diverged at step 260" in first[0].error
    assert "killed by SIGKILL (signal 9)" in first[1].error
    for outcome in first[:2]:  # the cause is kept in the run's own directory
        assert (tmp_path / outcome.job.name / ERROR_FILE).read_text().strip() == outcome.error
    assert not (tmp_path / jobs[2].name / ERROR_FILE).exists()
    # the killed run left its checkpoint at step 100 and that step's row
    killed = RunDirectory(tmp_path / jobs[1].name)
    assert [r["timesteps"] for r in killed.read_progress()] == [100]

    monkeypatch.delenv(FAULTS)
    again = run_jobs(jobs, tmp_path, workers=2)
    assert all(o.ok for o in again)
    assert [o.skipped for o in again] == [False, False, True]  # only the failed ones ran
    for outcome in again:
        assert [r["timesteps"] for r in outcome.rows] == [100, 200, 300]  # nothing twice
        assert not (tmp_path / outcome.job.name / ERROR_FILE).exists()


# ------------------------------------------------------------------ disk full
class BigModel:
    """Writes ``size`` bytes per file, like a model and its buffer."""

    def __init__(self, size: int) -> None:
        self.size = size

    def save(self, path):
        path.write_bytes(os.urandom(self.size))

    save_replay_buffer = save

    def get_vec_normalize_env(self):
        return None


@pytest.fixture
def small_tmpfs(tmp_path):
    """A 1 MiB tmpfs (needs the right to mount, as root on the project's machines)."""
    mount = tmp_path / "tmpfs"
    mount.mkdir()
    result = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mount)], capture_output=True
    )
    if result.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {result.stderr.decode().strip()}")
    yield mount
    subprocess.run(["umount", str(mount)], check=False)


def test_a_full_disk_during_a_checkpoint_keeps_the_previous_one(small_tmpfs):
    run = RunDirectory.create(small_tmpfs / "run", resolve_config("InvertedPendulum-v5", "sac"))
    run.save_checkpoint(BigModel(200_000), 1000, {"wall_time_s": 1.0, "row": _row(1000)})
    with pytest.raises(CheckpointWriteError) as raised:
        run.save_checkpoint(BigModel(400_000), 2000, {"wall_time_s": 2.0, "row": _row(2000)})
    message = str(raised.value)
    assert "could not write checkpoint step_0000002000" in message
    assert "No space left on device" in message and "step_0000001000 is intact" in message
    assert raised.value.__cause__.errno == errno.ENOSPC
    assert [c.name for c in run.checkpoints()] == ["step_0000001000"]
    assert run.checkpoint_problem(run.checkpoints()[0]) is None
    assert not list(run.checkpoints_dir.glob(".tmp_*"))  # the half-written one is gone


def test_lcer_train_stops_on_a_full_disk_with_one_line_and_resumes(tmp_path, monkeypatch, capsys):
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    from lcer.cli import main

    original = OffPolicyAlgorithm.save_replay_buffer
    calls = []

    def full_on_second_save(self, path):
        calls.append(path)
        if len(calls) == 2:
            with open(path, "wb") as handle:
                handle.write(b"partial")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        return original(self, path)

    monkeypatch.setattr(OffPolicyAlgorithm, "save_replay_buffer", full_on_second_save)
    args = ["train", "--env", "InvertedPendulum-v5", "--agent", "sac", "--out", str(tmp_path)]
    for key, value in TINY.items():
        if key != "framework":
            args += [f"--{key.replace('_', '-')}", ",".join(map(str, np.atleast_1d(value)))]
    assert main([*args, "--no-progress"]) == 1
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and "could not write checkpoint step_0000000200" in err[0]
    assert "step_0000000100 is intact" in err[0] and "--resume" in err[0]
    run = RunDirectory(tmp_path / "InvertedPendulum-v5_sac_s0")
    assert [r["timesteps"] for r in run.read_progress()] == [100]

    monkeypatch.setattr(OffPolicyAlgorithm, "save_replay_buffer", original)
    assert main(["train", "--resume", str(run.path), "--no-progress"]) == 0
    assert [r["timesteps"] for r in run.read_progress()] == [100, 200, 300]


# ------------------------------------------------------------------ two suites, one folder
def test_a_second_suite_on_the_same_folder_refuses_with_one_line(tmp_path, capsys):
    from test_suite import tiny_suite

    from lcer.cli import main
    from lcer.experiments.suite import exclusive_use

    suite, out = tiny_suite(tmp_path), tmp_path / "out"
    out.mkdir()
    with exclusive_use(out):  # as a first `lcer suite run` holds it
        with pytest.raises(SystemExit) as raised:
            main(["suite", "run", str(suite), "--out", str(out)])
    assert raised.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is in use by another `lcer suite run` (pid " in err[0]
    assert not list(out.glob("InvertedPendulum*"))  # nothing ran
    with exclusive_use(out):  # released when its holder is done
        pass
