"""The evaluation's results as a Markdown table (median and spread per phantom × voxel size ×
strategy), the goal checks, issue 18's comparisons at equal actions and at equal operator time,
plots of coverage against the number of actions and against operator time, and every run in
JSON. Cells of issue 18's matrix without a run say so: nothing is filled in."""
from __future__ import annotations

import json
import pathlib
import re
from collections import defaultdict

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402

from .metrics import LEVELS, level_crossings, stop_replay, value_after, value_at_time  # noqa: E402

BEGIN = "<!-- evaluation:results:begin (written by rosrun freehand_us_guide evaluate --docs) -->"
END = "<!-- evaluation:results:end -->"
GOAL_COVERAGE = 0.99          # guided, of the reachable voxels, at 1 and 2 mm on the thesis phantom
COLOURS = {"guided": "tab:blue", "single_resolution": "tab:cyan", "raster": "tab:orange",
           "random": "tab:green", "initial_only": "tab:gray"}
STRATEGY_ORDER = ("guided", "single_resolution", "raster", "random", "initial_only")
# Issue 18's matrix: every phantom at 1, 2 and 5 mm, these strategies, at least MIN_SEEDS seeds.
MATRIX_PHANTOMS = ("thesis", "ribs", "oblique", "twodepth")
MATRIX_SIZES = (0.001, 0.002, 0.005)
MATRIX_STRATEGIES = ("guided", "single_resolution", "raster", "random")
MIN_SEEDS = 5
TIME_POINTS = (60.0, 120.0, 180.0, 300.0)       # s of operator time at which strategies are compared
STOP_RATES = (1.0, 2.0, 5.0, 10.0, 20.0, 40.0)  # %/min of the RoI: candidate session/min_gain_rate values
RANDOM_FROM = 3                                  # guided ahead of random at every equal action count from this
# Issue 18's thesis goal (guided, 1 mm): (level, at most actions), and the operator time to the last level.
THESIS_GOALS = ((0.95, 6), (0.98, 12))
THESIS_TIME = 180.0

# (metric key, column title, scale, format)
COLUMNS = (("coverage_reachable", "coverage of reachable %", 100.0, "{:.1f}"),
           ("coverage_under_obstacles", "under obstacles %", 100.0, "{:.1f}"),
           ("blurred", "blurred left", 1.0, "{:.0f}"),
           ("weak", "weak left", 1.0, "{:.0f}"),
           ("actions", "actions", 1.0, "{:.0f}"),
           ("probe_travel", "probe travel m", 1.0, "{:.2f}"),
           ("session_time", "session time s", 1.0, "{:.0f}"),
           ("planning_time", "planning time s", 1.0, "{:.2f}"))


def _spread(values: list, scale: float, fmt: str) -> str:
    """'median (min–max)' of the values that exist; '—' when none."""
    values = [scale * v for v in values if v is not None]
    if not values:
        return "—"
    median = fmt.format(float(np.median(values)))
    if len(values) == 1:
        return median
    return f"{median} ({fmt.format(min(values))}–{fmt.format(max(values))})"


def _groups(records: list[dict]) -> dict[tuple, list[dict]]:
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for record in records:
        groups[(record["phantom"], record["voxel_size"], record["strategy"])].append(record)
    order = {s: i for i, s in enumerate(STRATEGY_ORDER)}
    return dict(sorted(groups.items(), key=lambda item: (item[0][0], item[0][1], order.get(item[0][2], 99))))


def results_table(records: list[dict]) -> str:
    """One row per phantom × voxel size × strategy over its seeds."""
    header = ["phantom", "voxel mm", "strategy", "runs ok"] + [title for _, title, _, _ in COLUMNS]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for (phantom, size, strategy), group in _groups(records).items():
        ok = [r["metrics"] for r in group if r["status"] == "ok"]
        cells = [phantom, f"{size * 1000:g}", strategy, f"{len(ok)}/{len(group)}"]
        cells += [_spread([m.get(key) for m in ok], scale, fmt) for key, _, scale, fmt in COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


# What the map shows, guided: (metric key, column title, goal); issue 15 sets them at 2 mm.
MAP_QUALITY = (("inclusion_precision", "inclusion precision", 0.85), ("inclusion_recall", "inclusion recall", 0.85),
               ("obstacle_precision", "obstacle precision", 0.8), ("obstacle_recall", "obstacle recall", None))


def map_quality_table(records: list[dict]) -> str:
    """Guided sessions per phantom × voxel size: the map's labels against the phantom's truth,
    median (min–max) over seeds, with whether the median meets its goal."""
    header = ["phantom", "voxel mm", "runs ok"] + [title for _, title, _ in MAP_QUALITY]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for (phantom, size, strategy), group in _groups(records).items():
        ok = [r["metrics"] for r in group if r["status"] == "ok"]
        if strategy != "guided" or not ok:
            continue
        cells = [phantom, f"{size * 1000:g}", f"{len(ok)}/{len(group)}"]
        for key, _, goal in MAP_QUALITY:
            values = [m.get(key) for m in ok if m.get(key) is not None]
            cell = _spread(values, 1.0, "{:.2f}")
            if goal is not None and values:
                cell += " ✓" if np.median(values) >= goal else f" (goal {goal:g})"
            cells.append(cell)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def coverage_goal(records: list[dict]) -> str:
    """Guided on the thesis phantom at 1 and 2 mm against the 99 % of reachable voxels."""
    lines = ["| voxel mm | seed | coverage of reachable % | short of 99 % by (points) "
             "| reachable voxels left unknown |", "|---|---|---|---|---|"]
    rows = [r for r in records if r["phantom"] == "thesis" and r["strategy"] == "guided"
            and round(r["voxel_size"] * 1000) in (1, 2)]
    for r in sorted(rows, key=lambda r: (r["voxel_size"], r["seed"])):
        if r["status"] != "ok":
            lines.append(f"| {r['voxel_size'] * 1000:g} | {r['seed']} | failed: {r['reason']} | | |")
            continue
        m = r["metrics"]
        coverage = m["coverage_reachable"]
        left = round((1.0 - coverage) * m["ground_truth"]["reachable"])
        lines.append(f"| {r['voxel_size'] * 1000:g} | {r['seed']} | {100 * coverage:.2f} | "
                     f"{max(0.0, 100 * (GOAL_COVERAGE - coverage)):.2f} | {left} |")
    return "\n".join(lines) if rows else "No guided run on the thesis phantom at 1 or 2 mm."


def matched_pairs(records: list[dict]) -> list[dict]:
    """Guided and raster runs of the same phantom, voxel size and seed, compared on the
    under-obstacle coverage after the same number of actions k (the smaller action count of
    the two, so neither curve is extended)."""
    ok = {(r["phantom"], r["voxel_size"], r["seed"], r["strategy"]): r["metrics"]
          for r in records if r["status"] == "ok"}
    pairs = []
    for (phantom, size, seed, strategy), guided in sorted(ok.items()):
        raster = ok.get((phantom, size, seed, "raster"))
        if strategy != "guided" or raster is None:
            continue
        k = min(guided["actions"], raster["actions"])
        g_curve, r_curve = guided["curve_coverage_under_obstacles"], raster["curve_coverage_under_obstacles"]
        if k < 1 or g_curve[0] is None:
            continue
        pairs.append({"phantom": phantom, "voxel_size": size, "seed": seed, "actions": k,
                      "guided": value_after(g_curve, k), "raster": value_after(r_curve, k),
                      "guided_actions": guided["actions"], "raster_actions": raster["actions"]})
    return pairs


def under_obstacle_goal(records: list[dict]) -> str:
    pairs = matched_pairs(records)
    if not pairs:
        return "No phantom has both a guided and a raster run of the same voxel size and seed."
    lines = ["| phantom | voxel mm | seed | actions compared (guided / raster total) | guided % | raster % | "
             "guided − raster (points) | strictly more |", "|---|---|---|---|---|---|---|---|"]
    for p in pairs:
        lines.append(f"| {p['phantom']} | {p['voxel_size'] * 1000:g} | {p['seed']} | {p['actions']} "
                     f"({p['guided_actions']} / {p['raster_actions']}) | {100 * p['guided']:.1f} | "
                     f"{100 * p['raster']:.1f} | {100 * (p['guided'] - p['raster']):+.1f} | "
                     f"{'yes' if p['guided'] > p['raster'] else 'no'} |")
    return "\n".join(lines)


def _mm(size: float) -> float:
    return round(size * 1000, 3)


def _cases(records: list[dict]) -> list[tuple[str, float]]:
    """Issue 18's phantom × voxel size matrix, then any other case that ran."""
    cases = [(p, s) for p in MATRIX_PHANTOMS for s in MATRIX_SIZES]
    known = {(p, _mm(s)) for p, s in cases}
    return cases + sorted({(r["phantom"], r["voxel_size"]) for r in records
                           if (r["phantom"], _mm(r["voxel_size"])) not in known})


def _runs(records: list[dict], phantom: str, size: float, strategy: str) -> tuple[dict[int, dict], int]:
    """The successful runs of a cell by seed, and how many runs the cell has in all."""
    cell = [r for r in records if r["phantom"] == phantom and _mm(r["voxel_size"]) == _mm(size)
            and r["strategy"] == strategy]
    return {r["seed"]: r["metrics"] for r in cell if r["status"] == "ok"}, len(cell)


def _seeds(seeds: list[int], total: int) -> str:
    """The seeds of a cell's successful runs, and how many of its runs failed."""
    text = ", ".join(str(seed) for seed in sorted(seeds)) or "none"
    return text + (f" ({total - len(seeds)} failed)" if total > len(seeds) else "")


def _crossings(m: dict) -> dict:
    """Actions and operator time to LEVELS, from the curves (so runs scored before these metrics
    existed still give their actions)."""
    return level_crossings(m["curve_coverage_reachable"], m.get("curve_operator_time"))


def _reached(values: list[float | None], fmt: str) -> str:
    """Median (min–max) over seeds of an 'actions / time to a level', a seed that never reached
    it counting as never (median 'never' when half or more never did)."""
    reached = [v for v in values if v is not None]
    median = float(np.median([np.inf if v is None else v for v in values]))
    text = "never" if np.isinf(median) else fmt.format(median)
    if len(reached) > 1:
        text += f" ({fmt.format(min(reached))}–{fmt.format(max(reached))})"
    if len(reached) < len(values):
        text += f", {len(reached)}/{len(values)} reached"
    return text


def levels_table(records: list[dict]) -> str:
    """Per phantom × voxel size × strategy of the matrix: actions and operator time to each of
    LEVELS of the reachable voxels, over the seeds."""
    header = ["phantom", "voxel mm", "strategy", "seeds"]
    for level in LEVELS:
        header += [f"actions to {100 * level:.0f} %", f"operator s to {100 * level:.0f} %"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for phantom, size in _cases(records):
        for strategy in MATRIX_STRATEGIES:
            ok, total = _runs(records, phantom, size, strategy)
            cells = [phantom, f"{size * 1000:g}", strategy, _seeds(list(ok), total)]
            if not ok:
                cells += ["not run" if not total else "failed"] * (2 * len(LEVELS))
            else:
                crossings = [_crossings(m) for m in ok.values()]
                timed = [c for c, m in zip(crossings, ok.values()) if m.get("curve_operator_time") is not None]
                for level in LEVELS:
                    name = f"{round(100 * level)}"
                    cells.append(_reached([c[f"actions_to_{name}"] for c in crossings], "{:g}"))
                    cells.append(_reached([c[f"operator_time_to_{name}"] for c in timed], "{:.0f}")
                                 if timed else "not measured")
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def time_table(records: list[dict]) -> str:
    """Per phantom × voxel size × strategy: coverage of the reachable voxels after TIME_POINTS of
    operator time (a session that ended earlier keeps its last value)."""
    header = ["phantom", "voxel mm", "strategy", "seeds timed", "operator time total s"]
    header += [f"coverage of reachable % at {t / 60:g} min" for t in TIME_POINTS]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for phantom, size in _cases(records):
        for strategy in MATRIX_STRATEGIES:
            ok, total = _runs(records, phantom, size, strategy)
            timed = {seed: m for seed, m in ok.items() if m.get("curve_operator_time") is not None}
            cells = [phantom, f"{size * 1000:g}", strategy, _seeds(list(timed), len(timed) + total - len(ok))]
            if not timed:
                cells += ["not run" if not total else ("failed" if not ok else "not measured")] * (1 + len(TIME_POINTS))
            else:
                cells.append(_spread([m["curve_operator_time"][-1] for m in timed.values()], 1.0, "{:.0f}"))
                cells += [_spread([value_at_time(m["curve_coverage_reachable"], m["curve_operator_time"], t)
                                   for m in timed.values()], 100.0, "{:.1f}") for t in TIME_POINTS]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def random_pairs(records: list[dict]) -> list[dict]:
    """Guided and random runs of the same phantom, voxel size and seed, compared after every
    equal action count k from RANDOM_FROM to the shorter session's end."""
    ok = {(r["phantom"], _mm(r["voxel_size"]), r["seed"], r["strategy"]): r for r in records if r["status"] == "ok"}
    pairs = []
    for (phantom, size, seed, strategy), guided in sorted(ok.items()):
        other = ok.get((phantom, size, seed, "random"))
        if strategy != "guided" or other is None:
            continue
        g, r = guided["metrics"], other["metrics"]
        for k in range(RANDOM_FROM, min(g["actions"], r["actions"]) + 1):
            under = (g["curve_coverage_under_obstacles"][k - 1], r["curve_coverage_under_obstacles"][k - 1])
            pairs.append({"phantom": phantom, "voxel_size": guided["voxel_size"], "seed": seed, "actions": k,
                          "reachable": (g["curve_coverage_reachable"][k - 1], r["curve_coverage_reachable"][k - 1]),
                          "under": None if None in under else under})
    return pairs


def _behind(rows: list[dict], key: str, most: int = 8) -> str:
    """The action counts at which guided is not strictly ahead, each with its seeds: 'k (seeds)'."""
    counts: dict[int, list[int]] = defaultdict(list)
    for p in rows:
        if p[key][0] <= p[key][1]:
            counts[p["actions"]].append(p["seed"])
    items = [f"{k} ({', '.join(map(str, sorted(seeds)))})" for k, seeds in sorted(counts.items())]
    if not items:
        return "none"
    return "; ".join(items[:most]) + (f"; … {len(items) - most} more" if len(items) > most else "")


def random_comparison(records: list[dict]) -> str:
    """Per phantom × voxel size: how many (seed, equal action count) comparisons guided leads
    strictly, on reachable and on under-obstacle coverage, its smallest lead, and the action
    counts where it does not lead."""
    pairs = random_pairs(records)
    lines = ["| phantom | voxel mm | seeds | action counts | reachable: guided strictly ahead | smallest lead "
             "(points, seed, k) | k not ahead (seeds) | under obstacles: guided strictly ahead | smallest lead "
             "(points, seed, k) | k not ahead (seeds) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for phantom, size in _cases(records):
        case = [p for p in pairs if p["phantom"] == phantom and _mm(p["voxel_size"]) == _mm(size)]
        if not case:
            lines.append(f"| {phantom} | {size * 1000:g} | not run |" + " |" * 7)
            continue
        cells = [phantom, f"{size * 1000:g}", str(len({p["seed"] for p in case})),
                 f"{min(p['actions'] for p in case)}–{max(p['actions'] for p in case)}"]
        for key in ("reachable", "under"):
            rows = [p for p in case if p[key] is not None]
            if not rows:
                cells += ["no region", "—", "—"]
                continue
            worst = min(rows, key=lambda p: p[key][0] - p[key][1])
            cells += [f"{sum(p[key][0] > p[key][1] for p in rows)}/{len(rows)}",
                      f"{100 * (worst[key][0] - worst[key][1]):+.2f} ({worst['seed']}, {worst['actions']})",
                      _behind(rows, key)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _stop_rows(phantom: str, size: str, runs: list[dict]) -> list[str]:
    """One row per candidate rate (and 0, no stop) of the stop-rule replay over ``runs``."""
    lines = []
    for rate in (0.0,) + STOP_RATES:
        stops = [stop_replay(m, rate / 6000.0) for m in runs]
        cells = [phantom, size, "0 (no stop)" if rate == 0.0 else f"{rate:g}",
                 f"{sum(s['stopped'] for s in stops)}/{len(stops)}",
                 _spread([s["actions"] for s in stops], 1.0, "{:g}"),
                 _spread([s["operator_time"] for s in stops], 1.0, "{:.0f}"),
                 _spread([s["coverage_reachable"] for s in stops], 100.0, "{:.1f}"),
                 _spread([s["coverage_lost"] for s in stops], 100.0, "{:.2f}"),
                 _spread([s["operator_time_saved"] for s in stops], 1.0, "{:.0f}")]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def stop_rule_table(records: list[dict]) -> str:
    """Guided sessions replayed with each of STOP_RATES as session/min_gain_rate: where guidance
    would have stopped, against the end of the session's own guided phase (median (min–max) over
    seeds), per phantom × voxel size and over every replayable guided run, to choose one rate."""
    header = ["phantom", "voxel mm", "min_gain_rate %/min", "runs stopped earlier", "actions", "operator time s",
              "coverage of reachable %", "coverage lost (points)", "operator time saved s"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    every = []
    for phantom, size in _cases(records):
        ok, total = _runs(records, phantom, size, "guided")
        replayable = [m for m in ok.values() if "curve_gain_rate" in m]
        every += replayable
        if not replayable:
            lines.append(f"| {phantom} | {size * 1000:g} | {'not run' if not total else 'not measured'} |"
                         + " |" * (len(header) - 3))
            continue
        lines += _stop_rows(phantom, f"{size * 1000:g}", replayable)
    if every:
        lines += _stop_rows("all", "all", every)
    return "\n".join(lines)


def _verdict(ahead: list[bool], complete: bool) -> str:
    """'not met' once one comparison fails; 'met' when every one passes and the matrix is complete."""
    if not all(ahead):
        return "**not met**"
    return "**met**" if complete and ahead else "**not measured** in full"


def thesis_goal(records: list[dict]) -> list[str]:
    """Issue 18's thesis goal, guided at 1 mm, judged on the median over at least MIN_SEEDS seeds."""
    ok, _ = _runs(records, "thesis", 0.001, "guided")
    if not ok:
        return ["- Thesis phantom, 1 mm, guided: **not measured** (not run)."]
    lines = []
    seeds = sorted(ok)
    enough = len(seeds) >= MIN_SEEDS
    for level, most in THESIS_GOALS:
        actions = [_crossings(ok[s])[f"actions_to_{round(100 * level)}"] for s in seeds]
        per_seed = ", ".join(f"{s}: {'never' if a is None else a}" for s, a in zip(seeds, actions))
        median = float(np.median([np.inf if a is None else a for a in actions]))
        verdict = ("**met**" if median <= most else "**not met**") if enough else \
            f"**not measured** ({len(seeds)} of {MIN_SEEDS} seeds)"
        lines.append(f"- ≥ {100 * level:.0f} % of the reachable voxels in ≤ {most} actions: {verdict}; median "
                     f"{'never' if np.isinf(median) else f'{median:g}'}, per seed {per_seed} "
                     f"({sum(a is not None and a <= most for a in actions)}/{len(seeds)} seeds within).")
    level = THESIS_GOALS[-1][0]
    timed = [s for s in seeds if ok[s].get("curve_operator_time") is not None]
    times = [_crossings(ok[s])[f"operator_time_to_{round(100 * level)}"] for s in timed]
    if not times:
        lines.append(f"- ≥ {100 * level:.0f} % in ≤ {THESIS_TIME / 60:g} min of operator time: **not measured** "
                     "(no operator time: runs scored without their paths)")
    else:
        median = float(np.median([np.inf if t is None else t for t in times]))
        verdict = ("**met**" if median <= THESIS_TIME else "**not met**") if len(times) >= MIN_SEEDS else \
            f"**not measured** ({len(times)} of {MIN_SEEDS} seeds)"
        lines.append(f"- ≥ {100 * level:.0f} % in ≤ {THESIS_TIME / 60:g} min of operator time at 8 mm/s: {verdict}; "
                     f"median {'never' if np.isinf(median) else f'{median:.0f} s'}, per seed "
                     f"{', '.join(f'{s}: ' + ('never' if t is None else f'{t:.0f} s') for s, t in zip(timed, times))}.")
    return lines


def issue18_goals(records: list[dict]) -> str:
    """Each of issue 18's goals: met, not met or not measured, with its numbers."""
    lines = ["Thesis phantom at 1 mm (guided; median over the seeds, at least 5):"] + thesis_goal(records)
    required = len(MATRIX_PHANTOMS) * len(MATRIX_SIZES) * MIN_SEEDS
    raster = [p for p in matched_pairs(records) if p["guided"] is not None and p["raster"] is not None]
    ahead = [p["guided"] > p["raster"] for p in raster]
    worst = min(raster, key=lambda p: p["guided"] - p["raster"], default=None)
    lines.append(f"- Under-obstacle coverage strictly above raster at equal actions in every phantom × voxel × "
                 f"seed pair ({required} in the matrix): {_verdict(ahead, len(ahead) >= required)}; {sum(ahead)} of "
                 f"{len(ahead)} pairs run" + ("" if worst is None else
                                              f", smallest lead {100 * (worst['guided'] - worst['raster']):+.1f} "
                                              f"points ({worst['phantom']}, {worst['voxel_size'] * 1000:g} mm, "
                                              f"seed {worst['seed']}, {worst['actions']} actions)") + ".")
    pairs = random_pairs(records)
    seeds = len({(p["phantom"], _mm(p["voxel_size"]), p["seed"]) for p in pairs})
    for key, name in (("reachable", "coverage of reachable"), ("under", "under-obstacle coverage")):
        rows = [p for p in pairs if p[key] is not None]
        ahead = [p[key][0] > p[key][1] for p in rows]
        lines.append(f"- Guided ahead of random at every equal action count ≥ {RANDOM_FROM} ({name}; "
                     f"{seeds} of {required} phantom × voxel × seed pairs run): "
                     f"{_verdict(ahead, seeds >= required)}; "
                     f"strictly ahead in {sum(ahead)} of {len(ahead)} comparisons.")
    return "\n".join(lines)


def failures(records: list[dict]) -> str:
    lines = [f"- {r['key']}: {_plain(r['reason'])}" for r in records if r["status"] != "ok"]
    lines += [f"- {r['key']} (succeeded on a later attempt) earlier: {_plain(reason)}"
              for r in records for reason in r.get("previous_failures", [])]
    return "\n".join(lines) if lines else "None."


def _plain(text: str | None) -> str:
    """Without terminal colour codes (older records kept roslaunch's)."""
    return re.sub(r"\x1b\[[0-9;]*m", "", text or "")


def plot_curves(records: list[dict], folder: pathlib.Path) -> list[pathlib.Path]:
    """Per phantom × voxel size: coverage of the reachable voxels and of the under-obstacle
    region against the number of actions, one line per run, coloured by strategy."""
    folder.mkdir(parents=True, exist_ok=True)
    by_case: dict[tuple, list[dict]] = defaultdict(list)
    for r in records:
        if r["status"] == "ok":
            by_case[(r["phantom"], r["voxel_size"])].append(r)
    written = []
    for (phantom, size), runs in sorted(by_case.items()):
        figure, axes = plt.subplots(1, 2, figsize=(11, 4.2))
        labelled = set()
        for r in sorted(runs, key=lambda r: STRATEGY_ORDER.index(r["strategy"])
                        if r["strategy"] in STRATEGY_ORDER else 99):
            m = r["metrics"]
            colour = COLOURS.get(r["strategy"], "black")
            label = None if r["strategy"] in labelled else r["strategy"]
            labelled.add(r["strategy"])
            for axis, key in zip(axes, ("curve_coverage_reachable", "curve_coverage_under_obstacles")):
                curve = [c for c in m[key] if c is not None]
                if curve:
                    actions = np.arange(1, len(curve) + 1)
                    axis.plot(actions, 100 * np.asarray(curve), marker="o", ms=3, lw=1.2, alpha=0.8,
                              color=colour, label=label)
        for axis, title in zip(axes, ("reachable voxels known (%)", "under-obstacle voxels known (%)")):
            axis.set_xlabel("number of actions (scan paths completed, initial scan = 1)")
            axis.set_ylabel(title)
            axis.grid(alpha=0.3)
        axes[0].legend(loc="lower right")
        figure.suptitle(f"{phantom} phantom, {size * 1000:g} mm voxels (one line per seed)")
        figure.tight_layout()
        path = folder / f"coverage_{phantom}_{size * 1000:g}mm.png"
        figure.savefig(path, dpi=90)
        plt.close(figure)
        written.append(path)
        timed = [r for r in runs if r["metrics"].get("curve_operator_time") is not None]
        if timed:
            written.append(_plot_time(timed, folder / f"coverage_time_{phantom}_{size * 1000:g}mm.png",
                                      f"{phantom} phantom, {size * 1000:g} mm voxels (one line per seed)"))
    return written


def _plot_time(runs: list[dict], path: pathlib.Path, title: str) -> pathlib.Path:
    """Coverage of the reachable voxels against cumulative operator time at 8 mm/s, a step after
    each completed path."""
    figure, axis = plt.subplots(figsize=(6.5, 4.2))
    labelled = set()
    for r in runs:
        m = r["metrics"]
        label = None if r["strategy"] in labelled else r["strategy"]
        labelled.add(r["strategy"])
        axis.step([0.0] + [t / 60 for t in m["curve_operator_time"]], [0.0] + [100 * c for c in
                  m["curve_coverage_reachable"]], where="post", lw=1.2, alpha=0.8,
                  color=COLOURS.get(r["strategy"], "black"), label=label)
    for t in TIME_POINTS:
        axis.axvline(t / 60, color="gray", lw=0.6, ls=":")
    axis.set_xlabel("operator time at 8 mm/s (min)")
    axis.set_ylabel("reachable voxels known (%)")
    axis.set_ylim(40, 100)
    axis.grid(alpha=0.3)
    axis.legend(loc="lower right")
    axis.set_title(title)
    figure.tight_layout()
    figure.savefig(path, dpi=90)
    plt.close(figure)
    return path


def report_text(records: list[dict], plots: list[pathlib.Path], relative_to: pathlib.Path) -> str:
    images = "\n".join(f"![{p.stem}]({p.relative_to(relative_to).as_posix()})" for p in plots)
    commits = sorted({r.get("commit") or "not recorded" for r in records})
    configs = sorted({pathlib.Path(r["simulation_config"]).name for r in records if r.get("simulation_config")})
    return "\n\n".join([
        f"{len(records)} runs ({sum(r['status'] == 'ok' for r in records)} ok); code at commit(s) "
        f"{', '.join(commits)}; simulation config {', '.join(configs) or 'not recorded'}.",
        "### Results (median, min–max over seeds)", results_table(records),
        "### Goal: guided ≥ 99 % of the reachable voxels at 1 and 2 mm (thesis phantom)", coverage_goal(records),
        "### Goal: more under-obstacle coverage than raster after the same number of actions",
        under_obstacle_goal(records),
        "### Issue 18: goals", issue18_goals(records),
        "### Issue 18: actions and operator time to 90, 95 and 98 % of the reachable voxels "
        "(median (min–max) over seeds; operator time at the product's 8 mm/s)", levels_table(records),
        "### Issue 18: at equal operator time (8 mm/s; a session that ended earlier keeps its last value)",
        time_table(records),
        f"### Issue 18: guided against random at every equal action count ≥ {RANDOM_FROM}", random_comparison(records),
        "### Issue 18: the guided phase's stop rule replayed (session/min_gain_rate; median (min–max) over seeds, "
        "against the end of the session's own guided phase)", stop_rule_table(records),
        "### Goal: what the map shows (guided; inclusion precision and recall ≥ 0.85, obstacle "
        "precision ≥ 0.8 at 2 mm)", map_quality_table(records),
        "### Failed runs", failures(records),
        "### Coverage against the number of actions and against operator time", images])


def write_report(records: list[dict], markdown: pathlib.Path, plot_dir: pathlib.Path,
                 write_runs: bool = False, into_markers: bool = False) -> pathlib.Path:
    """Write the report to ``markdown`` (``into_markers``: replace only the part between BEGIN and
    END of an existing file, appending them when missing) and the plots into ``plot_dir``;
    ``write_runs``: every record of the report (merged from several folders, maybe) into
    ``plot_dir``/runs.json too, linked from the report."""
    markdown = pathlib.Path(markdown)
    plots = plot_curves(records, pathlib.Path(plot_dir))
    text = report_text(records, plots, markdown.parent)
    if write_runs:
        runs = pathlib.Path(plot_dir) / "runs.json"
        runs.write_text(json.dumps({r["key"]: r for r in records}, indent=1))
        link = runs.relative_to(markdown.parent).as_posix()
        text += f"\n\nEvery run: [{link}]({link})."
    block = f"{BEGIN}\n{text}\n{END}"
    if into_markers and markdown.exists():
        existing = markdown.read_text()
        if BEGIN in existing and END in existing:
            head, rest = existing.split(BEGIN, 1)
            block = head + block + rest.split(END, 1)[1]
        else:
            block = existing.rstrip() + "\n\n" + block + "\n"
    markdown.parent.mkdir(parents=True, exist_ok=True)
    markdown.write_text(block if block.endswith("\n") else block + "\n")
    return markdown
