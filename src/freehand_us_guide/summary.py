"""Results of a guided session: summary.json and a coverage-over-time plot."""
from __future__ import annotations

import dataclasses
import json
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)


def write_summary(directory: str, *, coverage_log: list[tuple[float, float]], records: list,
                  drops: dict[str, int], counts: dict[str, int], phase: str, extra: dict | None = None
                  ) -> tuple[str, str]:
    """Write summary.json and coverage.png into ``directory``; returns both paths.

    ``coverage_log`` holds (seconds since start, coverage) pairs; ``records`` the PathRecords.
    """
    os.makedirs(directory, exist_ok=True)
    paths = [dataclasses.asdict(r) for r in records]
    start = coverage_log[0][0] if coverage_log else 0.0
    kinds: dict[str, int] = {}
    for record in paths:
        kinds[record["kind"]] = kinds.get(record["kind"], 0) + 1
        for key in ("suggested_at", "completed_at"):
            if record[key] is not None:
                record[key] -= start
        if record["completed_at"] is not None:
            record["duration"] = record["completed_at"] - record["suggested_at"]
    summary = {
        "phase": phase,
        "final_coverage": coverage_log[-1][1] if coverage_log else 0.0,
        "duration": (coverage_log[-1][0] - start) if coverage_log else 0.0,
        "paths": paths,
        "path_counts": kinds,
        "dropped_inputs": dict(drops),
        "voxel_counts": counts,
        "coverage_over_time": [[t - start, c] for t, c in coverage_log],
        **(extra or {}),
    }
    json_path = os.path.join(directory, "summary.json")
    with open(json_path, "w", encoding="utf-8") as stream:
        json.dump(summary, stream, indent=1)
    png_path = os.path.join(directory, "coverage.png")
    figure, axes = plt.subplots(figsize=(7, 4))
    axes.plot([t - start for t, _ in coverage_log], [100 * c for _, c in coverage_log], color="tab:blue")
    for record in paths:
        if record["completed_at"] is not None:
            axes.axvline(record["completed_at"], color="0.8", lw=0.8)
    axes.set_xlabel("time since start (s)")
    axes.set_ylabel("known voxels (%)")
    axes.set_title("Coverage of the region of interest (grey: a path completed)")
    axes.set_ylim(0, 100)
    axes.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(png_path, dpi=100)
    plt.close(figure)
    return json_path, png_path
