"""Every replay method lcer trains with, as data: one ``ReplayMethod`` each.

An agent name is ``[her-]<method>[-utd<N> | -nub<N>]``: the method's buffer (its HER form
with ``her-``) under SAC, with N gradient steps per env step (``utd``) or per episode
(``nub``) where the method allows it, else the schedule of the env preset. Everything that
depends on what an agent is reads this table: agent names (:func:`lcer.presets.parse_agent`),
the buffer and its keywords (:mod:`lcer.training`), the agent class and callbacks, the
suites' job order, the compute-time methods, and the README's agent table
(:func:`agent_table`, which a test compares with the README).

Adding a method is one entry here (and its buffer class).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover
    from lcer.config import RunConfig

Schedule = tuple[int | None, str | None]  # (gradient steps, "step" | "episode"); None: preset


@dataclass(frozen=True)
class ReplayMethod:
    """One replay method: its buffers (flat and HER form) and how names and runs use it.

    ``kwargs(config, her)`` gives the buffer's keywords from a run's configuration; the
    fields named in ``settings`` are the ``RunConfig`` keys it reads. ``compute_time`` maps
    each compute-time method (Table 5.11's rows) to the buffer keywords it times.
    """

    name: str
    buffer: str  # the buffer kind on a flat task (``AgentSpec.buffer``)
    buffer_class: str  # "module:Class", imported when a run builds it
    summary: str  # the README agent table's "replay buffer" cell
    schedule: str  # the README agent table's "gradient steps" cell
    kwargs: Callable[[RunConfig, bool], dict[str, Any]]
    settings: tuple[str, ...] = ()
    her_buffer: str | None = None  # the HER form's kind; None: the method has none
    her_buffer_class: str | None = None
    her_summary: str = ""
    her_schedule: str = ""
    suffixes: tuple[str, ...] = ()  # the schedule suffixes a flat name may carry
    her_suffixes: tuple[str, ...] = ()
    default: Schedule = (None, None)  # the bare name's schedule
    her_default: Schedule = (None, None)
    mixup: bool = False  # trains on synthetic transitions (needs a termination function)
    model_rollouts: bool = False  # MBPO: model fits and rollouts, the slowest runs
    agent_classes: dict[str, str] = field(default_factory=dict)  # framework -> "module:Class"
    callback: str | None = None  # "module:Class" of a callback the run adds
    compute_family: str | None = None  # the compute-time job's buffer family
    compute_time: dict[str, dict[str, str]] = field(default_factory=dict)

    def names(self) -> list[str]:
        """The agent names of this method, as the README lists them."""
        flat = [self.name] + [f"{self.name}-{s}<N>" for s in self.suffixes]
        her = []
        if self.her_buffer is not None:
            her = [f"her-{self.name}"] + [f"her-{self.name}-{s}<N>" for s in self.her_suffixes]
        return flat + her


def load(path: str) -> Any:
    """The object a ``"module:Name"`` path names."""
    module, _, name = path.partition(":")
    return getattr(importlib.import_module(module), name)


def _her(config: RunConfig) -> dict[str, Any]:
    return {"n_sampled_goal": config.n_sampled_goal, "goal_selection_strategy": "future"}


def _uniform(config: RunConfig, her: bool) -> dict[str, Any]:
    return _her(config) if her else {}


def _per(config: RunConfig, her: bool) -> dict[str, Any]:
    return {"alpha": config.per_alpha, "beta": config.per_beta, "epsilon": config.per_epsilon}


def _mbpo(config: RunConfig, her: bool) -> dict[str, Any]:
    min_epoch, max_epoch, min_length, max_length = config.mbpo_rollout
    kwargs = {
        "real_ratio": config.mbpo_real_ratio,
        "rollout_samples": config.mbpo_rollout_samples,
        "schedule": {
            "min_epoch": min_epoch,
            "max_epoch": max_epoch,
            "min_length": min_length,
            "max_length": max_length,
        },
        "epoch_length": config.mbpo_epoch_length,
        "model_train_freq": config.mbpo_model_train_freq,
        "retain_epochs": config.mbpo_retain_epochs,
        "seed": config.seed,
    }
    return {**kwargs, **(_her(config) if her else {})}


def _lcer(variant: str) -> Callable[[RunConfig, bool], dict[str, Any]]:
    def kwargs(config: RunConfig, her: bool) -> dict[str, Any]:
        out: dict[str, Any] = {"variant": variant, "n_clusters": config.n_clusters}
        if variant == "rm":
            out["kmeans_backend"] = config.kmeans_backend
        if variant == "cc":
            out["alpha"] = config.alpha
            out["minibatch_backend"] = config.minibatch_backend
            out["label_mode"] = config.label_mode
        return {**out, **({"n_sampled_goal": config.n_sampled_goal} if her else {})}

    return kwargs


def _nmer(config: RunConfig, her: bool) -> dict[str, Any]:
    out = {"n_neighbors": config.n_neighbors}
    return {**out, **({"n_sampled_goal": config.n_sampled_goal} if her else {})}


MBPO_SETTINGS = (
    "mbpo_real_ratio",
    "mbpo_rollout_samples",
    "mbpo_rollout",
    "mbpo_model_train_freq",
    "mbpo_epoch_length",
    "mbpo_retain_epochs",
)

METHODS: tuple[ReplayMethod, ...] = (
    ReplayMethod(
        name="sac",
        buffer="uniform",
        buffer_class="lcer.buffers.finite:FiniteReplayBuffer",
        summary="SB3's uniform `ReplayBuffer` (`FiniteReplayBuffer`: the same, NaN-checked)",
        schedule="1 per env step; `-utd<N>`: N per env step; `-nub<N>`: N per episode",
        kwargs=_uniform,
        settings=("her_gradient_steps", "n_sampled_goal"),
        her_buffer="her",
        her_buffer_class="lcer.buffers.shuffled:ShuffledHerReplayBuffer",
        her_summary="`ShuffledHerReplayBuffer` (SB3's HER, future, k = 4)",
        her_schedule="20 per episode (Table B.3's HER row); `-nub<N>`: N per episode",
        suffixes=("utd", "nub"),
        her_suffixes=("nub",),
        default=(1, "step"),
        her_default=(None, "episode"),
    ),
    ReplayMethod(
        name="lcer-rm",
        buffer="lcer-rm",
        buffer_class="lcer.buffers.lcer:LCERReplayBuffer",
        summary='`LCERReplayBuffer(variant="rm")`',
        schedule="the preset's UTD (Table B.2)",
        kwargs=_lcer("rm"),
        settings=("n_clusters", "kmeans_backend", "termination", "n_sampled_goal"),
        her_buffer="her-lcer-rm",
        her_buffer_class="lcer.buffers.her:HerLCERReplayBuffer",
        her_summary='`HerLCERReplayBuffer(variant="rm")`',
        her_schedule="the preset's per-episode steps (Table B.3)",
        mixup=True,
        compute_family="lcer",
        compute_time={
            "lcer-rm": {"variant": "rm"},
            "lcer-rm-sklearn": {"variant": "rm", "kmeans_backend": "sklearn"},
        },
    ),
    ReplayMethod(
        name="lcer-cc",
        buffer="lcer-cc",
        buffer_class="lcer.buffers.lcer:LCERReplayBuffer",
        summary='`LCERReplayBuffer(variant="cc")`',
        schedule="the preset's UTD",
        kwargs=_lcer("cc"),
        settings=(
            "n_clusters",
            "alpha",
            "minibatch_backend",
            "label_mode",
            "termination",
            "n_sampled_goal",
        ),
        her_buffer="her-lcer-cc",
        her_buffer_class="lcer.buffers.her:HerLCERReplayBuffer",
        her_summary='`HerLCERReplayBuffer(variant="cc")`',
        her_schedule="the preset's per-episode steps",
        mixup=True,
        compute_family="lcer",
        compute_time={
            "lcer-cc": {"variant": "cc"},
            "lcer-cc-sklearn": {"variant": "cc", "minibatch_backend": "sklearn"},
        },
    ),
    ReplayMethod(
        name="nmer",
        buffer="nmer",
        buffer_class="lcer.buffers.nmer:NMERReplayBuffer",
        summary="`NMERReplayBuffer`",
        schedule="the preset's UTD",
        kwargs=_nmer,
        settings=("n_neighbors", "termination", "n_sampled_goal"),
        her_buffer="her-nmer",
        her_buffer_class="lcer.buffers.her:HerNMERReplayBuffer",
        her_summary="`HerNMERReplayBuffer`",
        her_schedule="the preset's per-episode steps",
        mixup=True,
        compute_family="nmer",
        compute_time={"nmer": {"knn_backend": "faiss"}, "nmer-sklearn": {"knn_backend": "sklearn"}},
    ),
    ReplayMethod(
        name="per",
        buffer="per",
        buffer_class="lcer.buffers.per:PrioritizedReplayBuffer",
        summary="`PrioritizedReplayBuffer` (α 0.4, β 0.6, ε 1e-6) + PER SAC",
        schedule="1 per env step; `-utd<N>`: N per env step",
        kwargs=_per,
        settings=("per_alpha", "per_beta", "per_epsilon"),
        suffixes=("utd",),
        default=(1, "step"),
        agent_classes={
            "sbx": "lcer.agents.per_sbx:PERSAC",
            "sb3": "lcer.agents.per_sb3:TorchPERSAC",
        },
    ),
    ReplayMethod(
        name="mbpo",
        buffer="mbpo",
        buffer_class="lcer.buffers.mbpo:MBPOReplayBuffer",
        summary="`MBPOReplayBuffer` + `MBPOCallback` (model rollouts, 5% real data)",
        schedule="the preset's UTD",
        kwargs=_mbpo,
        settings=(*MBPO_SETTINGS, "termination", "n_sampled_goal"),
        her_buffer="her-mbpo",
        her_buffer_class="lcer.buffers.mbpo:HerMBPOReplayBuffer",
        her_summary="`HerMBPOReplayBuffer` + `MBPOCallback`",
        her_schedule="the preset's per-episode steps",
        model_rollouts=True,
        callback="lcer.mbpo.callback:MBPOCallback",
        compute_family="mbpo",
        compute_time={"mbpo-model": {}},  # the model fit on all data so far (no rollouts)
    ),
)

BY_NAME = {method.name: method for method in METHODS}
BY_BUFFER = {
    kind: method
    for method in METHODS
    for kind in (method.buffer, method.her_buffer)
    if kind is not None
}
COMPUTE_TIME_METHODS: dict[str, tuple[str, dict[str, Any]]] = {
    name: (method.compute_family, kwargs)
    for method in METHODS
    if method.compute_family is not None
    for name, kwargs in method.compute_time.items()
}


def agent_patterns() -> str:
    """Every agent name form, for error messages."""
    return ", ".join(name for method in METHODS for name in method.names())


def method_of_compute_time(name: str) -> ReplayMethod:
    return next(m for m in METHODS if name in m.compute_time)


def _flags(settings: tuple[str, ...], her: bool) -> str:
    """The settings that apply to a flat or HER form, as ``lcer train`` flags."""
    drop = "termination" if her else "n_sampled_goal"
    return " ".join(f"`--{s.replace('_', '-')}`" for s in settings if s != drop) or "–"


def agent_table() -> str:
    """The README's agent table (Markdown), one row per flat and HER form."""
    lines = ["| agent | replay buffer | gradient steps | its settings |", "|---|---|---|---|"]
    for her in (False, True):
        for method in METHODS:
            if her and method.her_buffer is None:
                continue
            names = ", ".join(f"`{n}`" for n in method.names() if n.startswith("her-") == her)
            summary, schedule = (
                (method.her_summary, method.her_schedule)
                if her
                else (method.summary, method.schedule)
            )
            lines.append(f"| {names} | {summary} | {schedule} | {_flags(method.settings, her)} |")
    return "\n".join(lines)


__all__ = [
    "BY_BUFFER",
    "BY_NAME",
    "COMPUTE_TIME_METHODS",
    "METHODS",
    "ReplayMethod",
    "agent_patterns",
    "agent_table",
    "load",
]
