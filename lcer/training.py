"""One training run: env + SAC + buffer, periodic evaluation, run directory, resume.

``train(...)`` starts a run, ``resume(run_dir)`` continues one from its last checkpoint; both
return the run's ``progress.csv`` rows. The loop itself is SB3's ``learn``; a callback adds the
evaluation, the checkpoints and the progress bar at exact step counts.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from lcer.buffers.episodic import episode_end_insert
from lcer.config import RunConfig, resolve_config
from lcer.envs import control_cost_weight, is_goal_conditioned, make_env
from lcer.evaluation import episode_seeds, evaluate
from lcer.exact_resume import RESUME_STATE, EpisodeRecorder, capture, restore
from lcer.learners import LEARNERS
from lcer.registry import load
from lcer.rundir import (
    SAFETY_CHECKPOINT_MINUTES,
    SPENT_KEYS,
    VEC_NORMALIZE,
    RunDirectory,
    default_run_name,
)
from lcer.signals import StopRequest, stop_at_a_safe_point
from lcer.termination import never_terminates, termination_fn_for


@dataclass
class TrainResult:
    run_dir: Path
    rows: list[dict[str, float]]
    resumed_from: int | None = None  # step of the checkpoint a resume started from
    already_finished: bool = False


def prepare_run(
    env: str,
    agent: str,
    *,
    out: str | Path = "runs",
    name: str | None = None,
    config_file: str | None = None,
    **overrides: Any,
) -> tuple[RunConfig, RunDirectory]:
    """Resolve and check everything, then create the run directory (all errors: ValueError)."""
    config = resolve_config(env, agent, overrides, config_file)
    return config, create_run(config, out=out, name=name)


def create_run(
    config: RunConfig, *, out: str | Path = "runs", name: str | None = None
) -> RunDirectory:
    """Check a resolved config against its env and agent, then create its run directory."""
    check_runnable(config)
    path = Path(out) / (name or default_run_name(config.env, config.label, config.seed))
    return RunDirectory.create(path, config)


def train(
    env: str,
    agent: str,
    *,
    steps: int | None = None,
    seed: int = 0,
    out: str | Path = "runs",
    name: str | None = None,
    config_file: str | None = None,
    progress: bool = True,
    **overrides: Any,
) -> TrainResult:
    """Train ``agent`` on ``env`` with the thesis' preset, overridden by ``config_file`` and
    keyword arguments (any ``RunConfig`` field), into ``out/name``.

    >>> train("InvertedPendulum-v5", "lcer-rm", steps=5000)  # doctest: +SKIP
    """
    config, run = prepare_run(
        env,
        agent,
        out=out,
        name=name,
        config_file=config_file,
        steps=steps,
        seed=seed,
        **overrides,
    )
    return run_training(config, run, progress=progress)


def open_run(run_dir: str | Path) -> tuple[RunConfig, RunDirectory]:
    run = RunDirectory.open(run_dir)
    return run.config(), run


def resume(run_dir: str | Path, *, progress: bool = True) -> TrainResult:
    """Continue an interrupted run from its last checkpoint; a finished run is left as is."""
    config, run = open_run(run_dir)
    return run_training(config, run, progress=progress, resume=True)


def task_env(config: RunConfig, render_mode: str | None = None) -> Any:
    """The run's env: goal-conditioned tasks keep their Dict observation for the HER agents
    and are flattened into one Box for the others (the thesis' plain "SAC" baseline)."""
    return make_env(config.env, render_mode=render_mode, flatten_goals=not config.agent_spec.her)


def check_runnable(config: RunConfig) -> None:
    """Errors that need the env: agent and observation kind, a missing termination function."""
    spec = config.agent_spec
    if spec.her and "MultiInputPolicy" not in getattr(agent_class(config), "policy_aliases", {}):
        raise ValueError(
            f"algo {config.algo!r} in {config.framework} takes no Dict observations (its "
            f"library has no MultiInputPolicy), and agent {config.agent!r} needs them; "
            "use --framework sbx"
        )
    env = make_env(config.env)
    try:
        goal_task = is_goal_conditioned(env)
        if spec.her and not goal_task:
            raise ValueError(
                f"agent {config.agent!r} relabels goals, and {config.env!r} is not "
                "goal-conditioned (no Dict observation with achieved/desired goal); use "
                f"{config.agent.removeprefix('her-')!r}"
            )
        if goal_task and spec.mixup and not spec.her:
            raise ValueError(
                f"environment {config.env!r} is goal-conditioned; use 'her-{config.agent}' "
                "(mixup with HER relabeling and the task's compute_reward)"
            )
        if spec.needs_termination:
            _termination_fn(config, spaces.flatdim(env.observation_space))
        if config.mixup_reward == "action-cost":
            control_cost_weight(config.env)
    finally:
        env.close()


def _termination_fn(config: RunConfig, obs_dim: int) -> Any:
    if config.termination == "never":
        return never_terminates
    try:
        termination_fn_for(config.termination, obs_dim=obs_dim)
    except ValueError as exc:
        raise ValueError(
            f"agent {config.agent!r} relabels synthetic transitions with the task's termination "
            f"function, and {config.env!r} has none known here ({exc}). For a task that never "
            "terminates, pass termination='never' (--termination never)."
        ) from None
    return config.termination


# --------------------------------------------------------------------------- model
def sac_class(framework: str) -> type[OffPolicyAlgorithm]:
    """SBX's SAC (JAX) or SB3's (PyTorch)."""
    return load(LEARNERS["sac"].agent_class_path(framework))


def learner_class(config: RunConfig) -> type[OffPolicyAlgorithm]:
    """The run's learner class in its framework (what loads its ``model.zip``)."""
    return load(config.learner.agent_class_path(config.framework))


def agent_class(config: RunConfig) -> type[OffPolicyAlgorithm]:
    """The run's learner: the PER agents' SAC weights the critic loss and writes
    priorities back."""
    path = config.agent_spec.method.agent_classes.get(config.framework)
    return load(path) if path else learner_class(config)


def buffer_arguments(config: RunConfig, env: Any) -> tuple[type, dict[str, Any]]:
    """The agent's replay buffer class and keyword arguments, from its registry entry;
    every buffer checks its input for NaN and inf under the run's ``nonfinite`` policy."""
    spec = config.agent_spec
    kwargs = spec.method.kwargs(config, spec.her)
    if spec.needs_termination:
        kwargs["termination_fn"] = _termination_fn(config, env.observation_space.shape[0])
    if spec.her and spec.mixup:  # the task's compute_reward, by id (model.zip stores it)
        kwargs["env"] = config.env
    if config.mixup_reward == "action-cost":
        kwargs["action_cost_weight"] = control_cost_weight(config.env)
    buffer_class = load(spec.buffer_class)
    if config.insert == "episode":  # the thesis' code: an episode is stored when it ends
        buffer_class = episode_end_insert(buffer_class)
    return buffer_class, {**kwargs, "nonfinite": config.nonfinite}


def buffer_capacity(config: RunConfig) -> int:
    """Replay capacity: the preset's, capped at what the run can store (HER mixup buffers
    store every transition with its ``n_sampled_goal`` relabeled copies)."""
    spec = config.agent_spec
    per_step = 1 + config.n_sampled_goal if spec.her and spec.mixup else 1
    return min(config.buffer_size, config.total_env_steps * per_step)


def build_model(config: RunConfig, env: Any) -> Any:
    """SAC of the chosen framework with the resolved hyperparameters."""
    buffer_class, buffer_kwargs = buffer_arguments(config, env)
    train_freq = 1 if config.train_every == "step" else (1, "episode")
    return agent_class(config)(
        "MultiInputPolicy" if config.agent_spec.her else "MlpPolicy",
        env,
        buffer_size=buffer_capacity(config),
        learning_starts=config.learning_starts,
        batch_size=config.batch_size,
        gamma=config.gamma,
        train_freq=train_freq,
        gradient_steps=config.gradient_steps,
        replay_buffer_class=buffer_class,
        replay_buffer_kwargs=buffer_kwargs,
        seed=config.seed,
        device=config.device,
        **learner_arguments(config, env),
        **per_arguments(config),
    )


def per_arguments(config: RunConfig) -> dict[str, Any]:
    """SBX's PER agent's ``priority_refresh`` (SB3's PER always refreshes per step)."""
    if config.agent_spec.method.agent_classes and config.framework == "sbx":
        return {"priority_refresh": config.per_refresh}
    return {}


def learner_arguments(config: RunConfig, env: Any) -> dict[str, Any]:
    """The learner's keywords: the run's learning rate, target smoothing, entropy settings
    and networks (where the learner has them; its own replaced the preset's in
    :func:`lcer.config.resolve_config`) and its own constructor keywords."""
    own = config.learner
    kwargs: dict[str, Any] = {"learning_rate": config.learning_rate}
    if own.takes("tau"):
        kwargs["tau"] = config.tau
    if own.takes("target_entropy"):
        kwargs.update(entropy_arguments(config))
    policy_kwargs: dict[str, Any] = {"net_arch": list(config.net_arch)} if config.net_arch else {}
    policy_kwargs.update(own.policy_kwargs)
    if policy_kwargs:
        kwargs["policy_kwargs"] = policy_kwargs
    if own.action_noise_std is not None:
        from stable_baselines3.common.noise import NormalActionNoise

        dim = int(np.prod(env.action_space.shape))
        kwargs["action_noise"] = NormalActionNoise(
            np.zeros(dim), np.full(dim, own.action_noise_std)
        )
    return {**kwargs, **own.constructor_kwargs(config.env)}


def entropy_arguments(config: RunConfig) -> dict[str, Any]:
    """SAC's ``ent_coef`` / ``target_entropy``: α learned from ``ent_coef_init`` towards the
    target, or (target ``'fixed'``) held at ``ent_coef_init``."""
    if config.target_entropy == "fixed":
        return {"ent_coef": float(config.ent_coef_init)}
    return {"ent_coef": f"auto_{config.ent_coef_init}", "target_entropy": config.target_entropy}


# --------------------------------------------------------------------------- the run
def run_training(
    config: RunConfig,
    run: RunDirectory,
    *,
    progress: bool = True,
    resume: bool = False,
    checkpoint_minutes: float = SAFETY_CHECKPOINT_MINUTES,
) -> TrainResult:
    """Train (or, with ``resume``, continue) the run in ``run``; see :func:`train`.

    ``checkpoint_minutes``: besides the scheduled checkpoints, checkpoint the step the run is
    at once this much wall time has passed since the last one (0: never), so that a process
    killed without warning (SIGKILL, a machine taken away) loses at most that much work. Such
    a checkpoint is rotated out like a stop's, and the run resumes from it bit for bit."""
    if not checkpoint_minutes >= 0:  # also NaN
        raise ValueError(f"checkpoint_minutes must be >= 0, got {checkpoint_minutes!r}")
    run.acquire()
    try:
        if resume and run.finished_state() is not None:
            return TrainResult(run.path, run.read_progress(), already_finished=True)
        return _train_in(config, run, progress=progress, resume=resume, minutes=checkpoint_minutes)
    finally:
        run.release()


def _train_in(
    config: RunConfig, run: RunDirectory, *, progress: bool, resume: bool, minutes: float
) -> TrainResult:
    from stable_baselines3.common.logger import configure

    algorithm = agent_class(config)
    env = EpisodeRecorder(task_env(config))  # what a checkpoint needs to continue the episode
    eval_envs = [task_env(config) for _ in range(config.eval_episodes)]
    if config.normalize_observations:  # Table B.3's "normalizing states and goals"
        env = _normalized(env, config, None)
    start_step, start_env_step, resumed_from = 0, 0, None
    clock_offsets = (0.0, 0.0)  # the wall and CPU time of the run before this process
    spent = dict.fromkeys(SPENT_KEYS, 0.0)
    loaded = _load_newest_intact_checkpoint(config, run, env, algorithm) if resume else None
    checkpoint = None
    if loaded is not None:
        checkpoint, model, env = loaded
        state = run.checkpoint_state(checkpoint)
        start_step = int(state["timesteps"])
        clock_offsets = (float(state["wall_time_s"]), float(state.get("cpu_time_s", math.nan)))
        # NaN where an older lcer wrote the checkpoint: those totals are unknown from here on
        spent = {key: float(state.get(key, math.nan)) for key in SPENT_KEYS}
        start_env_step = int(state.get("env_steps", start_step + config.warmup_offset))
        resumed_from = start_step
        _continue_where_it_stopped(model, checkpoint, run, config.seed + start_env_step)
        run.restore_progress(start_step, state.get("row"))
    else:
        if resume:  # interrupted before its first checkpoint: start over
            run.restore_progress(0, None)
        model = build_model(config, env)
    model.set_logger(configure(str(run.tensorboard_dir), ["tensorboard"]))
    stop = StopRequest()
    callback = RunCallback(
        config, run, eval_envs, clock_offsets, progress, stop, resumed_from, 60.0 * minutes, spent
    )
    callbacks: Any = callback
    extra = config.agent_spec.method.callback
    if extra is not None:  # MBPO's model fits and rollouts
        from stable_baselines3.common.callbacks import CallbackList

        callbacks = CallbackList(
            [load(extra)(start_after=max(config.learning_starts, 2)), callback]
        )
    try:
        with stop_at_a_safe_point(stop):
            model.learn(
                total_timesteps=config.total_env_steps - start_env_step,
                callback=callbacks,
                reset_num_timesteps=checkpoint is None,
                log_interval=10,
            )
        model.save(run.final_model_path)
        if model.get_vec_normalize_env() is not None:
            model.get_vec_normalize_env().save(run.path / VEC_NORMALIZE)
        run.mark_finished(
            {
                "timesteps": config.steps,
                "env_steps": config.total_env_steps,
                **callback.clocks(),
                **callback.spent_rounded(),
            }
        )
    finally:
        callback.close()
        model.logger.close()  # its TensorBoard writer thread and event file
        env.close()
        for eval_env in eval_envs:
            eval_env.close()
        _drop_compiled_functions()
    return TrainResult(run.path, run.read_progress(), resumed_from=resumed_from)


def _drop_compiled_functions() -> None:
    """Free JAX's compiled functions once the process holds half of Linux's memory maps.

    SBX caches its jitted updates per network object, so they serve no later run; kept, each
    run leaves ~500 memory maps behind, and a process that trains about 130 runs (a notebook,
    the test suite) reaches ``vm.max_map_count`` (65530) and segfaults inside XLA's compiler.
    Freeing after every run also drops the small compiled functions that later runs share,
    which made a file of tests 27% slower (measured: 482-490 s against 380-383 s), hence the
    threshold.
    """
    if "jax" in sys.modules and memory_map_share() >= MAP_SHARE_BEFORE_FREEING:
        sys.modules["jax"].clear_caches()


MAP_SHARE_BEFORE_FREEING = 0.5


def memory_maps() -> int:
    """The memory maps this process holds (Linux's /proc; raises OSError elsewhere)."""
    with open("/proc/self/maps", "rb") as maps:
        return sum(1 for _ in maps)


def memory_map_share() -> float:
    """The share of ``vm.max_map_count`` this process holds; 0 where Linux's /proc is not."""
    try:
        limit = int(Path("/proc/sys/vm/max_map_count").read_text())
        return memory_maps() / max(limit, 1)
    except (OSError, ValueError):
        return 0.0


class StoppedAtCheckpoint(KeyboardInterrupt):
    """A stop request (SIGTERM, Ctrl-C) ended the run after it checkpointed the step it was
    at (``step``; ``None`` in the warm-up, which a resume starts again)."""

    def __init__(self, step: int | None) -> None:
        super().__init__(step)
        self.step = step


def stop_message(stop: KeyboardInterrupt) -> str:
    """What a stopped run kept: its checkpoint of the step it was at, or its previous one."""
    if not isinstance(stop, StoppedAtCheckpoint):
        return "stopped before checkpointing its step; a resume starts from the last checkpoint"
    if stop.step is None:
        return "stopped in its warm-up, which a resume starts again"
    return f"stopped at step {stop.step}, checkpointed"


class DamagedRunError(ValueError):
    """A run has checkpoints, and none of them is intact."""


def _load_newest_intact_checkpoint(
    config: RunConfig, run: RunDirectory, env: Any, algorithm: type[OffPolicyAlgorithm]
) -> tuple[Path, Any, Any] | None:
    """``(checkpoint, model, env)`` of the newest checkpoint that passes its checksums and
    loads; ``None`` when the run has no checkpoint (it starts over).

    Damaged checkpoints newer than the one used are renamed ``damaged_step_*`` (one line on
    stderr says so), so that neither this resume nor the checkpoint rotation sees them
    again. Without any intact checkpoint it is a ``DamagedRunError`` naming each problem.
    """
    damaged: list[tuple[Path, str]] = []
    for checkpoint in reversed(run.checkpoints()):
        problem = run.checkpoint_problem(checkpoint)
        if problem is None:
            try:
                run_env = env
                if config.normalize_observations:  # continue with the checkpoint's statistics
                    run_env = _normalized(env.venv, config, checkpoint / VEC_NORMALIZE)
                model = algorithm.load(
                    checkpoint / "model.zip", env=run_env, device=config.device, force_reset=False
                )
                # the episode may go on (exact resume), so its last trajectory stays open
                model.load_replay_buffer(checkpoint / "replay_buffer.pkl", truncate_last_traj=False)
            except Exception as exc:  # intact bytes that do not load (e.g. another version)
                problem = f"it does not load ({type(exc).__name__}: {exc})"
        if problem is not None:
            damaged.append((checkpoint, problem))
            continue
        for bad, problem in damaged:
            print(
                f"lcer: checkpoint {bad.name} of {run.path} is damaged ({problem}); set aside "
                f"as {run.set_aside(bad).name}, resuming from {checkpoint.name}",
                file=sys.stderr,
                flush=True,
            )
        return checkpoint, model, run_env
    if damaged:
        problems = "; ".join(f"{bad.name}: {problem}" for bad, problem in damaged)
        raise DamagedRunError(
            f"run directory {str(run.path)!r} has no intact checkpoint to resume from "
            f"({problems}); start it again in a new --out or --name"
        )
    return None


def _continue_where_it_stopped(model: Any, checkpoint: Path, run: RunDirectory, seed: int) -> None:
    """Rebuild the checkpoint's running episode and random states (:mod:`lcer.exact_resume`),
    so that the run goes on bit for bit; where that cannot be done (a checkpoint of an older
    lcer, an env that replays differently), say so and start a new episode seeded by step,
    closing the buffer's open trajectory."""
    saved = checkpoint / RESUME_STATE
    try:
        why = restore(model, saved.read_bytes()) if saved.is_file() else "an older lcer wrote it"
    except Exception as exc:  # e.g. pickled by another library version
        why = f"its resume state does not load: {type(exc).__name__}: {exc}"
    if why is None:
        return
    print(
        f"lcer: {run.path} resumes from {checkpoint.name} with a new episode, not bit for bit "
        f"({why})",
        file=sys.stderr,
        flush=True,
    )
    buffer = model.replay_buffer
    if hasattr(buffer, "truncate_last_trajectory"):  # SB3's HER buffer
        buffer.truncate_last_trajectory()
    if hasattr(buffer, "flush_episodes"):  # HER mixup or episode-end insertion: store it
        buffer.flush_episodes()
    model._last_obs = None  # learn() resets the env
    model.set_random_seed(seed)


def _normalized(env: Any, config: RunConfig, stats: Path | None) -> Any:
    """``VecNormalize`` of observations (and goals) only; rewards stay the task's. Goals share
    one mean/std unless ``goal_statistics = "per-key"`` (:mod:`lcer.normalization`)."""
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize

    from lcer.normalization import normalizer_class

    venv = env if isinstance(env, VecEnv) else DummyVecEnv([lambda: Monitor(env)])
    if stats is not None:  # the pickled class: a run resumes with the statistics it began
        return VecNormalize.load(str(stats), venv)
    cls = normalizer_class(config.goal_statistics, is_goal_conditioned(venv))
    return cls(venv, norm_obs=True, norm_reward=False, gamma=config.gamma)


class RunCallback(BaseCallback):
    """Evaluates, checkpoints and reports at exact step counts.

    Steps are counted the thesis' way unless ``count_warmup``: step 0 is the end of the
    random warm-up, and ``timesteps`` in ``progress.csv`` counts the policy's env steps
    after it (``env_steps`` counts all of them).

    The evaluation runs where the step's callback is (after the env step, before the step is
    stored and trained on). Its checkpoint waits for the next rollout's start: only there has
    SB3 stored the transition and made the gradient steps, so that a resume continues with
    the next env step exactly. A stop request (SIGTERM, Ctrl-C) checkpoints there too, and so
    does ``checkpoint_seconds`` of wall time since the last checkpoint."""

    model: OffPolicyAlgorithm

    def __init__(
        self,
        config: RunConfig,
        run: RunDirectory,
        eval_envs: list[Any],
        clock_offsets: tuple[float, float],
        progress: bool,
        stop: StopRequest,
        resumed_from: int | None,
        checkpoint_seconds: float,
        spent: dict[str, float],
    ) -> None:
        super().__init__()
        self.config, self.run, self.eval_envs = config, run, eval_envs
        self.stop = stop
        self._saved_step = resumed_from  # the step of the newest checkpoint on disk
        self.checkpoint_seconds = checkpoint_seconds  # 0 or less: scheduled checkpoints only
        self._saved_at = time.perf_counter()
        self._checkpoint_due = False
        self._unwritten_rows: list[dict[str, Any]] = []  # rows wait for their checkpoint
        self.wall_offset, self.cpu_offset = clock_offsets  # NaN CPU offset: unknown
        self.session_start = time.perf_counter()
        self.session_cpu_start = time.process_time()
        self.show_progress = progress
        self.bar: Any = None
        self.last_eval = float("nan")
        self._rate_mark: tuple[float, int, int] | None = None
        # wall time in evaluations and in checkpoints, so far: what the harness adds to the
        # learner's own loop (a resume carries the totals in the checkpoint's state)
        self.spent = dict(spent)

    def wall_time(self) -> float:
        return self.wall_offset + time.perf_counter() - self.session_start

    def cpu_time(self) -> float:
        """The process's CPU time since this session began, plus the run's before it."""
        return self.cpu_offset + time.process_time() - self.session_cpu_start

    def clocks(self) -> dict[str, float]:
        return {"wall_time_s": round(self.wall_time(), 3), "cpu_time_s": round(self.cpu_time(), 3)}

    def spent_rounded(self) -> dict[str, float]:
        return {key: round(value, 3) for key, value in self.spent.items()}

    def _on_training_start(self) -> None:
        from tqdm.auto import tqdm

        self.bar = tqdm(
            total=self.config.total_env_steps,
            initial=self.num_timesteps,
            unit="step",
            disable=None if self.show_progress else True,  # None: only on a terminal
            mininterval=0.5,
            dynamic_ncols=True,
            desc=f"{self.config.env} {self.config.agent}",
        )
        self._rate_mark = (time.perf_counter(), self.num_timesteps, self.model._n_updates)

    def _on_step(self) -> bool:
        step = self.num_timesteps - self.config.warmup_offset
        if step > 0 and (step % self.config.eval_every == 0 or step == self.config.steps):
            self._evaluate(step)
        if self.bar is not None:
            self.bar.update(step - self.bar.n)
            self._refresh_rates()
        return True

    def _on_rollout_start(self) -> None:
        if self._checkpoint_due or self.stop.requested or self._checkpoint_overdue():
            self._checkpoint()
        if self.stop.requested:
            raise StoppedAtCheckpoint(self._saved_step)

    def _on_training_end(self) -> None:
        if self._checkpoint_due:
            self._checkpoint()

    def _checkpoint_overdue(self) -> bool:
        """The wall-time safety net: due once ``checkpoint_seconds`` passed since the last."""
        if self.checkpoint_seconds <= 0 or self.num_timesteps <= self.config.warmup_offset:
            return False
        return time.perf_counter() - self._saved_at >= self.checkpoint_seconds

    def _checkpoint(self) -> None:
        """Checkpoint the current step (once), then write the rows that waited for it: a row
        on disk always has a checkpoint at or after it."""
        step = self.num_timesteps - self.config.warmup_offset
        if step > 0 and step != self._saved_step:  # none in the warm-up: a resume starts over
            started = time.perf_counter()
            state = {
                **self.clocks(),
                **self.spent_rounded(),
                "env_steps": int(self.num_timesteps),
                "row": self._unwritten_rows[-1] if self._unwritten_rows else None,
                # unscheduled (a stop's, or the wall-time net's): rotated out once superseded
                "stop": not self._checkpoint_due,
            }
            self.run.save_checkpoint(
                self.model,
                step,
                state,
                {RESUME_STATE: capture(self.model)},
                keep_every=self.config.keep_checkpoints_every,
            )
            self._saved_step, self._saved_at = step, time.perf_counter()
            self.spent["checkpoint_time_s"] += self._saved_at - started
        for row in self._unwritten_rows:
            self.run.append_progress(row)
        self._unwritten_rows, self._checkpoint_due = [], False

    def _refresh_rates(self) -> None:
        now = time.perf_counter()
        if self._rate_mark is None:  # before training starts
            return
        mark_time, mark_steps, mark_updates = self._rate_mark
        if now - mark_time < 1.0:
            return
        elapsed = now - mark_time
        self.bar.set_postfix(
            env_sps=f"{(self.num_timesteps - mark_steps) / elapsed:.1f}",
            grad_sps=f"{(self.model._n_updates - mark_updates) / elapsed:.0f}",
            last_eval=f"{self.last_eval:.1f}",
            refresh=False,
        )
        self._rate_mark = (now, self.num_timesteps, self.model._n_updates)

    def _evaluate(self, step: int) -> None:
        started = time.perf_counter()
        normalizer = self.model.get_vec_normalize_env()

        def policy(obs: np.ndarray | dict[str, np.ndarray]) -> np.ndarray:
            if normalizer is not None:
                obs = normalizer.normalize_obs(obs)
            return self.model.predict(obs, deterministic=True)[0]

        seeds = episode_seeds(self.config.seed, step, len(self.eval_envs))
        summary = evaluate(policy, self.eval_envs, seeds).summary()
        self.spent["eval_time_s"] += time.perf_counter() - started
        buffer = self.model.replay_buffer
        row = {
            "timesteps": step,
            "env_steps": int(self.num_timesteps),
            **self.clocks(),
            "episodes": int(self.model._episode_num),
            "gradient_steps": int(self.model._n_updates),
            "cluster_updates": int(getattr(buffer, "n_cluster_updates", 0)),
            "cluster_update_time_s": round(float(getattr(buffer, "cluster_update_time", 0.0)), 4),
            "nonfinite_skipped": int(getattr(buffer, "n_nonfinite_skipped", 0)),
            **self.spent_rounded(),
            **summary,
        }
        self.last_eval = summary["eval_mean"]
        for key, value in summary.items():
            if not np.isnan(value):
                self.logger.record(f"eval/{key.removeprefix('eval_')}", value)
        self.logger.record("time/cluster_update_time_s", row["cluster_update_time_s"])
        for key in (*SPENT_KEYS, "cpu_time_s"):  # NaN: resumed from an older lcer's checkpoint
            if not math.isnan(row[key]):
                self.logger.record(f"time/{key}", row[key])
        self.logger.record("buffer/nonfinite_skipped", row["nonfinite_skipped"])
        self.logger.dump(step)
        if step % self.config.checkpoint_every == 0 or step == self.config.steps:
            self._checkpoint_due = True
        if self._checkpoint_due:
            self._unwritten_rows.append(row)
        else:
            self.run.append_progress(row)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
