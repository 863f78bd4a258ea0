"""The run directory: resolved config, ``progress.csv``, checkpoints, final model.

Layout::

    RUN_DIR/config.json          the fully resolved RunConfig
    RUN_DIR/progress.csv         one row per evaluation (see PROGRESS_COLUMNS)
    RUN_DIR/tb/                  TensorBoard events (SB3 logger)
    RUN_DIR/checkpoints/step_N/  model.zip, replay_buffer.pkl, state.json (the last two kept)
    RUN_DIR/model.zip            the final model (+ vecnormalize.pkl with normalize_observations)
    RUN_DIR/state.json           written when the run finished

Writes are crash-safe: a checkpoint is built in a temporary folder, made durable and renamed
into place, and an evaluation row is appended only after the checkpoint that follows it is
complete (the checkpoint also carries the row), so every row in ``progress.csv`` survives a
resume. ``state.json`` records the size and SHA-256 of the checkpoint's other files; a resume
checks them and falls back to the newest intact checkpoint (``lcer.training``).
"""

from __future__ import annotations

import csv
import fcntl
import hashlib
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
    # CPU time of the training process (all its threads) so far: unlike the wall time it does
    # not count a pause (SIGSTOP) or the turns a neighbour on a shared core takes; empty where
    # the run resumed from an older lcer's checkpoint, which did not record it
    "cpu_time_s",
    "episodes",
    "gradient_steps",
    "cluster_updates",
    "cluster_update_time_s",
    "nonfinite_skipped",  # transitions the buffer dropped for NaN or inf (nonfinite="skip")
    "eval_time_s",  # wall time spent in evaluations so far (this row's included)
    "checkpoint_time_s",  # ... and in writing checkpoints (empty: resumed from an older lcer)
    "eval_mean",
    "eval_std",
    "eval_median",
    "eval_q25",
    "eval_q75",
    "eval_iqr",
    "eval_length",
    "eval_success_rate",
]
# the harness's own wall time, summed over the run: progress columns and checkpoint state keys
SPENT_KEYS = ("eval_time_s", "checkpoint_time_s")
# the default wall-time safety net between scheduled checkpoints (training.run_training): a
# UTD-20 Walker2d or Ant run spends about 12 min per 5k-step interval alone on a core, 27 beside
# other work
SAFETY_CHECKPOINT_MINUTES = 10.0
KEEP_CHECKPOINTS = 2
VEC_NORMALIZE = "vecnormalize.pkl"


class CheckpointWriteError(OSError):
    """A checkpoint could not be written (disk full, ...); the previous one is untouched."""


def default_run_name(env: str, label: str, seed: int) -> str:
    """``Hopper-v5_lcer-rm_s0``; under another learner ``Hopper-v5_crossq+lcer-rm_s0``."""
    return f"{env}_{label.lower().replace('/', '+')}_s{seed}"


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

    def in_use(self) -> bool:
        """Whether a process holds the run's lock now (a run being trained), without taking
        it: a shared probe fails only against the holder's exclusive lock."""
        lock = self.path / ".lock"
        if self._lock_handle is not None:
            return True
        if not lock.is_file():
            return False
        with lock.open("r") as handle:
            try:
                fcntl.flock(handle, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(handle, fcntl.LOCK_UN)
        return False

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
    def save_checkpoint(
        self,
        model: Any,
        timesteps: int,
        state: dict[str, Any],
        extras: dict[str, bytes] | None = None,
        keep_every: int = 0,
    ) -> Path:
        """model + replay buffer + ``extras`` (file name: bytes) + state, renamed into place
        only once complete; state.json records the size and SHA-256 of every other file, so
        that a resume can check them. Rotation then spares the scheduled checkpoints at
        multiples of ``keep_every`` (0: none)."""
        self.checkpoints_dir.mkdir(parents=True, exist_ok=True)
        final = self.checkpoints_dir / f"step_{timesteps:010d}"
        tmp = self.checkpoints_dir / f".tmp_step_{timesteps:010d}"
        for stale in self.checkpoints_dir.glob(".tmp_step_*"):  # left by a killed save
            shutil.rmtree(stale, ignore_errors=True)
        try:
            tmp.mkdir()
            model.save(tmp / "model.zip")
            model.save_replay_buffer(tmp / "replay_buffer.pkl")
            normalizer = model.get_vec_normalize_env()
            if normalizer is not None:  # its running statistics belong to the model
                normalizer.save(tmp / VEC_NORMALIZE)
            for name, data in (extras or {}).items():
                (tmp / name).write_bytes(data)
            files = {path.name: file_digest(path) for path in sorted(tmp.iterdir())}
            record = {**state, "timesteps": timesteps, "files": files}
            _atomic_write(tmp / "state.json", json.dumps(record) + "\n", durable=True)
            _fsync_directory(tmp, with_files=True)
        except OSError as exc:  # disk full, quota, I/O error: the older checkpoints stay
            shutil.rmtree(tmp, ignore_errors=True)
            previous = self.latest_checkpoint()
            kept = f"{previous.name} is intact" if previous else "there is no earlier one"
            raise CheckpointWriteError(
                f"could not write checkpoint {final.name} of {str(self.path)!r} "
                f"({exc.strerror or exc}); {kept}: free the space, then "
                f"`lcer train --resume {self.path}`"
            ) from exc
        shutil.rmtree(final, ignore_errors=True)
        os.replace(tmp, final)
        _fsync_directory(self.checkpoints_dir)
        self._rotate(keep_every)
        return final

    def _rotate(self, keep_every: int = 0) -> None:
        """Keep the newest ``KEEP_CHECKPOINTS`` scheduled checkpoints (and those at multiples
        of ``keep_every``), and an unscheduled one (``"stop": true`` in its state: where a
        SIGTERM found the run, or the wall-time safety net) only while it is the newest, so
        that it never pushes out the scheduled steps that analyses read."""
        checkpoints = self.checkpoints()
        stops = [c for c in checkpoints if self._is_stop(c)]
        superseded = [c for c in stops if c != checkpoints[-1]]
        scheduled = [c for c in checkpoints if c not in stops]
        old_scheduled = [
            c
            for c in scheduled[:-KEEP_CHECKPOINTS]
            if not (keep_every and self.checkpoint_step(c) % keep_every == 0)
        ]
        for old in superseded + old_scheduled:
            shutil.rmtree(old, ignore_errors=True)

    def _is_stop(self, checkpoint: Path) -> bool:
        try:
            state = self.checkpoint_state(checkpoint)
        except (OSError, ValueError):  # damaged: rotated like a scheduled one
            return False
        return isinstance(state, dict) and state.get("stop") is True

    def checkpoints(self) -> list[Path]:
        """Checkpoint folders, oldest first (damaged ones included: see
        :meth:`checkpoint_problem`; a save killed half-way never has this name)."""
        if not self.checkpoints_dir.exists():
            return []
        return sorted(p for p in self.checkpoints_dir.glob("step_*") if p.is_dir())

    @staticmethod
    def checkpoint_step(checkpoint: Path) -> int:
        """The step a checkpoint folder holds, from its name (``step_0000010000``)."""
        return int(checkpoint.name.removeprefix("step_"))

    @staticmethod
    def checkpoint_problem(checkpoint: Path) -> str | None:
        """Why ``checkpoint`` cannot be trusted, in a few words; ``None`` if it is intact.

        Checkpoints of lcer before the checksums have none to compare: their model and
        buffer files must exist and be non-empty."""
        try:
            state = json.loads((checkpoint / "state.json").read_text(encoding="utf-8"))
        except FileNotFoundError:
            return "state.json is missing"
        except (OSError, ValueError) as exc:
            return f"state.json is unreadable ({type(exc).__name__})"
        files = state.get("files") if isinstance(state, dict) else None
        if not isinstance(files, dict):
            if not isinstance(state, dict) or "timesteps" not in state:
                return "state.json has no step"
            for name in ("model.zip", "replay_buffer.pkl"):
                path = checkpoint / name
                if not path.is_file() or path.stat().st_size == 0:
                    return f"{name} is missing or empty"
            return None
        for name, expected in files.items():
            path = checkpoint / name
            if not path.is_file():
                return f"{name} is missing"
            size = path.stat().st_size
            if size != expected.get("bytes"):
                return f"{name} has {size} bytes, the checkpoint recorded {expected.get('bytes')}"
            if file_digest(path)["sha256"] != expected.get("sha256"):
                return f"{name} fails its SHA-256 check"
        return None

    def set_aside(self, checkpoint: Path) -> Path:
        """Rename a damaged checkpoint out of the way (kept for inspection, never loaded,
        never counted among the checkpoints that rotation keeps)."""
        target = checkpoint.with_name(f"damaged_{checkpoint.name}")
        shutil.rmtree(target, ignore_errors=True)
        os.replace(checkpoint, target)
        return target

    def latest_checkpoint(self) -> Path | None:
        """The newest intact checkpoint."""
        for checkpoint in reversed(self.checkpoints()):
            if self.checkpoint_problem(checkpoint) is None:
                return checkpoint
        return None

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


def _atomic_write(path: Path, text: str, durable: bool = False) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", encoding="utf-8") as handle:
        handle.write(text)
        if durable:
            handle.flush()
            os.fsync(handle.fileno())
    os.replace(tmp, path)


def file_digest(path: Path) -> dict[str, Any]:
    """Size and SHA-256 of a file (read in 1 MiB blocks)."""
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return {"bytes": path.stat().st_size, "sha256": digest.hexdigest()}


def _fsync_directory(path: Path, with_files: bool = False) -> None:
    """Make a folder's entries (and, ``with_files``, its files' contents) durable, so that
    a power loss after the rename cannot leave a checkpoint with empty files."""
    for child in path.iterdir() if with_files else ():
        with child.open("rb") as handle:
            os.fsync(handle.fileno())
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
