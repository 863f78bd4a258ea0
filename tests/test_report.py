"""``lcer report`` on synthetic run directories: its statistics equal a hand computation."""

import csv
import gzip
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from lcer.cli import main
from lcer.reporting import archive as archive_module
from lcer.reporting import figures
from lcer.reporting.collect import RunRecord
from lcer.reporting.figures import curve_label, furthest_runs
from lcer.reporting.stats import band, ema, mean_iqr
from lcer.rundir import RunDirectory, file_digest

# per (agent, seed): eval_mean at 1000, 2000, 3000, 4000, 5000 steps
CURVES = {
    ("lcer-rm", 0): [10, 100, 300, 600, 900],
    ("lcer-rm", 1): [20, 200, 400, 800, 1000],
    ("lcer-rm", 2): [30, 150, 500, 700, 400],
    ("sac", 0): [5, 10, 20, 40, 80],
    ("sac", 1): [15, 30, 20, 60, 120],
    ("sac", 2): [10, 20, 50, 70, 100],
}


def write_runs(folder, suite=True):
    for (agent, seed), values in CURVES.items():
        path = folder / f"InvertedPendulum-v5_{agent}_s{seed}"
        path.mkdir(parents=True)
        meta = {"env": "InvertedPendulum-v5", "agent": agent, "seed": seed}
        (path / "config.json").write_text(json.dumps(meta))
        run = RunDirectory(path)
        for i, value in enumerate(values):
            row = {"timesteps": 1000 * (i + 1), "eval_mean": value}
            row["gradient_steps"] = 1000 * (i + 1)
            row["wall_time_s"] = 60.0 * (i + 1) * (seed + 1)
            row["cluster_update_time_s"] = 3.0 * (i + 1) if agent == "lcer-rm" else 0.0
            row["cluster_updates"] = 5 * (i + 1) if agent == "lcer-rm" else 0
            if agent == "lcer-rm":  # the sac runs come from an lcer that did not time these
                row["eval_time_s"], row["checkpoint_time_s"] = 12.0 * (i + 1), 1.2 * (i + 1)
                row["cpu_time_s"] = 54.0 * (i + 1) * (seed + 1)  # a run paused for a tenth
            run.append_progress(row)
    if suite:
        info = {
            "name": "locomotion-ip",
            "scale": "quick",
            "table": "5.3",
            "envs": ["InvertedPendulum-v5"],
            "agents": ["sac", "lcer-rm"],
            "checkpoints": [5000],
        }
        (folder / "suite.json").write_text(json.dumps(info))


def test_statistics_by_hand():
    assert mean_iqr([100, 200, 400]) == pytest.approx((700 / 3, 300 - 150))
    assert mean_iqr([900, 1000, 400]) == pytest.approx((2300 / 3, 950 - 650))
    np.testing.assert_allclose(ema([0, 100, 100]), [0, 25, 43.75])
    np.testing.assert_allclose(ema([4, 8], weight=0.5), [4, 6])
    mean, q25, q75 = band([[0, 4], [2, 8], [4, 6]])
    np.testing.assert_allclose(mean, [2, 6])
    np.testing.assert_allclose(q25, [1, 5])
    np.testing.assert_allclose(q75, [3, 7])
    with pytest.raises(ValueError, match="smoothing weight"):
        ema([1.0], weight=1.0)


def test_report_tables_match_a_hand_computation(tmp_path, capsys):
    write_runs(tmp_path)
    assert main(["report", str(tmp_path), "--out", str(tmp_path / "rep")]) == 0
    rows = list(csv.DictReader((tmp_path / "rep" / "tables.csv").open()))
    cells = {(r["agent"], int(r["timesteps"])): r for r in rows}
    assert set(cells) == {("sac", 5000), ("lcer-rm", 5000)}
    rm, sac = cells[("lcer-rm", 5000)], cells[("sac", 5000)]
    # lcer-rm at 5k: 900, 1000, 400 -> mean 766.67; q25 650, q75 950
    assert float(rm["mean"]) == pytest.approx(2300 / 3)
    assert float(rm["iqr"]) == pytest.approx(300)
    # sac at 5k: 80, 120, 100 -> mean 100; q25 90, q75 110
    assert (float(sac["mean"]), float(sac["iqr"])) == pytest.approx((100, 20))
    assert rm["seeds"] == "3" and rm["metric"] == "return"
    # the thesis' own cells of Table 5.3 at 5k sit alongside
    assert (float(rm["thesis_mean"]), float(rm["thesis_iqr"])) == (903, 71)
    assert (float(sac["thesis_mean"]), float(sac["thesis_iqr"])) == (92, 12)
    # EMA 0.75 per seed, by hand: seed 0: 10 -> 32.5 -> 99.375 -> 224.53 -> 393.40;
    # seeds 1 and 2 likewise end at 483.67 and 326.88; their mean is the thesis' kind of cell
    assert float(rm["mean_ema"]) == pytest.approx((393.3984375 + 483.671875 + 326.875) / 3)
    report = (tmp_path / "rep" / "report.md").read_text()
    assert "| lcer-rm | 401 | 767 | 300 | 903 |" in report
    assert "Steps include the random warm-up" in report  # these configs predate the protocol
    assert "| sac | 92 (12) | 77 (14) | 948 (27) |" in report  # the thesis' full row
    assert "v5" in report and "v2" in report
    # six runs of 300, 600 and 900 s (seeds 0-2): 1.00 h; the lcer-rm runs' 90% of it on the CPU
    assert "1.00 h in all, the longest 15.0 min" in report
    assert "CPU time: 0.45 h in all (3 of the runs recorded it)." in report
    # per run: wall time 600 s = 0.17 h, 2.0 min per 1k steps, 15 s of it in 25 cluster
    # updates (0.60 s each), 60 s in evaluations and 6 s in checkpoints, 540 s of CPU time
    # (0.15 h); a run without updates has no cost per update, one without the harness's
    # timings no shares of it and no CPU time
    run = "| InvertedPendulum-v5 | {} | {} | 5000 | 5000 | {} |"
    cells = "0.17 | 0.15 | 2.0 | 25 | 15 | 0.60 | 2.5% | 10.0% | 1.0%"
    assert run.format("lcer-rm", 1, cells) in report
    assert run.format("sac", 2, "0.25 | - | 3.0 | 0 | 0 | - | 0.0% | - | -") in report
    for name in ("learning_curves.png", "learning_curves.svg"):
        assert (tmp_path / "rep" / name).stat().st_size > 1000
    assert (tmp_path / "rep" / "learning_curves.png").read_bytes()[:4] == b"\x89PNG"


def test_cluster_update_seconds_keep_two_significant_digits_below_ten():
    from lcer.reporting.report import seconds_text

    cases = {0: "0", 15.4: "15", 1234.5: "1234", 9.96: "10.0", 4.97: "5.0", 0.6: "0.60"}
    cases |= {0.443: "0.44", 0.00223: "0.0022"}  # a hand task's LCER-CC update: about 2 ms
    assert {value: seconds_text(value) for value in cases} == cases
    assert seconds_text(float("nan")) == "-"  # a run from an lcer that did not time it


def test_a_report_written_again_from_the_same_runs_has_the_same_figures(tmp_path):
    """No date or random element ids in the figures: re-generating a committed report
    changes only what its runs changed."""
    write_runs(tmp_path / "runs")
    for out in ("first", "second"):
        assert main(["report", str(tmp_path / "runs"), "--out", str(tmp_path / out)]) == 0
    for name in ("learning_curves.png", "learning_curves.svg"):
        first = (tmp_path / "first" / name).read_bytes()
        assert first == (tmp_path / "second" / name).read_bytes(), name
    assert b"<dc:date>" not in (tmp_path / "first" / "learning_curves.svg").read_bytes()


def test_a_folder_without_suite_file_reports_every_run_at_its_last_step(tmp_path):
    write_runs(tmp_path, suite=False)
    main(["report", str(tmp_path)])
    text = (tmp_path / "report" / "tables.md").read_text()
    assert "| lcer-rm | 401 | 767 | 300 |\n" in text  # no thesis table named: no thesis column


def test_report_of_an_empty_folder_is_an_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["report", str(tmp_path)])
    assert exit_info.value.code == 2
    assert "holds no run directories" in capsys.readouterr().err


def test_compute_time_report_marks_methods_that_passed_their_budget(tmp_path):
    # (agent, cumulative seconds at 10k / 20k, stopped over budget after n transitions)
    methods = [("lcer-rm", [1.0, 3.0], None), ("nmer", [40.0], 15_000), ("mbpo-model", [], 6000)]
    for agent, seconds, stopped in methods:
        path = tmp_path / f"Hopper-v5_{agent}_s0"
        path.mkdir()
        meta = {"kind": "compute-time", "env": "Hopper-v5", "agent": agent, "seed": 0}
        (path / "compute_time.json").write_text(json.dumps({**meta, "budget_s": 300}))
        run = RunDirectory(path)
        for i, value in enumerate(seconds):
            row = {"timesteps": 10_000 * (i + 1), "cluster_updates": 10 * (i + 1)}
            run.append_progress({**row, "cluster_update_time_s": value})
        run.mark_finished({"timesteps": stopped or 20_000, "over_budget": stopped is not None})
    info = {"name": "compute-time", "scale": "quick", "table": "5.11", "envs": ["Hopper-v5"]}
    info |= {"agents": [m[0] for m in methods], "checkpoints": [10_000, 20_000]}
    (tmp_path / "suite.json").write_text(json.dumps(info))
    assert main(["report", str(tmp_path), "--out", str(tmp_path / "rep")]) == 0
    text = (tmp_path / "rep" / "tables.md").read_text()
    assert "| lcer-rm | 1.00 | 0.00 | 0.49 | 3.00 | 0.00 | 2.45 |" in text
    assert "| nmer | 40.00 | 0.00 | 0.61 | > 300 (budget) | - | 0.69 |" in text
    assert "| mbpo-model | > 300 (budget) | - | 55.00 | > 300 (budget) | - | 117.62 |" in text
    rows = list(csv.DictReader((tmp_path / "rep" / "tables.csv").open()))
    over = {(r["agent"], int(r["timesteps"])) for r in rows if r["over_budget_s"]}
    assert over == {("nmer", 20_000), ("mbpo-model", 10_000), ("mbpo-model", 20_000)}
    assert "3 runs" in (tmp_path / "rep" / "report.md").read_text()


def test_a_cell_with_fewer_seeds_says_how_many(tmp_path):
    write_runs(tmp_path)
    (tmp_path / "InvertedPendulum-v5_sac_s2" / "progress.csv").unlink()  # one seed unfinished
    assert main(["report", str(tmp_path), "--out", str(tmp_path / "rep")]) == 0
    text = (tmp_path / "rep" / "tables.md").read_text()
    assert "| agent | 5k μ EMA | 5k μ | 5k IQR | 5k seeds | 5k thesis μ |" in text
    assert "| sac | " in text and " | 2 | 92 |" in text  # 2 of 3 seeds, then the thesis' μ
    assert "| lcer-rm | 401 | 767 | 300 | 3 | 903 |" in text


def test_a_second_copy_of_a_run_in_a_subfolder_is_not_a_second_seed(tmp_path):
    """A suite run again in a parent folder after one suite per core could leave a run twice;
    the report keeps the copy that got further and names the other."""
    write_runs(tmp_path / "one")
    RunDirectory(tmp_path / "one" / "InvertedPendulum-v5_lcer-rm_s1").mark_finished(
        {"timesteps": 5000}
    )
    assert main(["report", str(tmp_path / "one"), "--out", str(tmp_path / "alone")]) == 0
    write_runs(tmp_path / "two")
    original = tmp_path / "two" / "InvertedPendulum-v5_lcer-rm_s1"
    copy = tmp_path / "two" / "core1" / original.name
    shutil.copytree(original, copy)
    (copy / "progress.csv").unlink()
    for step in (1000, 2000, 3000, 4000, 5000):  # unfinished, with other values
        RunDirectory(copy).append_progress({"timesteps": step, "eval_mean": 5000.0})
    RunDirectory(original).mark_finished({"timesteps": 5000})
    with pytest.warns(UserWarning, match=r"core1/InvertedPendulum-v5_lcer-rm_s1 is another copy"):
        assert main(["report", str(tmp_path / "two"), "--out", str(tmp_path / "both")]) == 0
    alone = (tmp_path / "alone" / "tables.md").read_text()
    assert (tmp_path / "both" / "tables.md").read_text() == alone
    assert "| lcer-rm | " in alone


def test_the_report_names_the_settings_a_run_has_beyond_todays_presets(tmp_path):
    """A diagnostic suite's one changed setting (and a default changed since a run was made)
    shows in the report; a run made with today's presets and defaults shows none."""
    from lcer.config import resolve_config

    for agent, overrides in (("per-utd20", {"per_refresh": "call"}), ("sac", {})):
        config = resolve_config("Hopper-v5", agent, {"steps": 2000, **overrides})
        run = RunDirectory(tmp_path / "runs" / f"Hopper-v5_{agent}_s0")
        run.path.mkdir(parents=True)
        (run.path / "config.json").write_text(config.to_json())
        run.append_progress({"timesteps": 1000, "eval_mean": 1.0, "wall_time_s": 1.0})
    (tmp_path / "runs" / "Hopper-v5_nmer_s0" / "config.json").parent.mkdir()
    (tmp_path / "runs" / "Hopper-v5_nmer_s0" / "config.json").write_text(
        '{"env": "Nope-v0", "agent": "nmer", "seed": 0}'
    )
    RunDirectory(tmp_path / "runs" / "Hopper-v5_nmer_s0").append_progress(
        {"timesteps": 1000, "eval_mean": 1.0}
    )
    assert main(["report", str(tmp_path / "runs"), "--out", str(tmp_path / "report")]) == 0
    text = (tmp_path / "report" / "report.md").read_text()
    assert "| Hopper-v5 | per-utd20 | per_refresh = 'call' (today: 'step') |" in text
    assert "| Hopper-v5 | sac | as today |" in text
    assert "| Nope-v0 | nmer | not read (no config.json, or it no longer resolves) |" in text


def test_a_run_under_another_learner_is_reported_under_its_label(tmp_path):
    path = tmp_path / "Hopper-v5_crossq+lcer-rm_s0"
    path.mkdir()
    meta = {"env": "Hopper-v5", "agent": "lcer-rm", "algo": "crossq", "seed": 0}
    (path / "config.json").write_text(json.dumps(meta))
    RunDirectory(path).append_progress({"timesteps": 1000, "eval_mean": 42.0})
    assert main(["report", str(tmp_path), "--out", str(tmp_path / "rep")]) == 0
    (row,) = csv.DictReader((tmp_path / "rep" / "tables.csv").open())
    assert (row["agent"], float(row["mean"])) == ("crossq/lcer-rm", 42.0)


def test_a_seed_that_has_just_begun_leaves_the_others_curve_whole(tmp_path, monkeypatch):
    def record(seed, last):
        rows = [{"timesteps": s, "eval_mean": 1.0} for s in range(1000, last + 1, 1000)]
        return RunRecord("Hopper-v5", "sac-utd20", seed, "training", rows, tmp_path)

    runs = [record(0, 30_000), record(1, 30_000), record(2, 1000)]
    assert [r.seed for r in furthest_runs(runs)] == [0, 1]
    assert curve_label("sac-utd20", 2, 3) == "sac-utd20 (2 of 3 seeds)"
    assert curve_label("sac-utd20", 3, 3) == "sac-utd20"
    finished = [record(0, 30_000), record(1, 30_000), record(2, 30_000)]
    assert furthest_runs(finished) == finished
    # a report of that half-finished suite draws the two seeds over all 30 steps
    for run in runs:
        path = tmp_path / f"Hopper-v5_sac-utd20_s{run.seed}"
        path.mkdir()
        meta = {"env": "Hopper-v5", "agent": "sac-utd20", "seed": run.seed}
        (path / "config.json").write_text(json.dumps(meta))
        for row in run.rows:
            RunDirectory(path).append_progress(row)
    drawn = {}

    def keep_lines(fig, out, stem):
        drawn.update({line.get_label(): len(line.get_xdata()) for line in fig.axes[0].lines})
        return [out / f"{stem}.png"]

    monkeypatch.setattr(figures, "_save", keep_lines)
    main(["report", str(tmp_path), "--out", str(tmp_path / "rep")])
    assert drawn["sac-utd20 (2 of 3 seeds)"] == 30  # the mean line over 30 evaluations


def test_a_written_figure_is_closed(tmp_path):
    import matplotlib.pyplot as plt

    rows = [{"timesteps": s, "eval_mean": 1.0} for s in (1000, 2000)]
    runs = [RunRecord("Hopper-v5", "sac", 0, "training", rows, tmp_path)]
    before = plt.get_fignums()
    for _ in range(3):
        figures.learning_curves(runs, ["Hopper-v5"], ["sac"], tmp_path, "curves")
    assert plt.get_fignums() == before  # a process writing many reports holds none of them


def test_the_legend_sits_on_the_first_panel_with_curves(tmp_path, monkeypatch, recwarn):
    rows = [{"timesteps": s, "eval_mean": 1.0} for s in (1000, 2000)]
    runs = [RunRecord("ShadowHandReachHard-v1", "her-lcer-cc", 0, "training", rows, tmp_path)]
    legends = []

    def keep_legends(fig, out, stem):
        legends.extend(ax.get_legend() is not None for ax in fig.axes)
        return [out / f"{stem}.png"]

    monkeypatch.setattr(figures, "_save", keep_legends)
    # the sac row of a one-agent folder: its panel (first) has no runs
    envs = ["ShadowHandReach-v1", "ShadowHandReachHard-v1"]
    figures.learning_curves(runs, envs, ["her-lcer-cc"], tmp_path, "curves")
    assert legends == [False, True]
    assert not [w for w in recwarn if "No artists with labels" in str(w.message)]


def test_runs_of_several_learners_get_a_pair_table_computed_by_hand(tmp_path):
    # (agent label, algo, agent, seed): eval means at 1k and 2k, wall and CPU time at 2k
    # (NaN: not recorded, as by an older lcer), UTD
    nan = float("nan")
    runs = [
        ("crossq/sac", "crossq", "sac", 0, [100, 300], 3600.0, 1800.0, 1),
        ("crossq/sac", "crossq", "sac", 1, [500, 1300], 7200.0, 1800.0, 1),
        ("crossq/lcer-rm", "crossq", "lcer-rm", 0, [200, 600], 3600.0, 2700.0, 1),
        ("crossq/lcer-rm", "crossq", "lcer-rm", 1, [400, 1000], 3600.0, 2700.0, 1),
        ("sac-utd20", "sac", "sac-utd20", 0, [100, 200], 7200.0, nan, 20),
        ("lcer-rm", "sac", "lcer-rm", 0, [300, 500], 9000.0, 4500.0, 20),
        ("crossq/sac", "crossq", "sac", 2, [900, 900], 3600.0, 1800.0, 1),  # no lcer-rm s2 yet
        ("sac", "sac", "sac", 0, [50, 60], 600.0, 600.0, 1),  # UTD 1: no pair with lcer-rm's 20
    ]
    for label, algo, agent, seed, values, wall, cpu, utd in runs:
        path = tmp_path / f"Hopper-v5_{label.replace('/', '+')}_s{seed}"
        path.mkdir()
        meta = {"env": "Hopper-v5", "agent": agent, "algo": algo, "seed": seed}
        (path / "config.json").write_text(json.dumps(meta))
        for step, value in zip((1000, 2000), values, strict=True):
            row = {"timesteps": step, "eval_mean": value, "gradient_steps": utd * step}
            clocks = {"wall_time_s": wall * step / 2000, "cpu_time_s": cpu * step / 2000}
            RunDirectory(path).append_progress({**row, **clocks})
    assert main(["report", str(tmp_path), "--out", str(tmp_path / "rep")]) == 0
    text = (tmp_path / "rep" / "report.md").read_text()
    assert "**Hopper-v5, replay methods paired with their learner's uniform buffer at 2k**" in text
    # μ EMA = mean over seeds of 0.75 x_1k + 0.25 x_2k; crossq: (150 + 700) / 2 = 425 and
    # (300 + 550) / 2 = 425, lcer-rm ahead on seed 0 only; every run of the pair has a CPU
    # time: 0.5 h and 0.75 h (the wall times, 1.5 h and 1 h, would turn the ratio round)
    assert (
        "| crossq | 1 | crossq/sac | 425 (2) | crossq/lcer-rm | 425 (2) | 1.00 | 1 of 2 "
        "| 0.50 | 0.75 | 1.50 | CPU |" in text
    )
    # sac-utd20 has no CPU time: the pair falls back to wall times, 2 h and 2.5 h
    assert (
        "| sac | 20 | sac-utd20 | 125 (1) | lcer-rm | 350 (1) | 2.80 | 1 of 1 "
        "| 2.00 | 2.50 | 1.25 | wall |" in text
    )
    # crossq/sac's seed 2 has no counterpart: named, and left out of the pair's cells
    assert "Not in a pair: crossq/sac seed 2 (the other side has not reached the step)." in text
    assert "| sac | 1 |" not in text
    assert "**Hopper-v5** (return)" in text  # no thesis table named: none claimed
    single = tmp_path / "single"
    write_runs(single)
    assert main(["report", str(single), "--out", str(single / "rep")]) == 0
    # one learner: its replay method against its uniform buffer, both at UTD 1 here
    single_text = (single / "rep" / "report.md").read_text()
    assert "| sac | 1 | sac | " in single_text and "| lcer-rm | " in single_text
    assert "| 3 of 3 |" in single_text  # lcer-rm's curves lie above sac's on every seed


def test_a_cell_that_rounds_to_zero_from_below_reads_0(tmp_path):
    """Two seeds at -3.0 and 2.2 (sac), -1.0 and 0.2 (lcer-rm): both means are -0.4, which
    Python's format prints as "-0"; the cell table and the pair table print 0."""
    for agent, values in (("sac", [-3.0, 2.2]), ("lcer-rm", [-1.0, 0.2])):
        for seed, value in enumerate(values):
            path = tmp_path / f"Hopper-v5_{agent}_s{seed}"
            path.mkdir()
            meta = {"env": "Hopper-v5", "agent": agent, "seed": seed}
            (path / "config.json").write_text(json.dumps(meta))
            row = {"timesteps": 1000, "eval_mean": value, "gradient_steps": 1000}
            RunDirectory(path).append_progress({**row, "wall_time_s": 60.0})
    assert main(["report", str(tmp_path), "--out", str(tmp_path / "rep")]) == 0
    text = (tmp_path / "rep" / "report.md").read_text()
    assert "| sac | 0 | 0 | 3 |" in text and "| lcer-rm | 0 | 0 | 1 |" in text  # μ EMA, μ, IQR
    assert "| sac | 1 | sac | 0 (2) | lcer-rm | 0 (2) |" in text
    assert "| -0 " not in text and "-0 (" not in text


def test_a_report_keeps_its_finished_runs_and_rebuilds_without_the_results_folder(tmp_path):
    results, report = tmp_path / "results", tmp_path / "rep"
    write_runs(results)
    for (agent, seed), values in CURVES.items():
        if (agent, seed) != ("sac", 2):  # sac s2 is still going: it is reported, not archived
            run = RunDirectory(results / f"InvertedPendulum-v5_{agent}_s{seed}")
            run.mark_finished({"timesteps": 1000 * len(values)})
    assert main(["report", str(results), "--out", str(report)]) == 0
    tables = (report / "tables.csv").read_text()
    archived = sorted(p.name for p in (report / "runs").iterdir() if p.is_dir())
    assert archived == sorted(
        f"InvertedPendulum-v5_{a}_s{s}" for a, s in CURVES if (a, s) != ("sac", 2)
    )
    kept = report / "runs" / "InvertedPendulum-v5_lcer-rm_s1"
    assert sorted(p.name for p in kept.iterdir()) == ["config.json", "progress.csv", "state.json"]
    source = results / "InvertedPendulum-v5_lcer-rm_s1" / "progress.csv"
    assert (kept / "progress.csv").read_text() == source.read_text()
    assert json.loads((report / "runs" / "suite.json").read_text())["table"] == "5.3"

    # the machine is replaced: a new results folder holds only the run still going
    going = results / "InvertedPendulum-v5_sac_s2"
    new_results = tmp_path / "new-results"
    new_results.mkdir()
    going.rename(new_results / going.name)
    shutil.rmtree(results)
    assert main(["report", str(new_results), "--out", str(report)]) == 0
    assert (report / "tables.csv").read_text() == tables  # nothing lost, nothing doubled

    # rebuilt from the archive alone: the five finished runs
    assert main(["report", str(report / "runs"), "--out", str(tmp_path / "rebuilt")]) == 0
    rows = list(csv.DictReader((tmp_path / "rebuilt" / "tables.csv").open()))
    seeds = {r["agent"]: r["seeds"] for r in rows}
    assert seeds == {"lcer-rm": "3", "sac": "2"}


def test_suite_restore_fills_a_new_results_folder_once(tmp_path, capsys):
    results, report, fresh = tmp_path / "results", tmp_path / "rep", tmp_path / "fresh"
    write_runs(results)
    for run in results.iterdir():
        if run.is_dir():
            RunDirectory(run).mark_finished({"timesteps": 5000})
    # a run's TensorBoard log travels with it (what benchmarks/critic_health.py reads)
    events = RunDirectory(results / "InvertedPendulum-v5_sac_s0").tensorboard_dir
    events.mkdir()
    (events / "events.out.tfevents.1.machine-a").write_bytes(b"\x00log of machine a")
    assert main(["report", str(results), "--out", str(report)]) == 0
    capsys.readouterr()
    assert main(["suite", "restore", str(report), "--out", str(fresh)]) == 0
    assert "6 finished runs restored" in capsys.readouterr().out
    moved = RunDirectory(fresh / "InvertedPendulum-v5_sac_s0").tensorboard_dir
    assert [f.name for f in moved.iterdir()] == ["events.out.tfevents.1.machine-a"]
    assert (moved / "events.out.tfevents.1.machine-a").read_bytes() == b"\x00log of machine a"
    for run in results.iterdir():
        if run.is_dir():
            restored = RunDirectory(fresh / run.name)
            assert restored.read_progress() == RunDirectory(run).read_progress()
            assert restored.finished_state() == {"timesteps": 5000, "finished": True}
    assert (fresh / "suite.json").read_text() == (results / "suite.json").read_text()
    assert main(["suite", "restore", str(report), "--out", str(fresh)]) == 0
    assert "0 finished runs restored" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exit_info:
        main(["suite", "restore", str(tmp_path / "nothing"), "--out", str(fresh)])
    assert exit_info.value.code == 2
    assert "holds no archived runs" in capsys.readouterr().err


def _checkpoint(run, step, payload):
    folder = run / "checkpoints" / f"step_{step:010d}"
    folder.mkdir(parents=True)
    (folder / "model.zip").write_bytes(payload)
    files = {"model.zip": file_digest(folder / "model.zip")}
    (folder / "state.json").write_text(json.dumps({"timesteps": step, "files": files}))


def test_a_checkpoint_that_changes_while_it_is_carried_gives_way_to_the_one_before(
    tmp_path, monkeypatch
):
    """Rotation beside a running suite can delete the newest checkpoint while it is copied:
    the copy fails its checksum and the next newest is carried instead."""
    results, archive = tmp_path / "results", tmp_path / "rep" / "runs"
    write_runs(results)
    run = results / "InvertedPendulum-v5_sac_s0"
    _checkpoint(run, 4000, b"older")
    _checkpoint(run, 5000, b"newest")
    copies, original = [], shutil.copytree

    def copytree(source, target, **kwargs):
        copies.append(Path(source).name)
        done = original(source, target, **kwargs)
        if len(copies) == 1:  # the source's model changed half-way
            (Path(target) / "model.zip").write_bytes(b"newe")
        return done

    monkeypatch.setattr(archive_module.shutil, "copytree", copytree)
    carried = archive_module.carry_unfinished_runs(results, archive)
    assert copies == ["step_0000005000", "step_0000004000"]
    kept = archive / run.name / "checkpoints"
    assert carried == [kept / "step_0000004000"]
    assert [p.name for p in kept.iterdir()] == ["step_0000004000"]
    assert gzip.decompress((kept / "step_0000004000" / "model.zip.gz").read_bytes()) == b"older"
    assert archive_module.carried_checkpoints(tmp_path / "rep") == carried
    assert not list(archive.glob(".*"))  # no staging folder left behind


def test_a_carry_above_its_limit_is_refused_whole_and_a_repeated_one_costs_nothing(
    tmp_path, capsys
):
    """A landing counts the checkpoints a carry adds and the ones it replaces: above
    ``--carry-limit-mib`` nothing is copied and the error names each run with its size; the
    same step carried again changes no bytes and costs nothing."""
    results, report = tmp_path / "results", tmp_path / "rep"
    archive = report / "runs"
    write_runs(results)
    big, small = results / "InvertedPendulum-v5_sac_s0", results / "InvertedPendulum-v5_sac_s1"
    noise = np.random.default_rng(0).bytes  # incompressible: carried at about its size
    _checkpoint(big, 5000, noise(3 * 2**20))
    _checkpoint(small, 3000, noise(2**20))
    cost = archive_module.carry_cost(results, archive)
    sizes = {run: size for run, _, size in cost.per_run}
    assert sizes[big.name] > 3 * 2**20 > sizes[small.name] > 2**20
    assert (cost.added, cost.replaced) == (sum(sizes.values()), 0)

    args = ["report", str(results), "--out", str(report), "--carry-checkpoints"]
    with pytest.raises(SystemExit) as raised:
        main([*args, "--carry-limit-mib", "3.5"])
    assert raised.value.code == 2
    err = capsys.readouterr().err
    assert "would add 4 MiB and replace 0 MiB" in err and "limit of 4 MiB" in err
    assert f"{big.name} at step_0000005000 (3 MiB)" in err and small.name in err
    assert archive_module.carried_checkpoints(report) == []

    assert main([*args, "--carry-limit-mib", "5"]) == 0
    assert "this carry adds 4 MiB and replaces 0 MiB" in capsys.readouterr().out
    assert len(archive_module.carried_checkpoints(report)) == 2
    again = archive_module.carry_cost(results, archive)
    assert (again.added, again.replaced, again.per_run) == (0, 0, ())
    assert main([*args, "--carry-limit-mib", "0.5"]) == 0  # nothing new to carry

    _checkpoint(big, 6000, noise(2**20))  # the next carry replaces the older one
    newer = archive_module.carry_cost(results, archive)
    assert newer.per_run == ((big.name, "step_0000006000", newer.added),)
    assert newer.replaced == sizes[big.name]


def test_a_carried_checkpoint_is_compressed_and_restored_byte_for_byte(tmp_path):
    """Carried files but ``state.json`` are gzip-compressed (a replay buffer of float64
    observations about halves); the cost counts the compressed size, and a restore gives the
    original bytes back, checksums intact."""
    results, report, fresh = tmp_path / "results", tmp_path / "rep", tmp_path / "fresh"
    write_runs(results)
    run = results / "InvertedPendulum-v5_sac_s0"
    payload = np.repeat(np.random.default_rng(1).normal(size=2**16), 4).tobytes()  # 2 MiB
    _checkpoint(run, 5000, payload)
    cost = archive_module.carry_cost(results, report / "runs")
    assert cost.added < len(payload) / 2
    (carried,) = archive_module.carry_unfinished_runs(results, report / "runs")
    assert sorted(f.name for f in carried.iterdir()) == ["model.zip.gz", "state.json"]
    assert sum(f.stat().st_size for f in carried.iterdir()) == cost.added
    again = tmp_path / "again" / "runs"  # the same bytes twice: a carry repeated is no change
    (copy,) = archive_module.carry_unfinished_runs(results, again)
    assert (copy / "model.zip.gz").read_bytes() == (carried / "model.zip.gz").read_bytes()

    shutil.rmtree(results)
    archive_module.restore_runs(report, fresh)
    restored = RunDirectory(fresh / run.name)
    (checkpoint,) = restored.checkpoints()
    assert (checkpoint / "model.zip").read_bytes() == payload
    assert not list(checkpoint.glob("*.gz")) and restored.checkpoint_problem(checkpoint) is None


def test_the_carry_limit_must_be_a_positive_number(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["report", str(tmp_path), "--carry-checkpoints", "--carry-limit-mib", "0"])
    assert "--carry-limit-mib: expected a number above 0, got '0'" in capsys.readouterr().err
