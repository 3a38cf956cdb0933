"""Where the next path comes from: the guided planner, or a baseline to compare it against.

Every strategy answers ``next_path(voxel_map, path_id, probe_pose) -> ScanPath | None`` so the
session, the nodes and the launch files are the same for all of them. ``state()`` and
``restore(state)`` carry a baseline's position (raster lane, random generator) across a restart:
a resumed session suggests the path the uninterrupted one would have.
"""
from __future__ import annotations

import math

import numpy as np

from .planner import Candidate, Planner, describe
from .scan_path import PathKind, ScanPath
from .voxel_map import VoxelMap

STRATEGIES = ("guided", "single_resolution", "raster", "random", "initial_only")


class _FromTheMap:
    """A strategy whose next path follows from the map alone: nothing of its own to resume."""

    def state(self) -> dict:
        return {}

    def restore(self, state: dict) -> None:
        pass


class Guided(_FromTheMap):
    """The next-best-scan planner (Algorithm 3), with or without the multi-resolution search."""

    def __init__(self, planner: Planner, multi_resolution: bool = True):
        self.planner = planner
        self.multi_resolution = multi_resolution

    def next_path(self, voxel_map: VoxelMap, path_id: int, probe_pose: np.ndarray | None) -> ScanPath | None:
        return self.planner.next_path(voxel_map, path_id, probe_pose, self.multi_resolution)


class InitialOnly(_FromTheMap):
    """The initial scan and nothing else."""

    def next_path(self, voxel_map: VoxelMap, path_id: int, probe_pose: np.ndarray | None) -> ScanPath | None:
        return None


class Raster:
    """What a non-expert does without guidance: parallel linear sweeps across the workspace, first
    along y, then crosswise along x, each an action of the same length as a guided sweep."""

    def __init__(self, planner: Planner, lanes: int = 5):
        self.planner = planner
        cfg = planner.config
        cx, cy = cfg.workspace_center
        offsets = (np.arange(lanes) - (lanes - 1) / 2.0) * cfg.workspace_size / lanes
        half = cfg.workspace_size / 2.0
        # (start xy, end xy, yaw): yaw 0 images along x and sweeps along y, yaw 90° the reverse;
        # lanes alternate direction, as a person mowing a lawn would.
        flip = [1.0 if i % 2 == 0 else -1.0 for i in range(lanes)]
        self.lanes = [((cx + o, cy - f * half), (cx + o, cy + f * half), 0.0) for o, f in zip(offsets, flip)]
        self.lanes += [((cx - f * half, cy + o), (cx + f * half, cy + o), math.pi / 2) for o, f in zip(offsets, flip)]
        self.done = 0

    def next_path(self, voxel_map: VoxelMap, path_id: int, probe_pose: np.ndarray | None) -> ScanPath | None:
        if self.done >= len(self.lanes):
            return None
        (x0, y0), (x1, y1), yaw = self.lanes[self.done]
        self.done += 1
        count = max(2, int(round(math.hypot(x1 - x0, y1 - y0) / voxel_map.voxel_size)) + 1)
        poses = np.array([self.planner.surface_pose(x, y, yaw, voxel_map)
                          for x, y in zip(np.linspace(x0, x1, count), np.linspace(y0, y1, count))])
        return ScanPath(id=path_id, kind=PathKind.LINEAR, poses=poses, anchor=poses[count // 2],
                        description=describe(PathKind.LINEAR, poses))

    def state(self) -> dict:
        return {"done": self.done}

    def restore(self, state: dict) -> None:
        self.done = int(state["done"])


class RandomPoses:
    """A random pose in the workspace and a random sweep type around it."""

    def __init__(self, planner: Planner, seed: int, max_paths: int):
        self.planner = planner
        self.rng = np.random.default_rng(seed)
        self.remaining = max_paths

    def next_path(self, voxel_map: VoxelMap, path_id: int, probe_pose: np.ndarray | None) -> ScanPath | None:
        if self.remaining <= 0:
            return None
        self.remaining -= 1
        cfg = self.planner.config
        half = cfg.workspace_size / 2.0
        x, y = np.asarray(cfg.workspace_center) + self.rng.uniform(-half, half, 2)
        candidate = Candidate(float(x), float(y), float(self.rng.choice(self.planner.yaws)), 0.0)
        kind = PathKind.LINEAR if self.rng.random() < 0.5 else PathKind.FAN
        poses, _ = self.planner.sweep(voxel_map, candidate, kind)    # trimmed like a planned sweep
        return ScanPath(id=path_id, kind=kind, poses=poses,
                        anchor=self.planner.surface_pose(candidate.x, candidate.y, candidate.yaw, voxel_map),
                        description=describe(kind, poses))

    def state(self) -> dict:
        return {"remaining": self.remaining, "rng": self.rng.bit_generator.state}

    def restore(self, state: dict) -> None:
        self.remaining = int(state["remaining"])
        self.rng.bit_generator.state = state["rng"]


def make_strategy(name: str, planner: Planner, seed: int = 0, max_paths: int = 40):
    """The strategy called ``name`` (one of STRATEGIES)."""
    if name == "guided":
        return Guided(planner)
    if name == "single_resolution":
        return Guided(planner, multi_resolution=False)
    if name == "raster":
        return Raster(planner)
    if name == "random":
        return RandomPoses(planner, seed, max_paths)
    if name == "initial_only":
        return InitialOnly()
    raise ValueError(f"parameter 'session/strategy' = {name!r} must be one of {', '.join(STRATEGIES)}")
