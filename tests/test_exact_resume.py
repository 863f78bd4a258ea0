"""A stopped run resumes bit for bit: SIGTERM checkpoints the step the run is at, and the
resume rebuilds the running episode and the random states (lcer.exact_resume)."""

import json
import pickle
import shutil
import signal

import numpy as np
import pytest
from gymnasium import spaces
from test_train_cli import MIXUP, TINY

from lcer.cli import main
from lcer.exact_resume import RESUME_STATE
from lcer.rundir import RunDirectory, file_digest
from lcer.training import RunCallback, learner_class

TIMING = (
    "wall_time_s",
    "cpu_time_s",
    "cluster_update_time_s",
    "eval_time_s",
    "checkpoint_time_s",
)
HOPPER = "Hopper-v5"  # the first policies fall within ~10 steps: a stop between two ends
HER = [*MIXUP, "--eval-every", "150", "--checkpoint-every", "150"]  # 50-step episodes


def _args(out, agent, name, env=HOPPER):
    return ["train", "--env", env, "--agent", agent, "--out", str(out), "--name", name]


def _stop_at(monkeypatch, step):
    """SIGTERM to this process right after env step ``step``, as ``kill`` would send it."""
    original = RunCallback._on_step

    def on_step(self):
        if self.num_timesteps - self.config.warmup_offset == step:
            signal.raise_signal(signal.SIGTERM)
        return original(self)

    monkeypatch.setattr(RunCallback, "_on_step", on_step)


def _untimed(rows):
    return [{k: v for k, v in row.items() if k not in TIMING} for row in rows]


def _actions(run):
    """The final policy's actions on fixed observations: equal only if every weight is."""
    config = run.config()
    model = learner_class(config).load(run.final_model_path, device="cpu")
    space = model.observation_space
    space.seed(0)
    samples = [space.sample() for _ in range(16)]
    if isinstance(space, spaces.Dict):
        obs = {key: np.stack([sample[key] for sample in samples]) for key in space.spaces}
    else:
        obs = np.stack(samples)
    return model.predict(obs, deterministic=True)[0]


@pytest.mark.parametrize(
    "env,agent,extra,stop,saved_at,mid_episode",
    [
        (HOPPER, "sac", [], 145, 145, True),  # SBX, stopped between two checkpoints
        (HOPPER, "lcer-rm", MIXUP, 200, 200, True),  # the stop falls on a checkpoint step
        (HOPPER, "sac", ["--framework", "sb3"], 125, 125, True),  # PyTorch's RNG, SB3's buffer
        # the running episode's steps are staged in the buffer, not stored: its pickle keeps them
        (HOPPER, "lcer-rm", [*MIXUP, "--insert", "episode"], 145, 145, True),
        # one rollout is an episode: the checkpoint waits for its end; open HER episodes,
        # observation statistics
        (
            "FetchReach-v4",
            "her-lcer-rm",
            [*HER, "--normalize-observations", "true"],
            170,
            200,
            False,
        ),
    ],
    ids=["sbx sac", "sbx lcer-rm", "sb3 sac", "sbx lcer-rm episode-end", "sbx her-lcer-rm"],
)
def test_a_stopped_run_resumes_bit_for_bit(
    tmp_path, monkeypatch, capsys, env, agent, extra, stop, saved_at, mid_episode
):
    common = [*TINY, *extra, "--seed", "3"]
    assert main([*_args(tmp_path, agent, "straight", env), *common]) == 0
    straight = RunDirectory(tmp_path / "straight")

    with monkeypatch.context() as patch:
        _stop_at(patch, stop)
        assert main([*_args(tmp_path, agent, "stopped", env), *common]) == 130
    stopped = RunDirectory(tmp_path / "stopped")
    assert stopped.latest_checkpoint().name == f"step_{saved_at:010d}"  # the step it was at
    resume_state = pickle.loads((stopped.latest_checkpoint() / RESUME_STATE).read_bytes())
    assert bool(resume_state["episode"]["actions"]) == mid_episode  # steps to replay
    if "--insert" in extra:  # episode-end insertion: the episode so far is staged, unstored
        buffer = pickle.loads((stopped.latest_checkpoint() / "replay_buffer.pkl").read_bytes())
        assert buffer.n_staged == len(resume_state["episode"]["actions"]) > 0
    every = straight.config().eval_every
    assert [r["timesteps"] for r in stopped.read_progress()] == list(
        range(every, saved_at + 1, every)
    )
    assert f"stopped at step {saved_at}, checkpointed; continue with" in capsys.readouterr().err

    assert main(["train", "--resume", str(stopped.path), "--no-progress"]) == 0
    captured = capsys.readouterr()
    assert f"resumed from the checkpoint at step {saved_at}" in captured.out
    assert "not bit for bit" not in captured.err
    assert _untimed(stopped.read_progress()) == _untimed(straight.read_progress())
    names = [[c.name for c in run.checkpoints()] for run in (stopped, straight)]
    assert names[0] == names[1]  # the stop's checkpoint went once superseded
    assert np.array_equal(_actions(stopped), _actions(straight))


def _other_actions(state):
    episode = state["episode"]
    return {**state, "episode": {**episode, "actions": [0 * a for a in episode["actions"]]}}


@pytest.mark.parametrize(
    "damage,why",
    [
        (None, "an older lcer wrote it"),  # checkpoints before lcer kept the episode
        (lambda state: {**state, "episode": None}, "the checkpoint holds no running episode"),
        (_other_actions, "the replayed episode does not reach the checkpoint's observation"),
        (lambda state: b"not a pickle", "its resume state does not load: UnpicklingError"),
    ],
    ids=["older lcer", "no episode", "other actions", "not a pickle"],
)
def test_a_checkpoint_without_its_episode_resumes_with_a_new_one(
    tmp_path, monkeypatch, capsys, damage, why
):
    """Intact bytes that cannot give the episode back: a new episode, said in one line."""
    with monkeypatch.context() as patch:
        _stop_at(patch, 145)
        assert main([*_args(tmp_path, "sac", "old"), *TINY]) == 130
    run = RunDirectory(tmp_path / "old")
    checkpoint = run.latest_checkpoint()
    state = json.loads((checkpoint / "state.json").read_text())
    saved = checkpoint / RESUME_STATE
    if damage is None:
        del state["files"][RESUME_STATE]
        saved.unlink()
    else:  # written with its checksum, so that the checkpoint counts as intact
        damaged = damage(pickle.loads(saved.read_bytes()))
        saved.write_bytes(damaged if isinstance(damaged, bytes) else pickle.dumps(damaged))
        state["files"][RESUME_STATE] = file_digest(saved)
    (checkpoint / "state.json").write_text(json.dumps(state))
    capsys.readouterr()
    assert main(["train", "--resume", str(run.path), "--no-progress"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith(
        f"lcer: {run.path} resumes from {checkpoint.name} with a new episode, not bit for bit "
        f"({why}"
    )
    assert [r["timesteps"] for r in run.read_progress()] == [100, 200, 300]


class _Killed(Exception):
    """What SIGKILL leaves behind, in-process: no stop request, no checkpoint of its own."""


def test_wall_time_checkpoints_change_nothing_and_a_kill_loses_only_what_came_after(
    tmp_path, monkeypatch, capsys
):
    """``--checkpoint-minutes``: checkpoints between the scheduled ones (here at every env
    step), rotated out like a stop's; a run killed without warning resumes from the newest
    one, and the run ends as the uninterrupted one does."""
    common = [*TINY, "--seed", "3"]
    assert main([*_args(tmp_path, "sac", "straight"), *common, "--checkpoint-minutes", "0"]) == 0
    straight = RunDirectory(tmp_path / "straight")
    saved: list[int] = []
    original_save, original_step = RunDirectory.save_checkpoint, RunCallback._on_step

    def save_checkpoint(self, model, timesteps, state, extras=None, **kwargs):
        saved.append(timesteps)
        return original_save(self, model, timesteps, state, extras, **kwargs)

    def on_step(self):
        if self.num_timesteps - self.config.warmup_offset == 130:
            raise _Killed
        return original_step(self)

    every_step = ["--checkpoint-minutes", "1e-9"]
    with monkeypatch.context() as patch:
        patch.setattr(RunDirectory, "save_checkpoint", save_checkpoint)
        patch.setattr(RunCallback, "_on_step", on_step)
        with pytest.raises(_Killed):
            main([*_args(tmp_path, "sac", "killed"), *common, *every_step])
    killed = RunDirectory(tmp_path / "killed")
    assert saved == list(range(1, 130))  # one per env step after the warm-up
    assert [c.name for c in killed.checkpoints()] == [f"step_{s:010d}" for s in (100, 129)]
    assert [r["timesteps"] for r in killed.read_progress()] == [100]

    capsys.readouterr()
    assert main(["train", "--resume", str(killed.path), "--no-progress"]) == 0
    assert "resumed from the checkpoint at step 129" in capsys.readouterr().out
    assert _untimed(killed.read_progress()) == _untimed(straight.read_progress())
    assert [c.name for c in killed.checkpoints()] == [c.name for c in straight.checkpoints()]
    assert np.array_equal(_actions(killed), _actions(straight))


def test_a_run_carried_in_its_report_resumes_bit_for_bit_on_a_new_machine(
    tmp_path, monkeypatch, capsys
):
    """``lcer report --carry-checkpoints`` keeps a stopped run's newest checkpoint in the
    report; a new machine restores it, resumes it and ends as the uninterrupted run; the next
    report archives the finished run without the checkpoint."""
    common = [*TINY, "--seed", "3"]
    assert main([*_args(tmp_path / "straight", "sac", "run"), *common]) == 0
    straight = RunDirectory(tmp_path / "straight" / "run")
    results, report, fresh = tmp_path / "results", tmp_path / "report", tmp_path / "fresh"
    with monkeypatch.context() as patch:
        _stop_at(patch, 145)
        assert main([*_args(results, "sac", "run"), *common]) == 130
    capsys.readouterr()
    assert main(["report", str(results), "--out", str(report), "--carry-checkpoints"]) == 0
    out = capsys.readouterr().out
    assert "1 unfinished runs carry a checkpoint" in out and "  run: step_0000000145" in out
    carried = report / "runs" / "run"
    assert sorted(p.name for p in carried.iterdir()) == [
        "checkpoints",
        "config.json",
        "progress.csv",
        "tb",  # the training log so far
    ]
    (first_log,) = (carried / "tb").iterdir()

    shutil.rmtree(results)  # the machine is replaced; the report was committed
    (fresh / "run").mkdir(parents=True)  # and the suite began the run again before restoring
    shutil.copy(carried / "config.json", fresh / "run" / "config.json")
    assert main(["suite", "restore", str(report), "--out", str(fresh)]) == 0
    assert "1 unfinished, which resume from their carried checkpoints" in capsys.readouterr().out
    assert main(["suite", "restore", str(report), "--out", str(fresh)]) == 0
    assert "1 it already held were left as they are" in capsys.readouterr().out
    assert main(["train", "--resume", str(fresh / "run"), "--no-progress"]) == 0
    captured = capsys.readouterr()
    assert "resumed from the checkpoint at step 145" in captured.out
    assert "not bit for bit" not in captured.err
    resumed = RunDirectory(fresh / "run")
    assert _untimed(resumed.read_progress()) == _untimed(straight.read_progress())
    assert np.array_equal(_actions(resumed), _actions(straight))
    # the resumed run's log holds the first machine's part and its own
    logs = sorted(resumed.tensorboard_dir.iterdir())
    assert len(logs) == 2 and first_log.name in [log.name for log in logs]

    assert main(["report", str(fresh), "--out", str(report), "--carry-checkpoints"]) == 0
    assert "0 unfinished runs carry a checkpoint" in capsys.readouterr().out
    assert sorted(p.name for p in carried.iterdir()) == [
        "config.json",
        "progress.csv",
        "state.json",
        "tb",
    ]
    assert len(list((carried / "tb").iterdir())) == 2
