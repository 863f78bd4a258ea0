"""The pinned worker pool: jobs run on their own core, and a rerun reuses finished runs."""

import pytest

from lcer.experiments.runner import Job, run_jobs

TINY = {
    "steps": 200,
    "learning_starts": 100,
    "eval_every": 100,
    "eval_episodes": 2,
    "net_arch": [16, 16],
    "batch_size": 16,
}


def test_jobs_run_in_parallel_and_a_rerun_reuses_them(tmp_path):
    jobs = [Job("InvertedPendulum-v5", "sac", seed, TINY) for seed in (0, 1)]
    first = run_jobs(jobs, tmp_path, workers=2)
    assert [[row["timesteps"] for row in rows] for rows in first] == [[100, 200], [100, 200]]
    stamps = [(tmp_path / job.name / "progress.csv").stat().st_mtime_ns for job in jobs]
    again = run_jobs(jobs, tmp_path, workers=2)
    columns = ("timesteps", "wall_time_s", "eval_mean", "gradient_steps")
    for rows_again, rows_first in zip(again, first, strict=True):
        assert [[r[c] for c in columns] for r in rows_again] == [
            [r[c] for c in columns] for r in rows_first
        ]
    assert [(tmp_path / job.name / "progress.csv").stat().st_mtime_ns for job in jobs] == stamps


def test_duplicate_job_names_are_refused(tmp_path):
    job = Job("InvertedPendulum-v5", "sac", 0, TINY)
    with pytest.raises(ValueError, match="share a run directory"):
        run_jobs([job, job], tmp_path)
