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

BufferKind = Literal[
    "uniform",
    "per",
    "mbpo",
    "lcer-rm",
    "lcer-cc",
    "nmer",
    "her",
    "her-lcer-rm",
    "her-lcer-cc",
    "her-nmer",
]
TrainEvery = Literal["step", "episode"]

MIXUP_AGENTS: tuple[str, ...] = ("lcer-rm", "lcer-cc", "nmer")
AGENT_PATTERNS = (
    "sac, sac-utd<N>, sac-nub<N>, per, per-utd<N>, mbpo, lcer-rm, lcer-cc, nmer, "
    "her-sac, her-sac-nub<N>, her-lcer-rm, her-lcer-cc, her-nmer, her-mbpo"
)


@dataclass(frozen=True)
class AgentSpec:
    """What an agent name means: SAC plus a buffer plus an update schedule.

    ``gradient_steps`` / ``train_every`` are ``None`` when the environment preset decides
    (the mixup agents use the UTD of Table B.2 or the per-episode steps of Table B.3).
    ``her`` agents take goal-conditioned (Dict) observations; the others a flat Box.
    """

    name: str
    buffer: BufferKind
    gradient_steps: int | None
    train_every: TrainEvery | None

    @property
    def her(self) -> bool:
        return self.buffer.startswith("her")

    @property
    def mixup(self) -> bool:
        return self.buffer not in ("uniform", "her", "per", "mbpo", "her-mbpo")

    @property
    def needs_termination(self) -> bool:
        """Mixup and model rollouts on flat tasks build transitions the env never produced;
        their terminal flag comes from the task's termination function (goal tasks only
        truncate)."""
        return (self.mixup or self.buffer == "mbpo") and not self.her


def parse_agent(name: str) -> AgentSpec:
    """``"sac-utd20"`` -> SAC with 20 gradient steps per env step, and so on (Table 5.1)."""
    key = name.strip().lower()
    if key in ("sac", "her-sac"):
        if key == "sac":
            return AgentSpec(key, "uniform", 1, "step")
        return AgentSpec(key, "her", None, "episode")  # Table B.3's HER row decides
    if key == "per":
        return AgentSpec(key, "per", 1, "step")
    if key in ("mbpo", "her-mbpo"):
        return AgentSpec(key, key, None, None)  # the env preset's UTD / steps per episode
    match = re.fullmatch(r"per-utd(\d+)", key)
    if match:
        if int(match.group(1)) < 1:
            raise ValueError(f"agent {name!r}: the number of gradient steps must be at least 1")
        return AgentSpec(key, "per", int(match.group(1)), "step")
    match = re.fullmatch(r"(her-)?sac-(utd|nub)(\d+)", key)
    if match and not (match.group(1) and match.group(2) == "utd"):
        steps = int(match.group(3))
        if steps < 1:
            raise ValueError(f"agent {name!r}: the number of gradient steps must be at least 1")
        every = "step" if match.group(2) == "utd" else "episode"
        return AgentSpec(key, "her" if match.group(1) else "uniform", steps, every)
    if key in MIXUP_AGENTS or key.removeprefix("her-") in MIXUP_AGENTS:
        return AgentSpec(key, key, None, None)  # type: ignore[arg-type]
    raise ValueError(f"unknown agent {name!r}; choose one of: {AGENT_PATTERNS}")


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
