"""Run many jobs on a local pool of pinned processes; failures are collected, not raised.

Two-thread PyTorch or JAX slows several-fold next to another busy process on a small machine,
so every worker owns its share of the cores (``os.sched_setaffinity``, the only limit JAX
obeys) and BLAS / OpenMP / torch use that many threads. A job whose run directory exists is
resumed (or reused when finished), so an interrupted batch picks up where it stopped.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import traceback
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lcer.experiments.jobs import Job, Rows, TrainJob

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

__all__ = ["Job", "Outcome", "TrainJob", "core_shares", "limit_threads", "run_jobs"]


@dataclass
class Outcome:
    """What became of one job: its progress rows, or the error that stopped it."""

    job: Job
    rows: Rows
    error: str | None = None
    skipped: bool = False  # already finished before this call

    @property
    def ok(self) -> bool:
        return self.error is None


def execute(job: Job, out: str) -> tuple[Rows, str | None]:
    """Run one job; an exception becomes its error text (the traceback's last lines)."""
    try:
        return job.run(out), None
    except Exception as exc:
        tail = "".join(traceback.format_exception(exc)[-3:]).strip()
        return [], f"{type(exc).__name__}: {exc}\n{tail}"


def limit_threads(n_threads: int) -> None:
    """Thread pools of BLAS, OpenMP and torch sized to the cores this process may use."""
    for name in THREAD_VARIABLES:
        os.environ[name] = str(n_threads)
    if n_threads == 1:
        os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")
    try:
        import torch

        torch.set_num_threads(n_threads)
    except ImportError:  # pragma: no cover
        pass


def core_shares(cores: list[int], workers: int) -> list[list[int]]:
    """Split ``cores`` into ``workers`` disjoint, nearly equal groups."""
    return [cores[i::workers] for i in range(workers)]


def _pin_worker(shares: Any) -> None:
    share = shares.get()
    os.sched_setaffinity(0, set(share))
    limit_threads(len(share))


def run_jobs(
    jobs: list[Job],
    out: str | Path,
    workers: int | None = None,
    on_done: Callable[[Outcome], None] | None = None,
) -> list[Outcome]:
    """Run ``jobs`` on ``workers`` pinned processes (default: one per usable core), finished
    runs skipped; one ``Outcome`` per job, in the order of ``jobs``."""
    names = [job.name for job in jobs]
    if len(set(names)) != len(names):
        raise ValueError("run_jobs: two jobs share a run directory name (env, agent, seed)")
    outcomes: list[Outcome | None] = [None] * len(jobs)
    todo = []
    for i, job in enumerate(jobs):
        if job.is_finished(out):
            outcomes[i] = Outcome(job, job.run(out), skipped=True)  # reads the rows only
            if on_done is not None:
                on_done(outcomes[i])
        else:
            todo.append(i)
    cores = sorted(os.sched_getaffinity(0))
    workers = min(workers or len(cores), len(cores), max(len(todo), 1))
    context = mp.get_context("spawn")  # no inherited JAX / torch thread pools
    manager = context.Manager()
    queue = manager.Queue()
    for share in core_shares(cores, workers):
        queue.put(share)
    pool = ProcessPoolExecutor(
        workers, mp_context=context, initializer=_pin_worker, initargs=(queue,)
    )
    try:
        futures = {pool.submit(execute, jobs[i], str(out)): i for i in todo}
        for future in as_completed(futures):
            i = futures[future]
            try:
                rows, error = future.result()
            except Exception as exc:
                rows, error = [], f"worker failed: {type(exc).__name__}: {exc}"
            outcomes[i] = Outcome(jobs[i], rows, error)
            if on_done is not None:
                on_done(outcomes[i])
    except BaseException:
        # Ctrl-C / SIGTERM: stop the workers now; their runs resume from their checkpoints
        processes = list(getattr(pool, "_processes", {}).values())
        for process in processes:
            process.terminate()
        for process in processes:  # gone now, so that exiting never waits on a worker
            process.join(timeout=10)
            if process.is_alive():
                process.kill()
        pool.shutdown(wait=False, cancel_futures=True)
        manager.shutdown()
        raise
    pool.shutdown()
    manager.shutdown()
    return [outcome for outcome in outcomes if outcome is not None]
