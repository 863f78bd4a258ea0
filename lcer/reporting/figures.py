"""Learning curves like the thesis' Figures 5.2 / 5.4 (mean line, IQR band, EMA 0.75) and
the computation-time figure (Figure 5.5), as PNG and SVG."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lcer.reporting.collect import RunRecord
from lcer.reporting.stats import SMOOTHING, band, ema


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def furthest_runs(runs: list[RunRecord]) -> list[RunRecord]:
    """The runs that reached the furthest evaluation step among ``runs``.

    A curve averages seeds only over the steps they all reached; a seed that has just begun
    (a suite still going) would cut the others' curve to its first steps, so it is left out
    of the figure until it catches up (the tables count the seeds of each cell)."""
    furthest = max(int(r.rows[-1]["timesteps"]) for r in runs)
    return [r for r in runs if int(r.rows[-1]["timesteps"]) == furthest]


def curve_label(agent: str, drawn: int, runs: int) -> str:
    """The legend entry: the agent, and how many of its seeds the curve rests on when that is
    not all of them."""
    return agent if drawn == runs else f"{agent} ({drawn} of {runs} seeds)"


def legend_on_first_drawn(panels) -> None:
    """The legend on the first panel that has curves: a panel with no runs (an env an agent
    subset never ran) has nothing to list, and the other panels share its colours."""
    for ax in panels:
        if ax.get_legend_handles_labels()[1]:
            ax.legend(fontsize=8)
            return


def learning_curves(
    records: list[RunRecord], envs: list[str], agents: list[str], out: Path, stem: str
) -> list[Path]:
    """One panel per env; per agent the mean over seeds of the EMA-smoothed curves, the band
    between their 25th and 75th percentiles (steps every drawn seed reached; a seed behind
    the furthest is left out, see :func:`furthest_runs`), and dots at the unsmoothed mean."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(envs), figsize=(5.5 * len(envs), 4), squeeze=False)
    for ax, env in zip(axes[0], envs, strict=True):
        mine = [r for r in records if r.env == env]
        for i, agent in enumerate(agents):  # one colour per agent in every panel
            runs = [r for r in mine if r.agent == agent]  # a training record has rows
            if not runs:
                continue
            drawn = furthest_runs(runs)
            label = curve_label(agent, len(drawn), len(runs))
            reached = ({int(x["timesteps"]) for x in r.rows} for r in drawn)
            steps = sorted(set.intersection(*reached))
            # every run has every step of the intersection, so no value is missing
            raw = [np.array([r.at(s) for s in steps], dtype=float) for r in drawn]
            mean, q25, q75 = band([ema(curve, SMOOTHING) for curve in raw])
            (line,) = ax.plot(steps, mean, label=label, color=f"C{i % 10}")
            ax.fill_between(steps, q25, q75, color=line.get_color(), alpha=0.2)
            # the unsmoothed mean: with few evaluations the EMA lags far behind it
            ax.plot(steps, np.mean(raw, axis=0), "o", ms=3, color=line.get_color(), alpha=0.6)
        metric = mine[0].metric if mine else "return"
        ax.set_title(env)
        ax.set_xlabel("timesteps")
        ax.set_ylabel("success rate %" if metric == "success" else "evaluation return")
        ax.grid(alpha=0.3)
    legend_on_first_drawn(axes[0])
    fig.tight_layout()
    return _save(fig, out, stem)


def compute_time_figure(
    records: list[RunRecord], envs: list[str], agents: list[str], out: Path, stem: str
) -> list[Path]:
    """Cumulative update time per method over timesteps (median over seeds), log scale."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(envs), figsize=(5.5 * len(envs), 4), squeeze=False)
    budgets = sorted({r.budget_s for r in records if r.budget_s is not None})
    for ax, env in zip(axes[0], envs, strict=True):
        for i, agent in enumerate(agents):  # one colour per method in every panel
            runs = [r for r in records if r.env == env and r.agent == agent]
            steps = sorted({int(x["timesteps"]) for r in runs for x in r.rows})
            if not steps:
                continue
            median = [np.median([v for r in runs if (v := r.at(s)) is not None]) for s in steps]
            ax.plot(steps, median, marker="o", label=agent, color=f"C{i % 10}")
        for budget in budgets:  # where methods were stopped
            ax.axhline(budget, color="grey", linestyle="--", linewidth=0.8)
        ax.set_title(env)
        ax.set_xlabel("timesteps")
        ax.set_ylabel("cumulative update time [s]")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    legend_on_first_drawn(axes[0])
    fig.tight_layout()
    return _save(fig, out, stem)


def _save(fig, out: Path, stem: str) -> list[Path]:
    """PNG and SVG. The SVG gets no creation date and element ids salted with a constant
    (matplotlib's default salt is random), so that a report written again from the same
    runs is the same file, and a commit of it changes only what the runs changed."""
    import matplotlib

    out.mkdir(parents=True, exist_ok=True)
    png, svg = out / f"{stem}.png", out / f"{stem}.svg"
    with matplotlib.rc_context({"svg.hashsalt": "lcer-report"}):
        fig.savefig(png, dpi=120)
        fig.savefig(svg, dpi=120, metadata={"Date": None})
    _pyplot().close(fig)  # pyplot keeps every figure it made until closed: a leak per report
    return [png, svg]
