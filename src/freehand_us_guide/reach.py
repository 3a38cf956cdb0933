"""Which voxels an admissible probe pose could show, given where the obstacles are (ROS-free).

The admissible poses are the planner's candidate space: the probe face centre anywhere in the
workspace square on the skin, the planner's yaws, tilts about the contact line in fan steps up to
the maximum tilt (on a curved skin: about the local normal, as ``Planner.surface_poses`` places
them). Each image is seen as ``simulation.bmode.visible_mask`` sees it: a beam reaches every
voxel up to and including its first obstacle sample, to the image depth; on a curved skin only
from elements within the coupling gap of the skin, and nothing above the skin. The evaluation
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
from .planner import PlannerConfig, Surface, normal_frames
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


@numba.njit(cache=True, nogil=True, inline="always")
def _mark_sample(obstacle, grid_origin, inv_cell, map_origin, inv_voxel, seen, x, y, z, visible):
    """Mark the voxel holding beam sample (x, y, z) seen (when ``visible``); True when the
    obstacle grid stops the beam there."""
    gx, gy, gz = obstacle.shape
    nx, ny, nz = seen.shape
    cx = min(max(int(math.floor((x - grid_origin[0]) * inv_cell)), 0), gx - 1)
    cy = min(max(int(math.floor((y - grid_origin[1]) * inv_cell)), 0), gy - 1)
    cz = min(max(int(math.floor((z - grid_origin[2]) * inv_cell)), 0), gz - 1)
    ix = int(math.floor((x - map_origin[0]) * inv_voxel))
    iy = int(math.floor((y - map_origin[1]) * inv_voxel))
    iz = int(math.floor((z - map_origin[2]) * inv_voxel))
    if visible and 0 <= ix < nx and 0 <= iy < ny and 0 <= iz < nz:
        seen[ix, iy, iz] = True
    return obstacle[cx, cy, cz]


@numba.njit(cache=True, nogil=True)
def _mark_planes(obstacle, grid_origin, inv_cell, base, along, beam, offsets, lo, hi, step, samples,
                 map_origin, inv_voxel, seen):
    """Mark every voxel a beam of the image planes reaches. Plane k holds the elements
    base + offsets[k]·across + s·along for s in [lo[k], hi[k]] (every ``step``); each beam takes
    ``samples`` samples ``step`` apart along ``beam`` and stops after its first obstacle sample."""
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
                if _mark_sample(obstacle, grid_origin, inv_cell, map_origin, inv_voxel, seen, x, y, z, True):
                    break


@numba.njit(cache=True, nogil=True)
def _skin_height(heights, origin, inv_spacing, x, y):
    """``planner.Surface.height`` of a grid of at least 2 × 2 nodes, at one point."""
    nx, ny = heights.shape
    fx = min(max((x - origin[0]) * inv_spacing, 0.0), nx - 1.0)
    fy = min(max((y - origin[1]) * inv_spacing, 0.0), ny - 1.0)
    i, j = min(int(fx), nx - 2), min(int(fy), ny - 2)
    wx, wy = fx - i, fy - j
    return ((1 - wx) * (1 - wy) * heights[i, j] + wx * (1 - wy) * heights[i + 1, j]
            + (1 - wx) * wy * heights[i, j + 1] + wx * wy * heights[i + 1, j + 1])


@numba.njit(cache=True, nogil=True)
def _mark_poses(obstacle, grid_origin, inv_cell, centres, along, beam, offsets, step, samples, heights,
                skin_origin, inv_spacing, coupling_gap, map_origin, inv_voxel, seen):
    """Mark every voxel a beam of the images at face centres ``centres`` reaches (array along
    ``along``, beams along ``beam``, one row per centre): elements at ``offsets`` along the
    array that are within ``coupling_gap`` of the skin; samples ``step`` apart, none above the
    skin marked, each beam stopping after its first obstacle sample or where it leaves the body
    (air beyond a skin that falls away, as beside an arm, sends nothing back)."""
    bottom = map_origin[2]
    for p in range(centres.shape[0]):
        for e in range(offsets.size):
            px = centres[p, 0] + offsets[e] * along[p, 0]
            py = centres[p, 1] + offsets[e] * along[p, 1]
            pz = centres[p, 2] + offsets[e] * along[p, 2]
            if pz - _skin_height(heights, skin_origin, inv_spacing, px, py) > coupling_gap:
                continue
            entered = False
            for r in range(samples):
                x = px + r * step * beam[p, 0]
                y = py + r * step * beam[p, 1]
                z = pz + r * step * beam[p, 2]
                if z < bottom:
                    break
                below_skin = z <= _skin_height(heights, skin_origin, inv_spacing, x, y)
                if below_skin:
                    entered = True
                elif entered:
                    break
                if _mark_sample(obstacle, grid_origin, inv_cell, map_origin, inv_voxel, seen, x, y, z, below_skin):
                    break


class _Grid(NamedTuple):
    """Where ``seen_from_admissible`` marks: a VoxelMap, or this coarser copy of its grid."""

    shape: tuple
    origin: np.ndarray
    voxel_size: float


def seen_from_admissible(obstacle: np.ndarray, grid_origin: np.ndarray, cell: float, voxel_map: VoxelMap | _Grid,
                         geometry: ImageGeometry, poses: AdmissiblePoses, skin: float | Surface,
                         coupling_gap: float = 1.0e-3) -> np.ndarray:
    """Voxels of ``voxel_map``'s grid seen from at least one admissible pose (bool, map shape),
    with ``obstacle`` (bool grid of ``cell``, corner at ``grid_origin``) stopping the beams;
    ``skin`` a flat skin's height or a Surface.

    Linear probes only (every beam runs straight down the probe). On a flat skin, for each yaw
    and tilt the image planes of all face centres in the workspace are swept half a voxel apart
    across the elevation; the planes of centres along one line of the image form one long plane,
    sampled half a voxel apart along it and along the beams, as ``visible_mask`` samples a single
    image. On a curved skin every pose is its own plane: face centres a voxel apart on the skin,
    elements and samples half a voxel apart, elements more than ``coupling_gap`` above the skin
    left out.
    """
    if geometry.kind != "linear":
        raise ValueError(f"reachable voxels: image kind {geometry.kind!r} is not supported (linear only)")
    poses.validate()
    obstacle = np.ascontiguousarray(obstacle, dtype=np.bool_)
    grid_origin = np.asarray(grid_origin, dtype=float)
    if isinstance(skin, Surface) and not skin.is_flat:
        return _seen_on_curved_skin(obstacle, grid_origin, cell, voxel_map, geometry, poses, skin, coupling_gap)
    skin_z = float(skin.heights[0, 0]) if isinstance(skin, Surface) else float(skin)
    step = voxel_map.voxel_size / 2.0
    samples = int(math.floor(geometry.depth / step + 1e-9)) + 1
    half_width = geometry.width / 2.0
    seen = np.zeros(voxel_map.shape, dtype=np.bool_)
    centre = np.array([poses.workspace_center[0], poses.workspace_center[1], skin_z])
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


def _seen_on_curved_skin(obstacle: np.ndarray, grid_origin: np.ndarray, cell: float, voxel_map: VoxelMap | _Grid,
                         geometry: ImageGeometry, poses: AdmissiblePoses, skin: Surface,
                         coupling_gap: float) -> np.ndarray:
    """``seen_from_admissible`` on a curved skin: one image plane per pose."""
    step = voxel_map.voxel_size / 2.0
    samples = int(math.floor(geometry.depth / step + 1e-9)) + 1
    count = int(math.floor(poses.workspace_size / voxel_map.voxel_size + 1e-9)) + 1
    ticks = (np.arange(count) - (count - 1) / 2.0) * voxel_map.voxel_size      # centred in the square
    x, y = (a.ravel() for a in np.meshgrid(poses.workspace_center[0] + ticks, poses.workspace_center[1] + ticks,
                                           indexing="ij"))
    centres = np.ascontiguousarray(np.column_stack([x, y, skin.height(x, y)]))
    frames = normal_frames(skin.normal(x, y))
    offsets = np.arange(-geometry.width / 2.0, geometry.width / 2.0 + 1e-12, step)
    seen = np.zeros(voxel_map.shape, dtype=np.bool_)
    heights = np.ascontiguousarray(skin.heights)
    if min(heights.shape) < 2:
        heights = np.ascontiguousarray(np.broadcast_to(skin.heights, (max(2, heights.shape[0]),
                                                                      max(2, heights.shape[1]))))
    for yaw in poses.yaws:
        for tilt in poses.tilts:
            rotation = frames @ (rot_z(yaw) @ rot_x(tilt))
            _mark_poses(obstacle, grid_origin, 1.0 / cell, centres, np.ascontiguousarray(rotation[:, :, 0]),
                        np.ascontiguousarray(-rotation[:, :, 2]), offsets, step, samples, heights,
                        np.asarray(skin.origin, dtype=float), 1.0 / skin.spacing, coupling_gap,
                        voxel_map.origin, 1.0 / voxel_map.voxel_size, seen)
    return seen


def achievable(voxel_map: VoxelMap, geometry: ImageGeometry, poses: AdmissiblePoses, skin: float | Surface,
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
    seen = seen_from_admissible(pooled, voxel_map.origin, grid.voxel_size, grid, geometry, poses, skin)
    full = np.repeat(np.repeat(np.repeat(seen, factor, 0), factor, 1), factor, 2)
    return full[:obstacle.shape[0], :obstacle.shape[1], :obstacle.shape[2]]
