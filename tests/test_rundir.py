"""The run directory: progress rows round trip, resume bookkeeping, crash-safe checkpoints."""

import json
import math

import pytest

from lcer.config import resolve_config
from lcer.rundir import KEEP_CHECKPOINTS, PROGRESS_COLUMNS, RunDirectory


class FakeModel:
    """Writes the two files a checkpoint holds."""

    def save(self, path):
        path.write_text("model")

    def save_replay_buffer(self, path):
        path.write_text("buffer")

    def get_vec_normalize_env(self):
        return None


def _row(step):
    return {
        "timesteps": step,
        "wall_time_s": step / 100,
        "eval_mean": step / 10.0,
        "eval_success_rate": math.nan,
    }


@pytest.fixture
def run(tmp_path):
    return RunDirectory.create(tmp_path / "run", resolve_config("InvertedPendulum-v5", "sac"))


def test_create_refuses_an_existing_run(run):
    with pytest.raises(ValueError, match=r"already holds a run.*--resume"):
        RunDirectory.create(run.path, run.config())
    with pytest.raises(ValueError, match="not a run directory"):
        RunDirectory.open(run.path / "nothing")


def test_progress_round_trip(run):
    for step in (1000, 2000):
        run.append_progress(_row(step))
    rows = run.read_progress()
    assert [r["timesteps"] for r in rows] == [1000, 2000]
    assert rows[1]["eval_mean"] == 200.0 and math.isnan(rows[1]["eval_success_rate"])
    header = run.progress_path.read_text().splitlines()[0].split(",")
    assert header == PROGRESS_COLUMNS


def test_restore_progress_keeps_rows_up_to_the_checkpoint_and_adds_its_row(run):
    for step in (1000, 2000, 3000):
        run.append_progress(_row(step))
    assert run.restore_progress(2000, _row(2000)) == 2
    assert [r["timesteps"] for r in run.read_progress()] == [1000, 2000]
    # killed between checkpoint and row: the checkpoint's row comes back
    assert run.restore_progress(4000, _row(4000)) == 3
    assert [r["timesteps"] for r in run.read_progress()] == [1000, 2000, 4000]


def test_checkpoints_are_complete_or_invisible(run):
    model = FakeModel()
    for step in (1000, 2000, 3000):
        run.save_checkpoint(model, step, {"wall_time_s": 1.0, "row": _row(step)})
    kept = run.checkpoints()
    assert len(kept) == KEEP_CHECKPOINTS
    assert run.checkpoint_state(run.latest_checkpoint())["timesteps"] == 3000
    # a half-written checkpoint (killed while saving) is ignored
    partial = run.checkpoints_dir / ".tmp_step_0000004000"
    partial.mkdir()
    (partial / "model.zip").write_text("x")
    assert run.latest_checkpoint().name == "step_0000003000"
    assert run.model_path() == run.latest_checkpoint() / "model.zip"
    run.mark_finished({"timesteps": 3000})
    assert json.loads(run.state_path.read_text())["finished"] is True


def test_a_stops_checkpoint_stays_only_while_it_is_the_newest(run):
    """A SIGTERM's checkpoint between two scheduled ones never pushes a scheduled one out."""
    model, names = FakeModel(), lambda: [c.name for c in run.checkpoints()]
    for step in (1000, 2000):
        run.save_checkpoint(model, step, {"wall_time_s": 1.0, "row": _row(step)})
    run.save_checkpoint(model, 2500, {"wall_time_s": 1.0, "row": None, "stop": True})
    assert names() == ["step_0000001000", "step_0000002000", "step_0000002500"]
    assert run.latest_checkpoint().name == "step_0000002500"  # a resume starts there
    run.save_checkpoint(model, 3000, {"wall_time_s": 1.0, "row": _row(3000)})
    assert names() == ["step_0000002000", "step_0000003000"]


def test_a_run_is_locked_by_its_process(run):
    run.acquire()
    other = RunDirectory.open(run.path)
    with pytest.raises(ValueError, match="in use by another lcer process"):
        other.acquire()
    run.release()
    other.acquire()
    other.release()
