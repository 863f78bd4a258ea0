"""Where a suite's runs stand, and about how long the rest will take on one core.

Long suites run across working periods; before restarting one, or when writing down how far
it got, one wants each run's state without opening a model: finished, running now, stopped
(and the checkpoint a resume starts from: the steps after it are trained again), failed (the
first line of its ``error.txt``), or not begun. Read-only and cheap: it reads progress rows,
checkpoint names and run locks, never a model or a buffer, so it is safe beside a running suite.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, replace
from itertools import pairwise
from pathlib import Path

from lcer.experiments.jobs import ComputeTimeJob, Job, TrainJob
from lcer.experiments.runner import ERROR_FILE
from lcer.rundir import RunDirectory

STATES = ("finished", "running", "stopped", "failed", "pending")


@dataclass(frozen=True)
class RunStatus:
    """One run of a suite as its directory shows it now."""

    name: str
    env: str
    agent: str
    steps: int  # the run's budget
    state: str  # one of STATES
    last_step: int = 0  # the last evaluated step
    resume_step: int = 0  # where a resume starts: the newest checkpoint (0: from the start)
    wall_time_s: float = 0.0  # training wall time of the rows so far
    cpu_time_s: float | None = None  # the process's CPU time of them; None: not recorded
    rate_s: float | None = None  # wall seconds per step of a typical recent stretch (median_rate)
    error: str = ""  # why the last attempt failed
    remaining_s: float | None = None  # one core's time to finish; None: no rate measured yet
    folder: str = ""  # the suite folder below ``out`` that holds the run ("": ``out`` itself)
    mismatch: str = ""  # settings the run was made with that the suite no longer asks for

    @property
    def path(self) -> str:
        """The run directory relative to the suite's ``out``."""
        return f"{self.folder}/{self.name}" if self.folder else self.name


def job_budget(job: Job) -> int:
    if isinstance(job, TrainJob):
        return int(job.overrides["steps"])
    if isinstance(job, ComputeTimeJob):
        return job.steps
    raise TypeError(f"unknown job type {type(job).__name__}")


def suite_folders(out: str | Path) -> list[Path]:
    """``out`` and each folder below it that holds a suite of its own (its ``suite.json``):
    where one suite per core (``--out results/NAME/core1``) keeps its runs."""
    from lcer.experiments.suite import SUITE_FILE

    out = Path(out)
    nested = sorted(
        path.parent
        for path in out.rglob(SUITE_FILE)
        if path.parent != out and "checkpoints" not in path.relative_to(out).parts
    )
    return [out, *nested]


def holders(job: Job, folders: list[Path]) -> list[Path]:
    """The ones of ``folders`` (``suite_folders``' order) that hold ``job``'s run directory."""
    return [folder for folder in folders if (folder / job.name).is_dir()]


def run_status(job: Job, out: str | Path, folders: list[Path] | None = None) -> RunStatus:
    """The state of ``job``'s directory under ``out`` (or under one of ``folders``, the suite
    folders below it: the run that got furthest), without a time estimate."""
    found = [_status_in(job, folder, Path(out)) for folder in holders(job, folders or [Path(out)])]
    if not found:
        return RunStatus(job.name, job.env, job.agent, job_budget(job), state="pending")
    return max(found, key=lambda s: (s.state == "finished", max(s.last_step, s.resume_step)))


def _status_in(job: Job, folder: Path, out: Path) -> RunStatus:
    run = RunDirectory(folder / job.name)
    where = "" if folder == out else str(folder.relative_to(out))
    status = RunStatus(job.name, job.env, job.agent, job_budget(job), "pending", folder=where)
    rows = _progress_rows(run)
    last = rows[-1] if rows else {}
    wall = float(last.get("wall_time_s", 0.0))  # empty in rows of older lcer versions
    cpu = float(last.get("cpu_time_s", float("nan")))  # empty after resuming an older one
    status = replace(
        status,
        last_step=int(last.get("timesteps", 0)),
        wall_time_s=wall if wall == wall else 0.0,
        cpu_time_s=cpu if cpu == cpu else None,
        rate_s=median_rate(rows),
        mismatch=job.mismatch(folder) or "",
    )
    if run.finished_state() is not None:
        return replace(status, state="finished")
    resume_step = max(map(run.checkpoint_step, run.checkpoints()), default=0)
    if isinstance(job, ComputeTimeJob):
        resume_step = 0  # an unfinished compute-time run starts again (it is minutes)
    error_file = run.path / ERROR_FILE
    if run.in_use():
        state, error = "running", ""
    elif error_file.is_file():
        lines = error_file.read_text(encoding="utf-8").strip().splitlines()
        state, error = "failed", (lines[0] if lines else "")
    else:
        state, error = "stopped", ""
    return replace(status, state=state, resume_step=resume_step, error=error)


RECENT_STRETCHES = 10  # the stretches between evaluations that the time-to-go rate reads


def median_rate(rows: list[dict[str, float]], recent: int = RECENT_STRETCHES) -> float | None:
    """Wall seconds per step over the median of the run's ``recent`` newest stretches between
    two evaluation rows.

    A long run on a shared machine has stretches slowed by other work (a test run, a CI
    run): its mean rate carries them into every estimate, its median stretch does not. A run
    resumed on another machine keeps the older machine's stretches in its rows; the steps to
    come run where its newest ones did, so only those are read. The stretch before the first
    row (warm-up, compilation) is left out. ``None`` with fewer than two rows that carry a
    wall time."""
    if recent < 1:
        raise ValueError(f"recent must be at least 1 stretch, got {recent}")
    nan = float("nan")
    walls = [(row.get("timesteps", nan), row.get("wall_time_s", nan)) for row in rows]
    points = [(float(step), float(wall)) for step, wall in walls if step == step and wall == wall]
    rates = [
        (wall - wall_before) / (step - step_before)
        for (step_before, wall_before), (step, wall) in pairwise(points)
        if step > step_before and wall > wall_before
    ]
    return float(statistics.median(rates[-recent:])) if rates else None


def _progress_rows(run: RunDirectory, tries: int = 3) -> list[dict[str, float]]:
    """The run's rows; a row that its trainer is appending at this instant reads as half a
    line, so a failed read is tried again a moment later."""
    for attempt in range(tries):
        try:
            return run.read_progress()
        except (TypeError, ValueError):
            if attempt == tries - 1:
                raise
            time.sleep(0.2)
    return []


def job_statuses(jobs: list[Job], out: str | Path) -> list[RunStatus]:
    """Each job's state, in the suite's order, with the time it still needs on one core.

    The rate is the run's own (:func:`median_rate`), else the median of the steady rates of
    the folder's runs of the same env and agent, else, while it has a single row, its wall
    time over its steps (which carries the warm-up and compilation, hence the last choice),
    else the median of such rates of its peers; a run still without one has
    ``remaining_s = None``. A run kept in a suite folder below ``out`` (one suite per core) is
    found there. A running run goes on from its last step, a stopped or failed one from its
    newest checkpoint. The estimate is that of a machine as busy as in a run's typical recent
    stretch; stretches slowed by other work to come make it err short."""
    folders = suite_folders(out)
    statuses = [run_status(job, out, folders) for job in jobs]

    def first_row_rate(status: RunStatus) -> float | None:
        if status.rate_s is None and status.last_step > 0 and status.wall_time_s > 0:
            return status.wall_time_s / status.last_step
        return None

    steady: dict[tuple[str, str], list[float]] = {}
    rough: dict[tuple[str, str], list[float]] = {}
    for status in statuses:
        key = (status.env, status.agent)
        if status.rate_s is not None:
            steady.setdefault(key, []).append(status.rate_s)
        elif (rate := first_row_rate(status)) is not None:
            rough.setdefault(key, []).append(rate)

    def rate_of(status: RunStatus) -> float | None:
        key = (status.env, status.agent)
        for rate in (
            status.rate_s,
            statistics.median(steady[key]) if key in steady else None,
            first_row_rate(status),
            statistics.median(rough[key]) if key in rough else None,
        ):
            if rate is not None:
                return float(rate)
        return None

    estimated = []
    for status in statuses:
        if status.state == "finished":
            estimated.append(replace(status, remaining_s=0.0))
            continue
        rate = rate_of(status)
        start = status.last_step if status.state == "running" else status.resume_step
        remaining = None if rate is None else rate * max(status.steps - start, 0)
        estimated.append(replace(status, remaining_s=remaining))
    return estimated


def format_status(statuses: list[RunStatus]) -> str:
    """One line per run and a summary line: counts per state and the time still to come."""
    width = max((len(status.path) for status in statuses), default=0)
    lines = []
    for status in statuses:
        where = f"{status.last_step}/{status.steps}"
        notes = []
        if status.state in ("stopped", "failed", "running") and status.resume_step:
            notes.append(f"checkpoint {status.resume_step}")
        if status.wall_time_s:
            hours = f"{status.wall_time_s / 3600:.2f} h"
            if status.cpu_time_s is not None:  # below the wall time: a pause, a shared core
                hours += f" (CPU {status.cpu_time_s / 3600:.2f} h)"
            notes.append(hours if status.state == "finished" else f"{hours} so far")
        if status.state != "finished":
            notes.append(
                "to go: unknown (no rate yet)"
                if status.remaining_s is None
                else f"to go: {status.remaining_s / 3600:.2f} h"
            )
        if status.error:
            notes.append(f"error: {status.error}")
        if status.mismatch:
            notes.append(f"made with other settings ({status.mismatch}): a run refuses it")
        lines.append(f"  {status.state:8s} {status.path:{width}s} {where:>13s}  {'; '.join(notes)}")
    counts = {state: sum(s.state == state for s in statuses) for state in STATES}
    summary = ", ".join(f"{n} {state}" for state, n in counts.items() if n)
    open_runs = [s for s in statuses if s.state != "finished"]
    known = sum(s.remaining_s or 0.0 for s in open_runs)
    unknown = sum(s.remaining_s is None for s in open_runs)
    to_come = f"to come: {known / 3600:.1f} h of one core"
    if unknown and unknown == len(open_runs):  # nothing begun yet: "0.0 h" would mislead
        to_come = "to come: unknown (no run has a measured rate yet)"
    elif unknown:
        to_come += f", plus {unknown} run(s) without a measured rate"
    lines.append(f"{len(statuses)} runs: {summary or 'none'}; {to_come}")
    return "\n".join(lines)
