"""Experiment suites as data: envs x agents x seeds at a scale, one run directory per run.

A suite is a TOML file (the thesis' tables ship in ``lcer/suites/``)::

    name = "locomotion-ip"
    table = "5.3"                      # the thesis table it reproduces (optional)
    kind = "training"                  # or "compute-time" (Table 5.11)
    envs = ["InvertedPendulum-v5"]
    agents = ["sac", "lcer-rm"]
    seeds = [0, 1, 2]
    settings = { framework = "sbx" }   # RunConfig keys for every run (optional)

    [agent_settings.lcer-rm]           # RunConfig keys for one agent's runs (optional)
    n_clusters = 20

    [scale.thesis]                     # one table per scale: steps, checkpoints, settings
    steps = 15_000
    checkpoints = [5_000, 10_000, 15_000]

A run's settings are the suite's, then its scale's, then its agent's, the later winning.

Every key is checked; a bad one is a ``ValueError`` that names the file and the key.
"""

from __future__ import annotations

import fcntl
import json
import os
import tomllib
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

from lcer.experiments.jobs import COMPUTE_TIME_METHODS, ComputeTimeJob, Job, TrainJob
from lcer.signals import sigterm_as_interrupt

KINDS = ("training", "compute-time")
TOP_KEYS = {
    "name",
    "table",
    "kind",
    "envs",
    "agents",
    "seeds",
    "settings",
    "agent_settings",
    "scale",
}
SCALE_KEYS = {"steps", "checkpoints", "settings", "agents"}
SUITE_WIDE = {"steps", "seed", "count_warmup"}  # one value per results folder, never per agent
SUITE_FILE = "suite.json"
SUITE_LOCK = ".suite.lock"


@dataclass(frozen=True)
class Suite:
    name: str
    envs: list[str]
    agents: list[str]
    seeds: list[int]
    scales: dict[str, dict[str, Any]]
    kind: str = "training"
    table: str = ""
    settings: dict[str, Any] = field(default_factory=dict)
    agent_settings: dict[str, dict[str, Any]] = field(default_factory=dict)
    source: str = ""

    def scale(self, scale: str) -> dict[str, Any]:
        if scale not in self.scales:
            raise ValueError(
                f"suite {self.name!r} has no scale {scale!r}; it has {', '.join(self.scales)}"
            )
        return self.scales[scale]

    def jobs(self, scale: str) -> list[Job]:
        """One job per (env, agent, seed): seed by seed, slowest agents first in each."""
        chosen = self.scale(scale)
        steps, checkpoints = chosen["steps"], chosen["checkpoints"]
        settings = {**self.settings, **chosen.get("settings", {})}
        agents = chosen.get("agents", self.agents)
        jobs: list[Job] = []
        for env in self.envs:
            for agent in agents:
                # the suite's settings reach the agents that read them (parse_suite checks
                # that one does); an agent's own settings, whole
                shared = {
                    k: v for k, v in settings.items() if self.kind != "training" or _reads(agent, k)
                }
                own = {**shared, **self.agent_settings.get(agent, {})}
                for seed in self.seeds:
                    if self.kind == "compute-time":
                        jobs.append(
                            ComputeTimeJob(env, agent, seed, steps, tuple(checkpoints), own)
                        )
                    else:
                        jobs.append(
                            TrainJob(env, agent, seed, {**own, "steps": steps}, tuple(checkpoints))
                        )
        return _in_run_order(jobs, self.seeds, self.envs)

    def select(
        self,
        scale: str,
        agents: list[str] | None,
        seeds: list[int] | None,
        envs: list[str] | None = None,
    ) -> list[Job]:
        """The jobs of ``scale`` whose env, agent and seed were asked for (``None``: all); an
        env or agent the suite does not have is an error that lists its own. A seed it does
        not list adds the runs of that seed (more seeds for every cell asked, into the same
        folder: a seed is no setting).

        They come in the suite's order (seed by seed, slowest agents first), except that
        asked seeds and envs come in the order asked: ``--envs Walker2d-v5,AntTruncated-v5``
        trains Walker2d first, where the suite file lists AntTruncated first."""
        negative = [seed for seed in seeds or () if seed < 0]
        if negative:
            raise ValueError(f"seeds must be integers from 0, got {negative}")
        more = [seed for seed in seeds or () if seed not in self.seeds]
        jobs = replace(self, seeds=[*self.seeds, *more]).jobs(scale)
        known_agents = self.scale(scale).get("agents", self.agents)
        for asked, known, what in (
            (envs, self.envs, "env"),
            (agents, known_agents, "agent"),
        ):
            missing = [item for item in asked or () if item not in known]
            if missing:
                raise ValueError(
                    f"suite {self.name!r} ({scale}) has no {what} "
                    f"{', '.join(map(str, missing))}; it has {', '.join(map(str, known))}"
                )
        chosen = [
            job
            for job in jobs
            if (envs is None or job.env in envs)
            and (agents is None or job.agent in agents)
            and (seeds is None or job.seed in seeds)
        ]
        return _in_run_order(chosen, seeds or self.seeds, envs or self.envs)

    def check(self, scale: str) -> None:
        """Resolve every run's configuration now, so a bad suite fails before any run."""
        for job in self.jobs(scale):
            job.check()

    def to_json(self, scale: str) -> str:
        return json.dumps(
            {
                "name": self.name,
                "kind": self.kind,
                "table": self.table,
                "scale": scale,
                "envs": self.envs,
                "agents": self.scale(scale).get("agents", self.agents),
                "seeds": self.seeds,
                "steps": self.scale(scale)["steps"],
                "checkpoints": self.scale(scale)["checkpoints"],
                "count_warmup": bool(
                    {**self.settings, **self.scale(scale).get("settings", {})}.get(
                        "count_warmup", False
                    )
                ),
                "source": self.source,
            },
            indent=2,
        )


def _in_run_order(jobs: list[Job], seeds: list[int], envs: list[str]) -> list[Job]:
    """Seed by seed (a half-finished suite has whole tables for its first seeds), within a
    seed the slowest agents first (the pool's cores end together), then env by env; ties
    keep the suite file's agent order."""
    return sorted(
        jobs, key=lambda job: (seeds.index(job.seed), _cost_rank(job.agent), envs.index(job.env))
    )


def _cost_rank(agent: str) -> int:
    """Model-based runs first, one-update-per-step runs last: the pool's cores end together
    (the registry's rank; a compute-time method ranks as its replay method)."""
    from lcer.learners import learner, split_run_label
    from lcer.presets import parse_agent
    from lcer.registry import method_of_compute_time

    if agent in COMPUTE_TIME_METHODS:
        return 0 if method_of_compute_time(agent).model_rollouts else 1
    algo, name = split_run_label(agent)
    spec, own = parse_agent(name), learner(algo or "sac")
    if own.replaces_schedule(spec) and not spec.method.model_rollouts:
        return 1 if (own.utd or 1) > 1 else 2  # the learner's own schedule decides the cost
    return spec.cost_rank


def builtin_suites() -> list[str]:
    folder = resources.files("lcer") / "suites"
    return sorted(
        p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml")
    )


def load_suite(name_or_file: str | Path) -> Suite:
    """A shipped suite by name (``locomotion-ip``) or a user's TOML file."""
    path = Path(name_or_file)
    if path.suffix == ".toml" or path.is_file():  # a folder named like a suite is not one
        if not path.is_file():
            raise ValueError(f"suite file {str(path)!r} does not exist")
        text, source = path.read_text(encoding="utf-8"), str(path)
    else:
        shipped = resources.files("lcer") / "suites" / f"{name_or_file}.toml"
        if not shipped.is_file():
            raise ValueError(
                f"unknown suite {str(name_or_file)!r}; built-in suites: "
                f"{', '.join(builtin_suites())} (or give a .toml file)"
            )
        text, source = shipped.read_text(encoding="utf-8"), f"lcer/suites/{name_or_file}.toml"
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"suite file {source!r} is not valid TOML: {exc}") from None
    return parse_suite(data, source)


def parse_suite(data: dict[str, Any], source: str) -> Suite:
    where = f"suite {source!r}"
    unknown = sorted(set(data) - TOP_KEYS)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {', '.join(unknown)}")
    for key in ("name", "envs", "agents", "seeds", "scale"):
        if key not in data:
            raise ValueError(f"{where}: missing key {key!r}")
    name = _typed(data, "name", str, where)
    kind = _typed(data, "kind", str, where, default="training")
    if kind not in KINDS:
        raise ValueError(f"{where}: kind must be one of {KINDS}, got {kind!r}")
    envs = _list_of(data, "envs", str, where)
    agents = _list_of(data, "agents", str, where)
    seeds = _list_of(data, "seeds", int, where)
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"{where}: seeds repeat: {seeds}")
    if kind == "compute-time":
        bad = [a for a in agents if a not in COMPUTE_TIME_METHODS]
        if bad:
            raise ValueError(
                f"{where}: agents {bad} are not compute-time methods "
                f"({', '.join(COMPUTE_TIME_METHODS)})"
            )
    settings = _typed(data, "settings", dict, where, default={})
    scales = _typed(data, "scale", dict, where)
    if not scales:
        raise ValueError(f"{where}: 'scale' needs at least one table, e.g. [scale.quick]")
    parsed = {
        scale: _parse_scale(body, f"{where}, scale.{scale}") for scale, body in scales.items()
    }
    agent_settings = _typed(data, "agent_settings", dict, where, default={})
    # every agent of every scale, in the order the suite names them
    named = list(
        dict.fromkeys([*agents, *(a for b in parsed.values() for a in b.get("agents", ()))])
    )
    for agent, own in agent_settings.items():
        if agent not in named:
            raise ValueError(
                f"{where}: agent_settings names agent {agent!r}, which the suite does not run; "
                f"it runs {', '.join(sorted(named))}"
            )
        if not isinstance(own, dict):
            raise ValueError(f"{where}: agent_settings.{agent} must be a table, got {own!r}")
        whole = sorted(set(own) & SUITE_WIDE)
        if whole:
            raise ValueError(
                f"{where}: agent_settings.{agent} sets {', '.join(whole)}, which the whole "
                "suite shares (the scale's steps, the seeds, the folder's protocol)"
            )
    if kind == "training":
        _check_settings_are_read(where, agents, named, settings, parsed, agent_settings)
    return Suite(
        name=name,
        envs=envs,
        agents=agents,
        seeds=seeds,
        scales=parsed,
        kind=kind,
        table=str(data.get("table", "")),
        settings=settings,
        agent_settings=agent_settings,
        source=source,
    )


def _reads(agent: str, name: str) -> bool:
    """Whether ``agent`` reads setting ``name``; an unknown agent does (its run's own check
    names it, with the agents there are)."""
    from lcer.config import agent_reads

    try:
        return agent_reads(agent, name)
    except ValueError:
        return True


def _check_settings_are_read(
    where: str,
    agents: list[str],
    named: list[str],
    settings: dict[str, Any],
    scales: dict[str, dict[str, Any]],
    agent_settings: dict[str, dict[str, Any]],
) -> None:
    """A setting only some agents read (``lcer.config.AGENT_SETTINGS``) must reach one: the
    suite's (or a scale's) settings go to the agents that read them, an agent's own to it.
    ``agents``: the suite's list (a scale without its own reaches those); ``named``: every
    agent of every scale (the suite's own settings reach them all)."""
    from lcer.config import AGENT_SETTINGS, unread_setting_error

    places = [("settings", settings, named)] + [
        (f"scale.{scale}.settings", body.get("settings", {}), body.get("agents", agents))
        for scale, body in scales.items()
    ]
    for place, values, readers in places:
        for name in sorted(set(values) & set(AGENT_SETTINGS)):
            if not any(_reads(agent, name) for agent in readers):
                raise ValueError(
                    f"{where}: {place}.{name} applies to {AGENT_SETTINGS[name][1]}, and none "
                    f"of the agents it reaches ({', '.join(readers)}) reads it"
                )
    for agent, own in agent_settings.items():
        for name in sorted(own):
            if not _reads(agent, name):
                raise ValueError(
                    f"{where}: agent_settings.{agent}: "
                    + unread_setting_error(agent, name, own[name])
                )


def _parse_scale(body: Any, where: str) -> dict[str, Any]:
    if not isinstance(body, dict):
        raise ValueError(f"{where}: must be a table with steps and checkpoints")
    unknown = sorted(set(body) - SCALE_KEYS)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {', '.join(unknown)}")
    steps = _typed(body, "steps", int, where)
    checkpoints = _list_of(body, "checkpoints", int, where)
    if steps < 1 or any(c < 1 or c > steps for c in checkpoints):
        raise ValueError(f"{where}: checkpoints {checkpoints} must lie in 1..steps ({steps})")
    if checkpoints != sorted(set(checkpoints)):
        raise ValueError(f"{where}: checkpoints must increase strictly, got {checkpoints}")
    parsed: dict[str, Any] = {"steps": steps, "checkpoints": checkpoints}
    if "settings" in body:
        parsed["settings"] = _typed(body, "settings", dict, where)
    if "agents" in body:
        parsed["agents"] = _list_of(body, "agents", str, where)
    return parsed


def _typed(data: dict[str, Any], key: str, kind: type, where: str, **default: Any) -> Any:
    if key not in data:
        if "default" in default:
            return default["default"]
        raise ValueError(f"{where}: missing key {key!r}")
    value = data[key]
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise ValueError(f"{where}: {key!r} must be a {kind.__name__}, got {value!r}")
    return value


def _list_of(data: dict[str, Any], key: str, kind: type, where: str) -> list[Any]:
    value = _typed(data, key, list, where)
    if not value or not all(isinstance(v, kind) and not isinstance(v, bool) for v in value):
        raise ValueError(f"{where}: {key!r} must be a non-empty list of {kind.__name__}")
    return list(value)


def recorded_suite(folder: str | Path) -> tuple[str, str]:
    """The suite (a shipped name or the path of its .toml) and the scale that results
    ``folder`` was run with, read from its ``suite.json``: so that ``lcer suite run FOLDER``
    resumes a suite without its name and scale being typed again."""
    folder = Path(folder)
    recorded = folder / SUITE_FILE
    if not recorded.is_file():
        raise ValueError(
            f"{str(folder)!r} is a folder without {SUITE_FILE}, so not a suite's results "
            "folder; give a built-in suite name or a suite .toml"
        )
    try:
        data = json.loads(recorded.read_text(encoding="utf-8"))
        source, scale = str(data["source"]), str(data["scale"])
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ValueError(f"{str(recorded)!r} is not a suite record ({exc})") from None
    shipped = "lcer/suites/"
    if source.startswith(shipped) and source.endswith(".toml"):
        return source.removeprefix(shipped).removesuffix(".toml"), scale
    if not Path(source).is_file():
        raise ValueError(
            f"{str(folder)!r} was run from the suite file {source!r}, which does not exist "
            "(here); give the suite's .toml and --out instead"
        )
    return source, scale


def check_same_suite(before: dict[str, Any], now: dict[str, Any], out: Path) -> None:
    """A results folder belongs to one suite at one scale; more envs, agents or seeds only
    add runs to it and are allowed (a suite grows as agents are added)."""
    fixed = ("name", "kind", "scale", "steps", "checkpoints", "count_warmup")
    # a folder written before the thesis' protocol counted the warm-up inside its steps
    before = {"count_warmup": True, **before}
    changed = [key for key in fixed if before.get(key) != now[key]]
    if changed:
        raise ValueError(
            f"{str(out)!r} holds another suite or scale ({', '.join(changed)} differ); "
            "choose another --out"
        )


def run_suite(
    suite: str | Path | Suite,
    *,
    scale: str = "quick",
    out: str | Path | None = None,
    workers: int | None = None,
    backend: str = "local",
    address: str | None = None,
    cpus_per_run: int = 1,
    gpus_per_run: float = 0,
    log: Any = None,
    agents: list[str] | None = None,
    seeds: list[int] | None = None,
    envs: list[str] | None = None,
    cores: list[int] | None = None,
) -> list[Any]:
    """Run every job of ``suite`` at ``scale`` into ``out`` (default ``results/NAME-SCALE``);
    the ``Outcome`` of each. Configurations are checked before the first run starts.
    ``cores`` (local backend) keeps the workers on those cores, e.g. one suite per core.

    ``envs`` / ``agents`` / ``seeds`` run only those of the suite's cells (e.g. the key pair's
    seeds first, or one env per core); the folder stays the suite's, and a later full run
    reuses what they finished."""
    suite = suite if isinstance(suite, Suite) else load_suite(suite)
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    if cores is not None:
        if backend == "ray":
            raise ValueError("cores: Ray places its runs itself; use --cpus-per-run instead")
        from lcer.experiments.runner import usable_cores

        cores = usable_cores(cores)
    suite.check(scale)
    out = results_folder(suite, scale, out)
    # names a cell the suite lacks before any run
    jobs = select_with_runs_found(suite, scale, agents, seeds, envs, out)
    out.mkdir(parents=True, exist_ok=True)
    with exclusive_use(out), sigterm_as_interrupt():  # a killed suite stops its workers
        return _run_suite_in(
            suite,
            scale,
            out,
            workers,
            backend,
            address,
            cpus_per_run,
            gpus_per_run,
            log,
            jobs,
            cores,
        )


def results_folder(suite: Suite, scale: str, out: str | Path | None) -> Path:
    """``out``, or the suite's default ``results/NAME-SCALE``."""
    return Path(out) if out is not None else Path("results") / f"{suite.name}-{scale}"


def select_with_runs_found(
    suite: Suite,
    scale: str,
    agents: list[str] | None,
    seeds: list[int] | None,
    envs: list[str] | None,
    out: Path,
) -> list[Job]:
    """:meth:`Suite.select`, and without ``seeds`` also the runs that ``out`` (or a suite
    folder below it) holds of the chosen cells with seeds the suite does not list: those an
    earlier ``--seeds 3,4`` added, so that ``lcer suite run FOLDER`` resumes them and
    ``status`` shows them."""
    from lcer.experiments.status import suite_folders

    jobs = suite.select(scale, agents, seeds, envs)
    if seeds is not None or not out.is_dir():
        return jobs
    cells = {job.name.removesuffix(f"_s{job.seed}") for job in jobs}
    found: set[str] = set()
    more: set[int] = set()
    for folder in suite_folders(out):
        for path in folder.iterdir():
            cell, marker, seed = path.name.rpartition("_s")
            if not (marker and cell in cells and seed.isdigit() and path.is_dir()):
                continue
            if int(seed) not in suite.seeds:
                found.add(path.name)
                more.add(int(seed))
    if not more:
        return jobs
    return jobs + [
        job for job in suite.select(scale, agents, sorted(more), envs) if job.name in found
    ]


def suite_status(
    suite: str | Path | Suite,
    *,
    scale: str = "quick",
    out: str | Path | None = None,
    agents: list[str] | None = None,
    seeds: list[int] | None = None,
    envs: list[str] | None = None,
) -> list[Any]:
    """Where each run of ``suite`` at ``scale`` stands in ``out`` (see
    :mod:`lcer.experiments.status`); reads only, so it is safe beside a running suite."""
    from lcer.experiments.status import job_statuses

    suite = suite if isinstance(suite, Suite) else load_suite(suite)
    out = results_folder(suite, scale, out)
    jobs = select_with_runs_found(suite, scale, agents, seeds, envs, out)
    if not out.is_dir():
        raise ValueError(f"results folder {str(out)!r} does not exist (no run has started)")
    recorded = out / SUITE_FILE
    if recorded.is_file():
        check_same_suite(json.loads(recorded.read_text()), json.loads(suite.to_json(scale)), out)
    return job_statuses(jobs, out)


@contextmanager
def exclusive_use(out: Path) -> Iterator[None]:
    """One ``lcer suite run`` per results folder at a time: a second one refuses with one
    line (the lock is the process's, so a killed suite never leaves the folder locked)."""
    handle = (out / SUITE_LOCK).open("a+", encoding="utf-8")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        holder = handle.read().strip() or "another process"
        handle.close()
        raise ValueError(
            f"results folder {str(out)!r} is in use by another `lcer suite run` ({holder}); "
            "wait for it to end, or choose another --out"
        ) from None
    handle.seek(0)
    handle.truncate()
    handle.write(f"pid {os.getpid()}\n")
    handle.flush()
    try:
        yield
    finally:
        handle.close()


def _run_suite_in(
    suite: Suite,
    scale: str,
    out: Path,
    workers: int | None,
    backend: str,
    address: str | None,
    cpus_per_run: int,
    gpus_per_run: float,
    log: Any,
    jobs: list[Job],
    cores: list[int] | None,
) -> list[Any]:
    from lcer.experiments.runner import run_jobs

    recorded = out / SUITE_FILE
    described = suite.to_json(scale)
    if recorded.is_file():
        check_same_suite(json.loads(recorded.read_text()), json.loads(described), out)
    placed = _placed(out, jobs)
    _refuse_other_settings(out, placed)  # before suite.json: a refused suite records nothing
    recorded.write_text(described + "\n", encoding="utf-8")
    say = log or (lambda line: None)
    total = len(suite.jobs(scale))
    chosen = "" if len(jobs) == total else f" (of {total})"
    say(f"suite {suite.name} ({scale}): {len(jobs)} runs{chosen} into {out}")

    def done(outcome: Any) -> None:
        state = "reused" if outcome.skipped else ("done" if outcome.ok else "FAILED")
        last = outcome.rows[-1] if outcome.rows else {}
        say(f"  {state:6s} {outcome.job.name} (last step {int(last.get('timesteps', 0))})")

    kept, jobs = _runs_kept_below(out, placed, say, done)
    if backend == "ray":
        from lcer.experiments.ray_backend import run_jobs_ray

        return kept + run_jobs_ray(
            jobs,
            out,
            address=address,
            cpus_per_run=cpus_per_run,
            gpus_per_run=gpus_per_run,
            on_done=done,
        )
    return kept + run_jobs(jobs, out, workers=workers, on_done=done, cores=cores)


def _placed(out: Path, jobs: list[Job]) -> list[tuple[Job, Path]]:
    """Each job with the suite folder that holds its run: ``out`` or one below it (one
    suite per core: ``--out OUT/core1``); ``out`` for a run not begun."""
    from lcer.experiments.status import holders, suite_folders

    folders = suite_folders(out)  # ``out`` first
    return [(job, next(iter(holders(job, folders)), out)) for job in jobs]


def _refuse_other_settings(out: Path, placed: list[tuple[Job, Path]]) -> None:
    """Before any run: a stored run made with other settings would be resumed or reported
    as it is, so the suite names each such run and stops."""
    stale = [(folder / job.name, why) for job, folder in placed if (why := job.mismatch(folder))]
    if stale:
        listed = "\n".join(f"  {path}: {why}" for path, why in stale)
        raise ValueError(
            f"{len(stale)} run(s) in {str(out)!r} were made with other settings than the suite "
            "asks for now, and would be resumed or reported as they are:\n"
            f"{listed}\nmove them aside (or choose another --out) to train them anew"
        )


def _runs_kept_below(
    out: Path, placed: list[tuple[Job, Path]], say: Any, done: Any
) -> tuple[list[Any], list[Job]]:
    """Runs that a suite folder below ``out`` holds (one suite per core: ``--out OUT/core1``)
    belong to that folder's suite: a finished one is reused from there, an unfinished one is
    left to it (its own command continues it), and neither is started again in ``out``. The
    outcomes of the reused runs, and the jobs still to run here."""
    from lcer.experiments.runner import Outcome

    kept, here = [], []
    for job, folder in placed:
        if folder == out:
            here.append(job)
        elif job.is_finished(folder):
            outcome = Outcome(job, job.run(str(folder)), skipped=True)  # reads rows only
            kept.append(outcome)
            done(outcome)
        else:
            say(
                f"  left   {folder.relative_to(out)}/{job.name}: unfinished there; continue it "
                f"with its own suite (--out {folder})"
            )
    return kept, here
