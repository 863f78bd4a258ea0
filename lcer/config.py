"""One run's fully resolved configuration: preset < TOML file < flags, then validated.

``RunConfig`` is the single source of the run's settings: the CLI flags are generated from
its fields, the run directory stores it as ``config.json``, and ``--resume`` reads it back.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lcer.envs import check_env_id
from lcer.learners import ALGOS, Learner, learner, run_label, split_run_label
from lcer.options import (
    GOAL_STATISTICS,
    INSERT_MODES,
    KMEANS_BACKENDS,
    LABEL_MODES,
    MINIBATCH_BACKENDS,
    NONFINITE_POLICIES,
    PRIORITY_REFRESH,
)
from lcer.presets import AgentSpec, env_preset, parse_agent

MIXUP_REWARDS = ("faithful", "action-cost")

FRAMEWORKS = ("sbx", "sb3")
ENTROPY_MODES = ("auto", "fixed")  # SB3's -dim(A) target; α held at ent_coef_init


def _opt(help_text: str, **extra: Any) -> Any:
    """A field that presets fill in; ``None`` means "take the preset's value"."""
    return field(default=None, metadata={"help": help_text, **extra})


def _own(default: Any, help_text: str) -> Any:
    """A field with a default of its own, which presets leave alone."""
    return field(default=default, metadata={"help": help_text})


@dataclass
class RunConfig:
    """Everything that determines a run. Field names are the TOML keys and the CLI flags."""

    env: str = field(metadata={"help": "gymnasium id, e.g. Hopper-v5 or AntTruncated-v5"})
    agent: str = field(metadata={"help": "sac, sac-utd<N>, sac-nub<N>, lcer-rm, ..., her-*"})
    steps: int = _opt(
        "policy steps to train after the random warm-up (preset: the thesis' last checkpoint)"
    )
    seed: int = field(default=0, metadata={"help": "seed of agent, buffer and envs"})
    framework: str = field(default="sbx", metadata={"help": "sbx (JAX, default) or sb3 (torch)"})
    algo: str = field(
        default="sac",
        metadata={"help": "learner: sac (the thesis), td3, tqc, crossq or droq (lcer.learners)"},
    )
    net_arch: list[int] = _opt(
        "hidden units of actor and critics, e.g. 256,256 (empty: the learner library's own)"
    )
    learning_rate: float = _opt("actor, critic and entropy-coefficient learning rate")
    gamma: float = _opt("discount factor")
    tau: float = _opt("Polyak coefficient of the target critics")
    batch_size: int = _opt("training batch size")
    buffer_size: int = _opt("replay capacity (capped at --steps: the same run, less memory)")
    ent_coef_init: float = _opt("initial entropy coefficient α (learned unless target 'fixed')")
    target_entropy: float | str = _opt(
        "entropy target, 'auto' for -dim(A), or 'fixed' to keep α at ent_coef_init"
    )
    learning_starts: int = _opt("warm-up steps with random actions before training")
    count_warmup: bool = _opt(
        "count the warm-up inside --steps and the checkpoints (lcer < 0.2); false: the "
        "thesis' protocol, the warm-up is played first and not counted"
    )
    gradient_steps: int = _opt("gradient steps per env step (or per episode, see train_every)")
    train_every: str = _opt("'step' (UTD) or 'episode' (gradient steps per episode)")
    n_clusters: int = _opt("LCER k-means clusters")
    alpha: float = _opt("LCER-CC noise weight")
    n_neighbors: int = _opt("NMER neighbours")
    per_alpha: float = _opt("PER priority exponent alpha")
    per_beta: float = _opt("PER importance-sampling exponent beta")
    per_epsilon: float = _opt("PER priority eps added to |TD error|")
    mbpo_real_ratio: float = _opt("MBPO: fraction of real transitions per batch")
    mbpo_rollout_samples: int = _opt("MBPO: rollout start states per model update")
    mbpo_rollout: list[int] = _opt("MBPO: min epoch, max epoch, min length, max length")
    mbpo_model_train_freq: int = _opt("MBPO: env steps between model fits and rollouts")
    mbpo_epoch_length: int = _opt("MBPO: env steps per epoch (rollout schedule unit)")
    mbpo_retain_epochs: int = _opt("MBPO: epochs of rollouts the model pool keeps")
    n_sampled_goal: int = _opt("HER: relabeled goals per transition (strategy 'future')")
    her_gradient_steps: int = _opt("her-sac: gradient steps per episode (Table B.3's HER row)")
    normalize_observations: bool = _opt("standardize observations and goals (VecNormalize)")
    termination: str = _opt("env id whose known termination function relabels mixup, or 'never'")
    eval_every: int = _opt("evaluate every this many env steps")
    eval_episodes: int = _opt("deterministic evaluation episodes")
    checkpoint_every: int = _opt("checkpoint model + buffer every this many steps")
    keep_checkpoints_every: int = _own(
        0,
        "also keep every checkpoint whose step is a multiple of this (for "
        "diagnostics at intermediate steps; a multiple of checkpoint_every); 0: keep only "
        "the newest two",
    )
    device: str = _own("auto", "torch/jax device (sb3: cpu, cuda)")
    goal_statistics: str = _own(
        "per-key",  # what a run written before this field had
        "with normalize_observations on a goal task: 'shared' (one mean/std for "
        "achieved and desired goals, as HER's reference code; the presets) or 'per-key'",
    )
    per_refresh: str = _own(
        "call",  # what a run written before this field had; a new PER run gets "step"
        "PER under SBX: write priorities back after each gradient step ('step', the "
        "default of the PER agents: as SB3 and the thesis) or after each training call "
        "('call', one jitted loop, SBX's way; faster, a delay of one call). SB3's PER "
        "always refreshes per step",
    )
    mixup_reward: str = _own(
        "faithful",  # what a run written before this field had
        "mixup agents: 'faithful' (the thesis: mix rewards as stored) or "
        "'action-cost' (mix them without the task's control cost -w|a|^2, which each "
        "synthetic transition then pays for its own action; not the thesis)",
    )
    kmeans_backend: str = _own(
        "lloyd",  # what every run written before this field had
        "LCER-RM's k-means: 'lloyd' (ours, numpy; the default), 'faiss', or 'sklearn' "
        "(scikit-learn's KMeans, the thesis' code)",
    )
    minibatch_backend: str = _own(
        "sculley",  # what every run written before this field had
        "LCER-CC's mini-batch k-means: 'sculley' (ours, vectorized Algorithm C.7; the "
        "default) or 'sklearn' (MiniBatchKMeans.partial_fit, the thesis' code)",
    )
    label_mode: str = _own(
        "stored",  # what every run written before this field had; a new LCER-CC run: "predict"
        "LCER-CC's cluster of a sampled transition: 'predict' (asked of the k-means for each "
        "sample, as Algorithm 4.1 and the thesis' code; the default of the LCER-CC agents) "
        "or 'stored' (the label it entered the cluster statistics with)",
    )
    insert: str = _own(
        "step",  # what a run written before this field had
        "when a transition becomes sampleable: 'step' (stored as it happens, SB3's way) or "
        "'episode' (the whole episode stored at its end, as the thesis' code does for every "
        "agent); goal-task HER buffers always sample ended episodes only",
    )
    nonfinite: str = _own(
        "raise", "a transition with NaN or inf: 'raise' (stop) or 'skip' (drop, count)"
    )
    preset: str = field(default="", metadata={"help": "preset the defaults came from", "cli": 0})
    family: str = field(default="", metadata={"help": "locomotion or robotics", "cli": 0})
    thesis_checkpoints: list[int] = field(
        default_factory=list, metadata={"help": "the thesis' table steps", "cli": 0}
    )

    @property
    def agent_spec(self) -> AgentSpec:
        return parse_agent(self.agent)

    @property
    def learner(self) -> Learner:
        return learner(self.algo)

    @property
    def label(self) -> str:
        """The run's name in tables: the agent, with its learner when not SAC."""
        return run_label(self.algo, self.agent)

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=2, sort_keys=True)

    @property
    def warmup_offset(self) -> int:
        """Env steps played before step 0 of ``steps`` and of the checkpoints."""
        return 0 if self.count_warmup else self.learning_starts

    @property
    def total_env_steps(self) -> int:
        """Env steps the whole run plays: the uncounted warm-up plus ``steps``."""
        return self.steps + self.warmup_offset

    @classmethod
    def from_json_file(cls, path: Path) -> RunConfig:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        # runs written before the thesis' protocol counted the warm-up inside their steps:
        # they resume and report as what they were
        data.setdefault("count_warmup", True)
        config = cls(**_known_keys(data, f"config file {path}"))
        # SB3's PER has always written priorities back per gradient step; the field's
        # fallback ("call") describes the SBX runs written before it
        legacy_sb3 = "per_refresh" not in data and config.framework == "sb3"
        if legacy_sb3 and config.agent_spec.method.agent_classes:
            config = dataclasses.replace(config, per_refresh="step")
        return config


FIELDS = {f.name: f for f in dataclasses.fields(RunConfig)}
CLI_FIELDS = [f for f in dataclasses.fields(RunConfig) if f.metadata.get("cli", 1)]


def _known_keys(data: dict[str, Any], source: str) -> dict[str, Any]:
    normalized = {key.replace("-", "_"): value for key, value in data.items()}
    unknown = sorted(set(normalized) - set(FIELDS))
    if unknown:
        raise ValueError(f"{source}: unknown key(s) {', '.join(unknown)}")
    return normalized


def load_toml(path: str | Path) -> dict[str, Any]:
    """A flat TOML table of ``RunConfig`` keys (``learning_rate = 1e-3``)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"config file {str(path)!r} does not exist")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"config file {str(path)!r} is not valid TOML: {exc}") from None
    return _known_keys(data, f"config file {str(path)!r}")


def resolve_config(
    env: str, agent: str, overrides: dict[str, Any] | None = None, config_file: str | None = None
) -> RunConfig:
    """Merge preset, config file and explicit overrides into a validated ``RunConfig``."""
    named_algo, agent = split_run_label(agent)
    spec = parse_agent(agent)
    check_env_id(env)
    preset = env_preset(env)
    values: dict[str, Any] = {
        k: v for k, v in preset.items() if k in FIELDS and k not in ("env", "agent")
    }
    values["thesis_checkpoints"] = list(preset.get("checkpoints", []))
    layered = dict(load_toml(config_file)) if config_file else {}
    layered.update({k: v for k, v in (overrides or {}).items() if v is not None})
    for key, given in (("env", env), ("agent", agent)):
        if layered.pop(key, None) not in (None, given):
            raise ValueError(f"'{key}' is given twice with different values")
    if named_algo is not None:
        if layered.get("algo", named_algo) != named_algo:
            raise ValueError(
                f"algo: the agent name {named_algo + '/' + agent!r} names the learner "
                f"{named_algo!r}, and algo={layered['algo']!r} was given too"
            )
        layered["algo"] = named_algo
    unread = [name for name in layered if not spec_reads(spec, name)]
    if unread:  # even at its default value: a flag that is given must do something
        name = unread[0]
        raise ValueError(
            unread_setting_error(agent, name, layered[name]) + "; given, it would change nothing"
        )
    own = learner(layered.get("algo", "sac"))
    unused = [name for name in own.unused if name in layered]
    if unused:
        raise ValueError(
            f"{unused[0]}: algo {own.name!r} has no use for it (lcer/learners.py); leave it out"
        )
    values.update(own.settings)  # the learner's own hyperparameters replace the preset's
    # a learner's own update-to-data ratio replaces the schedule of a bare agent name
    learner_utd = own.replaces_schedule(spec)
    if spec.gradient_steps is not None and not learner_utd:
        for key in ("gradient_steps", "train_every"):
            if key in layered:
                raise ValueError(
                    f"{key}: agent {agent!r} fixes its update schedule in its name; "
                    "use lcer-rm / lcer-cc / nmer, or another sac-utd<N> / sac-nub<N>"
                )
        values["gradient_steps"], values["train_every"] = spec.gradient_steps, spec.train_every
    her_schedule = spec.name == "her-sac" or (spec.name == "sac" and preset["family"] == "robotics")
    if her_schedule and not learner_utd:
        # HER+SAC and, on goal tasks, the plain "SAC" row: her_gradient_steps after each
        # episode (Table B.3's HER row; the thesis author's run scripts for plain SAC)
        steps = layered.pop("her_gradient_steps", values["her_gradient_steps"])
        values["her_gradient_steps"] = steps
        values["gradient_steps"], values["train_every"] = steps, "episode"
    if learner_utd:  # for every replay method, so that a pair runs at one schedule
        values["gradient_steps"], values["train_every"] = own.utd, "step"
    values.update(layered)
    if spec.method.agent_classes:  # PER: the thesis' refresh after every gradient step
        values.setdefault("per_refresh", "step")
        if values["per_refresh"] == "call" and values.get("framework", "sbx") == "sb3":
            raise ValueError(
                "per_refresh 'call': SB3's PER writes priorities back after every gradient "
                "step; 'call' is SBX's (--framework sbx)"
            )
    if spec.method.name == "lcer-cc":  # Algorithm 4.1, line 19: the label asked per sample
        values.setdefault("label_mode", "predict")
    values.setdefault("termination", env)
    if values.get("checkpoint_every") is None:
        values["checkpoint_every"] = values["eval_every"]
    elif "checkpoint_every" not in layered and values["checkpoint_every"] % values["eval_every"]:
        # the preset's cadence, rounded up to follow an evaluation of the given cadence
        every = values["eval_every"]
        values["checkpoint_every"] = -(-values["checkpoint_every"] // every) * every
    config = RunConfig(env=env, agent=spec.name, **values)
    validate(config)
    return config


# bookkeeping that a resumed run may take from the asker without changing what it trains
RESUME_MAY_DIFFER = frozenset(
    {
        "device",
        "checkpoint_every",
        "keep_checkpoints_every",
        "preset",
        "family",
        "thesis_checkpoints",
    }
)


def differing_keys(
    stored: dict[str, Any], wanted: dict[str, Any], skip: frozenset[str] = frozenset()
) -> list[str]:
    """The keys outside ``skip`` whose values differ between a stored run's settings and
    others (a key one side lacks counts as ``None`` there), in the stored settings' order."""
    return [
        key
        for key in dict.fromkeys([*stored, *wanted])
        if key not in skip and stored.get(key) != wanted.get(key)
    ]


def differences(
    stored: dict[str, Any], wanted: dict[str, Any], skip: frozenset[str] = frozenset()
) -> list[str]:
    """``"key: run has X, suite asks Y"`` for every key outside ``skip`` whose value differs
    between a stored run's settings and the ones asked for."""
    return [
        f"{key}: run has {stored.get(key)!r}, suite asks {wanted.get(key)!r}"
        for key in differing_keys(stored, wanted, skip)
    ]


def config_differences(stored: RunConfig, wanted: RunConfig) -> list[str]:
    """:func:`differences` over the settings that decide what a run trains."""
    return differences(
        dataclasses.asdict(stored), dataclasses.asdict(wanted), skip=RESUME_MAY_DIFFER
    )


def validate(config: RunConfig) -> None:
    """Raise ``ValueError`` naming the first bad setting."""
    positive = (
        "steps",
        "batch_size",
        "buffer_size",
        "gradient_steps",
        "n_clusters",
        "n_neighbors",
        "eval_every",
        "eval_episodes",
        "checkpoint_every",
        "her_gradient_steps",
        "mbpo_rollout_samples",
        "mbpo_model_train_freq",
        "mbpo_epoch_length",
        "mbpo_retain_epochs",
    )
    for name in positive:
        value = getattr(config, name)
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    for name in ("normalize_observations", "count_warmup"):
        if not isinstance(getattr(config, name), bool):
            raise ValueError(f"{name} must be true or false, got {getattr(config, name)!r}")
    if not isinstance(config.n_sampled_goal, int) or config.n_sampled_goal < 0:
        raise ValueError(f"n_sampled_goal must be an integer >= 0, got {config.n_sampled_goal!r}")
    for name in ("learning_rate", "tau", "ent_coef_init", "per_epsilon"):
        value = getattr(config, name)
        if not isinstance(value, int | float) or value <= 0:
            raise ValueError(f"{name} must be a positive number, got {value!r}")
    if not 0 < config.gamma <= 1:
        raise ValueError(f"gamma must lie in (0, 1], got {config.gamma!r}")
    if not 0 < config.mbpo_real_ratio <= 1:
        raise ValueError(f"mbpo_real_ratio must lie in (0, 1], got {config.mbpo_real_ratio!r}")
    rollout = config.mbpo_rollout
    if len(rollout) != 4 or any(int(v) < 0 for v in rollout) or rollout[2] > rollout[3]:
        raise ValueError(
            "mbpo_rollout must be four integers: min epoch, max epoch, min length, max length "
            f"(min length <= max length), got {rollout!r}"
        )
    for name in ("per_alpha", "per_beta"):
        value = getattr(config, name)
        if not isinstance(value, int | float) or value < 0:
            raise ValueError(f"{name} must be a number >= 0, got {value!r}")
    if config.alpha < 0:
        raise ValueError(f"alpha must be non-negative, got {config.alpha!r}")
    if config.learning_starts < 0:
        raise ValueError(f"learning_starts must be >= 0, got {config.learning_starts!r}")
    if config.count_warmup and config.learning_starts >= config.steps:
        raise ValueError(
            f"steps ({config.steps}) must exceed learning_starts ({config.learning_starts}) "
            "when count_warmup is true"
        )
    if config.framework not in FRAMEWORKS:
        raise ValueError(f"framework must be one of {FRAMEWORKS}, got {config.framework!r}")
    own = learner(config.algo)
    own.agent_class_path(config.framework)  # a clear error where the framework lacks it
    if config.agent_spec.method.agent_classes and not own.weighted_loss:
        raise ValueError(
            f"algo {config.algo!r} with agent {config.agent!r}: PER's importance-weighted "
            "critic loss is implemented for SAC only (--algo sac)"
        )
    for name, choices in _CHOICES.items():
        if getattr(config, name) not in choices:
            raise ValueError(f"{name} must be one of {choices}, got {getattr(config, name)!r}")
    for name in AGENT_SETTINGS:
        # a config read back (config.json, RunConfig(...)) names no flags: its value tells
        value = getattr(config, name)
        if value != FIELDS[name].default and not spec_reads(config.agent_spec, name):
            raise ValueError(unread_setting_error(config.agent, name, value))
    if config.insert == "episode" and config.agent_spec.her:
        raise ValueError(
            f"insert 'episode' applies to agents without HER, not {config.agent!r}: a HER "
            "buffer samples only episodes that have ended already"
        )
    if config.nonfinite not in NONFINITE_POLICIES:
        raise ValueError(f"nonfinite must be one of {NONFINITE_POLICIES}, got {config.nonfinite!r}")
    if config.train_every not in ("step", "episode"):
        raise ValueError(f"train_every must be 'step' or 'episode', got {config.train_every!r}")
    if not (
        isinstance(config.target_entropy, int | float) or config.target_entropy in ENTROPY_MODES
    ):
        raise ValueError(
            f"target_entropy must be a number, 'auto' or 'fixed', got {config.target_entropy!r}"
        )
    if any(int(h) < 1 for h in config.net_arch):  # empty: the learner library's own
        raise ValueError(f"net_arch must list positive layer sizes, got {config.net_arch!r}")
    if config.checkpoint_every % config.eval_every:
        raise ValueError(
            f"checkpoint_every ({config.checkpoint_every}) must be a multiple of eval_every "
            f"({config.eval_every}) so that every checkpoint follows an evaluation row"
        )
    keep = config.keep_checkpoints_every
    if not isinstance(keep, int) or isinstance(keep, bool) or keep < 0:
        raise ValueError(f"keep_checkpoints_every must be an integer >= 0, got {keep!r}")
    if keep % config.checkpoint_every:
        raise ValueError(
            f"keep_checkpoints_every ({keep}) must be a multiple of checkpoint_every "
            f"({config.checkpoint_every}), the steps that have a checkpoint"
        )


# ----------------------------------------------------------------------------- CLI flags
def _parse_net_arch(text: str) -> list[int]:
    try:
        sizes = [int(part) for part in text.replace(" ", "").split(",") if part]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from None
    return sizes


def _parse_entropy(text: str) -> float | str:
    if text in ENTROPY_MODES:
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a number, 'auto' or 'fixed', got {text!r}"
        ) from None


def _parse_bool(text: str) -> bool:
    lowered = text.lower()
    if lowered in ("true", "1", "yes", "on"):
        return True
    if lowered in ("false", "0", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


_PARSERS = {
    "net_arch": _parse_net_arch,
    "mbpo_rollout": _parse_net_arch,
    "target_entropy": _parse_entropy,
    "normalize_observations": _parse_bool,
    "count_warmup": _parse_bool,
}
_TYPES = {"int": int, "float": float, "str": str}


def _reads_per_refresh(spec: AgentSpec) -> bool:
    return bool(spec.method.agent_classes)


def _reads_mixup_reward(spec: AgentSpec) -> bool:
    return spec.mixup and not spec.her


def _reads_rm(spec: AgentSpec) -> bool:
    return spec.method.name == "lcer-rm"


def _reads_cc(spec: AgentSpec) -> bool:
    return spec.method.name == "lcer-cc"


# the settings only some agents read: which agents, and how an error names them
AGENT_SETTINGS: dict[str, tuple[Callable[[AgentSpec], bool], str]] = {
    "per_refresh": (_reads_per_refresh, "the PER agents (per, per-utd<N>)"),
    "mixup_reward": (_reads_mixup_reward, "the mixup agents without HER (lcer-rm, lcer-cc, nmer)"),
    "kmeans_backend": (_reads_rm, "the lcer-rm agents (lcer-rm, her-lcer-rm)"),
    "minibatch_backend": (_reads_cc, "the lcer-cc agents (lcer-cc, her-lcer-cc)"),
    "label_mode": (_reads_cc, "the lcer-cc agents (lcer-cc, her-lcer-cc)"),
}


def spec_reads(spec: AgentSpec, name: str) -> bool:
    """Whether an agent reads setting ``name``: every agent reads every setting but those of
    ``AGENT_SETTINGS``."""
    return name not in AGENT_SETTINGS or AGENT_SETTINGS[name][0](spec)


def agent_reads(agent: str, name: str) -> bool:
    """:func:`spec_reads` of a run label (``lcer-cc``, ``crossq/lcer-rm``)."""
    return spec_reads(parse_agent(split_run_label(agent)[1]), name)


def unread_setting_error(agent: str, name: str, value: Any) -> str:
    return f"{name} {value!r} applies to {AGENT_SETTINGS[name][1]}, not {agent!r}"


# the settings whose value is one of a few names (validate checks, the flags offer them)
_CHOICES = {
    "goal_statistics": GOAL_STATISTICS,
    "per_refresh": PRIORITY_REFRESH,
    "mixup_reward": MIXUP_REWARDS,
    "insert": INSERT_MODES,
    "kmeans_backend": KMEANS_BACKENDS,
    "minibatch_backend": MINIBATCH_BACKENDS,
    "label_mode": LABEL_MODES,
}


def add_config_arguments(parser: argparse.ArgumentParser, skip: tuple[str, ...] = ()) -> None:
    """One ``--flag`` per ``RunConfig`` field; all default to ``None`` (= preset decides)."""
    for f in CLI_FIELDS:
        if f.name in skip:
            continue
        kind = _PARSERS.get(f.name) or _TYPES[str(f.type).split(" ")[0]]
        flag = "--" + f.name.replace("_", "-")
        choices = {
            "framework": FRAMEWORKS,
            "algo": ALGOS,
            "train_every": ("step", "episode"),
            "nonfinite": NONFINITE_POLICIES,
            **_CHOICES,
        }.get(f.name)
        parser.add_argument(flag, type=kind, default=None, choices=choices, help=f.metadata["help"])


def overrides_from_args(args: argparse.Namespace, skip: tuple[str, ...] = ()) -> dict[str, Any]:
    return {
        f.name: getattr(args, f.name)
        for f in CLI_FIELDS
        if f.name not in skip and getattr(args, f.name, None) is not None
    }
