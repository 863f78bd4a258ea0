"""The pinned worker pool: jobs run on their own cores, a rerun reuses finished runs, and a
failing job is reported without stopping the others."""

import ast
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from conftest import TINY_RUN

from lcer.experiments.jobs import Job, Rows
from lcer.experiments.runner import TrainJob, core_shares, run_jobs, usable_cores

TINY = {**TINY_RUN, "steps": 200, "eval_episodes": 2, "framework": "sb3"}


def test_jobs_run_in_parallel_and_a_rerun_reuses_them(tmp_path):
    jobs = [TrainJob("InvertedPendulum-v5", "sac", seed, TINY) for seed in (0, 1)]
    first = run_jobs(jobs, tmp_path, workers=2)
    assert all(o.ok and not o.skipped for o in first)
    assert [[row["timesteps"] for row in o.rows] for o in first] == [[100, 200], [100, 200]]
    stamps = [(tmp_path / job.name / "progress.csv").stat().st_mtime_ns for job in jobs]
    again = run_jobs(jobs, tmp_path, workers=2)
    assert all(o.skipped for o in again)
    columns = ("timesteps", "wall_time_s", "eval_mean", "gradient_steps")
    for second, before in zip(again, first, strict=True):
        assert [[r[c] for c in columns] for r in second.rows] == [
            [r[c] for c in columns] for r in before.rows
        ]
    assert [(tmp_path / job.name / "progress.csv").stat().st_mtime_ns for job in jobs] == stamps


def test_a_failing_job_is_reported_and_the_others_finish(tmp_path):
    good = TrainJob("InvertedPendulum-v5", "sac", 0, TINY)
    bad = TrainJob("InvertedPendulum-v5", "sac", 1, {**TINY, "batch_size": 0})
    outcomes = run_jobs([bad, good], tmp_path, workers=2)
    assert [o.ok for o in outcomes] == [False, True]
    assert "batch_size must be a positive integer, got 0" in outcomes[0].error
    assert outcomes[1].rows[-1]["timesteps"] == 200


def test_duplicate_job_names_are_refused(tmp_path):
    job = TrainJob("InvertedPendulum-v5", "sac", 0, TINY)
    with pytest.raises(ValueError, match="share a run directory"):
        run_jobs([job, job], tmp_path)


def test_core_shares_split_disjointly():
    assert core_shares([0, 1, 2, 3, 4], 2) == [[0, 2, 4], [1, 3]]
    assert core_shares([0, 1], 2) == [[0], [1]]


class ProbeJob(Job):
    """A job that trains nothing and reports what its worker process sees."""

    def check(self) -> None:
        pass

    def mismatch(self, out: str | Path) -> str | None:
        return None


@dataclass(frozen=True)
class WhereJob(ProbeJob):
    """Reports the cores and thread budget its worker process was given."""

    env: str = "where"
    agent: str = "cores"
    seed: int = 0

    def run(self, out: str | Path) -> Rows:
        threads = os.environ["OMP_NUM_THREADS"]
        return [{"cores": sorted(os.sched_getaffinity(0)), "threads": threads}]


def test_cores_keep_the_workers_on_those_cores(tmp_path):
    last = usable_cores()[-1]
    jobs = [WhereJob(seed=seed) for seed in (0, 1)]
    outcomes = run_jobs(jobs, tmp_path, cores=[last])  # one suite per core: one worker there
    assert [o.rows for o in outcomes] == [[{"cores": [last], "threads": "1"}]] * 2
    everywhere = run_jobs([WhereJob()], tmp_path, workers=1)
    assert everywhere[0].rows[0]["cores"] == usable_cores()


def test_a_core_this_process_may_not_use_is_refused_by_number():
    allowed = os.sched_getaffinity(0)  # not always core 0: a pinned pytest worker, taskset
    taken = max(allowed) + 1
    with pytest.raises(ValueError, match=f"cores: {taken} not usable here; this process may run"):
        run_jobs([WhereJob()], "unused", cores=[min(allowed), taken])
    with pytest.raises(ValueError, match="at least one core"):
        usable_cores([])


@dataclass(frozen=True)
class CallerJob(ProbeJob):
    """Reports what its worker started with: the caller's directory and environment, and
    whether the module it names in ``imports`` was imported before it ran."""

    env: str = "caller"
    agent: str = "view"
    seed: int = 0

    @property
    def imports(self) -> tuple[str, ...]:
        return ("xml.dom.minidom",)  # imported by nothing else here

    def run(self, out: str | Path) -> Rows:
        return [
            {
                "cwd": os.getcwd(),
                "mark": os.environ.get("LCER_CALLER_MARK"),
                "preloaded": "xml.dom.minidom" in sys.modules,
                "forked_by_the_caller": os.getppid() == int(os.environ["LCER_CALLER_PID"]),
            }
        ]


CALLER = """
import os, sys
from pathlib import Path
sys.path.insert(0, {tests!r})
from test_runner import CallerJob
from lcer.experiments.runner import run_jobs
os.environ["LCER_CALLER_PID"] = str(os.getpid())
print(run_jobs([CallerJob(seed=0)], {out!r}, workers=1)[0].rows[0])
os.environ["LCER_CALLER_MARK"] = "set after the first pool"
os.chdir({here!r})
print(run_jobs([CallerJob(seed=1)], {out!r}, workers=1)[0].rows[0])
"""


def test_workers_fork_from_a_server_with_the_jobs_imports_and_take_the_callers_state(tmp_path):
    """A fresh interpreter per job spent about 10 s importing the training stack: workers
    fork from one server that imported it, yet each starts where the caller stands now."""
    here = tmp_path / "here"
    here.mkdir()
    script = CALLER.format(tests=str(Path(__file__).parent), out=str(tmp_path), here=str(here))
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=True
    )
    first, second = (ast.literal_eval(line) for line in done.stdout.splitlines()[-2:])
    assert first == {
        "cwd": os.getcwd(),
        "mark": None,
        "preloaded": True,
        "forked_by_the_caller": False,
    }
    assert second == {**first, "cwd": str(here), "mark": "set after the first pool"}
