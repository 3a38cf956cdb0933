"""Which voxels an admissible probe pose could show, given where the obstacles are (ROS-free).

The admissible poses are the planner's candidate space: the probe face centre anywhere in the
workspace square on the skin, the planner's yaws, tilts about the contact line in fan steps up to
the maximum tilt. Each image is seen as ``simulation.bmode.visible_mask`` sees it: a beam reaches
every voxel up to and including its first obstacle sample, to the image depth. The evaluation
marks this set on the phantom's true obstacles (its reachable set); the session marks it on the
obstacles found so far (what may still be learnt, ``achievable``).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np

from . import voxel_state
from .geometry import ImageGeometry, rot_x, rot_z
from .planner import PlannerConfig
from .voxel_map import VoxelMap


@dataclass(frozen=True)
class AdmissiblePoses:
    """The probe poses a strategy may ask for: the planner's candidate space."""

    workspace_center: tuple = (0.0, 0.0)   # m
    workspace_size: float = 0.1            # m, side of the square the face centre stays in
    yaws: tuple = ()                       # rad, in-plane rotations about map z
    tilts: tuple = (0.0,)                  # rad, about the probe's contact line (its x axis)

    @classmethod
    def from_planner(cls, config: PlannerConfig) -> "AdmissiblePoses":
        """Yaws as ``Planner.yaws``; tilts as the steps of a fan sweep (``Planner.sweep``)."""
        yaws = np.arange(0.0, math.pi - 1e-9, config.yaw_step)
        steps = np.arange(-config.sweep_steps, config.sweep_steps + 1) * config.fan_step
        tilts = steps[np.abs(steps) <= config.max_tilt + 1e-9]
        return cls(tuple(map(float, config.workspace_center)), float(config.workspace_size),
                   tuple(map(float, yaws)), tuple(map(float, tilts)))

    @classmethod
    def sparse(cls, config: PlannerConfig, yaw_step: float = math.radians(30.0),
               tilt_step: float = math.radians(15.0)) -> "AdmissiblePoses":
        """Every few of the planner's yaws and fan tilts (upright and the extreme tilts kept when
        they are multiples of ``tilt_step``): for an estimate that runs before every plan. With the
        defaults, 54 of 750 directions mark within 1.8 % of all of them on the three phantoms at 1 mm
        (docs/planner.md, "Operator time")."""
        full = cls.from_planner(config)
        yaw_every = max(1, round(yaw_step / config.yaw_step))
        tilt_every = max(1, round(tilt_step / config.fan_step))
        tilts = tuple(t for t in full.tilts if round(t / config.fan_step) % tilt_every == 0)
        return dataclasses.replace(full, yaws=full.yaws[::yaw_every], tilts=tilts)

    def validate(self) -> None:
        if self.workspace_size <= 0.0:
            raise ValueError(f"workspace_size={self.workspace_size} must be > 0 m")
        if not self.yaws or not self.tilts:
            raise ValueError("yaws and tilts need at least one angle each")
        if max(abs(t) for t in self.tilts) >= math.pi / 2:
            raise ValueError("tilts must stay within (−π/2, π/2) rad: a probe tilted further leaves the skin")


def _chords(poses: AdmissiblePoses, yaw: float, offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For face centres c = centre + a·(cos, sin) + h·(−sin, cos) (h = ``offsets``), the range
    [lo, hi] of a that keeps c inside the workspace square (lo > hi: none)."""
    half = poses.workspace_size / 2.0
    lo = np.full(offsets.shape, -np.inf)
    hi = np.full(offsets.shape, np.inf)
    # x − cx = a·cos − h·sin, y − cy = a·sin + h·cos; each must stay within ±half.
    for along, across in ((math.cos(yaw), -math.sin(yaw)), (math.sin(yaw), math.cos(yaw))):
        if abs(along) < 1e-12:
            outside = np.abs(offsets * across) > half + 1e-12
            lo[outside], hi[outside] = np.inf, -np.inf
            continue
        ends = np.stack([(-half - offsets * across) / along, (half - offsets * across) / along])
        lo = np.maximum(lo, ends.min(axis=0))
        hi = np.minimum(hi, ends.max(axis=0))
    return lo, hi


@numba.njit(cache=True, nogil=True)
def _mark_planes(obstacle, grid_origin, inv_cell, base, along, beam, offsets, lo, hi, step, samples,
                 map_origin, inv_voxel, seen):
    """Mark every voxel a beam of the image planes reaches. Plane k holds the elements
    base + offsets[k]·across + s·along for s in [lo[k], hi[k]] (every ``step``); each beam takes
    ``samples`` samples ``step`` apart along ``beam`` and stops after its first obstacle sample."""
    gx, gy, gz = obstacle.shape
    nx, ny, nz = seen.shape
    bottom = map_origin[2]
    for k in range(offsets.size):
        count = int(math.floor((hi[k] - lo[k]) / step + 1e-9)) + 1
        for e in range(count):
            s = lo[k] + e * step
            px = base[k, 0] + s * along[0]
            py = base[k, 1] + s * along[1]
            pz = base[k, 2] + s * along[2]
            for r in range(samples):
                x = px + r * step * beam[0]
                y = py + r * step * beam[1]
                z = pz + r * step * beam[2]
                if z < bottom:
                    break                      # beams only go down: nothing more in the map
                cx = min(max(int(math.floor((x - grid_origin[0]) * inv_cell)), 0), gx - 1)
                cy = min(max(int(math.floor((y - grid_origin[1]) * inv_cell)), 0), gy - 1)
                cz = min(max(int(math.floor((z - grid_origin[2]) * inv_cell)), 0), gz - 1)
                ix = int(math.floor((x - map_origin[0]) * inv_voxel))
                iy = int(math.floor((y - map_origin[1]) * inv_voxel))
                iz = int(math.floor((z - map_origin[2]) * inv_voxel))
                if 0 <= ix < nx and 0 <= iy < ny and 0 <= iz < nz:
                    seen[ix, iy, iz] = True
                if obstacle[cx, cy, cz]:
                    break


class _Grid(NamedTuple):
    """Where ``seen_from_admissible`` marks: a VoxelMap, or this coarser copy of its grid."""

    shape: tuple
    origin: np.ndarray
    voxel_size: float


def seen_from_admissible(obstacle: np.ndarray, grid_origin: np.ndarray, cell: float, voxel_map: VoxelMap | _Grid,
                         geometry: ImageGeometry, poses: AdmissiblePoses, skin_z: float) -> np.ndarray:
    """Voxels of ``voxel_map``'s grid seen from at least one admissible pose (bool, map shape),
    with ``obstacle`` (bool grid of ``cell``, corner at ``grid_origin``) stopping the beams.

    Linear probes only (every beam runs straight down the probe). For each yaw and tilt the image
    planes of all face centres in the workspace are swept half a voxel apart across the elevation;
    the planes of centres along one line of the image form one long plane, sampled half a voxel
    apart along it and along the beams, as ``visible_mask`` samples a single image.
    """
    if geometry.kind != "linear":
        raise ValueError(f"reachable voxels: image kind {geometry.kind!r} is not supported (linear only)")
    poses.validate()
    step = voxel_map.voxel_size / 2.0
    samples = int(math.floor(geometry.depth / step + 1e-9)) + 1
    half_width = geometry.width / 2.0
    seen = np.zeros(voxel_map.shape, dtype=np.bool_)
    centre = np.array([poses.workspace_center[0], poses.workspace_center[1], skin_z])
    obstacle = np.ascontiguousarray(obstacle, dtype=np.bool_)
    grid_origin = np.asarray(grid_origin, dtype=float)
    for yaw in poses.yaws:
        along = rot_z(yaw)[:, 0]
        across = rot_z(yaw)[:, 1]
        reach = poses.workspace_size / 2.0 * (abs(math.sin(yaw)) + abs(math.cos(yaw)))
        offsets = np.arange(-reach, reach + 1e-12, step)
        lo, hi = _chords(poses, yaw, offsets)
        keep = lo <= hi
        offsets, lo, hi = offsets[keep], lo[keep] - half_width, hi[keep] + half_width
        base = np.ascontiguousarray(centre + offsets[:, None] * across)
        for tilt in poses.tilts:
            beam = (rot_z(yaw) @ rot_x(tilt))[:, 2] * -1.0
            _mark_planes(obstacle, grid_origin, 1.0 / cell, base, along, beam, offsets, lo, hi, step,
                         samples, voxel_map.origin, 1.0 / voxel_map.voxel_size, seen)
    return seen


def achievable(voxel_map: VoxelMap, geometry: ImageGeometry, poses: AdmissiblePoses, skin_z: float,
               cell: float) -> np.ndarray:
    """Voxels some admissible pose could still show, with the obstacles found so far stopping the
    beams (bool, map shape). Marked on the map pooled to ``cell`` (a block is an obstacle when any
    of its voxels is: shadows come out wider, the estimate low), then spread back to the map's
    voxels; it costs (voxel/cell)³ of the full-resolution marking."""
    factor = max(1, int(round(cell / voxel_map.voxel_size)))
    obstacle = voxel_map.state == voxel_state.OBSTACLE
    padded = np.pad(obstacle, [(0, -n % factor) for n in obstacle.shape])
    blocks = tuple(n // factor for n in padded.shape)
    pooled = padded.reshape(blocks[0], factor, blocks[1], factor, blocks[2], factor).any(axis=(1, 3, 5))
    grid = _Grid(blocks, voxel_map.origin, voxel_map.voxel_size * factor)
    seen = seen_from_admissible(pooled, voxel_map.origin, grid.voxel_size, grid, geometry, poses, skin_z)
    full = np.repeat(np.repeat(np.repeat(seen, factor, 0), factor, 1), factor, 2)
    return full[:obstacle.shape[0], :obstacle.shape[1], :obstacle.shape[2]]
