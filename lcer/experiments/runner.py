"""Run many ``lcer train`` jobs on a local pool, one pinned core and one thread per worker.

Two-thread PyTorch or JAX slows several-fold next to another busy process on a small machine,
so every worker owns one core (``os.sched_setaffinity``, the only limit JAX obeys) and BLAS /
OpenMP / torch use one thread. A job whose run directory exists is resumed (or skipped when
finished), so an interrupted batch picks up where it stopped.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@dataclass(frozen=True)
class Job:
    env: str
    agent: str
    seed: int
    overrides: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        from lcer.training import default_run_name

        return default_run_name(self.env, self.agent, self.seed)


def run_job(job: Job, out: str | Path) -> list[dict[str, float]]:
    """Train, resume or reuse the job's run directory under ``out``; its progress rows."""
    from lcer.rundir import RunDirectory
    from lcer.training import resume, train

    path = Path(out) / job.name
    if RunDirectory(path).config_path.exists():
        return resume(path, progress=False).rows
    return train(
        job.env,
        job.agent,
        seed=job.seed,
        out=out,
        name=job.name,
        progress=False,
        **job.overrides,
    ).rows


def _pin_worker(cores: Any) -> None:
    core = cores.get()
    os.sched_setaffinity(0, {core})
    for name in THREAD_VARIABLES:
        os.environ[name] = "1"
    os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass


def run_jobs(
    jobs: list[Job],
    out: str | Path,
    workers: int | None = None,
    on_done: Callable[[Job, list[dict[str, float]]], None] | None = None,
) -> list[list[dict[str, float]]]:
    """Run ``jobs`` on ``workers`` pinned processes (default: one per usable core); the
    progress rows of each job, in the order of ``jobs``."""
    cores = sorted(os.sched_getaffinity(0))
    workers = min(workers or len(cores), len(cores), max(len(jobs), 1))
    context = mp.get_context("spawn")  # no inherited JAX / torch thread pools
    queue = context.Manager().Queue()
    for core in cores[:workers]:
        queue.put(core)
    names = [job.name for job in jobs]
    if len(set(names)) != len(names):
        raise ValueError("run_jobs: two jobs share a run directory name (env, agent, seed)")
    results: list[list[dict[str, float]]] = [[] for _ in jobs]
    with ProcessPoolExecutor(
        workers, mp_context=context, initializer=_pin_worker, initargs=(queue,)
    ) as pool:
        futures = {pool.submit(run_job, job, str(out)): i for i, job in enumerate(jobs)}
        for future in as_completed(futures):
            i = futures[future]
            results[i] = future.result()
            if on_done is not None:
                on_done(jobs[i], results[i])
    return results
