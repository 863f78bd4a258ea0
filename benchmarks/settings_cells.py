"""One agent's cells split by run settings that the report's cells pool (issue 17's diagnoses).

``lcer report`` makes one cell per env and agent, so runs of ``her-lcer-cc`` with the
engineered clustering and with the thesis code's (``label_mode``, ``minibatch_backend``)
would share a cell. This reads run directories from any number of folders, groups them by
env, agent and the named settings (read from each run's ``config.json``), and prints each
group's μ EMA at the given steps: per seed, and their mean, the report's cell.

    python benchmarks/settings_cells.py results/robotics-hand-quick-cc* \\
        --by label_mode,minibatch_backend --steps 5000,10000 --out NAME
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine_line, print_and_write, result_name


def grouped_cells(folders: list[Path], by: list[str], steps: list[int]) -> list[str]:
    """Markdown rows: env, agent, settings, seeds, per-seed μ EMA and their mean per step."""
    from lcer.config import FIELDS
    from lcer.reporting.collect import collect_runs
    from lcer.rundir import RunDirectory

    unknown = [name for name in by if name not in FIELDS]
    if unknown:
        raise SystemExit(f"--by: not a run setting: {', '.join(unknown)}")
    groups: dict[tuple, list] = defaultdict(list)
    for folder in folders:
        if not folder.is_dir():
            raise SystemExit(f"{str(folder)!r} is not a folder of run directories")
        for record in collect_runs(folder):
            config = RunDirectory(record.path).config()
            key = (record.env, record.agent, *(getattr(config, name) for name in by))
            groups[key].append(record)
    header = ["env", "agent", *by, "seeds"]
    for step in steps:
        header += [f"{step // 1000}k per seed", f"{step // 1000}k μ EMA"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for key in sorted(groups, key=str):
        records = sorted(groups[key], key=lambda r: r.seed)
        cells = [*map(str, key), ", ".join(str(r.seed) for r in records)]
        for step in steps:
            values = [r.smoothed_at(step) for r in records]
            reached = [v for v in values if v is not None]
            cells.append(", ".join("-" if v is None else f"{v:.0f}" for v in values))
            cells.append(f"{np.mean(reached):.0f} [{len(reached)}]" if reached else "-")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("folders", nargs="+", type=Path, help="folders of run directories")
    parser.add_argument("--by", required=True, help="run settings to split by, comma-separated")
    parser.add_argument("--steps", required=True, help="policy steps, comma-separated")
    parser.add_argument(
        "--out", type=result_name, help="also write benchmarks/results/settings_cells_OUT.md"
    )
    args = parser.parse_args()
    try:
        steps = [int(s) for s in args.steps.split(",")]
    except ValueError:
        parser.error(f"--steps: integers separated by commas, got {args.steps!r}")
    lines = [
        machine_line(),
        "",
        "μ EMA (the report's kind of cell) per seed and over seeds [seeds that reached it]",
        "",
        *grouped_cells(args.folders, [s for s in args.by.split(",") if s], steps),
    ]
    text = "\n".join(lines) + "\n"
    print_and_write(text, "settings_cells", args.out)


if __name__ == "__main__":
    main()
