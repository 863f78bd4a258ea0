"""Checkpoints that can be trusted: checksums, verified resume, fallback, one-line errors."""

import json
import shutil

import pytest
from test_rundir import FakeModel, _row

from lcer.cli import main
from lcer.config import resolve_config
from lcer.rundir import RunDirectory, file_digest

TINY = [
    "--steps", "300", "--learning-starts", "100", "--eval-every", "100",
    "--checkpoint-every", "100", "--eval-episodes", "1", "--net-arch", "16,16",
    "--batch-size", "32", "--no-progress",
]  # fmt: skip


@pytest.fixture
def run(tmp_path):
    return RunDirectory.create(tmp_path / "run", resolve_config("InvertedPendulum-v5", "sac"))


def _saved(run, steps=(1000, 2000)):
    for step in steps:
        run.save_checkpoint(FakeModel(), step, {"wall_time_s": 1.0, "row": _row(step)})
    return run.checkpoints()


def test_a_checkpoint_records_size_and_sha256_of_its_files(run):
    newest = _saved(run)[-1]
    files = run.checkpoint_state(newest)["files"]
    assert sorted(files) == ["model.zip", "replay_buffer.pkl"]
    assert files["replay_buffer.pkl"] == file_digest(newest / "replay_buffer.pkl")
    assert files["model.zip"]["bytes"] == len("model")
    assert run.checkpoint_problem(newest) is None


@pytest.mark.parametrize(
    "damage,problem",
    [
        (lambda c: (c / "replay_buffer.pkl").write_text("buf"), "replay_buffer.pkl has 3 bytes"),
        (lambda c: (c / "replay_buffer.pkl").write_text("BUFFER"), "fails its SHA-256 check"),
        (lambda c: (c / "model.zip").write_bytes(b""), "model.zip has 0 bytes"),
        (lambda c: (c / "model.zip").unlink(), "model.zip is missing"),
        (lambda c: (c / "state.json").unlink(), "state.json is missing"),
        (lambda c: (c / "state.json").write_text('{"timest'), "state.json is unreadable"),
    ],
    ids=["truncated-pickle", "same-size-bitflip", "zero-byte-model", "no-model", "no-state",
         "torn-state"],
)  # fmt: skip
def test_damage_is_named_and_the_newest_intact_checkpoint_is_used(run, damage, problem):
    older, newest = _saved(run)
    damage(newest)
    assert problem in run.checkpoint_problem(newest)
    assert run.latest_checkpoint() == older
    assert run.model_path() == older / "model.zip"


def test_a_save_killed_half_way_is_invisible_and_cleaned_up_by_the_next_save(run):
    _saved(run, (1000,))
    partial = run.checkpoints_dir / ".tmp_step_0000002000"
    partial.mkdir()
    (partial / "model.zip").write_text("mod")  # killed before the buffer and state.json
    assert [c.name for c in run.checkpoints()] == ["step_0000001000"]
    _saved(run, (3000,))
    assert not partial.exists()
    assert [c.name for c in run.checkpoints()] == ["step_0000001000", "step_0000003000"]


def test_a_checkpoint_of_an_older_lcer_without_checksums_is_still_trusted(run):
    newest = _saved(run)[-1]
    state = run.checkpoint_state(newest)
    del state["files"]
    (newest / "state.json").write_text(json.dumps(state))
    assert run.checkpoint_problem(newest) is None
    (newest / "replay_buffer.pkl").write_bytes(b"")
    assert run.checkpoint_problem(newest) == "replay_buffer.pkl is missing or empty"


# ------------------------------------------------------------------ lcer train --resume
def _unfinished_run(tmp_path):
    """A tiny run with checkpoints at 200 and 300, as if killed right after the second."""
    assert main(["train", "--env", "InvertedPendulum-v5", "--agent", "sac",
                 "--out", str(tmp_path), *TINY]) == 0  # fmt: skip
    run = RunDirectory(tmp_path / "InvertedPendulum-v5_sac_s0")
    run.final_model_path.unlink()
    run.state_path.unlink()
    return run


def test_resume_falls_back_past_a_truncated_buffer_in_one_line(tmp_path, capsys):
    run = _unfinished_run(tmp_path)
    rows_before = run.read_progress()
    older, newest = run.checkpoints()
    pickle = newest / "replay_buffer.pkl"
    pickle.write_bytes(pickle.read_bytes()[: pickle.stat().st_size // 2])
    capsys.readouterr()

    assert main(["train", "--resume", str(run.path), "--no-progress"]) == 0
    captured = capsys.readouterr()
    notes = [line for line in captured.err.splitlines() if line.startswith("lcer:")]
    assert len(notes) == 1 and "Traceback" not in captured.err
    assert f"checkpoint {newest.name}" in notes[0] and "replay_buffer.pkl has" in notes[0]
    assert f"resuming from {older.name}" in notes[0]
    assert "resumed from the checkpoint at step 200" in captured.out
    # the damaged one is kept aside, out of the rotation; a fresh step 300 replaced it
    assert (run.checkpoints_dir / f"damaged_{newest.name}" / "replay_buffer.pkl").is_file()
    assert [c.name for c in run.checkpoints()] == [older.name, newest.name]
    assert run.checkpoint_problem(newest) is None
    rows = run.read_progress()
    assert [r["timesteps"] for r in rows] == [100, 200, 300]  # nothing twice, nothing lost
    assert rows[:2] == rows_before[:2]  # the rows up to the checkpoint used are kept as they were


def test_intact_bytes_that_do_not_load_count_as_damage(tmp_path, capsys):
    """A buffer file that matches its checksum but is no pickle (written so by a bug, or by
    an incompatible version) is set aside like a damaged one."""
    run = _unfinished_run(tmp_path)
    _, newest = run.checkpoints()
    (newest / "replay_buffer.pkl").write_bytes(b"not a pickle")
    state = run.checkpoint_state(newest)
    state["files"]["replay_buffer.pkl"] = file_digest(newest / "replay_buffer.pkl")
    (newest / "state.json").write_text(json.dumps(state))
    capsys.readouterr()
    assert main(["train", "--resume", str(run.path), "--no-progress"]) == 0
    assert "it does not load" in capsys.readouterr().err


def test_no_intact_checkpoint_is_a_one_line_error_naming_the_files(tmp_path, capsys):
    run = _unfinished_run(tmp_path)
    older, newest = run.checkpoints()
    (newest / "model.zip").write_bytes(b"")
    (older / "state.json").unlink()
    capsys.readouterr()
    assert main(["train", "--resume", str(run.path), "--no-progress"]) == 1
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and err[0].startswith("lcer train: error: run directory")
    assert "no intact checkpoint" in err[0]
    assert f"{newest.name}: model.zip has 0 bytes" in err[0]
    assert f"{older.name}: state.json is missing" in err[0]
    assert run.progress_path.is_file() and len(run.read_progress()) == 3  # nothing was touched


def test_a_run_killed_before_its_first_checkpoint_starts_over(tmp_path):
    run = _unfinished_run(tmp_path)
    shutil.rmtree(run.checkpoints_dir)
    assert main(["train", "--resume", str(run.path), "--no-progress"]) == 0
    assert [r["timesteps"] for r in run.read_progress()] == [100, 200, 300]


def test_rotation_spares_the_checkpoints_at_multiples_of_keep_every(run):
    """The newest two scheduled checkpoints stay as always; older ones stay only at
    multiples of ``keep_every``, and an unscheduled (stop) one goes once superseded."""
    for step in (1000, 2000, 3000, 4000):
        run.save_checkpoint(FakeModel(), step, {"row": _row(step)}, keep_every=2000)
    run.save_checkpoint(FakeModel(), 4500, {"row": _row(4500), "stop": True}, keep_every=2000)
    run.save_checkpoint(FakeModel(), 5000, {"row": _row(5000)}, keep_every=2000)
    steps = [run.checkpoint_step(c) for c in run.checkpoints()]
    assert steps == [2000, 4000, 5000]
    run.save_checkpoint(FakeModel(), 6000, {"row": _row(6000)})  # keep_every 0: plain rotation
    assert [run.checkpoint_step(c) for c in run.checkpoints()] == [5000, 6000]


def test_a_run_with_keep_checkpoints_every_keeps_each_one_intact_and_refuses_odd_steps(
    tmp_path, capsys
):
    args = ["train", "--env", "InvertedPendulum-v5", "--agent", "sac", "--out", str(tmp_path)]
    assert main([*args, "--name", "kept", *TINY, "--keep-checkpoints-every", "100"]) == 0
    run = RunDirectory(tmp_path / "kept")
    assert [run.checkpoint_step(c) for c in run.checkpoints()] == [100, 200, 300]
    assert all(run.checkpoint_problem(c) is None for c in run.checkpoints())
    assert run.config_path.is_file() and '"keep_checkpoints_every": 100' in (
        run.config_path.read_text()
    )
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main([*args, "--name", "odd", *TINY, "--keep-checkpoints-every", "150"])
    err = capsys.readouterr().err
    assert "keep_checkpoints_every (150) must be a multiple of checkpoint_every (100)" in err
