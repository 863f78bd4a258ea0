"""The same jobs as Ray tasks on an existing Ray cluster (one task per run).

Every node needs lcer installed and ``out`` on a filesystem all nodes share; the run
directories are the ones the local pool writes, so ``lcer report`` reads either. Each task
declares its CPUs (and GPUs) to Ray's scheduler and sizes its thread pools to them.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from lcer.experiments.jobs import Job, Rows
from lcer.experiments.runner import (
    THREAD_VARIABLES,
    Outcome,
    execute,
    limit_threads,
    record_failure,
)


def _task(job: Job, out: str, n_threads: int) -> tuple[Rows, str | None]:
    limit_threads(n_threads)
    return execute(job, out)


def is_authentication_error(exc: BaseException) -> bool:
    """Ray >= 2.52 refuses a client without the cluster's token with ``AuthenticationError``."""
    try:
        from ray.exceptions import AuthenticationError
    except ImportError:  # a Ray without token authentication
        return False
    return isinstance(exc, AuthenticationError)


def authentication_message(target: str, exc: BaseException) -> str:
    """One line that says what the client lacks and where to put it."""
    reason = str(exc).split(". ")[0].strip().rstrip(".")
    where = os.environ.get("RAY_AUTH_TOKEN_PATH")
    source = f"RAY_AUTH_TOKEN_PATH={where}" if where else "~/.ray/auth_token"
    return (
        f"the Ray cluster at {target!r} refused this client's authentication token "
        f"({reason}; this client reads {source}): run `ray get-auth-token` on the head "
        "node and put that token in a file that RAY_AUTH_TOKEN_PATH names (or in "
        "~/.ray/auth_token) on this machine"
    )


def run_jobs_ray(
    jobs: list[Job],
    out: str | Path,
    *,
    address: str | None = None,
    cpus_per_run: int = 1,
    gpus_per_run: float = 0,
    on_done: Callable[[Outcome], None] | None = None,
) -> list[Outcome]:
    """Submit every unfinished job to the cluster at ``address`` (default: ``RAY_ADDRESS``,
    else a cluster started on this machine with ``ray start --head``)."""
    try:
        import ray
    except ImportError:
        raise ValueError("--backend ray needs Ray: pip install 'lcer[ray]'") from None
    if cpus_per_run < 1:
        raise ValueError(f"cpus_per_run must be at least 1, got {cpus_per_run}")
    out = str(Path(out).resolve())
    env_vars = {name: str(cpus_per_run) for name in THREAD_VARIABLES}
    target = address or os.environ.get("RAY_ADDRESS") or "auto"
    try:
        ray.init(
            address=target,
            runtime_env={"env_vars": env_vars},
            ignore_reinit_error=True,
            log_to_driver=False,
        )
    except ConnectionError as exc:  # Ray's AuthenticationError is a ConnectionError too
        ray.shutdown()
        if is_authentication_error(exc):
            raise ValueError(authentication_message(target, exc)) from None
        raise ValueError(
            f"no Ray cluster at {target!r} ({exc}); start one with `ray start --head` or "
            "give --address HOST:PORT"
        ) from None
    remote = ray.remote(num_cpus=cpus_per_run, num_gpus=gpus_per_run, max_retries=0)(_task)
    outcomes: dict[int, Outcome] = {}
    pending = {}
    for i, job in enumerate(jobs):
        if job.is_finished(out):
            outcomes[i] = Outcome(job, job.run(out), skipped=True)
            if on_done is not None:
                on_done(outcomes[i])
        else:
            pending[remote.remote(job, out, cpus_per_run)] = i
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            i = pending.pop(ready[0])
            try:
                rows, error = ray.get(ready[0])
            except Exception as exc:
                rows, error = [], f"ray task failed: {type(exc).__name__}: {exc}"
            record_failure(out, jobs[i], error)  # the results folder is shared by the nodes
            outcomes[i] = Outcome(jobs[i], rows, error)
            if on_done is not None:
                on_done(outcomes[i])
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    finally:
        ray.shutdown()
    return [outcomes[i] for i in sorted(outcomes)]
