"""The run directory: resolved config, ``progress.csv``, checkpoints, final model.

Layout::

    RUN_DIR/config.json          the fully resolved RunConfig
    RUN_DIR/progress.csv         one row per evaluation (see PROGRESS_COLUMNS)
    RUN_DIR/tb/                  TensorBoard events (SB3 logger)
    RUN_DIR/checkpoints/step_N/  model.zip, replay_buffer.pkl, state.json (the last two kept)
    RUN_DIR/model.zip            the final model (+ vecnormalize.pkl with normalize_observations)
    RUN_DIR/state.json           written when the run finished

Writes are crash-safe: a checkpoint is built in a temporary folder and renamed into place,
and an evaluation row is appended only after the checkpoint that follows it is complete (the
checkpoint also carries the row), so every row in ``progress.csv`` survives a resume.
"""

from __future__ import annotations

import csv
import fcntl
import json
import math
import os
import shutil
from pathlib import Path
from typing import Any

from lcer.config import RunConfig

PROGRESS_COLUMNS = [
    "timesteps",  # the thesis' step: policy steps after the warm-up (see count_warmup)
    "env_steps",  # every env step, the warm-up's included
    "wall_time_s",
    "episodes",
    "gradient_steps",
    "cluster_updates",
    "cluster_update_time_s",
    "nonfinite_skipped",  # transitions the buffer dropped for NaN or inf (nonfinite="skip")
    "eval_mean",
    "eval_std",
    "eval_median",
    "eval_q25",
    "eval_q75",
    "eval_iqr",
    "eval_length",
    "eval_success_rate",
]
KEEP_CHECKPOINTS = 2
VEC_NORMALIZE = "vecnormalize.pkl"


class RunDirectory:
    """Reads and writes one run's files; knows nothing about training."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.config_path = self.path / "config.json"
        self.progress_path = self.path / "progress.csv"
        self.tensorboard_dir = self.path / "tb"
        self.checkpoints_dir = self.path / "checkpoints"
        self.final_model_path = self.path / "model.zip"
        self.state_path = self.path / "state.json"
        self._lock_handle: Any = None

    # ------------------------------------------------------------------ create / open
    @classmethod
    def create(cls, path: str | Path, config: RunConfig) -> RunDirectory:
        run = cls(path)
        if run.config_path.exists():
            raise ValueError(
                f"run directory {str(run.path)!r} already holds a run; continue it with "
                f"`lcer train --resume {run.path}` or choose another --out / --name"
            )
        run.path.mkdir(parents=True, exist_ok=True)
        _atomic_write(run.config_path, config.to_json() + "\n")
        return run

    @classmethod
    def open(cls, path: str | Path) -> RunDirectory:
        run = cls(path)
        if not run.config_path.is_file():
            raise ValueError(f"{str(run.path)!r} is not a run directory (no config.json)")
        return run

    def acquire(self) -> None:
        """Hold the run's lock until this process ends (a killed process frees it), so two
        processes never write one run. Idempotent for the holder."""
        if self._lock_handle is not None:
            return
        handle = (self.path / ".lock").open("w")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            raise ValueError(
                f"run directory {str(self.path)!r} is in use by another lcer process"
            ) from None
        self._lock_handle = handle

    def release(self) -> None:
        if self._lock_handle is not None:
            self._lock_handle.close()
            self._lock_handle = None

    def config(self) -> RunConfig:
        return RunConfig.from_json_file(self.config_path)

    # ------------------------------------------------------------------ progress rows
    def read_progress(self) -> list[dict[str, float]]:
        if not self.progress_path.exists():
            return []
        with self.progress_path.open(newline="") as handle:
            return [
                {key: _number(value) for key, value in row.items()}
                for row in csv.DictReader(handle)
            ]

    def append_progress(self, row: dict[str, float]) -> None:
        new_file = not self.progress_path.exists()
        if not new_file and self._progress_header() != PROGRESS_COLUMNS:
            # a run from an older lcer: rewrite its rows under today's columns first
            self._write_progress(self.read_progress())
        with self.progress_path.open("a", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=PROGRESS_COLUMNS)
            if new_file:
                writer.writeheader()
            writer.writerow({key: _cell(row.get(key)) for key in PROGRESS_COLUMNS})
            handle.flush()
            os.fsync(handle.fileno())

    def restore_progress(self, until: int, last_row: dict[str, float] | None) -> int:
        """Keep the rows up to step ``until`` (those after it will be evaluated again) and
        make sure the checkpoint's own row is there. Returns the number of rows kept."""
        rows = [row for row in self.read_progress() if row["timesteps"] <= until]
        if last_row is not None and not any(r["timesteps"] == last_row["timesteps"] for r in rows):
            rows.append(last_row)
        self._write_progress(rows)
        return len(rows)

    def _progress_header(self) -> list[str]:
        with self.progress_path.open(newline="") as handle:
            return next(csv.reader(handle), [])

    def _write_progress(self, rows: list[dict[str, float]]) -> None:
        tmp = self.progress_path.with_suffix(".csv.tmp")
        with tmp.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=PROGRESS_COLUMNS)
            writer.writeheader()
            for row in rows:
                writer.writerow({key: _cell(row.get(key)) for key in PROGRESS_COLUMNS})
        os.replace(tmp, self.progress_path)

    # ------------------------------------------------------------------ checkpoints
    def save_checkpoint(self, model: Any, timesteps: int, state: dict[str, Any]) -> Path:
        """model + replay buffer + state, renamed into place only once complete."""
        self.checkpoints_dir.mkdir(parents=True, exist_ok=True)
        final = self.checkpoints_dir / f"step_{timesteps:010d}"
        tmp = self.checkpoints_dir / f".tmp_step_{timesteps:010d}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        model.save(tmp / "model.zip")
        model.save_replay_buffer(tmp / "replay_buffer.pkl")
        normalizer = model.get_vec_normalize_env()
        if normalizer is not None:  # its running statistics belong to the model
            normalizer.save(tmp / VEC_NORMALIZE)
        _atomic_write(tmp / "state.json", json.dumps({**state, "timesteps": timesteps}) + "\n")
        shutil.rmtree(final, ignore_errors=True)
        os.replace(tmp, final)
        for old in self.checkpoints()[:-KEEP_CHECKPOINTS]:
            shutil.rmtree(old, ignore_errors=True)
        return final

    def checkpoints(self) -> list[Path]:
        """Complete checkpoints, oldest first."""
        if not self.checkpoints_dir.exists():
            return []
        done = [p for p in self.checkpoints_dir.glob("step_*") if (p / "state.json").is_file()]
        return sorted(done)

    def latest_checkpoint(self) -> Path | None:
        found = self.checkpoints()
        return found[-1] if found else None

    @staticmethod
    def checkpoint_state(checkpoint: Path) -> dict[str, Any]:
        return json.loads((checkpoint / "state.json").read_text(encoding="utf-8"))

    # ------------------------------------------------------------------ finish
    def mark_finished(self, state: dict[str, Any]) -> None:
        _atomic_write(self.state_path, json.dumps({**state, "finished": True}) + "\n")

    def finished_state(self) -> dict[str, Any] | None:
        if not self.state_path.is_file():
            return None
        return json.loads(self.state_path.read_text(encoding="utf-8"))

    def model_path(self) -> Path:
        """The final model, or the latest checkpoint's of an unfinished run."""
        if self.final_model_path.is_file():
            return self.final_model_path
        latest = self.latest_checkpoint()
        if latest is None:
            raise ValueError(f"run directory {str(self.path)!r} has no model yet")
        return latest / "model.zip"


def _number(value: str) -> float:
    if value == "":
        return math.nan
    number = float(value)
    return int(number) if number.is_integer() and "." not in value and "e" not in value else number


def _cell(value: Any) -> Any:
    """A value as a CSV cell: missing ones (a column an older lcer did not write) empty."""
    return "" if value is None or (isinstance(value, float) and math.isnan(value)) else value


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
