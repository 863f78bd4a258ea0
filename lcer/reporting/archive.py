"""A report's ``runs/`` folder: the small files of every finished run, kept beside the report.

A results folder holds models, checkpoints and replay buffers (megabytes per run), so it is
not committed; a machine that is replaced takes it along. A finished run's numbers need only
three small files: ``config.json`` (or ``compute_time.json``), ``progress.csv`` and
``state.json``. ``lcer report`` copies them into ``REPORT/runs/`` under the run's path in the
results folder (with each ``suite.json``), so the report can always be rebuilt from what is
committed, and ``lcer suite restore REPORT --out RESULTS`` puts them back into a new results
folder: ``lcer suite run`` then reuses those runs instead of training them again. An archived
run is never deleted by a later report; an unfinished run is not archived (it has no
checkpoint to resume from once its results folder is gone).
"""

from __future__ import annotations

import shutil
from pathlib import Path

from lcer.experiments.suite import SUITE_FILE

ARCHIVE_FOLDER = "runs"
RUN_MARKERS = ("config.json", "compute_time.json")
RUN_FILES = (*RUN_MARKERS, "progress.csv", "state.json")


def run_folders(folder: Path, exclude: Path | None = None) -> list[Path]:
    """Every run directory below ``folder``, sorted (checkpoints and ``exclude`` skipped)."""
    skipped = exclude.resolve() if exclude is not None else None
    found = set()
    for marker in RUN_MARKERS:
        for path in folder.rglob(marker):
            if "checkpoints" in path.parent.relative_to(folder).parts:
                continue
            if skipped is not None and path.parent.resolve().is_relative_to(skipped):
                continue
            found.add(path.parent)
    return sorted(found)


def archive_finished_runs(folder: str | Path, archive: str | Path) -> list[Path]:
    """Copy each finished run's small files (and every ``suite.json``) from the results
    ``folder`` into ``archive``, under the same relative paths; the runs copied."""
    folder, archive = Path(folder).resolve(), Path(archive).resolve()
    if archive == folder or folder.is_relative_to(archive):
        return []  # a report rebuilt from its own archive
    copied = []
    for run in run_folders(folder, exclude=archive):
        if not (run / "state.json").is_file():
            continue
        target = archive / run.relative_to(folder)
        _copy_run(run, target)
        copied.append(target)
    _copy_suite_files(folder, archive, overwrite=True)
    return copied


def archive_of(report: str | Path) -> Path:
    """The archive of a report folder, or ``report`` itself when it is an archive."""
    report = Path(report)
    if (report / ARCHIVE_FOLDER).is_dir():
        return report / ARCHIVE_FOLDER
    if report.is_dir() and run_folders(report):
        return report
    raise ValueError(
        f"{str(report)!r} holds no archived runs (expected a report folder with a "
        f"{ARCHIVE_FOLDER}/ folder, written by `lcer report`)"
    )


def restore_runs(report: str | Path, out: str | Path) -> tuple[list[Path], list[Path]]:
    """Copy the archived runs of ``report`` into the results folder ``out``: (restored, kept),
    where kept are the runs ``out`` already holds (they are left as they are)."""
    archive, out = archive_of(report), Path(out)
    restored, kept = [], []
    for run in run_folders(archive):
        target = out / run.relative_to(archive)
        if any((target / marker).is_file() for marker in RUN_MARKERS):
            kept.append(target)
            continue
        _copy_run(run, target)
        restored.append(target)
    _copy_suite_files(archive, out, overwrite=False)
    return restored, kept


def _copy_run(source: Path, target: Path) -> None:
    target.mkdir(parents=True, exist_ok=True)
    for name in RUN_FILES:
        if (source / name).is_file():
            shutil.copy2(source / name, target / name)


def _copy_suite_files(source: Path, target: Path, overwrite: bool) -> None:
    """Each ``suite.json`` below ``source`` (none from inside ``target``) to ``target``."""
    for suite_file in source.rglob(SUITE_FILE):
        if suite_file.resolve().is_relative_to(target.resolve()):
            continue
        destination = target / suite_file.relative_to(source)
        if overwrite or not destination.is_file():
            destination.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(suite_file, destination)
