"""A report's ``runs/`` folder: the small files of every finished run, kept beside the report.

A results folder holds models, checkpoints and replay buffers (megabytes per run), so it is
not committed; a machine that is replaced takes it along. A finished run's numbers need only
three small files: ``config.json`` (or ``compute_time.json``), ``progress.csv`` and
``state.json``. ``lcer report`` copies them, and the run's TensorBoard log (``tb/``, tens of
KB: the critic loss and α over training, which diagnostics read), into ``REPORT/runs/`` under
the run's path in the results folder (with each ``suite.json``), so the report can always be
rebuilt from what is committed, and ``lcer suite restore REPORT --out RESULTS`` puts them
back into a new results folder: ``lcer suite run`` then reuses those runs instead of
training them again. An archived run is never deleted by a later report.

An unfinished run is archived only when asked (``lcer report --carry-checkpoints``): its small
files and its newest intact checkpoint (model, replay buffer, resume state: 46.5 MiB for an
AntTruncated run at 37k steps, whose float64 observations fill a buffer allocated whole at
the start), gzip-compressed but for its ``state.json`` (24.9 MiB of those 46.5), which
replace any checkpoint carried before and go once the run has finished. Restored (and
decompressed, its checksums intact), the run resumes from it bit for bit. That is how a run
longer than a machine's life (a 75k-step UTD-20 run needs about 3 hours of a core) goes on
elsewhere. A carry goes into git history, whose landings have a size limit: see
:class:`CarryCost`.
"""

from __future__ import annotations

import shutil
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lcer.experiments.suite import SUITE_FILE
from lcer.rundir import RunDirectory

ARCHIVE_FOLDER = "runs"
# A working period's landing is refused whole above 256 MiB of added and removed files (a
# file added and removed again counting twice); two AntTruncated checkpoints carry ~50 MiB.
CARRY_LIMIT_MIB = 128.0
COMPRESSED = ".gz"  # a carried checkpoint's files but state.json, gzip-compressed
_CHUNK = 1 << 22


def _compressor() -> Any:
    """gzip at level 6 with a zero timestamp: the same bytes give the same file, so a
    checkpoint carried again changes nothing in git."""
    return zlib.compressobj(6, zlib.DEFLATED, 31)


def _compressed_size(path: Path) -> int:
    """The size of ``path`` as :func:`_compress` would write it (streamed, nothing written)."""
    packer, size = _compressor(), 0
    with path.open("rb") as source:
        while chunk := source.read(_CHUNK):
            size += len(packer.compress(chunk))
    return size + len(packer.flush())


def _compress(path: Path) -> None:
    """Replace ``path`` by ``path.gz``."""
    packer = _compressor()
    with path.open("rb") as source, path.with_name(path.name + COMPRESSED).open("wb") as out:
        while chunk := source.read(_CHUNK):
            out.write(packer.compress(chunk))
        out.write(packer.flush())
    path.unlink()


def _decompress_carried(checkpoint: Path) -> None:
    """Undo :func:`_compress` for every file of a restored checkpoint folder."""
    for packed in sorted(checkpoint.glob(f"*{COMPRESSED}")):
        unpacker = zlib.decompressobj(31)
        with packed.open("rb") as source, packed.with_suffix("").open("wb") as out:
            while chunk := source.read(_CHUNK):
                out.write(unpacker.decompress(chunk))
            out.write(unpacker.flush())
        packed.unlink()


def _carried_size(checkpoint: Path) -> int:
    """The bytes ``checkpoint`` takes once carried (compressed; ``state.json`` as it is)."""
    return sum(
        f.stat().st_size if f.name == "state.json" else _compressed_size(f)
        for f in sorted(checkpoint.iterdir())
        if f.is_file()
    )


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
        shutil.rmtree(RunDirectory(target).checkpoints_dir, ignore_errors=True)  # carried
        copied.append(target)
    _copy_suite_files(folder, archive, overwrite=True)
    return copied


def carry_unfinished_runs(
    folder: str | Path, archive: str | Path, limit_bytes: int | None = None
) -> list[Path]:
    """Copy each unfinished run's small files and newest intact checkpoint from the results
    ``folder`` into ``archive`` (see the module docstring); the checkpoints carried.

    ``limit_bytes`` caps what the carry changes in the committed tree (:func:`carry_cost`):
    above it nothing is copied and a ``ValueError`` names the runs and their sizes.

    Safe beside a running suite: a checkpoint that rotation removes while it is copied fails
    its checksums in the copy, and the next newest is carried instead."""
    folder, archive = Path(folder).resolve(), Path(archive).resolve()
    if archive == folder or folder.is_relative_to(archive):
        return []
    runs = _unfinished_runs(folder, archive)
    if limit_bytes is not None:
        carry_cost(folder, archive).check(limit_bytes)
    carried = []
    for run in runs:
        target = archive / run.relative_to(folder)
        checkpoint = _carry_newest_checkpoint(RunDirectory(run), RunDirectory(target))
        if checkpoint is not None:
            _copy_run(run, target)
            carried.append(checkpoint)
    return carried


def _unfinished_runs(folder: Path, archive: Path) -> list[Path]:
    """The run directories below ``folder`` that have not finished (no ``state.json``)."""
    return [r for r in run_folders(folder, exclude=archive) if not (r / "state.json").is_file()]


@dataclass(frozen=True)
class CarryCost:
    """What a carry changes in the committed tree, in bytes: the checkpoints it adds and the
    ones it replaces (each run's previous carry). A landing counts every added and every
    removed file, and a file added and removed again within one landing twice, so a carry
    repeated within a working period costs its size each time it is replaced."""

    added: int
    replaced: int
    per_run: tuple[tuple[str, str, int], ...]  # (run, checkpoint, bytes) of each new carry

    def check(self, limit_bytes: int) -> None:
        """Raise ``ValueError`` (:meth:`refusal`) when the carry passes ``limit_bytes``."""
        if self.added + self.replaced > limit_bytes:
            raise ValueError(self.refusal(limit_bytes))

    def refusal(self, limit_bytes: int) -> str:
        runs = ", ".join(f"{run} at {name} ({_mib(size)})" for run, name, size in self.per_run)
        return (
            f"carrying these checkpoints would add {_mib(self.added)} and replace "
            f"{_mib(self.replaced)} of committed files, above the limit of "
            f"{_mib(limit_bytes)} (--carry-limit-mib): {runs}. Carry fewer runs (let the "
            "short ones start again), carry once per working period, or raise the limit"
        )


def carry_cost(folder: str | Path, archive: str | Path) -> CarryCost:
    """The :class:`CarryCost` of carrying each unfinished run's newest intact checkpoint
    from ``folder`` into ``archive`` now. A run whose archive already carries the same step
    costs nothing (the same bytes again)."""
    folder, archive = Path(folder).resolve(), Path(archive).resolve()
    added = replaced = 0
    per_run = []
    for run in _unfinished_runs(folder, archive):
        newest = RunDirectory(run).latest_checkpoint()
        if newest is None:
            continue
        previous = RunDirectory(archive / run.relative_to(folder)).checkpoints()
        if [p.name for p in previous] == [newest.name]:
            continue
        size = _carried_size(newest)
        added += size
        replaced += sum(_folder_bytes(p) for p in previous)
        per_run.append((str(run.relative_to(folder)), newest.name, size))
    return CarryCost(added, replaced, tuple(per_run))


def _folder_bytes(folder: Path) -> int:
    return sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())


def _mib(size: int) -> str:
    return f"{size / 2**20:.0f} MiB"


def carried_checkpoints(report: str | Path) -> list[Path]:
    """The checkpoints that the archive of the report folder ``report`` carries (one per
    unfinished run)."""
    archive = Path(report) / ARCHIVE_FOLDER
    if not archive.is_dir():
        return []
    return [c for run in run_folders(archive) for c in RunDirectory(run).checkpoints()]


def _carry_newest_checkpoint(run: RunDirectory, archived: RunDirectory) -> Path | None:
    """The newest of ``run``'s checkpoints that copies intact into ``archived`` (which then
    holds it alone); ``None``, and ``archived`` untouched, when none does."""
    into = archived.checkpoints_dir
    staging = into.with_name(f".{into.name}.tmp")
    for checkpoint in reversed(run.checkpoints()):
        if run.checkpoint_problem(checkpoint) is not None:
            continue
        shutil.rmtree(staging, ignore_errors=True)
        try:
            shutil.copytree(checkpoint, staging / checkpoint.name)
        except OSError:  # rotated out while copied
            continue
        if run.checkpoint_problem(staging / checkpoint.name) is None:
            for file in sorted((staging / checkpoint.name).iterdir()):
                if file.name != "state.json":
                    _compress(file)
            shutil.rmtree(into, ignore_errors=True)
            staging.rename(into)
            return into / checkpoint.name
    shutil.rmtree(staging, ignore_errors=True)
    return None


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
    """Copy the archived runs of ``report`` (with a carried checkpoint, if any) into the
    results folder ``out``: (restored, kept), where kept are the runs ``out`` already holds
    (they are left as they are, unless a carried checkpoint is further along: a suite started
    on a new machine before its restore, say)."""
    archive, out = archive_of(report), Path(out)
    restored, kept = [], []
    for run in run_folders(archive):
        target = out / run.relative_to(archive)
        if any((target / marker).is_file() for marker in RUN_MARKERS):
            if not _behind_its_carried_checkpoint(target, run):
                kept.append(target)
                continue
            shutil.rmtree(RunDirectory(target).checkpoints_dir, ignore_errors=True)
        _copy_run(run, target)
        carried = RunDirectory(run).checkpoints_dir
        if carried.is_dir():
            shutil.copytree(carried, RunDirectory(target).checkpoints_dir, dirs_exist_ok=True)
            for checkpoint in RunDirectory(target).checkpoints():
                _decompress_carried(checkpoint)  # carries before compression have none
        restored.append(target)
    _copy_suite_files(archive, out, overwrite=False)
    return restored, kept


def _behind_its_carried_checkpoint(target: Path, archived: Path) -> bool:
    """Whether the unfinished, idle run ``target`` has got less far than the checkpoint that
    its archived copy carries."""
    carried = RunDirectory(archived).checkpoints()
    run = RunDirectory(target)
    if not carried or run.finished_state() is not None or run.in_use():
        return False
    own = run.latest_checkpoint()
    return own is None or run.checkpoint_step(own) < run.checkpoint_step(carried[-1])


def _copy_run(source: Path, target: Path) -> None:
    target.mkdir(parents=True, exist_ok=True)
    for name in RUN_FILES:
        if (source / name).is_file():
            shutil.copy2(source / name, target / name)
    logs = RunDirectory(source).tensorboard_dir
    if logs.is_dir():  # the training log (critic loss, α): diagnostics read it after a move
        shutil.copytree(logs, RunDirectory(target).tensorboard_dir, dirs_exist_ok=True)


def _copy_suite_files(source: Path, target: Path, overwrite: bool) -> None:
    """Each ``suite.json`` below ``source`` (none from inside ``target``) to ``target``."""
    for suite_file in source.rglob(SUITE_FILE):
        if suite_file.resolve().is_relative_to(target.resolve()):
            continue
        destination = target / suite_file.relative_to(source)
        if overwrite or not destination.is_file():
            destination.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(suite_file, destination)
