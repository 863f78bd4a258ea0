"""The thesis' agents (Table 5.1) and hyperparameters (Tables B.2, B.3), read from data.

``presets.toml`` holds the tables; this module only parses agent names and merges a family's
shared rows with an environment's column.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any, Literal

from lcer.registry import BY_BUFFER, BY_NAME, ReplayMethod, agent_patterns

TrainEvery = Literal["step", "episode"]


@dataclass(frozen=True)
class AgentSpec:
    """What an agent name means: SAC plus a replay method's buffer plus an update schedule.

    ``buffer`` is the buffer kind (``lcer.registry``: a method's flat or HER form);
    ``gradient_steps`` / ``train_every`` are ``None`` when the environment preset decides
    (the mixup agents use the UTD of Table B.2 or the per-episode steps of Table B.3).
    ``her`` agents take goal-conditioned (Dict) observations; the others a flat Box.
    """

    name: str
    buffer: str
    gradient_steps: int | None
    train_every: TrainEvery | None

    @property
    def method(self) -> ReplayMethod:
        return BY_BUFFER[self.buffer]

    @property
    def her(self) -> bool:
        return self.buffer == self.method.her_buffer

    @property
    def names_schedule(self) -> bool:
        """Whether the name carries its schedule (``-utd<N>`` / ``-nub<N>``)."""
        return self.name not in (self.method.name, f"her-{self.method.name}")

    @property
    def mixup(self) -> bool:
        return self.method.mixup

    @property
    def needs_termination(self) -> bool:
        """Mixup and model rollouts on flat tasks build transitions the env never produced;
        their terminal flag comes from the task's termination function (goal tasks only
        truncate)."""
        return (self.mixup or self.method.model_rollouts) and not self.her

    @property
    def buffer_class(self) -> str:
        method = self.method
        return (method.her_buffer_class if self.her else method.buffer_class) or ""

    @property
    def cost_rank(self) -> int:
        """Suite order within a seed: model-based runs first (0), then the many-update runs
        (1), the bare one-update names (``sac``, ``her-sac``, ``per``) last (2)."""
        if self.method.model_rollouts:
            return 0
        bare = self.name in (self.method.name, f"her-{self.method.name}")
        return 2 if bare and not self.mixup else 1


_NAME = re.compile(r"(?P<her>her-)?(?P<root>[a-z][a-z0-9-]*?)(?:-(?P<kind>utd|nub)(?P<n>\d+))?")


def parse_agent(name: str) -> AgentSpec:
    """``"sac-utd20"`` -> SAC with 20 gradient steps per env step, and so on (Table 5.1);
    the forms each replay method allows come from :mod:`lcer.registry`."""
    key = name.strip().lower()
    match = _NAME.fullmatch(key)
    method = BY_NAME.get(match.group("root")) if match else None
    if match is None or method is None:
        raise ValueError(f"unknown agent {name!r}; choose one of: {agent_patterns()}")
    her, kind = bool(match.group("her")), match.group("kind")
    if her and method.her_buffer is None:
        raise ValueError(f"agent {name!r}: {method.name} has no HER form")
    if kind is None:
        steps, every = method.her_default if her else method.default
        return AgentSpec(key, method.her_buffer if her else method.buffer, steps, every)  # type: ignore[arg-type]
    allowed = method.her_suffixes if her else method.suffixes
    if kind not in allowed:
        forms = ", ".join(f"-{s}<N>" for s in allowed) or "no schedule suffix"
        raise ValueError(
            f"unknown agent {name!r}: {match.group('her') or ''}{method.name} takes {forms}"
        )
    steps = int(match.group("n"))
    if steps < 1:
        raise ValueError(f"agent {name!r}: the number of gradient steps must be at least 1")
    every = "step" if kind == "utd" else "episode"
    return AgentSpec(key, method.her_buffer if her else method.buffer, steps, every)  # type: ignore[arg-type]


@cache
def _tables() -> dict[str, Any]:
    text = resources.files("lcer").joinpath("presets.toml").read_text(encoding="utf-8")
    return tomllib.loads(text)


def preset_env_ids() -> list[str]:
    """The environments with a column in Tables B.2 / B.3."""
    return list(_tables()["env"])


def env_preset(env_id: str) -> dict[str, Any]:
    """The family's shared rows overlaid with the environment's column.

    An id without a column gets the ``[generic]`` entry (Table B.2's shared rows, SB3's
    entropy target). The result names its source under ``"preset"``.
    """
    tables = _tables()
    column = tables["env"].get(env_id)
    source = env_id
    if column is None:
        column, source = tables["generic"], "generic"
    merged = dict(tables["family"][column["family"]])
    merged.update(column)
    merged["preset"] = source
    return merged
