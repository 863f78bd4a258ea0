"""The thesis' table layout: per env and agent, μ and IQR over seeds at each checkpoint,
the EMA-smoothed μ (the thesis' kind of cell, compared with it) and the thesis' value of the
same cell alongside."""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass

import numpy as np

from lcer.reporting.collect import RunRecord
from lcer.reporting.stats import mean_iqr, whole
from lcer.reporting.thesis import thesis_value


@dataclass
class Cell:
    mean: float
    iqr: float
    seeds: int
    thesis_mean: float
    thesis_iqr: float | None
    over_budget_s: float | None = None  # no value: every seed passed this budget before
    smoothed: float = math.nan  # mean over seeds of each seed's EMA-smoothed curve there

    @property
    def measured(self) -> bool:
        return self.seeds > 0


@dataclass
class Table:
    env: str
    metric: str  # "return", "success" (%) or "seconds"
    checkpoints: list[int]
    agents: list[str]
    cells: dict[tuple[str, int], Cell]
    thesis_table: str

    def markdown(self) -> str:
        unit = {"success": "success rate %", "return": "return", "seconds": "cumulative s"}
        with_thesis = {
            step: any(
                c.thesis_mean == c.thesis_mean for (_, s), c in self.cells.items() if s == step
            )
            for step in self.checkpoints
        }  # a thesis column only where the thesis has a cell at that step
        smooth = self.metric != "seconds"
        most = max((c.seeds for c in self.cells.values()), default=0)
        partial = {  # a seeds column only where some cell has fewer seeds than the others
            step: any(0 < c.seeds < most for (_, s), c in self.cells.items() if s == step)
            for step in self.checkpoints
        }
        head = ["agent"]
        for step in self.checkpoints:
            head += [f"{_k(step)} μ EMA"] if smooth else []
            head += [f"{_k(step)} μ", f"{_k(step)} IQR"]
            head += [f"{_k(step)} seeds"] if partial[step] else []
            head += [f"{_k(step)} thesis μ"] if with_thesis[step] else []
        lines = [
            f"**{self.env}** ({unit[self.metric]}"
            + (f"; thesis Table {self.thesis_table})" if self.thesis_table else ")"),
            "",
            "| " + " | ".join(head) + " |",
            "|" + "---|" * len(head),
        ]
        for agent in self.agents:
            row = [agent]
            for step in self.checkpoints:
                cell = self.cells.get((agent, step))
                if cell is None:
                    row += ["-"] * (2 + smooth + partial[step] + with_thesis[step])
                    continue
                if smooth:
                    row.append(_fmt(cell.smoothed, self.metric))
                if cell.measured:
                    row += [_fmt(cell.mean, self.metric), _fmt(cell.iqr, self.metric)]
                else:
                    row += [f"> {cell.over_budget_s:g} (budget)", "-"]
                if partial[step]:
                    row.append(str(cell.seeds))
                if with_thesis[step]:
                    row.append(_fmt(cell.thesis_mean, self.metric))
            lines.append("| " + " | ".join(row) + " |")
        return "\n".join(lines)

    def csv_rows(self) -> list[dict[str, object]]:
        return [
            {
                "env": self.env,
                "agent": agent,
                "timesteps": step,
                "metric": self.metric,
                "mean": cell.mean,
                "mean_ema": "" if math.isnan(cell.smoothed) else cell.smoothed,
                "iqr": cell.iqr,
                "seeds": cell.seeds,
                "thesis_table": self.thesis_table,
                "thesis_mean": "" if math.isnan(cell.thesis_mean) else cell.thesis_mean,
                "thesis_iqr": "" if cell.thesis_iqr is None else cell.thesis_iqr,
                "over_budget_s": "" if cell.over_budget_s is None else cell.over_budget_s,
            }
            for (agent, step), cell in self.cells.items()
        ]


def build_table(
    records: list[RunRecord], env: str, checkpoints: list[int], agents: list[str], table: str
) -> Table:
    """μ and IQR over the seeds that reached each checkpoint (compute-time: the median's
    place is taken by the mean, as the table reports cumulative seconds)."""
    mine = [r for r in records if r.env == env]
    metric = "seconds" if mine and mine[0].kind == "compute-time" else _metric(mine)
    cells = {}
    for agent in agents:
        runs = [r for r in mine if r.agent == agent]
        for step in checkpoints:
            values = [v for r in runs if (v := r.at(step)) is not None]
            thesis_mean, thesis_iqr = thesis_value(table, env, agent, step)
            if values:
                mean, iqr = mean_iqr(values)
                cells[(agent, step)] = Cell(mean, iqr, len(values), thesis_mean, thesis_iqr)
                if metric != "seconds":
                    smoothed = [v for r in runs if (v := r.smoothed_at(step)) is not None]
                    cells[(agent, step)].smoothed = float(np.mean(smoothed))
            elif runs and all(r.stopped_at is not None and r.stopped_at < step for r in runs):
                budget = max(r.budget_s for r in runs if r.budget_s is not None)
                cells[(agent, step)] = Cell(
                    math.nan, math.nan, 0, thesis_mean, thesis_iqr, over_budget_s=budget
                )
    return Table(env, metric, checkpoints, agents, cells, table)


def tables_csv(tables: list[Table]) -> str:
    buffer = io.StringIO()
    fields = ["env", "agent", "timesteps", "metric", "mean", "mean_ema", "iqr", "seeds"]
    fields += ["thesis_table", "thesis_mean", "thesis_iqr", "over_budget_s"]
    writer = csv.DictWriter(buffer, fieldnames=fields)
    writer.writeheader()
    for table in tables:
        writer.writerows(table.csv_rows())
    return buffer.getvalue()


def _metric(records: list[RunRecord]) -> str:
    return "success" if any(r.metric == "success" for r in records) else "return"


def _fmt(value: float, metric: str) -> str:
    if metric == "seconds" and value == value:
        return f"{value:.2f}"
    return whole(value)


def _k(step: int) -> str:
    return f"{step / 1000:g}k"
