"""Read a folder of run directories (training and compute-time) into plain records."""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

from lcer.learners import run_label
from lcer.reporting.archive import RUN_MARKERS, run_folders
from lcer.reporting.stats import SMOOTHING, ema
from lcer.rundir import RunDirectory

Rows = list[dict[str, float]]


@dataclass
class RunRecord:
    env: str
    agent: str
    seed: int
    kind: str  # "training" or "compute-time"
    rows: Rows
    path: Path
    budget_s: float | None = None  # compute-time: the method passed this budget and stopped
    stopped_at: int | None = None  # ... after this many transitions

    @property
    def metric(self) -> str:
        """'success' (%) where the env reports ``is_success``, else 'return'."""
        rates = [row.get("eval_success_rate", math.nan) for row in self.rows]
        return "success" if any(r == r for r in rates) else "return"

    def value(self, row: dict[str, float]) -> float:
        if self.kind == "compute-time":
            return float(row["cluster_update_time_s"])
        if self.metric == "success":
            return 100.0 * float(row["eval_success_rate"])
        return float(row["eval_mean"])

    count_warmup: bool = False  # steps include the random warm-up (runs of lcer < 0.2)

    def row_at(self, timesteps: int) -> dict[str, float] | None:
        """The progress row of step ``timesteps``, if the run evaluated there."""
        for row in self.rows:
            if int(row["timesteps"]) == timesteps:
                return row
        return None

    def at(self, timesteps: int) -> float | None:
        row = self.row_at(timesteps)
        return None if row is None else self.value(row)

    def smoothed_at(self, timesteps: int, weight: float = SMOOTHING) -> float | None:
        """The thesis' kind of number: the EMA of this run's curve (every evaluation row up
        to ``timesteps``, in order; see :func:`lcer.reporting.stats.ema`) at that step."""
        curve = [self.value(row) for row in self.rows if int(row["timesteps"]) <= timesteps]
        if self.at(timesteps) is None:
            return None
        return float(ema(curve, weight)[-1])


def collect_runs(folder: str | Path, exclude: Path | None = None) -> list[RunRecord]:
    """Every run directory below ``folder`` (checkpoints and ``exclude`` are not searched)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{str(folder)!r} is not a folder of run directories")
    records = []
    for path in run_folders(folder, exclude=exclude):
        marker = next(path / name for name in RUN_MARKERS if (path / name).is_file())
        meta = json.loads(marker.read_text(encoding="utf-8"))
        kind = "compute-time" if marker.name == "compute_time.json" else "training"
        run = RunDirectory(path)
        rows = run.read_progress()
        label = run_label(meta.get("algo", "sac"), meta["agent"])  # older runs: SAC
        record = RunRecord(meta["env"], label, int(meta["seed"]), kind, rows, path)
        # a config without the key was written before the thesis' step counting
        record.count_warmup = kind == "training" and bool(meta.get("count_warmup", True))
        state = run.finished_state() or {}
        if kind == "compute-time" and state.get("over_budget"):
            record.budget_s = float(meta.get("budget_s", math.nan))
            record.stopped_at = int(state["timesteps"])
        if rows or record.budget_s is not None:  # over budget before its first checkpoint
            records.append(record)
    return one_record_per_run(records)


def one_record_per_run(records: list[RunRecord]) -> list[RunRecord]:
    """One record per (kind, env, agent, seed): the run directory that got furthest. Two
    copies of a run (a suite run again in a parent folder after one suite per core) would
    otherwise count as two seeds; each dropped copy is named in a warning."""
    best: dict[tuple[str, str, str, int], RunRecord] = {}
    for record in records:
        other = best.setdefault(_run_key(record), record)
        if other is not record:
            kept, dropped = sorted((other, record), key=_reach, reverse=True)
            warnings.warn(
                f"{dropped.path} is another copy of {kept.path} "
                f"({record.env} {record.agent} seed {record.seed}); the report uses the "
                "copy that got further",
                stacklevel=3,
            )
            best[_run_key(record)] = kept
    return [record for record in records if best[_run_key(record)] is record]


def _run_key(record: RunRecord) -> tuple[str, str, str, int]:
    return record.kind, record.env, record.agent, record.seed


def _reach(record: RunRecord) -> tuple[bool, float]:
    finished = RunDirectory(record.path).finished_state() is not None
    return finished, float(record.rows[-1]["timesteps"]) if record.rows else 0.0
