"""Issue 18's report from hand-made run records (no ROS): cells without runs, crossings, equal
operator time, guided against random, the stop-rule replay, the goals and the merge of sittings."""
import pytest

from freehand_us_guide.evaluation import cli, report


def run(strategy, seed, coverage, times=None, under=None, phantom="thesis", size=0.001, rates=None, kinds=None,
        status="ok", finished="2026-12-22T02:00:00"):
    """A run record with the curves the report reads (times None: scored without its paths)."""
    actions = len(coverage)
    metrics = None
    if status == "ok":
        metrics = {"coverage_reachable": coverage[-1], "coverage_under_obstacles": (under or coverage)[-1],
                   "actions": actions, "curve_coverage_reachable": coverage,
                   "curve_coverage_under_obstacles": under or coverage, "curve_operator_time": times,
                   "ground_truth": {"reachable": 1000}}
        if rates is not None:
            metrics.update(curve_gain_rate=rates, curve_kind=kinds or ["INITIAL"] + ["FAN"] * (actions - 1))
    return {"key": f"{phantom}-{strategy}-{size * 1000:g}mm-seed{seed}", "phantom": phantom, "strategy": strategy,
            "voxel_size": size, "seed": seed, "status": status, "reason": None if status == "ok" else "timeout",
            "metrics": metrics, "previous_failures": [], "finished_at": finished}


def row(table: str, *start: str) -> list[str]:
    """The cells of the one row of ``table`` that begins with ``start``."""
    prefix = "| " + " | ".join(start) + " |"
    rows = [line for line in table.splitlines() if line.startswith(prefix)]
    assert len(rows) == 1, (prefix, rows)
    return [cell.strip() for cell in rows[0].strip("|").split("|")]


THESIS = [0.6, 0.85, 0.93, 0.96, 0.97, 0.98, 0.99]        # 95 % after 4 actions, 98 % after 6
TIMES = [40.0, 60.0, 80.0, 100.0, 120.0, 150.0, 170.0]


def test_levels_table_gives_medians_over_seeds_and_says_not_run():
    records = [run("guided", 1, THESIS, TIMES), run("guided", 2, THESIS[:5], TIMES[:5]),
               run("guided", 3, [0.7, 0.96, 0.985], [50.0, 70.0, 90.0]),
               run("raster", 1, [0.5, 0.8], None)]
    table = report.levels_table(records)
    cells = row(table, "thesis", "1", "guided")
    # 90 %: actions 3, 3, 2; 95 %: 4, 4, 2; 98 %: 6, never, 3 (median 6 of 3, 6, ∞).
    assert cells[3:] == ["1, 2, 3", "3 (2–3)", "80 (70–80)", "4 (2–4)", "100 (70–100)",
                         "6 (3–6), 2/3 reached", "150 (90–150), 2/3 reached"]
    raster = row(table, "thesis", "1", "raster")
    assert raster[4:6] == ["never, 0/1 reached", "not measured"]
    assert row(table, "thesis", "1", "random")[3:] == ["none"] + ["not run"] * 6
    assert row(table, "twodepth", "5", "single_resolution")[4] == "not run"
    failed = report.levels_table([run("random", 1, [], status="failed")])
    assert row(failed, "thesis", "1", "random")[3:5] == ["none (1 failed)", "failed"]


def test_time_table_steps_at_each_completed_action():
    records = [run("guided", 1, THESIS, TIMES), run("guided", 2, [0.5, 0.9], [70.0, 130.0]),
               run("raster", 1, [0.5, 0.8], None)]
    table = report.time_table(records)
    # seed 1 at 60, 120, 180, 300 s: 0.85, 0.97, 0.99, 0.99; seed 2: 0.0, 0.5, 0.9, 0.9.
    assert row(table, "thesis", "1", "guided")[3:] == ["1, 2", "150 (130–170)", "42.5 (0.0–85.0)",
                                                       "73.5 (50.0–97.0)", "94.5 (90.0–99.0)", "94.5 (90.0–99.0)"]
    assert row(table, "thesis", "1", "raster")[3:5] == ["none", "not measured"]
    assert row(table, "ribs", "2", "guided")[4] == "not run"


def test_random_comparison_counts_every_equal_action_count_from_three():
    guided = run("guided", 1, [0.5, 0.6, 0.8, 0.9, 0.95], under=[0.1, 0.2, 0.5, 0.6, 0.7])
    random = run("random", 1, [0.5, 0.7, 0.75, 0.92], under=[0.1, 0.3, 0.4, 0.5])
    pairs = report.random_pairs([guided, random])
    assert [p["actions"] for p in pairs] == [3, 4]          # to the shorter session's 4 actions
    cells = row(report.random_comparison([guided, random]), "thesis", "1")
    assert cells[2:] == ["1", "3–4", "1/2", "-2.00 (1, 4)", "4 (1)", "2/2", "+10.00 (1, 3)", "none"]
    more = [run("guided", 2, [0.5, 0.6, 0.7, 0.8]), run("random", 2, [0.5, 0.6, 0.7, 0.8])]   # ties do not lead
    assert row(report.random_comparison([guided, random] + more), "thesis", "1")[6] == "3 (2); 4 (1, 2)"
    assert "| thesis | 2 | not run |" in report.random_comparison([guided, random])
    goals = report.issue18_goals([guided, random])
    assert "(coverage of reachable; 1 of 60 phantom × voxel × seed pairs run): **not met**; strictly ahead in " \
           "1 of 2 comparisons" in goals
    assert "(under-obstacle coverage; 1 of 60 phantom × voxel × seed pairs run): **not measured** in full; " \
           "strictly ahead in 2 of 2" in goals


def test_stop_rule_table_replays_each_rate():
    # Rates 1/s; the table's thresholds are %/min (× 6000): 0.003/s = 18 %/min, 0.0005/s = 3 %/min.
    records = [run("guided", 1, [0.6, 0.8, 0.9, 0.95], [50.0, 60.0, 80.0, 90.0], rates=[0.0, 0.003, 0.0005, 0.002])]
    table = report.stop_rule_table(records)
    assert row(table, "thesis", "1", "0 (no stop)")[3:] == ["0/1", "4", "90", "95.0", "0.00", "0"]
    assert row(table, "thesis", "1", "2")[3:] == ["0/1", "4", "90", "95.0", "0.00", "0"]
    assert row(table, "thesis", "1", "5")[3:] == ["1/1", "2", "60", "80.0", "15.00", "30"]
    assert row(table, "thesis", "1", "20")[3:] == ["1/1", "1", "50", "60.0", "35.00", "40"]
    records.append(run("guided", 2, [0.6, 0.7, 0.9, 0.95], [40.0, 60.0, 80.0, 100.0], rates=[0.0, 0.003, 0.001, 0.0]))
    assert row(report.stop_rule_table(records), "thesis", "1", "5")[3:6] == ["2/2", "2.5 (2–3)", "70 (60–80)"]
    assert row(report.stop_rule_table(records), "thesis", "1", "10")[3:5] == ["2/2", "2 (2–2)"]
    assert row(report.stop_rule_table(records + [run("guided", 1, [0.7, 0.9], [30.0, 40.0], rates=[0.0, 0.0001],
                                                     size=0.002)]), "all", "all", "5")[3:5] == ["3/3", "2 (1–3)"]
    assert "| thesis | 2 | not run |" in table
    old = report.stop_rule_table([run("guided", 1, [0.6, 0.8], [50.0, 60.0])])   # scored before the rates
    assert "| thesis | 1 | not measured |" in old


def test_thesis_goal_needs_five_seeds_and_says_which_part_fails():
    slow = [t * 1.2 for t in TIMES]                                  # 98 % after 180 s
    records = [run("guided", seed, THESIS, slow if seed > 3 else TIMES) for seed in (1, 2, 3, 4, 5)]
    lines = report.thesis_goal(records)
    assert lines[0].startswith("- ≥ 95 % of the reachable voxels in ≤ 6 actions: **met**; median 4")
    assert lines[1].startswith("- ≥ 98 % of the reachable voxels in ≤ 12 actions: **met**; median 6")
    assert "**met**; median 150 s, per seed 1: 150 s, 2: 150 s, 3: 150 s, 4: 180 s, 5: 180 s" in lines[2]
    slower = [run("guided", seed, THESIS, [t * 1.3 for t in TIMES]) for seed in (1, 2, 3, 4, 5)]
    assert "**not met**; median 195 s" in report.thesis_goal(slower)[2]
    late = [run("guided", seed, [0.6] * 10 + THESIS, [5.0 * k for k in range(1, 18)]) for seed in (1, 2, 3, 4, 5)]
    lines = report.thesis_goal(late)
    assert "**not met**; median 14" in lines[0] and "0/5 seeds within" in lines[0]
    assert "**not met**; median 16" in lines[1]
    assert "**met**; median 80 s" in lines[2]
    few = report.thesis_goal(records[:2])
    assert "**not measured** (2 of 5 seeds)" in few[0]
    untimed = report.thesis_goal([run("guided", seed, THESIS) for seed in range(1, 6)])
    assert "operator time: **not measured**" in untimed[2]
    assert report.thesis_goal([run("guided", 1, THESIS, TIMES, size=0.002)]) == [
        "- Thesis phantom, 1 mm, guided: **not measured** (not run)."]


def test_raster_goal_not_met_by_one_pair_met_only_on_the_full_matrix():
    pairs = [run("guided", 1, [0.5, 0.6], under=[0.2, 0.5]), run("raster", 1, [0.5, 0.6], under=[0.2, 0.4])]
    assert "(60 in the matrix): **not measured** in full; 1 of 1 pairs run" in report.issue18_goals(pairs)
    pairs.append(run("guided", 2, [0.5, 0.6], under=[0.2, 0.3]))
    pairs.append(run("raster", 2, [0.5, 0.6], under=[0.2, 0.4]))
    assert "**not met**; 1 of 2 pairs run, smallest lead -10.0 points (thesis, 1 mm, seed 2, 2 actions)" in \
        report.issue18_goals(pairs)
    full = [run(strategy, seed, [0.5, 0.6], under=[0.2, 0.5 if strategy == "guided" else 0.4], phantom=phantom,
                size=size)
            for phantom in report.MATRIX_PHANTOMS for size in report.MATRIX_SIZES for seed in range(1, 6)
            for strategy in ("guided", "raster")]
    assert "(60 in the matrix): **met**; 60 of 60 pairs run" in report.issue18_goals(full)


def test_write_report_writes_every_merged_run_and_the_time_plot(tmp_path):
    records = [run("guided", 1, THESIS, TIMES, rates=[0.0] + [0.001] * 6), run("raster", 1, [0.5, 0.8], None)]
    markdown = tmp_path / "evaluation.md"
    markdown.write_text(f"# Method\n\n{report.BEGIN}\nold\n{report.END}\n")
    report.write_report(records, markdown, tmp_path / "evaluation", write_runs=True, into_markers=True)
    text = markdown.read_text()
    assert "### Issue 18: goals" in text and "Every run: [evaluation/runs.json](evaluation/runs.json)." in text
    assert (tmp_path / "evaluation" / "coverage_time_thesis_1mm.png").stat().st_size > 0
    assert "![coverage_time_thesis_1mm](evaluation/coverage_time_thesis_1mm.png)" in text
    assert '"thesis-raster-1mm-seed1"' in (tmp_path / "evaluation" / "runs.json").read_text()


def test_merge_prefers_a_successful_run_then_the_later_one():
    failed = run("guided", 1, [], status="failed", finished="2026-12-22T03:00:00")
    early = run("guided", 1, [0.5], finished="2026-12-22T01:00:00")
    late = run("guided", 1, [0.7], finished="2026-12-22T02:00:00")
    other = run("raster", 1, [0.4])
    merged = cli.merge({early["key"]: early, other["key"]: other}, {failed["key"]: failed},
                       {late["key"]: late})
    assert merged[early["key"]]["metrics"]["coverage_reachable"] == 0.7 and len(merged) == 2
    assert cli.merge({failed["key"]: failed}, {early["key"]: early})[early["key"]] is early
    assert cli.merge({early["key"]: early}, {failed["key"]: failed})[early["key"]] is early


def test_report_only_merges_out_folders_without_writing_to_them(tmp_path):
    import json

    first, second = tmp_path / "a", tmp_path / "b"
    for folder, record in ((first, run("guided", 1, THESIS, TIMES)), (second, run("raster", 1, [0.5, 0.8]))):
        folder.mkdir()
        (folder / "runs.json").write_text(json.dumps({record["key"]: record}))
    before = (second / "runs.json").read_text()
    docs = tmp_path / "docs" / "evaluation.md"
    assert cli.main(["--report-only", "--out", str(first), "--also", str(second), "--docs", str(docs)]) == 0
    assert (second / "runs.json").read_text() == before and not (second / "plots").exists()
    merged = json.loads((tmp_path / "docs" / "evaluation" / "runs.json").read_text())
    assert sorted(merged) == ["thesis-guided-1mm-seed1", "thesis-raster-1mm-seed1"]
    assert "| thesis | 1 | raster | 1/1 |" in docs.read_text()
    assert cli.main(["--report-only", "--out", str(first), "--also", str(tmp_path / "none")]) == 2


@pytest.mark.parametrize("values, text", [([3, None, None], "never, 1/3 reached"),
                                          ([4, 6, None], "6 (4–6), 2/3 reached"), ([5, 7], "6 (5–7)")])
def test_reached_counts_a_seed_that_never_reached_as_never(values, text):
    assert report._reached(values, "{:.0f}") == text
