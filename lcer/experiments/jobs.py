"""The unit of work of a suite: one run into one directory, resumable, picklable.

``TrainJob`` is an ``lcer train`` run. ``ComputeTimeJob`` times the cluster (neighbourhood)
update of one buffer on a seeded transition stream (thesis Table 5.11). Both are plain
dataclasses, so the local pool and Ray ship them to workers as they are.
"""

from __future__ import annotations

import json
import math
import shutil
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lcer.registry import COMPUTE_TIME_METHODS
from lcer.rundir import default_run_name

if TYPE_CHECKING:
    from lcer.config import RunConfig

Rows = list[dict[str, float]]

# compute-time methods (Table 5.11's rows): buffer family and keywords, from the registry
COMPUTE_TIME_SETTINGS = ("budget_s", "update_every")
# what a training run imports beyond lcer.training, by framework: torch's optimizers import
# torch._dynamo on first use (about 3 s), SBX imports JAX, flax and TFP (about 5 s)
FRAMEWORK_IMPORTS = {"sb3": ("torch._dynamo",), "sbx": ("sbx",)}


class Job(ABC):
    """What the pool needs of a job: a run directory name, a check, and ``run(out)``."""

    env: str
    agent: str
    seed: int

    @property
    def name(self) -> str:
        return default_run_name(self.env, self.agent, self.seed)

    @abstractmethod
    def check(self) -> None:
        """Raise ``ValueError`` naming the problem if the job cannot run."""

    @abstractmethod
    def run(self, out: str | Path) -> Rows:
        """Run (or resume, or reuse) the job's directory under ``out``; its progress rows."""

    def is_finished(self, out: str | Path) -> bool:
        return (Path(out) / self.name / "state.json").is_file()

    @property
    def imports(self) -> tuple[str, ...]:
        """The modules ``run`` imports, slow to import: a pool imports them once for all
        its workers (``lcer.experiments.runner.worker_context``)."""
        return ()

    @abstractmethod
    def mismatch(self, out: str | Path) -> str | None:
        """Why the run directory under ``out`` was made with other settings than this job
        asks for (``None``: it was not, or there is none). A suite resumes or reuses a run
        as stored, so a run made under another suite file, preset or code would otherwise
        stand in its table for a run it is not."""


@dataclass(frozen=True)
class TrainJob(Job):
    """``lcer train --env ENV --agent AGENT --seed SEED`` plus RunConfig ``overrides``; the
    ``checkpoints`` (if given) must each fall on an evaluation step."""

    env: str
    agent: str
    seed: int
    overrides: dict[str, Any] = field(default_factory=dict)
    checkpoints: tuple[int, ...] | list[int] = ()

    def check(self) -> None:
        from lcer.training import check_runnable

        config = self.config()
        check_runnable(config)
        off = [c for c in self.checkpoints if c % config.eval_every]
        if off:
            raise ValueError(
                f"{self.name}: checkpoints {off} are not multiples of eval_every "
                f"({config.eval_every}); set eval_every in the suite's settings"
            )

    @property
    def imports(self) -> tuple[str, ...]:
        try:
            framework = self.config().framework
        except ValueError:  # the run names the problem, as its own failure
            framework = ""
        return ("lcer.training", "lcer.clustering", *FRAMEWORK_IMPORTS.get(framework, ()))

    def config(self) -> RunConfig:
        from lcer.config import resolve_config

        return resolve_config(self.env, self.agent, {**self.overrides, "seed": self.seed})

    def mismatch(self, out: str | Path) -> str | None:
        from lcer.config import config_differences
        from lcer.rundir import RunDirectory

        run = RunDirectory(Path(out) / self.name)
        if not run.config_path.exists():
            return None
        return "; ".join(config_differences(run.config(), self.config())) or None

    def run(self, out: str | Path) -> Rows:
        """Train, resume or reuse the job's run directory under ``out``; its progress rows."""
        from lcer.rundir import RunDirectory
        from lcer.training import resume, train

        path = Path(out) / self.name
        if RunDirectory(path).config_path.exists():
            return resume(path, progress=False).rows
        return train(
            self.env,
            self.agent,
            seed=self.seed,
            out=out,
            name=self.name,
            progress=False,
            **self.overrides,
        ).rows


@dataclass(frozen=True)
class ComputeTimeJob(Job):
    """Cumulative cluster-update time of method ``agent`` on ``env`` at ``checkpoints``.

    The stream is a seeded uniform-random policy on the env (goal tasks: observation and
    desired goal, z = (s, g, a)); the buffer updates every ``update_every`` transitions
    (default: the env's episode length), so every method sees the same schedule. A method
    whose cumulative time passes ``budget_s`` stops; its later checkpoints stay absent.
    A rerun reuses a finished directory and restarts an unfinished one (a run is minutes).
    """

    env: str
    agent: str
    seed: int
    steps: int
    checkpoints: tuple[int, ...]
    settings: dict[str, Any] = field(default_factory=dict)

    def check(self) -> None:
        from lcer.envs import check_env_id

        if self.agent not in COMPUTE_TIME_METHODS:
            raise ValueError(
                f"compute-time method {self.agent!r} is unknown; "
                f"methods: {', '.join(COMPUTE_TIME_METHODS)}"
            )
        unknown = sorted(set(self.settings) - set(COMPUTE_TIME_SETTINGS))
        if unknown:
            raise ValueError(
                f"{self.name}: unknown compute-time setting(s) {', '.join(unknown)}; "
                f"known: {', '.join(COMPUTE_TIME_SETTINGS)}"
            )
        check_env_id(self.env)

    @property
    def imports(self) -> tuple[str, ...]:
        return ("lcer.buffers.lcer", "lcer.buffers.nmer")

    def mismatch(self, out: str | Path) -> str | None:
        from lcer.config import differences

        recorded = Path(out) / self.name / "compute_time.json"
        if not self.is_finished(out) or not recorded.is_file():
            return None  # an unfinished one is restarted from scratch anyway
        before, now = json.loads(recorded.read_text()), json.loads(self.describe())
        return "; ".join(differences(before, now)) or None

    def run(self, out: str | Path) -> Rows:
        from lcer.experiments.streams import episode_length, random_stream
        from lcer.rundir import RunDirectory

        path = Path(out) / self.name
        run = RunDirectory(path)
        if self.is_finished(out):
            return run.read_progress()
        shutil.rmtree(path, ignore_errors=True)
        path.mkdir(parents=True)
        (path / "compute_time.json").write_text(self.describe() + "\n", encoding="utf-8")
        run.acquire()
        stream = random_stream(self.env, self.steps, self.seed)
        obs, actions, next_obs = (
            stream[key].astype(np.float32) for key in ("obs", "actions", "next_obs")
        )
        update_every = int(self.settings.get("update_every", episode_length(self.env)))
        budget = float(self.settings.get("budget_s", math.inf))
        if COMPUTE_TIME_METHODS[self.agent][0] == "mbpo":
            buffer: Any = ModelFitTimer(obs, actions, next_obs, update_every, self.seed)
        else:
            buffer = self._buffer(obs.shape[1], actions.shape[1], update_every)
        done = np.zeros(1, dtype=bool)
        info: list[dict[str, Any]] = [{}]
        for t in range(self.steps):
            buffer.add(obs[t : t + 1], next_obs[t : t + 1], actions[t : t + 1], [0.0], done, info)
            if t + 1 in self.checkpoints:
                row = {
                    "timesteps": t + 1,
                    "cluster_updates": buffer.n_cluster_updates,
                    "cluster_update_time_s": round(buffer.cluster_update_time, 4),
                }
                run.append_progress(row)
            if buffer.cluster_update_time > budget:
                break
        run.mark_finished({"timesteps": t + 1, "over_budget": buffer.cluster_update_time > budget})
        run.release()
        return run.read_progress()

    def describe(self) -> str:
        return json.dumps(
            {
                "kind": "compute-time",
                "env": self.env,
                "agent": self.agent,
                "seed": self.seed,
                "steps": self.steps,
                "checkpoints": list(self.checkpoints),
                **self.settings,
            },
            indent=2,
        )

    def _buffer(self, obs_dim: int, act_dim: int, update_every: int) -> Any:
        from gymnasium import spaces

        from lcer.buffers.lcer import LCERReplayBuffer
        from lcer.buffers.nmer import NMERReplayBuffer
        from lcer.presets import env_preset
        from lcer.termination import never_terminates

        family, kwargs = COMPUTE_TIME_METHODS[self.agent]
        preset = env_preset(self.env)
        extra: dict[str, Any] = (
            {"n_clusters": preset["n_clusters"]}
            if family == "lcer"
            else {"n_neighbors": preset["n_neighbors"]}
        )
        cls = LCERReplayBuffer if family == "lcer" else NMERReplayBuffer
        return cls(
            self.steps,
            spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float32),
            spaces.Box(-1.0, 1.0, shape=(act_dim,), dtype=np.float32),
            device="cpu",
            termination_fn=never_terminates,
            update_every=update_every,
            defer_first_fit=False,  # the stream is never sampled: time every update
            seed=self.seed,
            **extra,
            **kwargs,
        )


class ModelFitTimer:
    """The compute-time stand-in of a buffer for MBPO: every ``update_every`` added
    transitions, refit a fresh-data GaussianEnsemble (7 members, [200] x 5) on all of them."""

    def __init__(self, obs, actions, next_obs, update_every: int, seed: int) -> None:
        from lcer.mbpo.dynamics import GaussianEnsemble

        self.data = (obs, actions, next_obs)
        self.update_every, self.seen = update_every, 0
        self.model = GaussianEnsemble(obs.shape[1], actions.shape[1], seed=seed)
        self.n_cluster_updates, self.cluster_update_time = 0, 0.0

    def add(self, *_: Any) -> None:
        self.seen += 1
        if self.seen % self.update_every == 0:
            obs, actions, next_obs = (part[: self.seen] for part in self.data)
            rewards = np.zeros(self.seen, dtype=np.float32)  # the stream's rewards do not time
            result = self.model.fit(obs, actions, next_obs, rewards)
            self.n_cluster_updates += 1
            self.cluster_update_time += result.seconds
