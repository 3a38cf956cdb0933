"""How good a session was, measured against the phantom's ground truth (ROS-free).

The reachable set is what any admissible probe pose could show: the planner's candidate space
(the probe face centre anywhere in the workspace square on the skin, the planner's yaws, tilts
about the contact line in fan steps up to the maximum tilt), each image seen as
``simulation.bmode.visible_mask`` sees it (a beam reaches every voxel up to and including its
first obstacle sample, to the image depth). Voxels outside it cannot be known by any strategy,
so coverage is scored against it. The under-obstacle region is every voxel with an obstacle
voxel above it in its column of the true voxel states: what guidance has to look under.

Operator time is what the suggested paths cost the product's operator (``operator_time``'s
defaults, 8 mm/s along paths), not the session's wall time: the evaluation's simulated hand
moves faster to save wall time.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import pathlib
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .. import voxel_state
from ..geometry import ImageGeometry, upright_probe_pose
from ..operator_time import OperatorTimeConfig, path_duration
from .. import reach
from ..reach import AdmissiblePoses
from ..simulation.phantom import Phantom
from ..voxel_map import RoiConfig, VoxelMap

# Bump when the reachable-set computation changes, so stale cache files are not reused.
CACHE_VERSION = 2
# Shares of the reachable voxels whose crossing is reported (actions and operator time to reach them).
LEVELS = (0.90, 0.95, 0.98)
# Path kinds the guided phase's stop rule judges (session._plan): not the initial scan, not REFINE.
UNGUIDED_KINDS = ("INITIAL", "REFINE")


def obstacle_grid(phantom: Phantom, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Obstacle material on the phantom's region grid of ``cell`` (bool) and the grid origin."""
    volume = phantom.region_volume(cell)
    is_obstacle = phantom.state_of_labels(phantom.region_materials) == voxel_state.OBSTACLE
    return is_obstacle[volume.data], volume.origin


def reachable_voxels(phantom: Phantom, voxel_map: VoxelMap, geometry: ImageGeometry, poses: AdmissiblePoses,
                     obstacle_cell: float = 2.5e-4) -> np.ndarray:
    """Voxels of the map seen from at least one admissible pose (bool, map shape), the phantom's
    obstacle material looked up on its region grid of ``obstacle_cell`` (the renderer's)."""
    obstacle, grid_origin = obstacle_grid(phantom, obstacle_cell)
    return reach.seen_from_admissible(obstacle, grid_origin, obstacle_cell, voxel_map, geometry, poses,
                                      phantom.skin)


def under_obstacles(states: np.ndarray) -> np.ndarray:
    """Voxels that are not obstacle and have an obstacle voxel above them in their column
    (index z grows upwards)."""
    obstacle = states == voxel_state.OBSTACLE
    above = np.flip(np.logical_or.accumulate(np.flip(obstacle, axis=2), axis=2), axis=2)
    shadowed = np.zeros_like(obstacle)
    shadowed[:, :, :-1] = above[:, :, 1:]
    return shadowed & ~obstacle


@dataclass(frozen=True)
class GroundTruth:
    """What the phantom holds on one voxel grid and what any strategy could see of it."""

    states: np.ndarray          # true voxel states (uint8, map shape)
    reachable: np.ndarray       # bool, seen from at least one admissible pose
    under_obstacle: np.ndarray  # bool, below an obstacle in its column

    def counts(self) -> dict[str, int]:
        return {"voxels": int(self.states.size), "reachable": int(self.reachable.sum()),
                "under_obstacle": int(self.under_obstacle.sum()),
                "under_obstacle_reachable": int((self.under_obstacle & self.reachable).sum())}


def _cache_key(phantom_spec: dict, roi: RoiConfig, geometry: ImageGeometry, poses: AdmissiblePoses,
               obstacle_cell: float) -> str:
    content = json.dumps({"version": CACHE_VERSION, "phantom": phantom_spec, "roi": dataclasses.asdict(roi),
                          "geometry": dataclasses.asdict(geometry), "poses": dataclasses.asdict(poses),
                          "obstacle_cell": obstacle_cell}, sort_keys=True, default=str)
    return hashlib.sha256(content.encode()).hexdigest()[:20]


def default_cache_dir() -> pathlib.Path:
    """$XDG_CACHE_HOME/freehand_us_guide/reachable (~/.cache/... when unset)."""
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return pathlib.Path(root) / "freehand_us_guide" / "reachable"


def ground_truth(phantom_spec: dict, roi: RoiConfig, geometry: ImageGeometry, poses: AdmissiblePoses,
                 cache_dir: pathlib.Path | None = None, obstacle_cell: float = 2.5e-4) -> GroundTruth:
    """Ground truth of ``phantom_spec`` (the phantom YAML's content) on the RoI's grid, read from
    ``cache_dir`` when computed before for the same phantom, grid, probe and pose set."""
    voxel_map = VoxelMap(roi)
    path = None
    if cache_dir is not None:
        key = _cache_key(phantom_spec, roi, geometry, poses, obstacle_cell)
        path = pathlib.Path(cache_dir) / f"{phantom_spec.get('name', 'phantom')}-{roi.voxel_size * 1000:g}mm-{key}.npz"
        if path.exists():
            with np.load(path, allow_pickle=False) as archive:
                unpack = [np.unpackbits(archive[name], count=voxel_map.size).astype(bool).reshape(voxel_map.shape)
                          for name in ("reachable", "under_obstacle")]
                return GroundTruth(archive["states"].reshape(voxel_map.shape), *unpack)
    phantom = Phantom.from_dict(phantom_spec)
    states = phantom.voxel_states(voxel_map)
    truth = GroundTruth(states, reachable_voxels(phantom, voxel_map, geometry, poses, obstacle_cell),
                        under_obstacles(states))
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(path.stem + f".{os.getpid()}.tmp.npz")
        np.savez_compressed(partial, states=states, reachable=np.packbits(truth.reachable.ravel()),
                            under_obstacle=np.packbits(truth.under_obstacle.ravel()))
        os.replace(partial, path)
    return truth


def _fraction(part: np.ndarray, whole: np.ndarray) -> float | None:
    total = int(whole.sum())
    return int((part & whole).sum()) / total if total else None


def map_metrics(voxel_map: VoxelMap, truth: GroundTruth) -> dict:
    """Coverage of one map against ground truth. Fractions are None where the region is empty
    (a phantom without obstacles has no under-obstacle region)."""
    if voxel_map.shape != truth.states.shape:
        raise ValueError(f"map shape {voxel_map.shape} differs from the ground truth's {truth.states.shape}")
    known = voxel_map.state != voxel_state.UNKNOWN
    return {
        "coverage": float(known.mean()),
        "coverage_reachable": _fraction(known, truth.reachable),
        "coverage_under_obstacles": _fraction(known, truth.under_obstacle),
        "coverage_under_obstacles_reachable": _fraction(known, truth.under_obstacle & truth.reachable),
        "known_unreachable": int((known & ~truth.reachable).sum()),
        # Of those, true obstacle voxels (an obstacle's interior labelled from its echo's ring-down).
        "known_unreachable_obstacle": int((known & ~truth.reachable & (truth.states == voxel_state.OBSTACLE)).sum()),
        "blurred": int(voxel_map.blurred.sum()),
        "weak": int(voxel_map.weak.sum()),
        **{f"{name}_{kind}": value
           for name, state in (("inclusion", voxel_state.INCLUSION), ("obstacle", voxel_state.OBSTACLE))
           for kind, value in zip(("precision", "recall"), _agreement(voxel_map.state, truth.states, state))},
    }


def _agreement(mapped: np.ndarray, true: np.ndarray, state: int) -> tuple[float | None, float | None]:
    """Precision (labelled ``state`` and truly so / labelled) and recall (/ truly so) of a label."""
    labelled, actual = mapped == state, true == state
    hits = int((labelled & actual).sum())
    return (hits / int(labelled.sum()) if labelled.any() else None,
            hits / int(actual.sum()) if actual.any() else None)


def probe_travel(paths: Sequence[np.ndarray], start: np.ndarray) -> float:
    """Metres the probe face centre moves through the planned waypoints of ``paths`` (each
    (n, 4, 4), in the order suggested), starting at ``start`` (3,), with a straight move from
    the end of one path to the start of the next, as the simulated operator moves."""
    position = np.asarray(start, dtype=float)
    total = 0.0
    for poses in paths:
        points = np.asarray(poses, dtype=float).reshape(-1, 4, 4)[:, :3, 3]
        if len(points) == 0:
            continue
        total += float(np.linalg.norm(points[0] - position))
        total += float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())
        position = points[-1]
    return total


def value_after(curve: Sequence[float], actions: int) -> float:
    """A curve's value after ``actions`` actions (curve[k − 1] holds it after k); a session that
    stopped earlier keeps its last value."""
    if actions < 1 or not curve:
        raise ValueError(f"value_after: need actions >= 1 and a non-empty curve (actions={actions})")
    return float(curve[min(actions, len(curve)) - 1])


def start_pose_of(start: np.ndarray) -> np.ndarray:
    """The operator's starting probe pose: a (4, 4) pose as given, a (3,) position upright at yaw 0
    (as operator_node places the probe)."""
    start = np.asarray(start, dtype=float)
    return start if start.shape == (4, 4) else upright_probe_pose(*start, 0.0)


def path_operator_times(paths: Sequence[np.ndarray], start: np.ndarray,
                        config: OperatorTimeConfig = OperatorTimeConfig()) -> list[float]:
    """Seconds the operator of ``config`` needs for each of ``paths`` (in order), the first from
    ``start``, each later one from where the previous one ended."""
    pose = start_pose_of(start)
    times = []
    for poses in paths:
        poses = np.asarray(poses, dtype=float).reshape(-1, 4, 4)
        times.append(path_duration(poses, pose, config))
        if len(poses):
            pose = poses[-1]
    return times


def first_reaching(curve: Sequence[float | None], level: float) -> int | None:
    """The number of actions after which ``curve`` first reaches ``level`` (None: never)."""
    for k, value in enumerate(curve, 1):
        if value is not None and value >= level:
            return k
    return None


def level_crossings(coverage: Sequence[float | None], operator_time: Sequence[float] | None) -> dict:
    """Actions and operator time (s, at the end of the action that crosses) to each of LEVELS of
    the reachable voxels; None when never reached, or operator time unknown."""
    result = {}
    for level in LEVELS:
        k = first_reaching(coverage, level)
        name = f"{round(100 * level)}"
        result[f"actions_to_{name}"] = k
        result[f"operator_time_to_{name}"] = None if k is None or operator_time is None else operator_time[k - 1]
    return result


def value_at_time(curve: Sequence[float | None], operator_time: Sequence[float], seconds: float) -> float | None:
    """A curve's value after the last action done within ``seconds`` of cumulative operator time
    (same indexing): 0 before the first (nothing known), the last value once the session ended."""
    done = sum(t <= seconds for t in operator_time)      # the cumulative times never decrease
    return 0.0 if done == 0 else curve[done - 1]


def gain_rate(expected_gain: float, expected_duration: float, roi_voxels: int) -> float:
    """A path's expected gain as a share of the RoI's voxels per second of operator time, as the
    guided phase's stop rule computes it (session._plan, session/min_gain_rate)."""
    return expected_gain / roi_voxels / max(expected_duration, 1e-3)


def stop_replay(m: dict, min_gain_rate: float) -> dict:
    """Where the guided phase would have stopped with ``session/min_gain_rate`` = ``min_gain_rate``
    (1/s), replayed on a session that ran without it: before the first guided path whose planned
    gain rate is below it. Up to that point the session is the one that would have run, so the
    replay is exact there; the blurred phase that would follow is not replayed, so "lost" is
    against the end of the session's own guided phase."""
    kinds, rates, coverage = m["curve_kind"], m["curve_gain_rate"], m["curve_coverage_reachable"]
    times = m.get("curve_operator_time")
    guided_end = next((k for k, kind in enumerate(kinds) if kind == "REFINE"), len(kinds))
    stop = next((k for k in range(guided_end) if kinds[k] not in UNGUIDED_KINDS and rates[k] is not None
                 and rates[k] < min_gain_rate), None)
    actions = guided_end if stop is None else stop
    return {"stopped": stop is not None, "actions": actions, "coverage_reachable": coverage[actions - 1],
            "coverage_lost": coverage[guided_end - 1] - coverage[actions - 1],
            "operator_time": None if times is None else times[actions - 1],
            "operator_time_saved": None if times is None else times[guided_end - 1] - times[actions - 1]}


def session_metrics(summary: dict, snapshots: Sequence[VoxelMap], truth: GroundTruth,
                    paths: Sequence[np.ndarray] | None, start: np.ndarray,
                    operator: OperatorTimeConfig = OperatorTimeConfig()) -> dict:
    """Every metric of one session: final map against ground truth, actions, travel, times, and
    the curves over the number of actions (one snapshot after each completed path, in order).
    ``paths`` are the suggested paths' poses in the order of summary's path records (None: travel
    and operator time unknown); operator time is that of ``operator`` over the completed ones."""
    if not snapshots:
        raise ValueError("session_metrics: no voxel map snapshot (no path was completed)")
    final = map_metrics(snapshots[-1], truth)
    curve = [map_metrics(snapshot, truth) for snapshot in snapshots]
    records = summary.get("paths", [])
    done = [i for i, r in enumerate(records) if r.get("completed_at") is not None]
    completed = [records[i] for i in done]
    if len(completed) != len(snapshots):
        raise ValueError(f"session_metrics: {len(completed)} completed paths but {len(snapshots)} map snapshots")
    planning = [float(r.get("planning_time", 0.0)) for r in records if r.get("kind") != "INITIAL"]
    coverage = [c["coverage_reachable"] for c in curve]
    operator_time = None
    if paths is not None:
        operator_time = np.cumsum(path_operator_times([paths[i] for i in done], start, operator)).tolist()
    return {
        **final,
        "actions": len(completed),
        "actions_by_kind": {kind: sum(r["kind"] == kind for r in completed)
                            for kind in sorted({r["kind"] for r in completed})},
        "completed_by_operator": sum(r.get("completed_by") == "operator" for r in completed),
        "probe_travel": None if paths is None else probe_travel(paths, start),
        "session_time": float(summary.get("duration", 0.0)),
        "operator_time": None if operator_time is None else operator_time[-1],
        **level_crossings(coverage, operator_time),
        "planning_time": float(sum(planning)),
        "planning_time_max": float(max(planning, default=0.0)),
        "before_refine": summary.get("before_refine"),
        "refine_targets": summary.get("refine_targets"),
        "refine_targets_left": summary.get("refine_targets_left"),
        "refine_aimed": summary.get("refine_aimed"),
        "refine_aimed_left": summary.get("refine_aimed_left"),
        "given_up_voxels": summary.get("given_up_voxels"),
        "dropped_inputs": int(sum(summary.get("dropped_inputs", {}).values())),
        "images_registered": summary.get("images_registered"),
        "map_coverage_reported": summary.get("final_coverage"),
        "curve_coverage_reachable": coverage,
        "curve_coverage_under_obstacles": [c["coverage_under_obstacles"] for c in curve],
        "curve_known_unreachable": [c["known_unreachable"] for c in curve],
        "curve_operator_time": operator_time,
        "curve_kind": [r["kind"] for r in completed],
        "curve_gain_rate": [None if "expected_duration" not in r else
                            gain_rate(float(r["expected_gain"]), float(r["expected_duration"]), truth.states.size)
                            for r in completed],
    }
