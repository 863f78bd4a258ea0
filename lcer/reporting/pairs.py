"""Each learner's uniform buffer against its replay methods, side by side (issue 18's question,
and issue 17's SAC-UTD20 against LCER-RM).

The per-agent table leaves the reader to pair the rows. This table pairs them: per env and
learner (with or without HER), the uniform-buffer agent against each other replay method of
the same learner *at the same gradient-step schedule* (``sac-utd20`` against ``lcer-rm``, not
``sac`` at UTD 1), at one step, over the seeds both have, with the return ratio, the seeds on
which the replay method is ahead and the time ratio, so that "does LCER help this
learner, by how much, at what cost" is one row.

The cost is the ratio of CPU times where every run of the pair recorded one (``cpu_time_s``),
else of wall times. The two sides of a pair often shared their cores unevenly (a third queue
on one core, a pause), and a wall time counts the neighbour's turns and the pause, a CPU time
neither. The table says which clock each row used.
"""

from __future__ import annotations

import math

import numpy as np

from lcer.learners import split_run_label
from lcer.presets import parse_agent
from lcer.reporting.collect import RunRecord
from lcer.reporting.stats import whole

UNIFORM = "sac"  # the replay method of SB3's uniform buffer (lcer.registry)


def _learner_and_method(agent: str) -> tuple[str, str]:
    """(learner, replay method): ``"crossq"`` / ``"crossq + HER"``, ``"lcer-rm"``."""
    algo, name = split_run_label(agent)
    spec = parse_agent(name)
    learner = algo or "sac"
    return (f"{learner} + HER" if spec.her else learner), spec.method.name


def _smoothed(run: RunRecord, step: int) -> float:
    """μ EMA of a run that reached ``step`` (the pairs hold only those)."""
    value = run.smoothed_at(step)
    assert value is not None, f"{run.agent} seed {run.seed} has not reached {step}"
    return value


def _cell(runs: list[RunRecord], step: int) -> tuple[float, int]:
    """μ EMA over the runs (all at ``step``) and their number."""
    if not runs:
        return math.nan, 0
    return float(np.mean([_smoothed(r, step) for r in runs])), len(runs)


def _clock_at(run: RunRecord, step: int, clock: str) -> float:
    """The run's ``clock`` column (``cpu_time_s`` or ``wall_time_s``) in its row at ``step``."""
    row = run.row_at(step)
    return math.nan if row is None else float(row.get(clock, math.nan))


def _costs(uniform: list[RunRecord], other: list[RunRecord], step: int) -> tuple[str, float, float]:
    """(clock name, mean seconds per uniform run, per replay run) up to ``step``: CPU time
    where every run of the pair has it, else wall time."""
    if uniform and other:  # no seed in common: nothing to cost
        for clock, name in (("cpu_time_s", "CPU"), ("wall_time_s", "wall")):
            base, mine = ([_clock_at(r, step, clock) for r in runs] for runs in (uniform, other))
            if not any(math.isnan(t) for t in (*base, *mine)):
                return name, float(np.mean(base)), float(np.mean(mine))
    return "-", math.nan, math.nan


def _gradient_steps_per_step(runs: list[RunRecord]) -> str:
    """The schedule the runs trained at, from their rows (both sides of a pair must match)."""
    rates = set()
    for run in runs:
        last = run.rows[-1]
        grads, steps = last.get("gradient_steps", math.nan), last["timesteps"]
        if grads == grads and steps:
            rates.add(round(grads / steps, 1))  # HER: 0.4 or 4 per step; SAC: 19.98 is 20
    return "/".join(f"{rate:g}" for rate in sorted(rates)) or "-"


def pair_table(records: list[RunRecord], env: str, step: int, agents: list[str]) -> list[str]:
    """Markdown lines: one row per (learner, replay method other than uniform) on ``env``."""
    mine = [r for r in records if r.env == env and r.kind == "training"]
    by_learner: dict[str, dict[str, list[str]]] = {}
    for agent in agents:
        if not any(r.agent == agent for r in mine):
            continue
        algo, method = _learner_and_method(agent)
        by_learner.setdefault(algo, {}).setdefault(method, []).append(agent)
    schedule = {
        agent: _gradient_steps_per_step([r for r in mine if r.agent == agent])
        for methods in by_learner.values()
        for names in methods.values()
        for agent in names
    }
    lines, unpaired = [], set()
    for algo, methods in by_learner.items():
        for uniform_agent in methods.get(UNIFORM, []):
            rate = schedule[uniform_agent]
            for method, others in methods.items():
                if method == UNIFORM:
                    continue
                for other_agent in others:
                    if rate == "-" or rate != schedule[other_agent]:
                        continue  # an unknown or another schedule (sac at UTD 1, lcer-rm at 20)
                    # a ratio over different seeds would mix seed luck into it: the seeds
                    # both sides reached the step with, and the others named below
                    uniform, other, left = _paired_seeds(mine, uniform_agent, other_agent, step)
                    unpaired |= left
                    base, base_seeds = _cell(uniform, step)
                    value, seeds = _cell(other, step)
                    clock, base_time, other_time = _costs(uniform, other, step)
                    lines.append(
                        f"| {algo} | {rate} "
                        f"| {uniform_agent} | {whole(base)} ({base_seeds}) "
                        f"| {other_agent} | {whole(value)} ({seeds}) | {_ratio(value, base)} "
                        f"| {_seeds_ahead(uniform, other, step)} "
                        f"| {_hours(base_time)} | {_hours(other_time)} "
                        f"| {_ratio(other_time, base_time)} | {clock} |"
                    )
    if not lines:
        return []
    head = [
        f"**{env}, replay methods paired with their learner's uniform buffer at "
        f"{step / 1000:g}k** (the same learner and gradient-step schedule; μ EMA over the "
        "seeds that both runs of a pair reached the step with, their number in brackets; "
        "time: mean per run up to that step, in CPU time where every run of the pair "
        "recorded it, else in wall time (clock); ahead: on how many of those seeds the "
        "replay method's μ EMA is above the uniform buffer's: a ratio of means can rest on "
        "one seed)",
        "",
        "| learner | gradient steps per env step | uniform | μ EMA (seeds) | replay method "
        "| μ EMA (seeds) | replay / uniform | ahead | uniform: h | replay: h | time ratio "
        "| clock |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    left_out = [f"{agent} seed {seed}" for agent, seed in sorted(unpaired)]
    note = (
        ["", f"Not in a pair: {', '.join(left_out)} (the other side has not reached the step)."]
        if left_out
        else []
    )
    return [*head, *lines, *note, ""]


def _paired_seeds(
    runs: list[RunRecord], uniform_agent: str, other_agent: str, step: int
) -> tuple[list[RunRecord], list[RunRecord], set[tuple[str, int]]]:
    """Both agents' runs of the seeds both reached ``step`` with, and the (agent, seed) of
    the runs that reached it without their counterpart."""
    reached = {
        agent: {r.seed: r for r in runs if r.agent == agent and r.at(step) is not None}
        for agent in (uniform_agent, other_agent)
    }
    common = sorted(set(reached[uniform_agent]) & set(reached[other_agent]))
    left = {
        (agent, seed)
        for agent, by_seed in reached.items()
        for seed in by_seed
        if seed not in common
    }
    uniform = [reached[uniform_agent][seed] for seed in common]
    other = [reached[other_agent][seed] for seed in common]
    return uniform, other, left


def _seeds_ahead(uniform: list[RunRecord], other: list[RunRecord], step: int) -> str:
    """``"k of n"``: the matched seeds (same order on both sides) on which ``other``'s
    smoothed return at ``step`` is above ``uniform``'s."""
    if not uniform:
        return "-"
    pairs = zip(uniform, other, strict=True)
    ahead = sum(_smoothed(o, step) > _smoothed(u, step) for u, o in pairs)
    return f"{ahead} of {len(uniform)}"


def _hours(seconds: float) -> str:
    return "-" if seconds != seconds else f"{seconds / 3600:.2f}"


def _ratio(value: float, base: float) -> str:
    if value != value or base != base or base <= 0:  # a ratio to a non-positive return says nothing
        return "-"
    return f"{value / base:.2f}"
