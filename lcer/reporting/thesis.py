"""The thesis' own numbers (Tables 5.3-5.11) as data, next to ours in the reports."""

from __future__ import annotations

import csv
from functools import cache
from importlib import resources

# today's ids -> the thesis' environment names (v2 MuJoCo, v1 Fetch, ShadowHand-Gym)
THESIS_ENV = {
    "InvertedPendulum-v5": "InvertedPendulum",
    "Hopper-v5": "Hopper",
    "Walker2d-v5": "Walker2d",
    "AntTruncated-v5": "AntTruncated",
    "HalfCheetah-v5": "HalfCheetah",
    "FetchReach-v4": "FetchReach",
    "ShadowHandReach-v1": "ShadowHandReach",
    "ShadowHandReachHard-v1": "ShadowHandReachHard",
    "ShadowHandBlock-v1": "ShadowHandBlock",
}  # gymnasium-robotics' HandReach-v3, HandManipulateBlock-v1: other tasks, no cells


@cache
def thesis_cells() -> dict[tuple[str, str, str, int], tuple[float, float | None]]:
    """(table, thesis env, agent, timesteps) -> (mean, IQR or None)."""
    text = (resources.files("lcer") / "reporting" / "thesis_tables.csv").read_text("utf-8")
    cells = {}
    for row in csv.DictReader(text.splitlines()):
        iqr = float(row["iqr"]) if row["iqr"] else None
        key = (row["table"], row["env"], row["agent"], int(row["timesteps"]))
        cells[key] = (float(row["mean"]), iqr)
    return cells


def thesis_value(table: str, env: str, agent: str, timesteps: int) -> tuple[float, float | None]:
    """The thesis' (mean, IQR) of a cell, or ``(nan, None)`` where it has none."""
    name = THESIS_ENV.get(env, env)
    return thesis_cells().get((table, name, agent, timesteps), (float("nan"), None))


def thesis_checkpoints(table: str, env: str) -> list[int]:
    name = THESIS_ENV.get(env, env)
    return sorted({k[3] for k in thesis_cells() if k[0] == table and k[1] == name})
