"""``lcer report DIR``: the thesis' tables (Markdown + CSV), figures and a ``report.md``."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

from lcer.experiments.suite import SUITE_FILE
from lcer.reporting.archive import ARCHIVE_FOLDER, archive_finished_runs, carry_unfinished_runs
from lcer.reporting.collect import RunRecord, collect_runs
from lcer.reporting.figures import compute_time_figure, learning_curves
from lcer.reporting.pairs import pair_table
from lcer.reporting.stats import SMOOTHING
from lcer.reporting.tables import Table, build_table, tables_csv
from lcer.reporting.thesis import THESIS_ENV, thesis_checkpoints, thesis_value
from lcer.rundir import SPENT_KEYS

VERSION_NOTE = (
    "The thesis ran gym's MuJoCo v2 tasks (mujoco-py), FetchReach-v1 and the PyBullet "
    "ShadowHand-Gym tasks. These runs use gymnasium's v5 tasks (the maintained MuJoCo "
    "bindings; v5 fixes v2's model and reward details, e.g. Hopper's and Walker2d's "
    "contact and healthy ranges), gymnasium-robotics' FetchReach-v4, and for the hand tasks "
    "lcer.shadowhand's port of ShadowHand-Gym to today's PyBullet (the same model, goals "
    "and rewards; the *-mujoco suites run gymnasium-robotics' MuJoCo hand tasks instead, "
    "other tasks). The thesis' numbers show the expected shape of each comparison, not "
    "exact targets."
)


def write_report(
    folder: str | Path,
    out: str | Path | None = None,
    carry_checkpoints: bool = False,
    carry_limit_bytes: int | None = None,
) -> Path:
    """Write ``report.md``, ``tables.md``, ``tables.csv``, figures and ``runs/`` (the
    finished runs' small files and, with ``carry_checkpoints``, each unfinished run's newest
    checkpoint, refused above ``carry_limit_bytes``: :mod:`lcer.reporting.archive`); the
    report's path."""
    folder = Path(folder)
    out = Path(out) if out is not None else folder / "report"
    records = _records_with_archive(
        folder, out / ARCHIVE_FOLDER, carry_checkpoints, carry_limit_bytes
    )
    if not records:
        raise ValueError(f"{str(folder)!r} holds no run directories with progress rows")
    suite = _suite_info(folder) or _suite_info(out / ARCHIVE_FOLDER)
    table_id = suite.get("table", "")
    envs = suite.get("envs") or sorted({r.env for r in records})
    agents = suite.get("agents") or sorted({r.agent for r in records})
    checkpoints = suite.get("checkpoints") or sorted(
        {int(r.rows[-1]["timesteps"]) for r in records if r.rows}
    )
    tables = [build_table(records, env, checkpoints, agents, table_id) for env in envs]
    compute = any(r.kind == "compute-time" for r in records)
    figure = (compute_time_figure if compute else learning_curves)(
        records, envs, agents, out, "compute_time" if compute else "learning_curves"
    )
    markdown_tables = "\n\n".join(t.markdown() for t in tables)
    out.mkdir(parents=True, exist_ok=True)
    (out / "tables.md").write_text(markdown_tables + "\n", encoding="utf-8")
    (out / "tables.csv").write_text(tables_csv(tables), encoding="utf-8")
    report = out / "report.md"
    report.write_text(
        _report_text(records, suite, tables, figure[0].name, compute, table_id), encoding="utf-8"
    )
    return report


def _records_with_archive(
    folder: Path, archive: Path, carry: bool, carry_limit: int | None
) -> list[RunRecord]:
    """The runs of ``folder``, after archiving its finished ones into ``archive`` (and with
    ``carry``, the unfinished ones' checkpoints), plus the archived runs ``folder`` no longer
    holds (a results folder lost with its machine)."""
    if not folder.is_dir():
        raise ValueError(f"{str(folder)!r} is not a folder of run directories")
    if folder.resolve().is_relative_to(archive.resolve()):
        return collect_runs(folder)  # the report rebuilt from its own archive
    archive_finished_runs(folder, archive)
    if carry:
        carry_unfinished_runs(folder, archive, limit_bytes=carry_limit)
    records = collect_runs(folder, exclude=archive)
    if archive.is_dir():
        held = {(r.kind, r.env, r.agent, r.seed) for r in records}
        records += [
            r for r in collect_runs(archive) if (r.kind, r.env, r.agent, r.seed) not in held
        ]
    return records


def _suite_info(folder: Path) -> dict:
    path = folder / SUITE_FILE
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}


def _last_known(records: list[RunRecord], key: str) -> list[float]:
    """``key`` of each run's last row, where the run recorded it."""
    values = [r.rows[-1].get(key, math.nan) for r in records if r.rows]
    return [value for value in values if value == value]


def _report_text(
    records: list[RunRecord],
    suite: dict,
    tables: list[Table],
    figure: str,
    compute: bool,
    table_id: str,
) -> str:
    title = suite.get("name", "runs")
    seeds = sorted({r.seed for r in records})
    lines = [f"# Report: {title}" + (f" ({suite['scale']} scale)" if "scale" in suite else "")]
    lines += ["", f"{len(records)} runs; seeds {seeds}."]
    walls, cpus = (_last_known(records, key) for key in ("wall_time_s", "cpu_time_s"))
    if walls:
        line = (
            f"Training time of the runs: {sum(walls) / 3600:.2f} h in all, the longest "
            f"{max(walls) / 60:.1f} min (wall time: a pause and a shared core's other work "
            "count in it)."
        )
        if cpus:  # runs of an older lcer, or resumed from its checkpoints, did not record it
            some = "" if len(cpus) == len(records) else f" ({len(cpus)} of the runs recorded it)"
            line += f" CPU time: {sum(cpus) / 3600:.2f} h in all{some}."
        lines.append(line)
    if table_id:
        lines.append(f"Reproduces thesis Table {table_id}.")
    if compute:
        lines += [
            "",
            "Cumulative time of the cluster (neighbourhood) update, mean over seeds, at each "
            "checkpoint; the thesis' Table 5.11 values alongside (its GPU k-Means and "
            "mini-batch k-Means accel rows are matched to our `lcer-rm` and `lcer-cc`, which "
            'run on the CPU). "> B (budget)": the method\'s cumulative update time passed '
            "its budget of B seconds before that checkpoint, and the run was stopped there.",
        ]
    else:
        lines += [
            "",
            "μ: mean over seeds of each seed's evaluation (10 deterministic episodes: the mean "
            "return, or the success rate at episode end for goal tasks); IQR: q75 - q25 over "
            "seeds. μ EMA: the thesis' kind of cell (Section 5.1), the mean over seeds of each "
            f"seed's curve smoothed with an exponential moving average of factor {SMOOTHING} "
            f"over its evaluation rows (s_0 = x_0, s_t = {SMOOTHING} s_(t-1) + "
            f"{1 - SMOOTHING:g} x_t, as TensorBoard smooths, without its debiasing); it is "
            "the number to compare with the thesis' μ. A seeds column appears where some "
            "cell rests on fewer seeds than the others (runs still going). The figure draws "
            "the same smoothed mean and the band between q25 and q75 over seeds; the dots are "
            "the unsmoothed means. It draws an agent's seeds that reached its furthest step "
            "(a seed still going joins when it gets there; the legend then says how many "
            "seeds a curve rests on).",
            "",
            _protocol_line(records),
        ]
    lines += ["", f"![figure]({figure})", ""]
    for table in tables:
        lines += [table.markdown(), ""]
        if table_id:
            lines += _thesis_only(table, table_id)
    pairs = [
        line
        for table in ([] if compute else tables)
        for line in pair_table(records, table.env, table.checkpoints[-1], table.agents)
    ]
    if pairs:
        lines += [
            *pairs,
            "A pair's wall times are those of its own runs; a run that shared the machine with "
            "other work ran slower, so for the cost per step trust the benchmarks that time "
            "both sides in one process (`benchmarks/learner_step_cost.py` for the learners, "
            "`benchmarks/overhead.py` for LCER's replay).",
            "",
        ]
    if not compute:
        lines += _run_times(records)
        lines += _settings_section(records)
    lines += ["## Versions", "", VERSION_NOTE, ""]
    return "\n".join(lines)


def seconds_text(value: float) -> str:
    """Whole seconds from 10 s up, two significant digits below: a goal task's LCER-CC update
    costs about 2 ms, which a fixed number of decimals would print as 0."""
    if value != value:
        return "-"
    if value >= 10 or value <= 0:
        return f"{value:.0f}"
    return f"{value:.{1 - math.floor(math.log10(value))}f}"


def _run_times(records: list[RunRecord]) -> list[str]:
    """One row per run: how far it got, its wall time and the cluster update's share (with
    its cost per update, which shows a run slowed by a machine or a setting where the share
    alone would blame the schedule)."""
    lines = [
        "## Runs",
        "",
        "Wall time of the run so far (training, evaluation and checkpoints; a suite pins each"
        " run to one core, which another run may have shared), and the share of it spent in "
        "the cluster update (LCER's k-means, NMER's neighbour search, MBPO's model fits: "
        "Table 5.11's 'fit dynamics model', without MBPO's rollouts), with the number of "
        "updates and their mean cost; then the shares spent in evaluations and in writing "
        "checkpoints ('-': a run from an lcer that did not time them). The CPU time (the "
        "process's, all its threads) does not count a pause or the turns a neighbour on a "
        "shared core took; it is '-' for a run that resumed from a checkpoint of an lcer that"
        " did not record it.",
        "",
        "| env | agent | seed | steps | gradient steps | wall time: h | CPU time: h "
        "| per 1k steps: min | cluster updates | cluster update: s | per update: s "
        "| cluster update share | evaluation share | checkpoint share |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def cell(value: float, text: str) -> str:
        return "-" if value != value else text  # a column older runs do not have

    for r in sorted(records, key=lambda r: (r.env, r.agent, r.seed)):
        last, nan = r.rows[-1], float("nan")
        steps, wall = int(last["timesteps"]), last.get("wall_time_s", nan)
        cpu = last.get("cpu_time_s", nan)
        update, grads = last.get("cluster_update_time_s", nan), last.get("gradient_steps", nan)
        count = last.get("cluster_updates", nan)
        per_update = update / count if count == count and count > 0 else nan
        cells = [
            cell(grads, f"{grads:.0f}"),
            cell(wall, f"{wall / 3600:.2f}"),
            cell(cpu, f"{cpu / 3600:.2f}"),
            cell(wall, f"{wall / 60 / max(steps / 1000, 1e-9):.1f}"),
            cell(count, f"{count:.0f}"),
            cell(update, seconds_text(update)),
            cell(per_update, seconds_text(per_update)),
            cell(update / wall, f"{100 * update / wall:.1f}%"),
            *(
                cell(spent / wall, f"{100 * spent / wall:.1f}%")
                for spent in (last.get(key, nan) for key in SPENT_KEYS)
            ),
        ]
        lines.append(f"| {r.env} | {r.agent} | {r.seed} | {steps} | {' | '.join(cells)} |")
    return [*lines, ""]


# what a run's budget, seed and bookkeeping are, not what it trains with
_NOT_SETTINGS = frozenset({"steps", "seed", "count_warmup", "framework"})


def settings_beside_today(config_path: Path) -> list[str] | None:
    """``key = value (today: default)`` for every setting of a stored run that differs from
    what ``lcer train`` resolves today for its env, agent, framework, budget and protocol
    (presets and defaults): what a suite or a flag changed, or a default changed since.
    ``None`` where the config cannot be read or no longer resolves."""
    from lcer.config import RESUME_MAY_DIFFER, RunConfig, differing_keys, resolve_config

    try:
        stored = RunConfig.from_json_file(config_path)
        today = resolve_config(
            stored.env,
            stored.label,
            {key: getattr(stored, key) for key in sorted(_NOT_SETTINGS)},
        )
    except (OSError, TypeError, ValueError):
        return None
    skip = RESUME_MAY_DIFFER | _NOT_SETTINGS
    mine, theirs = dataclasses.asdict(stored), dataclasses.asdict(today)
    return [
        f"{key} = {mine.get(key)!r} (today: {theirs.get(key)!r})"
        for key in differing_keys(mine, theirs, skip)
        # None: a setting the stored config does not record (written before it existed)
        if mine.get(key) is not None
    ]


def _settings_section(records: list[RunRecord]) -> list[str]:
    """Per agent, the settings its runs were made with beyond today's presets and defaults,
    so that a report says what a diagnostic suite changed and what an older run lacked."""
    by_agent: dict[tuple[str, str], set[str]] = {}
    unread: set[tuple[str, str]] = set()
    for r in records:
        if r.kind != "training":
            continue
        found = settings_beside_today(r.path / "config.json")
        if found is None:
            unread.add((r.env, r.agent))
        else:
            by_agent.setdefault((r.env, r.agent), set()).update(found)
    lines = [
        "## Settings",
        "",
        "Each agent's settings that differ from what `lcer train --env ENV --agent AGENT` "
        "chooses today (its presets and defaults, at the run's budget and protocol): what "
        "the suite or a flag changed, or a default changed since the run was made.",
        "",
        "| env | agent | settings |",
        "|---|---|---|",
    ]
    for (env, agent), changed in sorted(by_agent.items()):
        lines.append(f"| {env} | {agent} | {'; '.join(sorted(changed)) or 'as today'} |")
    for env, agent in sorted(unread - set(by_agent)):
        lines.append(f"| {env} | {agent} | not read (no config.json, or it no longer resolves) |")
    return [*lines, ""]


def _protocol_line(records: list[RunRecord]) -> str:
    counted = {r.count_warmup for r in records if r.kind == "training"}
    thesis = (
        "Steps count the policy's env steps after the random warm-up, which is played "
        "first and not counted (the thesis' protocol)."
    )
    older = (
        "Steps include the random warm-up (runs written before the thesis' protocol: "
        "a checkpoint has that many fewer learning steps than the thesis' cell)."
    )
    if counted == {False}:
        return thesis
    if counted == {True}:
        return older
    return "Mixed step counting: " + thesis + " Some runs: " + older


def _thesis_only(table: Table, table_id: str) -> list[str]:
    """The thesis' full row for each agent, at its own checkpoints (a quick scale stops
    earlier, so most of these cells have no counterpart above)."""
    steps = thesis_checkpoints(table_id, table.env)
    if not steps:
        return []
    name = THESIS_ENV.get(table.env, table.env)
    head = "| agent | " + " | ".join(f"{s / 1000:g}k μ (IQR)" for s in steps) + " |"
    lines = [f"Thesis Table {table_id}, {name}:", "", head, "|" + "---|" * (len(steps) + 1)]
    for agent in table.agents:
        cells = [thesis_value(table_id, table.env, agent, s) for s in steps]
        if all(m != m for m, _ in cells):
            continue
        text = [f"{m:g}" + (f" ({q:g})" if q is not None else "") for m, q in cells]
        lines.append(f"| {agent} | " + " | ".join(text) + " |")
    return [*lines, ""]
