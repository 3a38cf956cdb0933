"""How much of what the planner predicted a path would reveal the path did reveal, from a run's
saved maps: the planner's own prediction (``Planner.visible_indices``, unweighted) replayed on
the map before each guided path, against the voxels that map and the one after it tell apart.

The path's score (``expected_gain``) weighs priority voxels more, so it cannot be set against a
count of voxels; this can (docs/evaluation.md, the priority weight).
"""
from __future__ import annotations

import json
import pathlib

import numpy as np

from .. import voxel_state
from ..io.map_io import load_map
from ..planner import Planner, tilt_angle
from ..voxel_map import VoxelMap

KINDS = ("upright", "tilted", "fan")


def path_prediction(planner: Planner, before: VoxelMap, after: VoxelMap, poses: np.ndarray) -> dict[str, int]:
    """Unknown voxels the poses were predicted to see on ``before`` (and of them priority ones),
    voxels known in ``after`` that were unknown in ``before`` (new), and the new ones among the
    predicted (hit) and among the predicted priority ones (priority_hit)."""
    seen = np.zeros(before.size, dtype=bool)
    seen[planner.visible_indices(before, poses)] = True
    unknown = before.state.ravel() == voxel_state.UNKNOWN
    priority = unknown & before.priority.ravel()
    new = unknown & (after.state.ravel() != voxel_state.UNKNOWN)
    return {"predicted": int((unknown & seen).sum()), "predicted_priority": int((priority & seen).sum()),
            "new": int(new.sum()), "hit": int((new & seen).sum()), "priority_hit": int((new & priority & seen).sum())}


def path_kind(kind: str, poses: np.ndarray) -> str | None:
    """upright, tilted (a linear sweep held tilted) or fan; None for the initial scan and REFINE."""
    if kind == "FAN":
        return "fan"
    if kind == "LINEAR":
        return "tilted" if round(np.degrees(abs(tilt_angle(poses[0])))) else "upright"
    return None


def run_predictions(run_dir: pathlib.Path, planner: Planner) -> list[dict]:
    """One row per guided path of an evaluation run folder (summary.json, paths.npz, maps/) whose
    maps before and after were saved."""
    summary = json.loads((run_dir / "summary.json").read_text())
    paths = np.load(run_dir / "paths.npz")
    loaded: dict[int, VoxelMap] = {}        # the map after path k is the one before path k + 1: read once

    def map_after(number: int) -> VoxelMap:
        if number not in loaded:
            loaded.clear()
            loaded[number] = load_map(run_dir / "maps" / f"map_after_path_{number:03d}.npz")
        return loaded[number]

    rows = []
    for record in summary["paths"]:
        number = record["id"]
        key = f"path_{number:03d}"
        kind = path_kind(record["kind"], paths[key]) if key in paths else None
        if kind is None or not all((run_dir / "maps" / f"map_after_path_{k:03d}.npz").exists()
                                   for k in (number - 1, number)):
            continue
        before = map_after(number - 1)
        rows.append({"id": number, "kind": kind, **path_prediction(planner, before, map_after(number), paths[key])})
    return rows


def summarize(rows: list[dict]) -> dict[str, dict]:
    """Per kind: paths, predicted, new ÷ predicted, hit ÷ predicted, priority_hit ÷ predicted_priority."""
    table = {}
    for kind in KINDS:
        mine = [row for row in rows if row["kind"] == kind]
        if not mine:
            continue
        keys = ("predicted", "predicted_priority", "new", "hit", "priority_hit")
        total = {key: sum(row[key] for row in mine) for key in keys}
        other = total["predicted"] - total["predicted_priority"]
        table[kind] = {"paths": len(mine), **total,
                       "new_per_predicted": total["new"] / max(total["predicted"], 1),
                       "hit_share": total["hit"] / max(total["predicted"], 1),
                       "priority_hit_share": total["priority_hit"] / max(total["predicted_priority"], 1),
                       "other_hit_share": (total["hit"] - total["priority_hit"]) / max(other, 1)}
    return table
