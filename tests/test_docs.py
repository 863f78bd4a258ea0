"""The documents' links and cited result files exist in the repository (tracked by git, so
a file that ``.gitignore`` hides from a commit fails here, not on a reader's clone)."""

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LINK = re.compile(r"\]\(([^)\s]+)\)")
CITED = re.compile(r"`((?:benchmarks|docs)/results/[\w./-]+\.(?:md|png|svg|csv))`")


def tracked() -> set[str]:
    try:
        out = subprocess.run(
            ["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return set(out.splitlines())


def test_links_and_cited_results_are_tracked():
    files = tracked()
    folders = {str(Path(f).parent) for f in files}
    documents = [f for f in files if f.endswith(".md")]
    assert "README.md" in documents
    missing = []
    for doc in documents:
        text = (ROOT / doc).read_text(encoding="utf-8")
        targets = [t for t in LINK.findall(text) if not re.match(r"[a-z]+:|#", t)]
        for target in targets:
            path = (ROOT / Path(doc).parent / target.split("#")[0]).resolve()
            rel = str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)
            if rel not in files and rel not in folders:
                missing.append(f"{doc}: link {target}")
        for cited in CITED.findall(text):
            if cited not in files:
                missing.append(f"{doc}: cites {cited}")
    assert not missing, "\n".join(missing)


def test_a_reports_archived_runs_are_not_ignored_by_git():
    """``lcer report`` archives finished runs (and, with ``--carry-checkpoints``, unfinished
    runs' checkpoints) in ``REPORT/runs/``; an ignore rule that caught them would drop a
    report's evidence, or a run's progress, from every commit without a word."""
    tracked()  # skips outside a git checkout
    archived = [
        "docs/results/any-suite/runs/Hopper-v5_sac_s0/progress.csv",
        "docs/results/any-suite/runs/core1/Hopper-v5_sac_s0/config.json",
        "docs/results/any-suite/runs/suite.json",
        "docs/results/any-suite/runs/core1/Ant_s0/checkpoints/step_0000060000/model.zip",
        "docs/results/any-suite/runs/Ant_s0/checkpoints/step_0000060000/replay_buffer.pkl",
    ]
    result = subprocess.run(
        ["git", "check-ignore", "--no-index", *archived], cwd=ROOT, capture_output=True, text=True
    )
    assert result.stdout == "", f"ignored by .gitignore: {result.stdout}"
    assert subprocess.run(["git", "check-ignore", "-q", "results/x"], cwd=ROOT).returncode == 0
