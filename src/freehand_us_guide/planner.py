"""Next-best-scan planner (thesis Chapter 4): candidate poses on the skin, scored by marching
image columns through the voxel map, searched coarse to fine, then grown into the better of a
linear and a fan sweep."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import voxel_state
from .geometry import ImageGeometry, upright_probe_pose
from .scan_path import PathKind, ScanPath
from .scoring import blocked_after_obstacle, cell_weights, ray_gain
from .validation import check_range
from .voxel_map import VoxelMap


@dataclass(frozen=True)
class PlannerConfig:
    workspace_center: tuple = (0.0, 0.0)   # m, centre of the square the probe may touch
    workspace_size: float = 0.1            # m, side of that square (thesis §5.1.3)
    yaw_step: float = math.radians(6.0)    # candidate in-plane rotations over [0, π)
    layers: tuple = (4, 2, 1)              # voxel length factors, coarsest first (Algorithm 3)
    keep: tuple = (48, 12)                 # candidates kept after each coarser layer (n_i)
    unknown_score: float = 1.0             # eq. 3.1
    priority_score: float = 2.0            # an unknown voxel inside a priority region
    obstacle_score: float = -100.0         # eq. 3.1: a column that meets an obstacle
    continuity_weight: float = 200.0       # score lost per metre away from the previous anchor
    sweep_steps: int = 15                  # steps each way (thesis §5.1.3)
    fan_step: float = math.radians(5.0)
    max_tilt: float = math.radians(60.0)   # beams stay within 30°..150° of the skin (thesis §3.2)
    min_gain: float = 10.0                 # voxels; below this the search ends (thesis §3.3)
    initial_overlap: float = 0.1           # fraction of image width shared by initial sweeps

    def validate(self) -> None:
        check_range("workspace_size", self.workspace_size, 1e-3, 1.0)
        check_range("yaw_step", self.yaw_step, math.radians(0.5), math.radians(90.0))
        if not self.layers or self.layers[-1] != 1 or any(
                a <= b for a, b in zip(self.layers, self.layers[1:])):
            raise ValueError(f"parameter 'layers' = {self.layers} must decrease strictly and end with 1")
        if len(self.keep) != len(self.layers) - 1 or min(self.keep, default=1) < 1:
            raise ValueError(f"parameter 'keep' = {self.keep} needs {len(self.layers) - 1} values >= 1")
        check_range("obstacle_score", self.obstacle_score, -1e6, 0.0)
        check_range("continuity_weight", self.continuity_weight, 0.0, 1e6)
        check_range("sweep_steps", self.sweep_steps, 1, 100)
        check_range("fan_step", self.fan_step, math.radians(0.5), math.radians(30.0))
        check_range("max_tilt", self.max_tilt, 0.0, math.radians(80.0))
        check_range("min_gain", self.min_gain, 0.0, 1e9)
        check_range("initial_overlap", self.initial_overlap, 0.0, 0.9)


@dataclass(frozen=True)
class Candidate:
    x: float
    y: float
    yaw: float
    score: float


class _Layer:
    """The map seen at ``factor`` times the voxel length: one gain per vertical column."""

    def __init__(self, voxel_map: VoxelMap, weights: np.ndarray, obstacle: np.ndarray,
                 factor: int, depth_voxels: int, obstacle_score: float):
        self.factor = factor
        self.length = voxel_map.voxel_size * factor
        self.origin = voxel_map.origin[:2]
        top = obstacle.shape[2]
        weights = weights[:, :, top - depth_voxels:]
        obstacle = obstacle[:, :, top - depth_voxels:]
        if factor > 1:
            weights, obstacle = _pool(weights, factor, np.sum) / factor ** 2, _pool(obstacle, factor, np.any)
        self.gain = ray_gain(weights[:, :, ::-1], obstacle[:, :, ::-1], obstacle_score)   # marching down

    def score(self, x: np.ndarray, y: np.ndarray, yaw: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """Sum of column gains under the image line of each upright candidate."""
        px = x[:, None] + offsets[None, :] * np.cos(yaw)[:, None]
        py = y[:, None] + offsets[None, :] * np.sin(yaw)[:, None]
        ix = np.floor((px - self.origin[0]) / self.length).astype(np.int64)
        iy = np.floor((py - self.origin[1]) / self.length).astype(np.int64)
        inside = (ix >= 0) & (ix < self.gain.shape[0]) & (iy >= 0) & (iy < self.gain.shape[1])
        gains = np.where(inside, self.gain[np.where(inside, ix, 0), np.where(inside, iy, 0)], 0.0)
        return self.factor * gains.sum(axis=1)


def _pool(volume: np.ndarray, factor: int, reduce) -> np.ndarray:
    pad = [(0, (-n) % factor) for n in volume.shape]
    volume = np.pad(volume, pad)
    nx, ny, nz = (n // factor for n in volume.shape)
    return reduce(volume.reshape(nx, factor, ny, factor, nz, factor), axis=(1, 3, 5))


class Planner:
    def __init__(self, geometry: ImageGeometry, config: PlannerConfig = PlannerConfig(),
                 skin_height: float | None = None):
        config.validate()
        self.geometry = geometry
        self.config = config
        self.skin_height = skin_height
        self.yaws = np.arange(0.0, math.pi - 1e-9, config.yaw_step)

    # --- scoring -----------------------------------------------------------------------------
    def voxel_weights(self, voxel_map: VoxelMap) -> np.ndarray:
        return cell_weights(voxel_map.state, voxel_map.priority, self.config.unknown_score,
                            self.config.priority_score)

    def layers(self, voxel_map: VoxelMap) -> list[_Layer]:
        weights = self.voxel_weights(voxel_map)
        obstacle = voxel_map.state == voxel_state.OBSTACLE
        depth_voxels = min(voxel_map.shape[2], int(self.geometry.depth // voxel_map.voxel_size) + 1)
        return [_Layer(voxel_map, weights, obstacle, f, depth_voxels, self.config.obstacle_score)
                for f in self.config.layers]

    def _offsets(self, length: float) -> np.ndarray:
        half = self.geometry.width / 2.0
        count = int(half // length)
        return np.arange(-count, count + 1) * length

    def _score(self, layer: _Layer, x, y, yaw, previous: np.ndarray | None) -> np.ndarray:
        score = layer.score(x, y, yaw, self._offsets(layer.length))
        if previous is not None:
            score -= self.config.continuity_weight * np.hypot(x - previous[0], y - previous[1])
        return score

    def _grid(self, step: float) -> tuple[np.ndarray, np.ndarray]:
        cx, cy = self.config.workspace_center
        half = self.config.workspace_size / 2.0
        count = int(round(half / step))
        axis = np.arange(-count, count + 1) * step
        gx, gy = np.meshgrid(cx + axis, cy + axis, indexing="ij")
        return gx.ravel(), gy.ravel()

    def _in_workspace(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        cx, cy = self.config.workspace_center
        half = self.config.workspace_size / 2.0 + 1e-9
        return (np.abs(x - cx) <= half) & (np.abs(y - cy) <= half)

    # --- search --------------------------------------------------------------------------------
    def best_candidate(self, voxel_map: VoxelMap, previous: np.ndarray | None = None,
                       multi_resolution: bool = True) -> Candidate:
        """Algorithm 3: score all candidates on the coarsest layer, keep the top n_i, refine.

        ``previous`` is the (x, y) of the last anchor for the continuity term. With
        ``multi_resolution`` False every fine candidate is scored at full resolution.
        """
        layers = self.layers(voxel_map)
        if not multi_resolution:
            layers = layers[-1:]
        voxel = voxel_map.voxel_size
        gx, gy = self._grid(layers[0].length)
        x, y = np.repeat(gx, len(self.yaws)), np.repeat(gy, len(self.yaws))
        yaw_index = np.tile(np.arange(len(self.yaws)), len(gx))
        for depth, layer in enumerate(layers[:-1]):
            score = self._score(layer, x, y, self.yaws[yaw_index], previous)
            top = np.argsort(score)[::-1][: self.config.keep[depth]]
            step = layers[depth + 1].length
            shifts = np.array([(dx, dy) for dx in (-step, 0.0, step) for dy in (-step, 0.0, step)])
            x = (x[top, None] + shifts[None, :, 0]).ravel()
            y = (y[top, None] + shifts[None, :, 1]).ravel()
            yaw_index = np.repeat(yaw_index[top], len(shifts))
            keys = np.stack([np.round(x / voxel), np.round(y / voxel), yaw_index], axis=1)
            _, unique = np.unique(keys, axis=0, return_index=True)
            keep = unique[self._in_workspace(x[unique], y[unique])]
            x, y, yaw_index = x[keep], y[keep], yaw_index[keep]
        score = self._score(layers[-1], x, y, self.yaws[yaw_index], previous)
        best = int(np.argmax(score))
        return Candidate(float(x[best]), float(y[best]), float(self.yaws[yaw_index[best]]), float(score[best]))

    # --- sweeps --------------------------------------------------------------------------------
    def surface_pose(self, x: float, y: float, yaw: float, voxel_map: VoxelMap, tilt: float = 0.0):
        z = voxel_map.top_z if self.skin_height is None else self.skin_height
        return upright_probe_pose(x, y, z, yaw, tilt)

    def visible_voxels(self, voxel_map: VoxelMap, probe_pose: np.ndarray) -> np.ndarray:
        """Flat indices of the voxels an image at this pose would observe (up to obstacles)."""
        half_voxel = 0.5 * voxel_map.voxel_size     # samples at half a voxel hit every voxel crossed
        offsets = self._offsets(half_voxel)
        depths = np.arange(0.0, self.geometry.depth, half_voxel)
        rotation, origin = probe_pose[:3, :3], probe_pose[:3, 3]
        points = (origin + offsets[:, None, None] * rotation[:, 0]
                  - depths[None, :, None] * rotation[:, 2])
        flat, inside = voxel_map.index_of(points)
        obstacle = inside & (voxel_map.state.reshape(-1)[flat] == voxel_state.OBSTACLE)
        return np.unique(flat[inside & ~blocked_after_obstacle(obstacle)])

    def step_gains(self, voxel_map: VoxelMap, poses: np.ndarray, anchor_index: int) -> np.ndarray:
        """New-voxel gain of each pose of a sweep, counting every voxel once, from the anchor outward."""
        weights = self.voxel_weights(voxel_map).reshape(-1)
        seen = np.zeros(voxel_map.size, dtype=bool)
        order = sorted(range(len(poses)), key=lambda i: (abs(i - anchor_index), i))
        gains = np.zeros(len(poses))
        for i in order:
            flat = self.visible_voxels(voxel_map, poses[i])
            new = flat[~seen[flat]]
            seen[new] = True
            gains[i] = weights[new].sum()
        return gains

    def sweep(self, voxel_map: VoxelMap, anchor: Candidate, kind: PathKind) -> tuple[np.ndarray, float]:
        """Poses of a trimmed linear or fan sweep around the anchor, and their total gain."""
        cfg = self.config
        steps = np.arange(-cfg.sweep_steps, cfg.sweep_steps + 1)
        if kind == PathKind.LINEAR:
            elevation = np.array([-math.sin(anchor.yaw), math.cos(anchor.yaw)])
            xy = np.array([anchor.x, anchor.y]) + steps[:, None] * voxel_map.voxel_size * elevation
            keep = self._in_workspace(xy[:, 0], xy[:, 1])
            poses = [self.surface_pose(px, py, anchor.yaw, voxel_map) for px, py in xy[keep]]
        else:
            tilts = steps * cfg.fan_step
            keep = np.abs(tilts) <= cfg.max_tilt + 1e-9
            poses = [self.surface_pose(anchor.x, anchor.y, anchor.yaw, voxel_map, t) for t in tilts[keep]]
        poses = np.asarray(poses)
        anchor_index = int(np.flatnonzero(steps[keep] == 0)[0])
        gains = self.step_gains(voxel_map, poses, anchor_index)
        useful = np.flatnonzero(gains > 0.0)
        if useful.size == 0:
            return poses[anchor_index:anchor_index + 1], 0.0
        first, last = min(useful[0], anchor_index), max(useful[-1], anchor_index)
        return poses[first:last + 1], float(gains.sum())

    def next_path(self, voxel_map: VoxelMap, path_id: int, previous: np.ndarray | None = None,
                  multi_resolution: bool = True) -> ScanPath | None:
        """The next sweep to suggest, or None when no sweep gains at least min_gain voxels."""
        best = self.best_candidate(voxel_map, previous, multi_resolution)
        options = {kind: self.sweep(voxel_map, best, kind) for kind in (PathKind.LINEAR, PathKind.FAN)}
        kind = max(options, key=lambda k: options[k][1])
        poses, gain = options[kind]
        if gain < self.config.min_gain:
            return None
        return ScanPath(id=path_id, kind=kind, poses=poses,
                        anchor=self.surface_pose(best.x, best.y, best.yaw, voxel_map),
                        expected_gain=gain, description=describe(kind, poses))

    def initial_scan(self, voxel_map: VoxelMap, path_id: int = 0) -> ScanPath:
        """Parallel linear sweeps along map y that together cover the region of interest."""
        cfg = self.config
        cx, cy = cfg.workspace_center
        half = cfg.workspace_size / 2.0
        roi_half_x = voxel_map.shape[0] * voxel_map.voxel_size / 2.0
        lane = self.geometry.width * (1.0 - cfg.initial_overlap)
        lanes = max(1, math.ceil(2.0 * roi_half_x / lane))
        xs = cx + (np.arange(lanes) - (lanes - 1) / 2.0) * lane
        xs = np.clip(xs, cx - half, cx + half)
        ys = np.arange(cy - half, cy + half + 1e-9, voxel_map.voxel_size)
        poses = []
        for lane_index, x in enumerate(xs):
            for y in (ys if lane_index % 2 == 0 else ys[::-1]):
                poses.append(self.surface_pose(float(x), float(y), 0.0, voxel_map))
        poses = np.asarray(poses)
        return ScanPath(id=path_id, kind=PathKind.INITIAL, poses=poses, anchor=poses[0],
                        expected_gain=float(voxel_map.size),
                        description=f"initial scan: {lanes} linear sweeps of "
                                    f"{cfg.workspace_size * 1000:.0f} mm along +y/−y")


def describe(kind: PathKind, poses: np.ndarray) -> str:
    """The next action in the operator's words."""
    if kind == PathKind.FAN:
        tilts = [math.degrees(tilt_angle(p)) for p in (poses[0], poses[-1])]
        return f"fan sweep: tilt from {tilts[0]:+.0f}° to {tilts[1]:+.0f}° about the contact line"
    if kind == PathKind.LINEAR:
        delta = poses[-1][:3, 3] - poses[0][:3, 3]
        axis = "x" if abs(delta[0]) >= abs(delta[1]) else "y"
        sign = "+" if delta[0 if axis == "x" else 1] >= 0 else "−"
        return f"linear sweep: {np.linalg.norm(delta) * 1000:.0f} mm along {sign}{axis}"
    if kind == PathKind.REFINE:
        return "refine: hold the probe along the blurred surface's normal"
    return "initial scan"


def tilt_angle(probe_pose: np.ndarray) -> float:
    """Tilt of the probe about its contact line (its x axis), 0 when upright."""
    x_axis, z_axis = probe_pose[:3, 0], probe_pose[:3, 2]
    elevation = np.array([-x_axis[1], x_axis[0], 0.0])
    return math.atan2(-float(z_axis @ elevation), float(z_axis[2]))
