"""The evaluation's results as a Markdown table (median and spread per phantom × voxel size ×
strategy), the goal checks, plots of coverage against the number of actions, and every run in
JSON."""
from __future__ import annotations

import pathlib
import re
import shutil
from collections import defaultdict

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402

from .metrics import value_after  # noqa: E402

BEGIN = "<!-- evaluation:results:begin (written by rosrun freehand_us_guide evaluate --docs) -->"
END = "<!-- evaluation:results:end -->"
GOAL_COVERAGE = 0.99          # guided, of the reachable voxels, at 1 and 2 mm on the thesis phantom
COLOURS = {"guided": "tab:blue", "single_resolution": "tab:cyan", "raster": "tab:orange",
           "random": "tab:green", "initial_only": "tab:gray"}
STRATEGY_ORDER = ("guided", "single_resolution", "raster", "random", "initial_only")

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
    return written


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
        "### Goal: what the map shows (guided; inclusion precision and recall ≥ 0.85, obstacle "
        "precision ≥ 0.8 at 2 mm)", map_quality_table(records),
        "### Failed runs", failures(records),
        "### Coverage against the number of actions", images])


def write_report(records: list[dict], markdown: pathlib.Path, plot_dir: pathlib.Path,
                 runs_json: pathlib.Path | None = None, into_markers: bool = False) -> pathlib.Path:
    """Write the report to ``markdown`` (``into_markers``: replace only the part between BEGIN and
    END of an existing file, appending them when missing) and the plots into ``plot_dir``;
    copy ``runs_json`` there too."""
    markdown = pathlib.Path(markdown)
    plots = plot_curves(records, pathlib.Path(plot_dir))
    text = report_text(records, plots, markdown.parent)
    if runs_json is not None:
        shutil.copyfile(runs_json, pathlib.Path(plot_dir) / "runs.json")
        text += f"\n\nEvery run: [{(pathlib.Path(plot_dir) / 'runs.json').relative_to(markdown.parent).as_posix()}]" \
                f"({(pathlib.Path(plot_dir) / 'runs.json').relative_to(markdown.parent).as_posix()})."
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
