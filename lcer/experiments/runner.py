"""Run many jobs on a local pool of pinned processes; failures are collected, not raised.

Two-thread PyTorch or JAX slows several-fold next to another busy process on a small machine,
so every worker owns its share of the cores (``os.sched_setaffinity``, the only limit JAX
obeys) and BLAS / OpenMP / torch use that many threads (``pin_to_cores``). A job
whose run directory exists is resumed (or reused when finished), so an interrupted batch
picks up where it stopped.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sys
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from multiprocessing.context import ForkServerContext
from pathlib import Path
from typing import Any, cast

from lcer.experiments.jobs import Job, Rows, TrainJob

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
ERROR_FILE = "error.txt"
STOP_GRACE_S = 60  # a stopped worker's time to checkpoint the step it is at

__all__ = [
    "Job",
    "Outcome",
    "TrainJob",
    "core_shares",
    "death_message",
    "limit_threads",
    "pin_to_cores",
    "record_failure",
    "run_jobs",
    "usable_cores",
    "worker_context",
]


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


def usable_cores(cores: list[int] | None = None) -> list[int]:
    """The cores a pool runs on: ``cores`` (one suite per core: ``--cores 1``), each one this
    process may use, or every core it may use."""
    allowed = sorted(os.sched_getaffinity(0))
    if cores is None:
        return allowed
    if not cores:
        raise ValueError("cores: expected at least one core number")
    outside = sorted(set(cores) - set(allowed))
    if outside:
        raise ValueError(
            f"cores: {', '.join(map(str, outside))} not usable here; this process may run "
            f"on cores {', '.join(map(str, allowed))}"
        )
    return sorted(set(cores))


def pin_to_cores(cores: list[int]) -> None:
    """This process on ``cores``, with BLAS / OpenMP / torch pools of that many threads.

    A thread keeps the affinity it was started with, so this must come before JAX or torch
    start their pools. In ``lcer train --cores`` numpy is loaded by then (its settings), and
    its OpenBLAS threads, started before the pin, may run elsewhere: they are cut to the new
    count in place (threadpoolctl), so they stay idle. A suite's worker is forked with one
    thread, so every thread it starts stays on ``cores``. Thread counts do not change the
    numbers (``tests/test_stream_replay.py``)."""
    import threadpoolctl

    os.sched_setaffinity(0, set(cores))
    limit_threads(len(cores))
    threadpoolctl.threadpool_limits(limits=len(cores))


def worker_context(imports: list[str]) -> ForkServerContext:
    """Workers forked from a server that has imported ``imports`` once.

    A fresh interpreter spends about 10 s of a core importing torch, SB3 and scikit-learn
    (more with JAX), longer than a short job trains; forked, each further worker starts at
    once. The server imports but computes nothing, so it starts no JAX, torch or OpenMP
    thread pool, and a forked worker pins itself before any pool starts, as a spawned one
    did. The server lives as long as this process and keeps the imports of the first pool
    that started it. A worker takes the caller's working directory and environment as they
    are at its start (``_job_process``), but a setting a library reads only on import
    (``JAX_PLATFORMS``, say) is read at the server's start."""
    context = mp.get_context("forkserver")
    context.set_forkserver_preload(imports)  # a module not installed is skipped
    return context


def _job_process(
    job: Job, out: str, share: list[int], conn: Connection, environ: dict[str, str]
) -> None:
    """A worker: with the caller's environment, pinned to ``share``, runs one job and sends
    back ``(rows, error)``. Ctrl-C reaches the whole process group; the suite stops its
    workers itself (SIGTERM), once.

    multiprocessing gives a forked worker the caller's working directory and ``sys.path``,
    not its environment. The caller's variables are set over the server's; those that the
    server's imports added (``KMP_INIT_AT_FORK``, say) stay, as a fresh interpreter's own
    imports would have set them."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.environ.update(environ)
    pin_to_cores(share)
    try:
        conn.send(execute(job, out))
    except KeyboardInterrupt as stop:  # a stop is expected: one line, not a traceback
        from lcer.training import stop_message

        print(f"lcer suite: {job.name} {stop_message(stop)}", file=sys.stderr, flush=True)
    conn.close()


def death_message(exitcode: int | None) -> str:
    """Why a worker ended without sending its result."""
    if exitcode is not None and exitcode < 0:
        name = signal.Signals(-exitcode).name if -exitcode in signal.valid_signals() else "?"
        cause = " (out of memory, or killed by hand)" if -exitcode == signal.SIGKILL else ""
        return f"the worker process was killed by {name} (signal {-exitcode}){cause}"
    return f"the worker process exited with code {exitcode} before reporting a result"


def record_failure(out: str | Path, job: Job, error: str | None) -> None:
    """``RUN_DIR/error.txt`` holds why the run's last attempt failed; a success removes it."""
    path = Path(out) / job.name / ERROR_FILE
    if error is None:
        path.unlink(missing_ok=True)
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"{error}\n", encoding="utf-8")


def run_jobs(
    jobs: list[Job],
    out: str | Path,
    workers: int | None = None,
    on_done: Callable[[Outcome], None] | None = None,
    cores: list[int] | None = None,
) -> list[Outcome]:
    """Run ``jobs`` on ``workers`` pinned processes (default: one per core of ``cores``, or
    of every usable core), finished runs skipped; one ``Outcome`` per job, in the order of
    ``jobs``.

    Each job runs in a fresh process (forked from a server that has only imported the
    training stack, so no JAX or torch thread pool is inherited: ``worker_context``).
    A job that raises, and a worker that dies (SIGKILL, out of memory), fail that job alone:
    its error goes into its ``Outcome`` and its run directory's ``error.txt``, and the other
    jobs go on. A rerun resumes exactly the jobs that did not finish.
    """
    cores = usable_cores(cores)  # a core this process may not use is refused before any run
    names = [job.name for job in jobs]
    if len(set(names)) != len(names):
        raise ValueError("run_jobs: two jobs share a run directory name (env, agent, seed)")
    outcomes: list[Outcome | None] = [None] * len(jobs)
    pending = []
    for i, job in enumerate(jobs):
        if job.is_finished(out):
            outcome = outcomes[i] = Outcome(job, job.run(out), skipped=True)  # reads rows only
            if on_done is not None:
                on_done(outcome)
        else:
            pending.append(i)
    workers = min(workers or len(cores), len(cores), max(len(pending), 1))
    free = core_shares(cores, workers)
    context = worker_context(sorted({name for i in pending for name in jobs[i].imports}))
    running: dict[Connection, tuple[int, Any, list[int]]] = {}
    try:
        while pending or running:
            while pending and free:
                i, share = pending.pop(0), free.pop(0)
                receiver, sender = context.Pipe(duplex=False)
                process = context.Process(
                    target=_job_process,
                    args=(jobs[i], str(out), share, sender, dict(os.environ)),
                )
                process.start()
                sender.close()  # the child's end: EOF here once the child is gone
                running[receiver] = (i, process, share)
            for receiver in cast(list[Connection], wait(list(running))):
                i, process, share = running.pop(receiver)
                try:
                    rows, error = receiver.recv()
                except (EOFError, OSError):
                    process.join()
                    rows, error = [], death_message(process.exitcode)
                receiver.close()
                process.join()
                free.append(share)
                record_failure(out, jobs[i], error)
                outcome = outcomes[i] = Outcome(jobs[i], rows, error)
                if on_done is not None:
                    on_done(outcome)
    except BaseException:
        # Ctrl-C / SIGTERM: stop the workers; each checkpoints the step it is at (it finishes
        # that step or evaluation first), and one that takes too long is killed, to resume
        # from its previous checkpoint
        processes = [process for _, process, _ in running.values()]
        for process in processes:
            process.terminate()
        for process in processes:  # gone now, so that exiting never waits on a worker
            process.join(timeout=STOP_GRACE_S)
            if process.is_alive():
                process.kill()
                process.join()
        raise
    return [outcome for outcome in outcomes if outcome is not None]
