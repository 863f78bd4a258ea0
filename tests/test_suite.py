"""Suites end to end (local pool and Ray), resumption after an interrupt, bad suite files,
and the shipped thesis suites."""

import fcntl
import json
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
from conftest import default_sigint

from lcer.cli import main as cli_main
from lcer.config import FIELDS
from lcer.experiments.jobs import ComputeTimeJob
from lcer.experiments.status import median_rate
from lcer.experiments.suite import (
    builtin_suites,
    check_same_suite,
    load_suite,
    parse_suite,
    recorded_suite,
    run_suite,
    suite_status,
)
from lcer.reporting.archive import restore_runs
from lcer.reporting.report import write_report
from lcer.reporting.thesis import thesis_cells, thesis_checkpoints
from lcer.rundir import RunDirectory

TINY = """
name = "tiny"
table = "5.3"
envs = ["InvertedPendulum-v5"]
agents = ["sac", "lcer-rm"]
seeds = [0, 1]
settings = {{ framework = "sb3", learning_starts = 100, eval_every = 100, eval_episodes = 2, \
net_arch = [16, 16], batch_size = 16, n_clusters = 8 }}

[agent_settings."lcer-rm"]  # the suite machinery is under test here, not LCER's UTD 20
gradient_steps = 2

[scale.quick]
steps = {steps}
checkpoints = [200, {steps}]
"""
LCER = [sys.executable, "-m", "lcer"]


def tiny_suite(tmp_path: Path, steps: int = 300) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(TINY.format(steps=steps))
    return path


def stamps(out: Path) -> dict[str, int]:
    return {p.parent.name: p.stat().st_mtime_ns for p in sorted(out.glob("*/progress.csv"))}


def test_tiny_suite_runs_locally_and_a_rerun_skips_every_run(tmp_path):
    out = tmp_path / "out"
    outcomes = run_suite(tiny_suite(tmp_path), out=out, workers=2)
    assert [o.ok for o in outcomes] == [True] * 4
    assert sorted(o.job.name for o in outcomes) == sorted(
        f"InvertedPendulum-v5_{a}_s{s}" for a in ("sac", "lcer-rm") for s in (0, 1)
    )
    assert all([r["timesteps"] for r in o.rows] == [100, 200, 300] for o in outcomes)
    before = stamps(out)
    again = run_suite(tiny_suite(tmp_path), out=out, workers=2)
    assert all(o.skipped for o in again)
    assert stamps(out) == before
    # the results folder alone names its suite and scale: `lcer suite run OUT` resumes it
    assert cli_main(["suite", "run", str(out)]) == 0
    assert stamps(out) == before
    # a new machine: the report's archive restores every finished run, and nothing retrains
    write_report(out, tmp_path / "report")
    restore_runs(tmp_path / "report", tmp_path / "fresh")
    restored = run_suite(tiny_suite(tmp_path), out=tmp_path / "fresh", workers=2)
    assert all(o.skipped for o in restored)
    for outcome in restored:
        progress = Path(outcome.job.name) / "progress.csv"
        assert (tmp_path / "fresh" / progress).read_text() == (out / progress).read_text()
        assert len(outcome.rows) == 3
    with pytest.raises(ValueError, match="holds another suite or scale \\(steps, checkpoints"):
        run_suite(tiny_suite(tmp_path, steps=400), out=out)


def test_a_chosen_cell_runs_alone_and_the_full_suite_then_reuses_it(tmp_path, capsys):
    out = tmp_path / "out"
    first = run_suite(tiny_suite(tmp_path), out=out, workers=1, agents=["lcer-rm"], seeds=[1])
    assert [(o.job.name, o.ok) for o in first] == [("InvertedPendulum-v5_lcer-rm_s1", True)]
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == [first[0].job.name]
    rest = run_suite(tiny_suite(tmp_path), out=out, workers=1)
    assert {o.job.name: o.skipped for o in rest} == {
        f"InvertedPendulum-v5_{a}_s{s}": (a, s) == ("lcer-rm", 1)
        for a in ("sac", "lcer-rm")
        for s in (0, 1)
    }
    with pytest.raises(ValueError, match="has no agent per, nmer; it has sac, lcer-rm"):
        run_suite(tiny_suite(tmp_path), out=out, agents=["per", "sac", "nmer"])
    # a seed the suite does not list adds its runs, in the order asked, beside the suite's
    more = load_suite(tiny_suite(tmp_path)).select("quick", ["lcer-rm"], [7, 1])
    assert [job.name for job in more] == [
        "InvertedPendulum-v5_lcer-rm_s7",
        "InvertedPendulum-v5_lcer-rm_s1",
    ]
    assert more[0].overrides == more[1].overrides  # the same cell, only the seed differs
    statuses = suite_status(tiny_suite(tmp_path), out=out, agents=["lcer-rm"], seeds=[1, 7])
    assert [status.state for status in statuses] == [
        "finished",
        "pending",
    ]
    # once run, such a seed's run belongs to the folder: a run without --seeds reuses (or
    # resumes) it and status shows it; a run of a cell the suite lacks stays outside
    added = run_suite(tiny_suite(tmp_path), out=out, workers=1, agents=["lcer-rm"], seeds=[7])
    assert [(o.job.name, o.ok, o.skipped) for o in added] == [(more[0].name, True, False)]
    (out / "InvertedPendulum-v5_per_s9").mkdir()
    again = run_suite(tiny_suite(tmp_path), out=out, workers=1)
    assert len(again) == 5 and all(o.skipped for o in again)
    assert again[-1].job.name == more[0].name
    assert [(s.name, s.state) for s in suite_status(tiny_suite(tmp_path), out=out)][-1] == (
        more[0].name,
        "finished",
    )
    with pytest.raises(ValueError, match=r"seeds must be integers from 0, got \[-1\]"):
        run_suite(tiny_suite(tmp_path), out=out, seeds=[-1])
    for flags, message in (
        (["--agents", "lcer-xx"], "has no agent lcer-xx"),
        (["--seeds", "1,x"], "expected comma-separated integers"),
        (["--seeds", "-1"], "expected comma-separated integers from 0"),
        (["--agents", ","], "expected comma-separated names"),
    ):
        with pytest.raises(SystemExit) as exit_info:
            cli_main(["suite", "run", str(tiny_suite(tmp_path)), "--out", str(out), *flags])
        assert exit_info.value.code == 2
        assert message in capsys.readouterr().err


def test_an_env_filter_picks_that_envs_runs_and_names_an_unknown_env(tmp_path, capsys):
    suite = load_suite("locomotion-ant-walker")
    walker = suite.select("first", ["sac-utd20"], [0], ["Walker2d-v5"])
    assert [job.name for job in walker] == ["Walker2d-v5_sac-utd20_s0"]
    both = suite.select("first", ["sac-utd20"], [0])
    assert [job.env for job in both] == ["AntTruncated-v5", "Walker2d-v5"]  # the file's order
    asked = suite.select(
        "first", ["sac-utd20", "lcer-rm"], [1, 0], ["Walker2d-v5", "AntTruncated-v5"]
    )
    assert [job.name for job in asked] == [  # seeds and envs as asked (both UTD 20: alike)
        f"{env}_{agent}_s{seed}"
        for seed in (1, 0)
        for env in ("Walker2d-v5", "AntTruncated-v5")
        for agent in ("sac-utd20", "lcer-rm")
    ]
    cheap_last = suite.select("first", None, [0], ["Walker2d-v5", "AntTruncated-v5"])
    assert [job.name for job in cheap_last][-2:] == ["Walker2d-v5_sac_s0", "AntTruncated-v5_sac_s0"]
    with pytest.raises(ValueError, match="has no env Walker2d-v4; it has AntTruncated-v5, Wal"):
        suite.select("first", None, None, ["Walker2d-v4"])
    out = tmp_path / "out"
    out.mkdir()
    only = suite_status(suite, scale="first", out=out, envs=["AntTruncated-v5"], seeds=[0])
    assert [(s.env, s.state) for s in only] == [("AntTruncated-v5", "pending")] * 3
    with pytest.raises(SystemExit) as exit_info:
        cli_main(["suite", "status", "locomotion-ant-walker", "--out", str(out), "--envs", ","])
    assert exit_info.value.code == 2
    assert "expected comma-separated names" in capsys.readouterr().err


def test_a_results_folder_may_grow_but_not_change_its_suite(tmp_path):
    suite = load_suite("locomotion-ip")
    before = json.loads(suite.to_json("quick"))
    grown = {**before, "agents": [*before["agents"], "sac-utd20"], "seeds": [0, 1, 2, 3]}
    check_same_suite(before, grown, tmp_path)  # more agents and seeds: allowed
    with pytest.raises(ValueError, match="scale differ"):
        check_same_suite(before, {**before, "scale": "thesis"}, tmp_path)


def test_a_run_made_with_other_settings_is_refused_before_any_run(tmp_path):
    """A suite resumes or reuses a run directory as stored: a run made before the suite file
    (or a preset) changed must not stand in the table for the run the suite now asks for."""
    out = tmp_path / "out"
    run_suite(tiny_suite(tmp_path), out=out / "core1", workers=1, agents=["sac"], seeds=[0])
    before = stamps(out / "core1")
    recorded = (out / "core1" / "suite.json").read_bytes()
    changed = tmp_path / "changed.toml"
    changed.write_text(TINY.format(steps=300).replace("batch_size = 16", "batch_size = 32"))
    for where in (out, out / "core1"):  # the folder itself and a suite folder below it
        with pytest.raises(ValueError) as refused:
            run_suite(changed, out=where, workers=1)
        message = str(refused.value)
        assert "1 run(s) in" in message and "move them aside" in message
        assert "core1/InvertedPendulum-v5_sac_s0: batch_size: run has 16, suite asks 32" in message
    assert stamps(out / "core1") == before
    assert (out / "core1" / "suite.json").read_bytes() == recorded  # a refusal records nothing
    assert not (out / "suite.json").exists()
    assert not (out / "InvertedPendulum-v5_lcer-rm_s0").exists()  # nothing else started
    status = {s.name: s for s in suite_status(changed, out=out)}["InvertedPendulum-v5_sac_s0"]
    assert (status.state, status.mismatch) == ("finished", "batch_size: run has 16, suite asks 32")
    # bookkeeping may differ: the device and the checkpoint cadence change nothing trained
    relaxed = tmp_path / "relaxed.toml"
    relaxed.write_text(
        TINY.format(steps=300).replace(
            "n_clusters = 8",
            'n_clusters = 8, device = "cpu", keep_checkpoints_every = 200, checkpoint_every = 200',
        )
    )
    reused = run_suite(relaxed, out=out / "core1", workers=1, agents=["sac"], seeds=[0])
    assert [o.skipped for o in reused] == [True]


def test_a_finished_compute_time_run_with_other_settings_is_named(tmp_path):
    job = ComputeTimeJob("InvertedPendulum-v5", "lcer-cc", 0, 1000, (1000,), {"update_every": 250})
    assert job.mismatch(tmp_path) is None  # nothing there yet
    job.run(tmp_path)
    assert job.mismatch(tmp_path) is None
    other = ComputeTimeJob(
        "InvertedPendulum-v5", "lcer-cc", 0, 1000, (1000,), {"update_every": 100}
    )
    assert other.mismatch(tmp_path) == "update_every: run has 250, suite asks 100"


def lock_is_free(run_dir: Path) -> bool:
    with (run_dir / ".lock").open("a") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        return True


@pytest.mark.parametrize("stop", ["Ctrl-C to the group", "SIGTERM to the suite alone"])
def test_an_interrupted_suite_resumes_without_repeating_finished_runs(tmp_path, stop):
    suite, out = tiny_suite(tmp_path, steps=600), tmp_path / "out"
    # seed 0 alone: one finished run and one stopped are all the resume needs
    command = [*LCER, "suite", "run", str(suite), "--out", str(out), "--workers", "1"]
    command += ["--seeds", "0"]
    stderr = (tmp_path / "stderr.txt").open("w")
    process = subprocess.Popen(
        command,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=stderr,
        preexec_fn=default_sigint,
    )
    # a liveness guard, not a speed test: beside two busy suites a 600-step run took 4 min
    deadline = time.monotonic() + 900

    def training() -> bool:  # the first run has finished, and the next one has its logger
        finished = {p.parent for p in out.glob("*/state.json")}
        started = {p.parent.parent for p in out.glob("*/tb/*events*")}
        return bool(finished) and bool(started - finished)

    while not training():
        assert time.monotonic() < deadline and process.poll() is None
        time.sleep(0.5)
    if stop == "Ctrl-C to the group":
        os.killpg(process.pid, signal.SIGINT)  # Ctrl-C reaches the pool's workers too
    else:  # kill PID: the suite must stop the worker it started, not leave it orphaned
        process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=120) == 130  # a loaded machine can take a while
    stderr.close()
    stopped = (tmp_path / "stderr.txt").read_text()
    assert "Traceback" not in stopped  # the stopped worker says so in one line
    assert re.search(r"lcer suite: InvertedPendulum-v5_\S+ stopped (at step|in its warm)", stopped)
    assert "interrupted; rerun the same command" in stopped
    assert all(lock_is_free(run) for run in out.iterdir() if (run / ".lock").is_file())
    finished = {p.parent.name for p in out.glob("*/state.json")}
    assert len(finished) == 1
    first = {name: stamp for name, stamp in stamps(out).items() if name in finished}
    rerun = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert rerun.returncode == 0, rerun.stderr
    assert "2 of 2 runs finished" in rerun.stdout
    assert "not bit for bit" not in rerun.stderr  # stopped workers kept their episodes
    assert {name: stamps(out)[name] for name in finished} == first  # untouched
    for progress in out.glob("*/progress.csv"):
        steps = [int(line.split(",")[0]) for line in progress.read_text().splitlines()[1:]]
        assert steps == [100, 200, 300, 400, 500, 600], progress


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _ray_environment(home: Path, token_file: Path) -> dict[str, str]:
    """A process environment that sees no ``RAY_*`` setting of the caller and no ``~/.ray``:
    its HOME is a temporary folder and its token is ``token_file``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    # Ray runs its workers at nice 15 by default; next to any busy process they would crawl
    env.update(HOME=str(home), RAY_AUTH_TOKEN_PATH=str(token_file), RAY_worker_niceness="0")
    return env


def test_tiny_suite_on_a_local_ray_cluster(tmp_path):
    """A token-authenticated local cluster (Ray's default since 2.59): the head and the
    client read the same random token from a temporary file; a client with another token
    gets a one-line error that says what to do."""
    pytest.importorskip("ray")
    ray_bin = Path(sys.executable).with_name("ray")
    home = tmp_path / "home"
    home.mkdir()
    token = tmp_path / "auth_token"
    token.write_text(secrets.token_hex(32))
    env = _ray_environment(home, token)
    port = _free_port()
    temp = Path("/tmp") / f"ray_lcer_{os.getpid()}"  # short: Ray's socket paths are limited
    start = [str(ray_bin), "start", "--head", f"--port={port}", "--num-cpus=2"]
    start += ["--include-dashboard=false", "--disable-usage-stats", f"--temp-dir={temp}"]
    started = subprocess.run(start, capture_output=True, text=True, timeout=120, env=env)
    assert started.returncode == 0, started.stdout[-2000:] + started.stderr[-2000:]
    try:
        out = tmp_path / "ray_out"
        command = [*LCER, "suite", "run", str(tiny_suite(tmp_path)), "--out", str(out)]
        command += ["--backend", "ray", "--address", f"127.0.0.1:{port}"]

        wrong = tmp_path / "wrong_token"
        wrong.write_text(secrets.token_hex(32))
        refused = subprocess.run(
            command, capture_output=True, text=True, timeout=300, env=_ray_environment(home, wrong)
        )
        assert refused.returncode == 2, refused.stderr[-2000:]
        error_lines = [ln for ln in refused.stderr.splitlines() if ln.startswith("lcer suite:")]
        assert len(error_lines) == 1, refused.stderr[-2000:]
        assert "refused this client's authentication token" in error_lines[0]
        assert "RAY_AUTH_TOKEN_PATH" in error_lines[0]
        assert "Traceback" not in refused.stderr

        result = subprocess.run(command, capture_output=True, text=True, timeout=600, env=env)
        assert result.returncode == 0, result.stderr[-2000:]
        assert "4 of 4 runs finished" in result.stdout
        for progress in out.glob("*/progress.csv"):
            assert [line.split(",")[0] for line in progress.read_text().splitlines()[1:]] == [
                "100",
                "200",
                "300",
            ]
        assert len(list(out.glob("*/state.json"))) == 4
        assert not (home / ".ray").exists()  # the token came from the file, none was made
    finally:
        stop = [str(ray_bin), "stop", "--force"]
        subprocess.run(stop, capture_output=True, timeout=120, env=env)
        shutil.rmtree(temp, ignore_errors=True)


BAD_SUITES = [
    (
        "name = 'x'\nenvs = ['Hopper-v5']\nagents = ['sac']\nseeds = [0]\nsead = 1\n"
        "[scale.quick]\nsteps = 10\ncheckpoints = [10]\n",
        "unknown key\\(s\\) sead",
    ),
    (
        "name = 'x'\nenvs = ['Hopper-v5']\nagents = ['sac']\nseeds = [0]\n"
        "[scale.quick]\nsteps = 10\ncheckpoints = [10]\nstep = 3\n",
        "scale.quick: unknown key",
    ),
    (
        "name = 'x'\nagents = ['sac']\nseeds = [0]\n"
        "[scale.quick]\nsteps = 10\ncheckpoints = [10]\n",
        "missing key 'envs'",
    ),
    (
        "name = 'x'\nenvs = 'Hopper-v5'\nagents = ['sac']\nseeds = [0]\n"
        "[scale.quick]\nsteps = 10\ncheckpoints = [10]\n",
        "'envs' must be a list",
    ),
    (
        "name = 'x'\nenvs = ['Hopper-v5']\nagents = ['sac']\nseeds = [0]\n"
        "[scale.quick]\nsteps = 10\ncheckpoints = [20]\n",
        "checkpoints \\[20\\] must lie in",
    ),
    (
        "name = 'x'\nenvs = ['Hopper-v5']\nagents = ['sac']\nseeds = [0, 0]\n"
        "[scale.quick]\nsteps = 10\ncheckpoints = [10]\n",
        "seeds repeat",
    ),
    (
        "name = 'x'\nkind = 'compute-time'\nenvs = ['Hopper-v5']\nagents = ['sac']\nseeds = [0]\n"
        "[scale.quick]\nsteps = 10\ncheckpoints = [10]\n",
        "not compute-time methods",
    ),
    ("name = 'x\n", "not valid TOML"),
]


@pytest.mark.parametrize(("text", "message"), BAD_SUITES)
def test_a_malformed_suite_file_names_the_bad_key(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        load_suite(path)


def test_agent_settings_apply_to_that_agents_runs_only(tmp_path):
    suite = load_suite(tiny_suite(tmp_path))
    jobs = {job.name: job for job in suite.jobs("quick")}
    lcer_rm, sac = jobs["InvertedPendulum-v5_lcer-rm_s0"], jobs["InvertedPendulum-v5_sac_s1"]
    assert lcer_rm.overrides["gradient_steps"] == 2 and "gradient_steps" not in sac.overrides
    assert lcer_rm.overrides["n_clusters"] == 8  # the suite's settings still apply
    assert lcer_rm.config().gradient_steps == 2 and sac.config().gradient_steps == 1
    path = tiny_suite(tmp_path)
    path.write_text(path.read_text().replace('agent_settings."lcer-rm"', 'agent_settings."nmer"'))
    with pytest.raises(ValueError, match="agent_settings names agent 'nmer', which the suite"):
        load_suite(path)
    text = TINY.format(steps=300)
    header = text[text.index("[agent_settings") : text.index("[scale.quick]")]
    path.write_text(text.replace(header, "agent_settings = { sac = 1 }\n\n"))
    with pytest.raises(ValueError, match=r"agent_settings\.sac must be a table, got 1"):
        load_suite(path)
    path.write_text(text.replace("gradient_steps = 2", "gradient_steps = 2\nsteps = 50"))
    with pytest.raises(ValueError, match=r"agent_settings\.lcer-rm sets steps, which the whole"):
        load_suite(path)


def test_a_setting_some_agents_read_reaches_those_and_must_reach_one(tmp_path):
    head = "name = 'x'\nenvs = ['Hopper-v5']\nseeds = [0]\n"
    scale = "[scale.quick]\nsteps = 2000\ncheckpoints = [1000]\n"
    mixed = parse_suite(
        tomllib.loads(
            head + "agents = ['sac', 'lcer-cc', 'crossq/lcer-cc']\n"
            "settings = { label_mode = 'stored', batch_size = 64 }\n" + scale
        ),
        "mixed",
    )
    by_agent = {job.agent: job for job in mixed.jobs("quick")}
    # a setting that only a scale's own agent reads is allowed in the suite's settings
    scaled = "agents = ['sac']\nsettings = { label_mode = 'stored' }\n" + scale
    parse_suite(tomllib.loads(head + scaled + "agents = ['lcer-cc']\n"), "scaled")
    assert "label_mode" not in by_agent["sac"].overrides  # it reads none: it gets none
    assert by_agent["sac"].overrides["batch_size"] == 64
    assert by_agent["lcer-cc"].config().label_mode == "stored"  # not the agent's default
    assert by_agent["crossq/lcer-cc"].config().label_mode == "stored"
    assert by_agent["sac"].config().label_mode == FIELDS["label_mode"].default
    for text, message in [
        (
            "agents = ['sac', 'lcer-rm']\nsettings = { label_mode = 'stored' }\n" + scale,
            r"settings\.label_mode applies to the lcer-cc agents .*none of the agents it "
            r"reaches \(sac, lcer-rm\) reads it",
        ),
        (
            "agents = ['sac', 'per']\n" + scale + "agents = ['sac']\n"
            "settings = { per_refresh = 'call' }\n",
            r"scale\.quick\.settings\.per_refresh applies to the PER agents",
        ),
        (  # a scale's own agents hear the suite's settings too, and here none reads it
            "agents = ['sac']\nsettings = { mixup_reward = 'faithful' }\n"
            + scale
            + "agents = ['sac-utd20']\n",
            r"settings\.mixup_reward applies .*\(sac, sac-utd20\) reads it",
        ),
        (
            "agents = ['sac', 'lcer-cc']\n[agent_settings.sac]\nminibatch_backend = 'sklearn'\n"
            + scale,
            r"agent_settings\.sac: minibatch_backend 'sklearn' applies to the lcer-cc agents",
        ),
    ]:
        with pytest.raises(ValueError, match=message):
            parse_suite(tomllib.loads(head + text), "bad")


def test_bad_suite_settings_fail_before_any_run_with_one_line(tmp_path):
    path = tiny_suite(tmp_path)
    path.write_text(path.read_text().replace('"lcer-rm"', '"lcer-xx"'))
    result = subprocess.run(
        [*LCER, "suite", "run", str(path), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2
    assert result.stderr.startswith("lcer suite: error:") and "lcer-xx" in result.stderr
    assert not list((tmp_path / "o").glob("*/config.json"))
    with pytest.raises(ValueError, match="unknown suite 'nope'"):
        load_suite("nope")
    path = tiny_suite(tmp_path)
    path.write_text(path.read_text().replace("checkpoints = [200, 300]", "checkpoints = [250]"))
    with pytest.raises(ValueError, match="not multiples of eval_every"):
        load_suite(path).check("quick")


# diagnostic suite: (the thesis suite whose first cells it reruns, its agents, the one setting)
ONE_SETTING_SUITES = {
    "ant-mixup-reward": ("locomotion-ant-walker", ["lcer-rm"], ("mixup_reward", "action-cost")),
    "hopper-insert-episode": ("locomotion-hopper", ["sac-utd20", "lcer-rm"], ("insert", "episode")),
    "hopper-per-refresh": ("locomotion-hopper", ["per-utd20"], ("per_refresh", "call")),
}


def test_the_shipped_suites_follow_the_thesis_tables():
    names = builtin_suites()
    assert names == sorted(
        [
            "ant-mixup-reward",
            "beyond-sac",
            "compute-time",
            "hopper-insert-episode",
            "hopper-per-refresh",
            "locomotion-ant-walker",
            "locomotion-halfcheetah",
            "locomotion-hopper",
            "locomotion-ip",
            "robotics-block",
            "robotics-block-mujoco",
            "robotics-fetch",
            "robotics-hand",
            "robotics-hand-mujoco",
        ]
    )
    for name in names:
        suite = load_suite(name)
        assert suite.seeds == [0, 1, 2] or suite.kind == "compute-time"
        # gymnasium-robotics' hand tasks are other tasks, and the thesis tests SAC only:
        # extra suites, no thesis table
        # and the one-setting diagnostic suites change what the thesis did
        extra = name.endswith("-mujoco") or name == "beyond-sac" or name in ONE_SETTING_SUITES
        assert (suite.table == "") == extra, name
        for env in suite.envs if suite.table else []:
            assert suite.scale("thesis")["checkpoints"] == thesis_checkpoints(suite.table, env)
            thesis_agents = {k[2] for k in thesis_cells() if k[0] == suite.table}
            assert set(suite.agents) <= thesis_agents, name
        for scale in suite.scales:  # quick, thesis and (locomotion) first
            suite.check(scale)  # every run's configuration resolves
        if name == "beyond-sac":  # SAC's pair is locomotion-hopper's, at its first scale
            hopper = load_suite("locomotion-hopper").scale("first")
            assert suite.scale("first")["steps"] == hopper["steps"]
            assert {"sac-utd20", "lcer-rm"} <= set(hopper["agents"]) & set(suite.agents)
            order = [job.agent for job in suite.jobs("first") if job.seed == 0]
            assert order[:2] == ["droq/sac", "droq/lcer-rm"]  # a learner's UTD 20: early
            assert order[-2:] == ["crossq/sac", "crossq/lcer-rm"]  # its UTD 1: the cheapest
        if name in ONE_SETTING_SUITES:  # a thesis suite's first cells, one setting changed
            counterpart, agents, (setting, value) = ONE_SETTING_SUITES[name]
            first = load_suite(counterpart).scale("first")
            for key in ("steps", "checkpoints"):
                assert suite.scale("first")[key] == first[key], name
            assert suite.agents == agents and set(agents) <= set(first["agents"]), name
            overrides = [j.overrides[setting] for j in suite.jobs("first")]
            assert overrides == [value] * 3 * len(agents), name
        if name.startswith("locomotion-") and name != "locomotion-ip":
            first = suite.scale("first")  # the thesis' first checkpoint as the budget
            assert first["steps"] == suite.scale("thesis")["checkpoints"][0], name


def test_compute_time_job_times_a_fixed_update_schedule(tmp_path):
    job = ComputeTimeJob(
        "InvertedPendulum-v5", "lcer-cc", 0, 1000, (500, 1000), {"update_every": 250}
    )
    job.check()
    rows = job.run(tmp_path)
    assert [(r["timesteps"], r["cluster_updates"]) for r in rows] == [(500, 2), (1000, 4)]
    assert 0 < rows[0]["cluster_update_time_s"] <= rows[1]["cluster_update_time_s"]
    stamp = (tmp_path / job.name / "progress.csv").stat().st_mtime_ns
    key = [(r["timesteps"], r["cluster_update_time_s"]) for r in rows]
    assert [(r["timesteps"], r["cluster_update_time_s"]) for r in job.run(tmp_path)] == key
    assert (tmp_path / job.name / "progress.csv").stat().st_mtime_ns == stamp
    with pytest.raises(ValueError, match="unknown compute-time setting"):
        ComputeTimeJob("Hopper-v5", "lcer-rm", 0, 10, (10,), {"updte_every": 1}).check()


def test_a_failed_run_is_reported_and_the_suite_exits_non_zero(tmp_path, capsys):
    from lcer.cli import main
    from lcer.rundir import RunDirectory

    suite, out = tiny_suite(tmp_path), tmp_path / "out"
    job = next(j for j in load_suite(suite).jobs("quick") if j.name.endswith("_sac_s0"))
    held = RunDirectory.create(out / job.name, job.config())
    held.acquire()  # another process holds this run: it must fail, the others finish
    try:
        code = main(["suite", "run", str(suite), "--out", str(out), "--workers", "2"])
    finally:
        held.release()
    captured = capsys.readouterr()
    assert code == 1
    assert "FAILED InvertedPendulum-v5_sac_s0" in captured.err and "in use" in captured.err
    assert "3 of 4 runs finished" in captured.out
    assert len(list(out.glob("*/state.json"))) == 3


def test_suite_run_cores_names_a_bad_core_before_any_run(tmp_path, capsys):
    from lcer.cli import main

    suite, out = tiny_suite(tmp_path), tmp_path / "out"
    taken = max(os.sched_getaffinity(0)) + 1
    with pytest.raises(SystemExit):
        main(["suite", "run", str(suite), "--out", str(out), "--cores", str(taken)])
    assert f"cores: {taken} not usable here" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["suite", "run", str(suite), "--out", str(out), "--cores", "first"])
    assert "expected comma-separated core numbers" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["suite", "run", str(suite), "--out", str(out), "--cores", "0", "--backend", "ray"])
    assert "Ray places its runs itself" in capsys.readouterr().err
    assert not list(out.glob("*/progress.csv"))  # nothing began


def _fake_run(
    out: Path, name: str, walls: dict[int, float], checkpoint: int = 0, cpu_share: float = 0.0
) -> RunDirectory:
    """A run directory as training leaves it: progress rows (step: wall time, and a CPU time
    of ``cpu_share`` of it where that is not 0), a checkpoint."""
    run = RunDirectory(out / name)
    run.path.mkdir(parents=True)
    for step, wall in walls.items():
        row = {"timesteps": step, "wall_time_s": wall, "eval_mean": 1.0}
        run.append_progress({**row, **({"cpu_time_s": wall * cpu_share} if cpu_share else {})})
    if checkpoint:
        (run.checkpoints_dir / f"step_{checkpoint:010d}").mkdir(parents=True)
    return run


def test_a_suite_leaves_the_runs_of_a_suite_folder_below_it_where_they_are(tmp_path):
    """After one suite per core (``--out OUT/core1``), the whole suite in ``OUT`` reuses the
    finished runs of ``core1`` and does not start a second copy of its unfinished ones."""
    suite, out = tiny_suite(tmp_path), tmp_path / "out"
    env = "InvertedPendulum-v5"
    run_suite(suite, out=out / "core1", workers=1, agents=["sac"], seeds=[0])
    _fake_run(out / "core1", f"{env}_lcer-rm_s0", {100: 10.0}, checkpoint=100)
    before = stamps(out / "core1")
    lines: list[str] = []
    outcomes = run_suite(suite, out=out, workers=1, seeds=[0], log=lines.append)
    by_name = {o.job.name: o for o in outcomes}
    reused = by_name[f"{env}_sac_s0"]
    assert reused.skipped and [r["timesteps"] for r in reused.rows] == [100, 200, 300]
    assert stamps(out / "core1") == before  # read, not trained again
    assert f"{env}_lcer-rm_s0" not in by_name
    assert any(f"left   core1/{env}_lcer-rm_s0" in line for line in lines), lines
    assert not (out / f"{env}_sac_s0").exists() and not (out / f"{env}_lcer-rm_s0").exists()


def test_suite_status_finds_the_runs_of_a_suite_folder_below_out(tmp_path, capsys):
    """One suite per core keeps its runs in ``--out results/NAME/core1``; the parent's status
    shows them there, and a run in both places counts where it got further."""
    suite, out = tiny_suite(tmp_path), tmp_path / "out"
    env = "InvertedPendulum-v5"
    (out / "core1").mkdir(parents=True)
    (out / "core1" / "suite.json").write_text("{}")
    # the lcer-rm run shared its core: half its wall time was its own CPU time
    rows = {100: 1800.0, 200: 3600.0}
    _fake_run(out / "core1", f"{env}_lcer-rm_s0", rows, checkpoint=200, cpu_share=0.5)
    _fake_run(out, f"{env}_sac_s1", {100: 10.0}, checkpoint=100)  # started again on top
    _fake_run(out / "core1", f"{env}_sac_s1", {100: 10.0, 200: 20.0, 300: 30.0})
    RunDirectory(out / "core1" / f"{env}_sac_s1").mark_finished({"timesteps": 300})
    statuses = {s.name: s for s in suite_status(suite, out=out)}
    nested = statuses[f"{env}_lcer-rm_s0"]
    assert (nested.state, nested.folder, nested.resume_step) == ("stopped", "core1", 200)
    assert nested.remaining_s == pytest.approx(18.0 * 100)
    assert nested.cpu_time_s == pytest.approx(1800.0)
    assert statuses[f"{env}_sac_s1"].cpu_time_s is None  # rows without it (an older lcer)
    assert (statuses[f"{env}_sac_s1"].state, statuses[f"{env}_sac_s1"].folder) == (
        "finished",
        "core1",
    )
    assert statuses[f"{env}_sac_s0"].state == "pending"
    assert cli_main(["suite", "status", str(suite), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"core1/{env}_lcer-rm_s0" in printed
    assert "1.00 h (CPU 0.50 h) so far" in printed
    assert "4 runs: 1 finished, 1 stopped, 2 pending" in printed


def test_suite_status_estimates_from_a_runs_typical_stretch_not_its_slowed_ones(tmp_path):
    """A long run on a shared machine has stretches slowed by other work; the time still to
    come is estimated from its median stretch between evaluations, not its mean rate."""
    suite, out = tiny_suite(tmp_path, steps=600), tmp_path / "out"
    env = "InvertedPendulum-v5"
    # 0.5 s a step up to the first row (warm-up, compilation), then 0.1 s a step, but the
    # stretch 100 -> 200 slowed tenfold: a mean rate of 170 / 400 = 0.425 s a step
    walls = {100: 50.0, 200: 150.0, 300: 160.0, 400: 170.0}
    _fake_run(out, f"{env}_sac_s0", walls, checkpoint=400)
    statuses = {s.name: s for s in suite_status(suite, out=out)}
    stopped = statuses[f"{env}_sac_s0"]
    assert stopped.rate_s == pytest.approx(0.1)
    assert stopped.remaining_s == pytest.approx(0.1 * 200)  # from its checkpoint at 400
    assert statuses[f"{env}_sac_s1"].remaining_s == pytest.approx(0.1 * 600)  # its peer's rate
    assert statuses[f"{env}_lcer-rm_s0"].remaining_s is None
    # one row has no stretch between evaluations; rows without a wall time are left out
    assert median_rate([{"timesteps": 100.0, "wall_time_s": 10.0}]) is None
    nan = float("nan")
    rows = [{"timesteps": t, "wall_time_s": w} for t, w in ((100, 10), (200, nan), (300, 30))]
    assert median_rate(rows) == pytest.approx(0.1)


def test_suite_status_reads_the_newest_stretches_of_a_run_resumed_on_a_slower_machine(tmp_path):
    """A run carried to another machine keeps the old machine's stretches in its rows; its
    steps to come run at the new machine's rate, which its newest stretches measure."""
    suite, out = tiny_suite(tmp_path, steps=6000), tmp_path / "out"
    env = "InvertedPendulum-v5"
    # 30 stretches of 100 steps at 0.1 s a step, then 10 at 0.4 s a step, one of them
    # slowed tenfold by a test run beside it: the median over all 40 would read 0.1
    walls, wall = {}, 5.0
    for i in range(1, 42):
        walls[100 * i] = wall
        wall += 100 * (0.1 if i <= 30 else 4.0 if i == 35 else 0.4)
    _fake_run(out, f"{env}_sac_s0", walls, checkpoint=4100)
    stopped = {s.name: s for s in suite_status(suite, out=out)}[f"{env}_sac_s0"]
    assert stopped.rate_s == pytest.approx(0.4)
    assert stopped.remaining_s == pytest.approx(0.4 * (6000 - 4100))
    rows = [{"timesteps": float(step), "wall_time_s": w} for step, w in walls.items()]
    assert median_rate(rows, recent=40) == pytest.approx(0.1)
    assert median_rate(rows, recent=1) == pytest.approx(0.4)
    with pytest.raises(ValueError, match="recent must be at least 1 stretch, got 0"):
        median_rate(rows, recent=0)


def test_suite_status_prefers_a_peers_steady_rate_to_a_first_row_with_the_warm_up(tmp_path):
    """A run with a single row has only its wall time over its steps, which carries the
    warm-up and compilation; a peer of its env and agent with a stretch between two
    evaluations gives the steadier rate, and the single-row rate serves where none has one."""
    suite, out = tiny_suite(tmp_path, steps=600), tmp_path / "out"
    env = "InvertedPendulum-v5"
    _fake_run(out, f"{env}_sac_s0", {100: 50.0, 200: 60.0, 300: 70.0}, checkpoint=300)
    _fake_run(out, f"{env}_sac_s1", {100: 50.0}, checkpoint=100)  # 0.5 s a step, warm-up in
    _fake_run(out, f"{env}_lcer-rm_s0", {100: 30.0}, checkpoint=100)  # no steady peer
    statuses = {s.name: s for s in suite_status(suite, out=out)}
    assert statuses[f"{env}_sac_s1"].remaining_s == pytest.approx(0.1 * 500)
    assert statuses[f"{env}_lcer-rm_s0"].remaining_s == pytest.approx(0.3 * 500)
    assert statuses[f"{env}_lcer-rm_s1"].remaining_s == pytest.approx(0.3 * 600)


def test_suite_status_says_when_no_run_has_a_rate_to_estimate_from(tmp_path, capsys):
    suite, out = tiny_suite(tmp_path), tmp_path / "out"
    out.mkdir()
    assert cli_main(["suite", "status", str(suite), "--out", str(out)]) == 0
    assert "4 runs: 4 pending; to come: unknown (no run has a measured rate yet)" in (
        capsys.readouterr().out
    )
    _fake_run(out, "InvertedPendulum-v5_sac_s0", {100: 10.0}, checkpoint=100)  # 0.1 s a step
    assert cli_main(["suite", "status", str(suite), "--out", str(out)]) == 0
    # the pending sac seed takes the stopped one's rate; the lcer-rm runs have none
    assert "to come: 0.0 h of one core, plus 2 run(s) without a measured rate" in (
        capsys.readouterr().out
    )


def test_a_results_folder_stands_for_the_suite_and_scale_it_recorded(tmp_path, capsys):
    suite, out = tiny_suite(tmp_path), tmp_path / "out"
    _fake_run(out, "InvertedPendulum-v5_sac_s0", {100: 10.0}, checkpoint=100)
    (out / "suite.json").write_text(load_suite(suite).to_json("quick"))
    assert cli_main(["suite", "status", str(suite), "--out", str(out)]) == 0
    by_name = capsys.readouterr().out
    assert "stopped" in by_name and "3 pending" in by_name
    assert cli_main(["suite", "status", str(out)]) == 0
    assert capsys.readouterr().out == by_name
    assert recorded_suite(out) == (str(suite), "quick")
    shipped = load_suite("locomotion-hopper")
    (tmp_path / "hopper").mkdir()
    (tmp_path / "hopper" / "suite.json").write_text(shipped.to_json("first"))
    assert recorded_suite(tmp_path / "hopper") == ("locomotion-hopper", "first")

    def refused(argv: list[str]) -> str:
        with pytest.raises(SystemExit):
            cli_main(argv)
        return capsys.readouterr().err

    assert "holds the 'quick' scale of suite" in refused(
        ["suite", "status", str(out), "--scale", "first"]
    )
    assert "differ; give one of them" in refused(
        ["suite", "run", str(out), "--out", str(tmp_path / "elsewhere")]
    )
    assert "a folder without suite.json" in refused(["suite", "status", str(tmp_path)])
    (tmp_path / "locomotion-ip").mkdir()  # a bare folder named like a built-in suite
    cwd = Path.cwd()
    os.chdir(tmp_path)
    try:
        assert "results folder 'results/locomotion-ip-quick' does not exist" in refused(
            ["suite", "status", "locomotion-ip"]
        )
    finally:
        os.chdir(cwd)
    suite.rename(tmp_path / "moved.toml")
    assert f"was run from the suite file {str(suite)!r}, which does not exist" in refused(
        ["suite", "run", str(out)]
    )


def test_suite_status_names_each_runs_state_and_the_time_still_to_come(tmp_path, capsys):
    suite, out = tiny_suite(tmp_path), tmp_path / "out"
    env = "InvertedPendulum-v5"
    done = _fake_run(out, f"{env}_sac_s0", {100: 10.0, 200: 20.0, 300: 30.0}, checkpoint=300)
    done.mark_finished({"timesteps": 300})
    going = _fake_run(out, f"{env}_sac_s1", {100: 10.0, 200: 20.0}, checkpoint=100)
    failed = _fake_run(out, f"{env}_lcer-rm_s0", {100: 20.0, 200: 40.0}, checkpoint=100)
    (failed.path / "error.txt").write_text("RuntimeError: boom\n  a traceback line\n")
    holder = RunDirectory(going.path)
    holder.acquire()  # as a training process holds it
    try:
        statuses = {s.name: s for s in suite_status(suite, out=out)}
        running = statuses[f"{env}_sac_s1"]
        assert (running.state, running.last_step, running.resume_step) == ("running", 200, 100)
        assert running.remaining_s == pytest.approx(0.1 * 100)  # goes on from its last step
        assert cli_main(["suite", "status", str(suite), "--out", str(out)]) == 0
    finally:
        holder.release()
    printed = capsys.readouterr().out
    assert "4 runs: 1 finished, 1 running, 1 failed, 1 pending; to come: 0.0 h" in printed
    assert "error: RuntimeError: boom" in printed
    statuses = {s.name: s for s in suite_status(suite, out=out)}
    assert statuses[f"{env}_sac_s0"].state == "finished"
    assert statuses[f"{env}_sac_s0"].remaining_s == 0.0
    stopped = statuses[f"{env}_sac_s1"]  # its process has gone: a resume starts at 100
    assert (stopped.state, stopped.remaining_s) == ("stopped", pytest.approx(0.1 * 200))
    broken = statuses[f"{env}_lcer-rm_s0"]
    assert (broken.state, broken.error) == ("failed", "RuntimeError: boom")
    assert broken.remaining_s == pytest.approx(0.2 * 200)
    pending = statuses[f"{env}_lcer-rm_s1"]  # the rate of the folder's other lcer-rm run
    assert (pending.state, pending.remaining_s) == ("pending", pytest.approx(0.2 * 300))
    only = suite_status(suite, out=out, agents=["sac"], seeds=[1])
    assert [s.name for s in only] == [f"{env}_sac_s1"]
    with pytest.raises(ValueError, match="does not exist"):
        suite_status(suite, out=tmp_path / "nowhere")
