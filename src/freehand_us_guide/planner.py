"""Next-best-scan planner (thesis Chapter 4): candidate poses on the skin, scored by marching
image columns through the voxel map, searched coarse to fine, then grown into the better of a
linear and a fan sweep.

Upright candidates (thesis §4.3.1: θ = φ = 0) see vertical voxel columns: one pass over the map
gives each column's eq. 3.1 gain, a candidate's score is the sum of the column gains under its
image line, and the coarse layers of Algorithm 3 hold the best of the fine columns they cover,
so a coarse score bounds the fine scores it stands for and that search is exact.

Tilted candidates (issue 18: the fan's tilts about the contact line) see parallel beams, every
beam of a direction the same voxel template shifted to its start column. They are searched on
the map pooled to 2×, 4×, 8× the voxel length (Algorithm 3 as the thesis has it: the best n_i
kept per layer), the survivors marched through the full-resolution map. Sweeps grow from the
chosen pose, tilted or not. See docs/planner.md.
"""
from __future__ import annotations

import functools
import math
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numba
import numpy as np

from . import voxel_state
from .geometry import ImageGeometry
from .operator_time import OperatorTimeConfig, path_duration
from .scan_path import PathKind, ScanPath
from .scoring import STATE_COUNT, beam_gain, beam_template, cell_weights, column_gains, weight_table
from .validation import check_range
from .voxel_map import VoxelMap

_OBSTACLE = int(voxel_state.OBSTACLE)


@dataclass(frozen=True)
class PlannerConfig:
    workspace_center: tuple[float, float] = (0.0, 0.0)   # m, centre of the square the probe may touch
    workspace_size: float = 0.1            # m, side of that square (thesis §5.1.3)
    yaw_step: float = math.radians(6.0)    # candidate in-plane rotations over [0, π)
    layers: tuple[int, ...] = (4, 2, 1)    # voxel length factors, coarsest first (Algorithm 3)
    keep: tuple[int, ...] = (256, 128)     # cells kept after each coarser layer (n_i), at most
    unknown_score: float = 1.0             # eq. 3.1
    priority_score: float = 2.0            # an unknown voxel inside a priority region
    obstacle_score: float = -100.0         # eq. 3.1: a column that meets an obstacle
    continuity_weight: float = 200.0       # score lost per metre away from the previous anchor
    sweep_steps: int = 15                  # steps each way (thesis §5.1.3)
    linear_reach: float = 0.05             # m a linear sweep may run each way (in voxel steps, at least sweep_steps)
    fan_step: float = math.radians(5.0)
    max_tilt: float = math.radians(60.0)   # beams stay within 30°..150° of the skin (thesis §3.2)
    min_gain: float = 10.0                 # voxels; below this the search ends (thesis §3.3)
    initial_overlap: float = 0.1           # fraction of image width shared by initial sweeps
    tilted: bool = True                    # candidates tilted by fan steps up to max_tilt too
    tilt_coarsest: float = 0.01            # m, longest voxel of the tilted search's pooled maps
    tilt_keep: tuple[int, int] = (1024, 384)       # tilted candidates kept after the coarsest grid and the next
    priority_margin: float = 0.003         # m: unknown voxels this near a found inclusion are priority
    coupling_gap: float = 0.001            # m: on a curved skin an element further above it images nothing

    def validate(self) -> None:
        check_range("planner/workspace_size", self.workspace_size, 1e-3, 1.0)
        check_range("planner/yaw_step", self.yaw_step, math.radians(0.5), math.radians(90.0))
        if not self.layers or self.layers[-1] != 1 or any(
                a <= b or a % b for a, b in zip(self.layers, self.layers[1:])):
            raise ValueError(f"parameter 'planner/layers' = {self.layers} must decrease strictly, each factor a "
                             "multiple of the next, and end with 1")
        if len(self.keep) != len(self.layers) - 1 or min(self.keep, default=1) < 1:
            raise ValueError(f"parameter 'planner/keep' = {self.keep} needs {len(self.layers) - 1} values >= 1")
        check_range("planner/unknown_score", self.unknown_score, 0.0, 1e6)
        check_range("planner/priority_score", self.priority_score, 0.0, 1e6)
        check_range("planner/obstacle_score", self.obstacle_score, -1e6, 0.0)
        check_range("planner/continuity_weight", self.continuity_weight, 0.0, 1e6)
        check_range("planner/sweep_steps", self.sweep_steps, 1, 100)
        check_range("planner/linear_reach", self.linear_reach, 0.0, 1.0)
        check_range("planner/fan_step", self.fan_step, math.radians(0.5), math.radians(30.0))
        check_range("planner/max_tilt", self.max_tilt, 0.0, math.radians(80.0))
        check_range("planner/min_gain", self.min_gain, 0.0, 1e9)
        check_range("planner/initial_overlap", self.initial_overlap, 0.0, 0.9)
        check_range("planner/tilt_coarsest", self.tilt_coarsest, 0.0, 0.1)
        if len(self.tilt_keep) != 2 or min(self.tilt_keep) < 1:
            raise ValueError(f"parameter 'planner/tilt_keep' = {self.tilt_keep} needs 2 values >= 1")
        check_range("planner/priority_margin", self.priority_margin, 0.0, 0.05)
        check_range("planner/coupling_gap", self.coupling_gap, 0.0, 0.01)


class Surface:
    """The skin z = f(x, y) in map that candidate poses touch (thesis §4.3.1).

    ``heights[i, j]`` is the skin height at x = origin[0] + i·spacing, y = origin[1] + j·spacing;
    heights between nodes are bilinear, beyond the grid the nearest edge holds. A 1×1 grid is a
    flat skin. Voxels whose centre lies above the skin are air: never worth scanning.
    """

    def __init__(self, heights, origin: tuple = (0.0, 0.0), spacing: float = 1.0):
        self.heights = np.atleast_2d(np.asarray(heights, dtype=float))
        self.origin = (float(origin[0]), float(origin[1]))
        self.spacing = float(spacing)
        if self.heights.ndim != 2 or not np.isfinite(self.heights).all():
            raise ValueError("parameter 'surface/heights' must be a finite 2D grid of heights (m)")
        check_range("surface/spacing", self.spacing, 1e-5, 10.0)

    @classmethod
    def flat(cls, height: float) -> "Surface":
        return cls([[height]])

    def height(self, x, y) -> np.ndarray:
        """Skin height at map (x, y), metres."""
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        if self.is_flat:
            return np.full(np.broadcast(x, y).shape, self.heights[0, 0])
        return self._bilinear(self.heights, x, y)

    @property
    def is_flat(self) -> bool:
        return self.heights.size == 1

    @property
    def top(self) -> float:
        """The highest skin point, metres."""
        return float(self.heights.max())

    def _bilinear(self, values: np.ndarray, x, y) -> np.ndarray:
        """``values`` (one per node) interpolated at map (x, y), the nearest edge beyond the grid."""
        nx, ny = values.shape
        fx = np.clip((x - self.origin[0]) / self.spacing, 0.0, nx - 1.0)
        fy = np.clip((y - self.origin[1]) / self.spacing, 0.0, ny - 1.0)
        i = np.minimum(fx.astype(np.int64), max(nx - 2, 0))
        j = np.minimum(fy.astype(np.int64), max(ny - 2, 0))
        i1, j1 = np.minimum(i + 1, nx - 1), np.minimum(j + 1, ny - 1)
        wx, wy = fx - i, fy - j
        h = values
        return ((1 - wx) * (1 - wy) * h[i, j] + wx * (1 - wy) * h[i1, j]
                + (1 - wx) * wy * h[i, j1] + wx * wy * h[i1, j1])

    def normal(self, x, y) -> np.ndarray:
        """Upward unit normal (..., 3) at map (x, y). The slopes are central differences at the
        nodes, interpolated bilinearly: the slope of the bilinear heights jumps at every node (on
        a 40 mm cylinder sampled every 2 mm, by 2.9°), these change smoothly."""
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        normals = np.zeros(x.shape + (3,))
        normals[..., 2] = 1.0
        if self.is_flat:
            return normals
        gx, gy = (np.gradient(self.heights, self.spacing, axis=a) if self.heights.shape[a] > 1
                  else np.zeros_like(self.heights) for a in (0, 1))
        normals[..., 0] = -self._bilinear(gx, x, y)
        normals[..., 1] = -self._bilinear(gy, x, y)
        return normals / np.linalg.norm(normals, axis=-1, keepdims=True)

    def tissue_top(self, voxel_map: VoxelMap) -> np.ndarray:
        """Per voxel column (nx, ny): the highest layer iz whose centre is not above the skin
        at the column centre (−1: the whole column is air)."""
        cx, cy, _ = voxel_map.axis_centers()
        skin = self.height(cx[:, None], cy[None, :])
        top = np.floor((skin - voxel_map.origin[2]) / voxel_map.voxel_size - 0.5 + 1e-9).astype(np.int64)
        return np.clip(top, -1, voxel_map.shape[2] - 1)

    def above(self, voxel_map: VoxelMap) -> np.ndarray:
        """Voxels of the map above the skin (bool, map shape)."""
        return np.arange(voxel_map.shape[2])[None, None, :] > self.tissue_top(voxel_map)[:, :, None]


@dataclass(frozen=True)
class Candidate:
    x: float
    y: float
    yaw: float
    score: float
    tilt: float = 0.0           # about the contact line, a fan step (0: upright)


class _Layer:
    """The column gains seen at ``factor`` times the voxel length (a layer of Algorithm 3).

    Entry [p, q] is the best gain of the factor×factor fine columns [p, p + factor) ×
    [q, q + factor), so a line sampled on it bounds the score of every candidate in the cell of
    factor×factor candidate columns it starts from (factor 1: the fine gains themselves).
    Stored with a margin of zeros (columns beyond the map) of ``pad`` on every side.
    """

    def __init__(self, fine_gain: np.ndarray, factor: int, pad: int):
        values = np.pad(fine_gain, pad)
        for _ in range(2):                   # along axis 0, then (transposed) along axis 1
            window = values.copy()
            for shift in range(1, factor):
                np.maximum(window[:-shift], values[shift:], out=window[:-shift])
            values = window.T
        self.factor = factor
        self.pad = pad
        self.padded = np.ascontiguousarray(values)

    @property
    def gain(self) -> np.ndarray:
        """(nx, ny) per map column."""
        return self.padded[self.pad:-self.pad, self.pad:-self.pad]

    def line_sums(self, i: np.ndarray, j: np.ndarray, yaw_index: np.ndarray, lines: np.ndarray) -> np.ndarray:
        """Sum over each candidate's image line: the columns (i, j) + lines[yaw_index]."""
        out = np.empty(len(i))
        _line_sums(self.padded, self.pad, i, j, yaw_index, lines, out)
        return out


class _Grid:
    """The map as tilted beams are marched through it at ``factor`` times the voxel length: a
    uint8 code per voxel whose weight is ``table[code]`` (eq. 3.1, air 0, negative: an obstacle),
    each column's top tissue layer, and the penalty of a beam that meets an obstacle (a pooled
    beam stands for ``factor`` fine ones).

    At factor 1 the code is state + STATE_COUNT · priority, so the grid costs one add and its
    scores are exact. A pooled voxel weighs (sum of its fine weights) / factor, what one fine
    beam collects crossing it if the weight is spread evenly. It is an obstacle when every one
    of its fine columns holds an obstacle voxel: a sheet stops the beams that cross it, a rim
    lets them pass into the shadow beyond, as the best tilted views do. On the coarsest grid,
    whose voxels are as large as the obstacles (8–10 mm), no rule serves both (see
    Planner._best_tilted), so it comes twice: with obstacles and without. Layers are pooled
    from the top of the map down, so the skin layer stays whole.
    """

    def __init__(self, codes: np.ndarray, table: np.ndarray, top: np.ndarray, factor: int,
                 obstacle_score: float):
        self.codes, self.table, self.top = codes, table, top
        self.factor = factor
        self.obstacle_score = obstacle_score * factor

    @classmethod
    def pooled(cls, sums: np.ndarray, covered: np.ndarray, top: np.ndarray, factor: int, heaviest: float,
               obstacle_score: float, blocking: bool) -> "_Grid":
        """From block sums of fine weights and the count of fine columns holding an obstacle
        (obstacles ignored unless ``blocking``); ``heaviest`` is the most a fine voxel weighs.
        Weights go in 254 steps of their square root, so that a pooled voxel holding a single
        unknown voxel of 512 still weighs something (the first step is 1/64 516 of the most)."""
        most = max(heaviest, 1e-9) * factor * factor
        codes = np.rint(np.sqrt(sums * np.float32(1.0 / (factor * most))) * np.float32(254.0)).astype(np.uint8)
        if blocking:
            codes[covered >= factor * factor] = 255
        table = np.concatenate([most * (np.arange(255) / 254.0) ** 2, [-1.0]])
        return cls(codes, table, top, factor, obstacle_score)


def _halve(values: np.ndarray, axis: int) -> np.ndarray:
    """Sums of neighbouring pairs along ``axis``; x and y pair from their start, z (axis 2) from
    the top, an odd leftover pairing with zero."""
    if values.shape[axis] % 2:
        pad = [(0, 0)] * values.ndim
        pad[axis] = (1, 0) if axis == 2 else (0, 1)
        values = np.pad(values, pad)
    index = [slice(None)] * values.ndim
    index[axis] = slice(0, None, 2)
    even = values[tuple(index)]
    index[axis] = slice(1, None, 2)
    return even + values[tuple(index)]


def _pooled_top(top: np.ndarray, layers: int, factor: int) -> np.ndarray:
    """The top tissue layer of each block of factor × factor columns in pooled layers (the map's
    ``layers`` pooled from the top), −1 where all of them are air."""
    pooled = np.where(top >= 0, (top + (-layers % factor)) // factor, -1)
    pooled = np.pad(pooled, [(0, -n % factor) for n in top.shape], constant_values=-1)
    return pooled.reshape(pooled.shape[0] // factor, factor, -1, factor).max(axis=(1, 3))


class _MapView:
    """What one decision needs from the map, each part computed once: the column pass (for
    upright candidates and linear sweeps), the skin and weights for 3D marching (fan sweeps) and
    the grids of the tilted search."""

    def __init__(self, planner: "Planner", voxel_map: VoxelMap):
        cfg = planner.config
        self._planner = planner
        self.map = voxel_map
        self.top = planner.surface_of(voxel_map).tissue_top(voxel_map)
        self.table = weight_table(cfg.unknown_score, cfg.priority_score)
        self.priority = voxel_map.priority.view(np.uint8)
        self._depth_layers = int(planner.geometry.depth // voxel_map.voxel_size) + 1
        self._obstacle_score = float(cfg.obstacle_score)
        self._layers: dict[int, _Layer] = {}
        self._grids: dict[tuple[int, bool], _Grid] = {}

    @functools.cached_property
    def columns(self) -> tuple[np.ndarray, np.ndarray]:
        """(gain, visible) of every vertical column from the skin down to the image depth."""
        bottom = np.maximum(self.top - self._depth_layers + 1, 0)
        return column_gains(self.map.state, self.priority, self.top, bottom, self.table, self._obstacle_score)

    def layer(self, factor: int, pad: int) -> _Layer:
        if factor not in self._layers:
            self._layers[factor] = _Layer(self.columns[0], factor, pad)
        return self._layers[factor]

    def grid(self, factor: int, blocking: bool = True) -> _Grid:
        """The map for tilted beams at ``factor`` × the voxel length (1: the map itself; the
        coarsest also without obstacles); the pooled ones are built in one pass the first time."""
        if factor == 1:
            return self.fine
        if not self._grids:
            self._build_grids(self._planner.tilt_factors(self.map.voxel_size))
        return self._grids[factor, blocking]

    @functools.cached_property
    def fine(self) -> _Grid:
        """The map itself as a grid: one add, then one byte per voxel for every march."""
        state, table = self.map.state, self.table
        codes = state + np.uint8(STATE_COUNT) * self.priority
        if self.top.min() < state.shape[2] - 1:           # air weighs nothing; an obstacle there still blocks
            air = np.arange(state.shape[2])[None, None, :] > self.top[:, :, None]
            codes[air & (state != voxel_state.OBSTACLE)] = 2 * STATE_COUNT
        signed = np.zeros(256)
        signed[:table.size] = table                           # codes beyond: air, worth nothing
        signed[int(voxel_state.OBSTACLE) + STATE_COUNT * np.arange(2)] = -1.0
        return _Grid(codes, signed, self.top, 1, self._obstacle_score)

    def _build_grids(self, factors: tuple[int, ...]) -> None:
        """The pooled grids of ``factors`` (coarsest first, ending with 1), pooled pairwise through
        every power of two up to the coarsest."""
        state, codes, signed = self.map.state, self.fine.codes, self.fine.table
        chain = [2 ** n for n in range(1, factors[0].bit_length())]
        pooled = [tuple(-(-n // factor) for n in state.shape) for factor in chain]
        sums = np.zeros(pooled[0], np.float32)
        covered = tuple(np.zeros(shape, np.float32) for shape in pooled)
        _pool_pairs(codes, np.maximum(signed, 0.0), signed < 0.0, sums, covered)
        heaviest = float(signed.max())
        for q, factor in enumerate(chain):
            if factor > 2:
                for axis in range(3):
                    sums = _halve(sums, axis)
            if factor not in factors:
                continue
            top = _pooled_top(self.top, state.shape[2], factor)
            for blocking in (True, False) if factor == factors[0] else (True,):
                self._grids[factor, blocking] = _Grid.pooled(sums, covered[q], top, factor, heaviest,
                                                             self._obstacle_score, blocking)

    def march(self, poses: np.ndarray, order: np.ndarray, offsets: np.ndarray, depths: np.ndarray,
              found: np.ndarray) -> tuple[np.ndarray, int]:
        """New-voxel gain of each pose, visiting poses in ``order`` and counting each voxel once."""
        seen = self._planner._scratch(self.map.size)
        fine = self.fine
        poses = np.ascontiguousarray(poses, dtype=float)
        return _march_poses(poses, order, offsets, depths, fine.codes, fine.table, self.map.origin,
                            1.0 / self.map.voxel_size, self._planner.touching(poses, offsets, self.map), seen, found)


class Planner:
    def __init__(self, geometry: ImageGeometry, config: PlannerConfig = PlannerConfig(),
                 skin_height: float | None = None, surface: Surface | None = None,
                 operator_time: OperatorTimeConfig = OperatorTimeConfig()):
        """``surface`` is the skin the probe touches; without it the skin is flat at
        ``skin_height``, or at the top of the map when that is None too. ``operator_time`` is the
        operator whose time the chosen sweep spends best."""
        config.validate()
        operator_time.validate()
        self.geometry = geometry
        self.config = config
        self.operator_time = operator_time
        self.skin_height = skin_height
        self.surface = surface
        self.yaws = np.arange(0.0, math.pi - 1e-9, config.yaw_step)
        steps = np.arange(1, int(config.max_tilt / config.fan_step + 1e-9) + 1) * config.fan_step
        # Tilted candidates' tilts: the fan's steps either way, upright apart (yaws cover [0, π)).
        self.tilts = np.concatenate([-steps[::-1], steps]) if config.tilted else np.zeros(0)
        self._templates: dict[tuple[float, bool], tuple[np.ndarray, np.ndarray]] = {}
        self._thread = threading.local()
        self._worker: ThreadPoolExecutor | None = None

    def _background(self) -> ThreadPoolExecutor:
        """The planner's one worker thread, started on first use."""
        if self._worker is None:
            self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="planner")
        return self._worker

    def _scratch(self, size: int) -> np.ndarray:
        """A cleared bool array of ``size`` for marking seen voxels, one per thread, reused across
        decisions (clearing it is cheaper than the page faults of a fresh one)."""
        seen = getattr(self._thread, "seen", None)
        if seen is None or seen.size != size:
            seen = self._thread.seen = np.zeros(size, dtype=np.bool_)
        else:
            seen.fill(False)
        return seen

    def surface_of(self, voxel_map: VoxelMap) -> Surface:
        if self.surface is not None:
            return self.surface
        return Surface.flat(voxel_map.top_z if self.skin_height is None else self.skin_height)

    # --- scoring -----------------------------------------------------------------------------
    def voxel_weights(self, voxel_map: VoxelMap) -> np.ndarray:
        """Eq. 3.1 weight of every voxel; voxels above the skin are worth nothing."""
        weights = cell_weights(voxel_map.state, voxel_map.priority, self.config.unknown_score,
                               self.config.priority_score)
        weights[self.surface_of(voxel_map).above(voxel_map)] = 0.0
        return weights

    def layers(self, voxel_map: VoxelMap) -> list[_Layer]:
        """The layers of Algorithm 3 for this map, coarsest first."""
        view = _MapView(self, voxel_map)
        pad = self._pad(voxel_map.voxel_size)
        return [view.layer(f, pad) for f in self.config.layers]

    def _offsets(self, length: float) -> np.ndarray:
        half = self.geometry.width / 2.0
        count = int(half // length)
        return np.arange(-count, count + 1) * length

    def image_lines(self, voxel_size: float, yaws: np.ndarray | None = None) -> np.ndarray:
        """(yaws, samples, 2) column offsets of an image's line from its centre column (of the
        planner's yaws unless given): one sample per voxel length of image width, rounded to the
        nearest column."""
        yaws = self.yaws if yaws is None else yaws
        steps = self._offsets(voxel_size) / voxel_size
        direction = np.stack([np.cos(yaws), np.sin(yaws)], axis=-1)
        return np.floor(0.5 + steps[None, :, None] * direction[:, None, :] + 1e-9).astype(np.int64)

    def _pad(self, voxel_size: float) -> int:
        return int(self.geometry.width / 2.0 // voxel_size) + 1 + self.config.layers[0]

    def _candidate_columns(self, voxel_map: VoxelMap) -> tuple[np.ndarray, np.ndarray]:
        """Map columns whose centres lie in the workspace, along x and along y: the candidate
        positions (thesis §4.3.1: an even sampling of x, y)."""
        cfg = self.config
        centres = voxel_map.axis_centers()[:2]
        half = cfg.workspace_size / 2.0 + 1e-9
        return tuple(np.flatnonzero(np.abs(c - cfg.workspace_center[a]) <= half)
                     for a, c in enumerate(centres))

    def _continuity(self, voxel_map: VoxelMap, previous: np.ndarray | None, i_lo: np.ndarray, i_hi: np.ndarray,
                    j_lo: np.ndarray, j_hi: np.ndarray) -> np.ndarray:
        """Continuity term at its best over the candidate columns [i_lo, i_hi] × [j_lo, j_hi]."""
        if previous is None or self.config.continuity_weight == 0.0:
            return np.zeros(len(i_lo))
        length = voxel_map.voxel_size
        (x0, y0) = voxel_map.origin[:2] + 0.5 * length
        dx = np.maximum(0.0, np.maximum(x0 + i_lo * length - previous[0], previous[0] - x0 - i_hi * length))
        dy = np.maximum(0.0, np.maximum(y0 + j_lo * length - previous[1], previous[1] - y0 - j_hi * length))
        return -self.config.continuity_weight * np.hypot(dx, dy)

    # --- search --------------------------------------------------------------------------------
    def best_candidate(self, voxel_map: VoxelMap, previous: np.ndarray | None = None,
                       multi_resolution: bool = True, view: _MapView | None = None) -> Candidate:
        """The best upright or tilted candidate (Algorithm 3, see the two searches below).

        ``previous`` is the (x, y) of the last anchor for the continuity term; with
        ``multi_resolution`` False every candidate is scored at full resolution (the exhaustive
        reference of both searches).
        """
        return max(self.candidates(voxel_map, previous, multi_resolution, view), key=lambda c: c.score)

    def candidates(self, voxel_map: VoxelMap, previous: np.ndarray | None = None, multi_resolution: bool = True,
                   view: _MapView | None = None) -> list[Candidate]:
        """The best upright candidate, and the best tilted one when the planner tilts."""
        view = view or _MapView(self, voxel_map)
        best = [self._upright_candidate(view, previous, multi_resolution)]
        if self.tilts.size:
            best.append(self._tilted_candidate(view, previous, multi_resolution))
        return best

    def _upright_candidate(self, view: _MapView, previous: np.ndarray | None, multi_resolution: bool) -> Candidate:
        score, i, j, k = self._best_upright(view, previous, multi_resolution)
        centres = view.map.axis_centers()
        return Candidate(float(centres[0][i]), float(centres[1][j]), float(self.yaws[k]), score)

    def _tilted_candidate(self, view: _MapView, previous: np.ndarray | None, multi_resolution: bool) -> Candidate:
        score, i, j, direction = self._best_tilted(view, previous, multi_resolution)
        k, m = divmod(direction, self.tilts.size)
        centres = view.map.axis_centers()
        return Candidate(float(centres[0][i]), float(centres[1][j]), float(self.yaws[k]), score,
                         float(self.tilts[m]))

    def _best_upright(self, view: _MapView, previous: np.ndarray | None,
                      multi_resolution: bool) -> tuple[float, int, int, int]:
        """Upright candidates, searched exactly: (score, column i, column j, yaw index).

        The candidates are the map columns in the workspace × all yaws. A coarse candidate is a
        cell of factor×factor columns with one yaw, scored on its layer: an upper bound of every
        candidate in the cell. The exact score of the centre of each kept cell is a lower bound of
        the best; cells whose bound is not above it cannot win and are dropped too, so the search
        is exact unless more than n_i cells stay in play.
        """
        voxel_map = view.map
        cfg = self.config
        pad = self._pad(voxel_map.voxel_size)
        lines = self.image_lines(voxel_map.voxel_size)
        fine = view.layer(1, pad)
        columns_x, columns_y = self._candidate_columns(voxel_map)
        if columns_x.size == 0 or columns_y.size == 0:
            raise ValueError("parameter 'planner/workspace_size' leaves no map column to place the probe on")
        x_last, y_last = columns_x[-1], columns_y[-1]
        yaw_count = len(self.yaws)

        def exact(i, j, k):
            return fine.line_sums(i, j, k, lines) + self._continuity(voxel_map, previous, i, i, j, j)

        factors = cfg.layers if multi_resolution else (1,)
        i, j = (a.ravel() for a in np.meshgrid(columns_x[::factors[0]], columns_y[::factors[0]], indexing="ij"))
        i, j = np.repeat(i, yaw_count), np.repeat(j, yaw_count)
        k = np.tile(np.arange(yaw_count), len(i) // yaw_count)
        best_score, best = -np.inf, (0, 0, 0)
        for depth, factor in enumerate(factors[:-1]):
            if len(i) == 0:
                break
            i_hi, j_hi = np.minimum(i + factor - 1, x_last), np.minimum(j + factor - 1, y_last)
            bound = view.layer(factor, pad).line_sums(i, j, k, lines) + self._continuity(
                voxel_map, previous, i, i_hi, j, j_hi)
            keep = min(cfg.keep[depth], len(bound))
            top = np.argpartition(-bound, keep - 1)[:keep]
            centre_i, centre_j = (i[top] + i_hi[top]) // 2, (j[top] + j_hi[top]) // 2
            score = exact(centre_i, centre_j, k[top])
            if score.max() > best_score:
                index = int(np.argmax(score))
                best_score, best = float(score[index]), (centre_i[index], centre_j[index], k[top][index])
            top = top[bound[top] > best_score]
            step = factors[depth + 1]
            sub = np.arange(0, factor, step)
            di, dj = (a.ravel() for a in np.meshgrid(sub, sub, indexing="ij"))
            i = (i[top, None] + di[None, :]).ravel()
            j = (j[top, None] + dj[None, :]).ravel()
            k = np.repeat(k[top], di.size)
            inside = (i <= x_last) & (j <= y_last)
            i, j, k = i[inside], j[inside], k[inside]
        if len(i):
            score = exact(i, j, k)
            index = int(np.argmax(score))
            if score[index] > best_score:
                best_score, best = float(score[index]), (i[index], j[index], k[index])
        return best_score, int(best[0]), int(best[1]), int(best[2])

    def tilt_factors(self, voxel_size: float) -> tuple[int, ...]:
        """Voxel length factors of the tilted search, coarsest first: the largest power of two whose
        voxel is at most ``tilt_coarsest``, its half, and the map itself (8, 4, 1 at 1 mm; 4, 2, 1
        at 2 mm; 2, 1 at 5 mm). No grid in between: at 1 mm the 2 mm grid's pooled obstacles
        stopped the views past the rod's rim that won (docs/planner.md, Tilted search)."""
        coarsest = 1
        while 2 * coarsest * voxel_size <= self.config.tilt_coarsest + 1e-12:
            coarsest *= 2
        return tuple(sorted({coarsest, max(coarsest // 2, 1), 1}, reverse=True))

    def _angles(self, paired: bool) -> tuple[np.ndarray, np.ndarray]:
        """The yaws and tilts of the tilted directions, or the means of neighbouring pairs of each
        (the coarse directions of the first layer of the tilted search)."""
        if not paired:
            return self.yaws, self.tilts
        return tuple(np.add.reduceat(a, np.arange(0, a.size, 2)) / np.diff(np.append(np.arange(0, a.size, 2), a.size))
                     for a in (self.yaws, self.tilts))

    def beam_templates(self, voxel_size: float, paired: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Beam templates of every tilted direction (yaw index · tilts + tilt index; ``paired``:
        of the pair means) at this voxel length, concatenated: (offsets (n, 3), start of each
        direction's run (directions + 1))."""
        key = (round(voxel_size, 12), paired)
        if key not in self._templates:
            yaw, tilt = (a.ravel() for a in np.meshgrid(*self._angles(paired), indexing="ij"))
            # the beam is −z of rot_z(yaw) @ rot_x(tilt), as in surface_poses
            beams = np.stack([-np.sin(yaw) * np.sin(tilt), np.cos(yaw) * np.sin(tilt), -np.cos(tilt)], axis=-1)
            runs = [beam_template(beam, voxel_size, self.geometry.depth) for beam in beams]
            starts = np.concatenate([[0], np.cumsum([len(r) for r in runs])]).astype(np.int64)
            self._templates[key] = (np.ascontiguousarray(np.concatenate(runs)), starts)
        return self._templates[key]

    def _best_tilted(self, view: _MapView, previous: np.ndarray | None,
                     multi_resolution: bool) -> tuple[float, int, int, int]:
        """Tilted candidates: (score, column i, column j, direction index).

        A candidate is a workspace column, a yaw and a tilt; its score is eq. 3.1 summed over the
        beams of its image (one per voxel of width, from the columns under its image line, as
        upright) marched through the map, plus the continuity term. On the coarsest grid every
        cell × coarse direction (a pair of yaws × a pair of tilts, at their means) is scored, a
        direction's beams shared by all cells, twice: with the pooled obstacles and without. A
        view past an obstacle's rim into its shadow scores low with them (on the benchmark's
        first 1 mm decision the best ranked 116 164th of 121 680, and the search kept 0.97 of
        its score), a view through a thin plate scores high without them (a plate's shadow:
        0.96); the best tilt_keep[0] of each go on. They are split into the cells (and their
        member directions) of the next grid and scored there, the best tilt_keep[1] kept and
        split into their columns, scored exactly at full resolution. Pooling keeps the coarse scores
        close, not bounding, so this search is checked against the exhaustive one
        (``multi_resolution`` False).
        """
        voxel_map = view.map
        columns_x, columns_y = self._candidate_columns(voxel_map)
        lo, hi = np.array([columns_x[0], columns_y[0]]), np.array([columns_x[-1], columns_y[-1]])
        factors = self.tilt_factors(voxel_map.voxel_size) if multi_resolution else (1,)
        tilt_count = self.tilts.size
        coarsest = factors[0]
        cells = np.stack([a.ravel() for a in np.meshgrid(
            *(np.arange(lo[a] // coarsest, hi[a] // coarsest + 1) for a in range(2)), indexing="ij")], axis=1)
        paired = len(factors) > 1
        yaws, tilts = self._angles(paired)
        templates, starts = self.beam_templates(voxel_map.voxel_size * coarsest, paired)
        lines = self.image_lines(voxel_map.voxel_size * coarsest, yaws)
        first, last = np.maximum(cells * coarsest, lo), np.minimum(cells * coarsest + coarsest - 1, hi)
        continuity = self._continuity(voxel_map, previous, first[:, 0], last[:, 0], first[:, 1], last[:, 1])
        chosen = []
        for blocking in (True, False) if paired else (True,):
            grid = view.grid(coarsest, blocking)
            scores = np.empty((len(cells), len(starts) - 1), np.float32)
            _direction_scores(grid.codes, grid.table, grid.top, templates, starts, tilts.size, lines,
                              int(np.abs(lines).max()) + 1, cells[:, 0], cells[:, 1], grid.obstacle_score, scores)
            scores = (scores + continuity.astype(np.float32)[:, None]).ravel()
            if not paired:                    # exhaustive: the winner rescored in float64
                cell, direction = np.divmod(np.argmax(scores, keepdims=True), len(starts) - 1)
                i, j = cells[cell, 0], cells[cell, 1]
                return float(self._tilted_scores(view, 1, i, j, direction, previous)[0]), int(i[0]), int(j[0]), \
                    int(direction[0])
            keep = min(self.config.tilt_keep[0], scores.size)
            chosen.append(np.argpartition(-scores, keep - 1)[:keep])
        cell, pair = np.divmod(np.unique(np.concatenate(chosen)), len(starts) - 1)
        i, j = cells[cell, 0] * coarsest, cells[cell, 1] * coarsest
        # each coarse direction stands for its (up to) 2 × 2 member directions
        yaw, tilt = (2 * a[:, None] + np.array([0, 0, 1, 1, 0, 1, 0, 1]).reshape(2, 4)[n]
                     for n, a in enumerate(np.divmod(pair, tilts.size)))
        real = (yaw < self.yaws.size) & (tilt < tilt_count)
        direction = yaw * tilt_count + tilt
        i, j = (np.broadcast_to(a[:, None], real.shape)[real] for a in (i, j))
        direction = direction[real]
        for depth, factor in enumerate(factors[1:]):
            if depth:
                keep = min(self.config.tilt_keep[1], scores.size)
                top = np.argpartition(-scores, keep - 1)[:keep]
                i, j, direction = i[top], j[top], direction[top]
            sub = np.arange(0, factors[depth], factor)
            di, dj = (a.ravel() for a in np.meshgrid(sub, sub, indexing="ij"))
            i = (i[:, None] + di[None, :]).ravel()
            j = (j[:, None] + dj[None, :]).ravel()
            direction = np.repeat(direction, di.size)
            inside = (i + factor > lo[0]) & (i <= hi[0]) & (j + factor > lo[1]) & (j <= hi[1])
            i, j, direction = i[inside], j[inside], direction[inside]
            order = np.argsort(direction, kind="stable")
            i, j, direction = i[order], j[order], direction[order]
            scores = self._tilted_scores(view, factor, i, j, direction, previous)
        best = int(np.argmax(scores))
        return float(scores[best]), int(i[best]), int(j[best]), int(direction[best])

    def _tilted_scores(self, view: _MapView, factor: int, i: np.ndarray, j: np.ndarray, direction: np.ndarray,
                       previous: np.ndarray | None) -> np.ndarray:
        """Scores on grid ``factor`` of the cells of candidate columns [i, i + factor) × [j, j + factor)
        in the workspace, with tilted directions (sorted by direction, so shared beams are marched once)."""
        voxel_map = view.map
        columns_x, columns_y = self._candidate_columns(voxel_map)
        grid = view.grid(factor)
        templates, starts = self.beam_templates(voxel_map.voxel_size * factor)
        lines = self.image_lines(voxel_map.voxel_size * factor)
        scores = np.empty(len(i))
        _candidate_scores(grid.codes, grid.table, grid.top, templates, starts, self.tilts.size, lines,
                          int(np.abs(lines).max()) + 1, i // factor, j // factor, direction, grid.obstacle_score,
                          scores)
        return scores + self._continuity(voxel_map, previous, np.maximum(i, columns_x[0]),
                                         np.minimum(i + factor - 1, columns_x[-1]), np.maximum(j, columns_y[0]),
                                         np.minimum(j + factor - 1, columns_y[-1]))

    # --- sweeps --------------------------------------------------------------------------------
    def surface_pose(self, x: float, y: float, yaw: float, voxel_map: VoxelMap, tilt: float = 0.0) -> np.ndarray:
        """Probe pose touching the skin at (x, y), array at ``yaw``, tilted about the contact line."""
        return self.surface_poses(x, y, yaw, voxel_map, tilt)[0]

    def surface_poses(self, x, y, yaw, voxel_map: VoxelMap, tilt=0.0) -> np.ndarray:
        """(n, 4, 4) ``surface_pose`` of arrays of positions, yaws and tilts (broadcast)."""
        x, y, yaw, tilt = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, dtype=float)) for a in (x, y, yaw, tilt)))
        c, s, ct, st = np.cos(yaw), np.sin(yaw), np.cos(tilt), np.sin(tilt)
        poses = np.zeros(x.shape + (4, 4))
        # rot_z(yaw) @ rot_x(tilt), as geometry.upright_probe_pose
        poses[:, 0, :3] = np.stack([c, -s * ct, s * st], axis=-1)
        poses[:, 1, :3] = np.stack([s, c * ct, -c * st], axis=-1)
        poses[:, 2, :3] = np.stack([np.zeros_like(c), st, ct], axis=-1)
        surface = self.surface_of(voxel_map)
        poses[:, :3, 3] = np.stack([x, y, surface.height(x, y)], axis=-1)
        poses[:, 3, 3] = 1.0
        if not surface.is_flat:      # yaw and tilt are about the local normal: the face lies on the skin
            poses[:, :3, :3] = normal_frames(surface.normal(x, y)) @ poses[:, :3, :3]
        return poses

    def touching(self, poses: np.ndarray, offsets: np.ndarray, voxel_map: VoxelMap) -> np.ndarray:
        """(poses, offsets) the elements at ``offsets`` along each pose's array that lie within
        ``coupling_gap`` of the skin: a flat face on a convex skin images only where it touches
        (on a flat skin, all of them)."""
        surface = self.surface_of(voxel_map)
        if surface.is_flat:
            return np.ones((len(poses), offsets.size), dtype=np.bool_)
        elements = poses[:, None, :3, 3] + offsets[None, :, None] * poses[:, None, :3, 0]
        return elements[..., 2] - surface.height(elements[..., 0], elements[..., 1]) <= self.config.coupling_gap

    def _beam_samples(self, voxel_map: VoxelMap) -> tuple[np.ndarray, np.ndarray]:
        """Lateral offsets and depths of the samples of a predicted image: half a voxel apart,
        so every voxel a column crosses is hit."""
        half_voxel = 0.5 * voxel_map.voxel_size
        return self._offsets(half_voxel), np.arange(0.0, self.geometry.depth, half_voxel)

    def visible_indices(self, voxel_map: VoxelMap, probe_poses: np.ndarray) -> np.ndarray:
        """Sorted flat indices of the voxels that images at these poses (one 4×4 pose or a stack)
        would observe, up to obstacles; one march with a shared scratch, no duplicates."""
        poses = np.asarray(probe_poses, dtype=float).reshape(-1, 4, 4)
        offsets, depths = self._beam_samples(voxel_map)
        found = np.empty(min(voxel_map.size, len(poses) * offsets.size * depths.size), dtype=np.int64)
        _, count = _MapView(self, voxel_map).march(poses, np.arange(len(poses)), offsets, depths, found)
        return np.sort(found[:count])

    @staticmethod
    def _outward(count: int, anchor_index: int) -> np.ndarray:
        """Pose order from the anchor outward, so the steps nearest the anchor own shared voxels."""
        return np.array(sorted(range(count), key=lambda i: (abs(i - anchor_index), i)), dtype=np.int64)

    def step_gains(self, voxel_map: VoxelMap, poses: np.ndarray, anchor_index: int,
                   view: _MapView | None = None) -> np.ndarray:
        """New-voxel gain of each pose of a sweep, counting every voxel once, from the anchor outward."""
        view = view or _MapView(self, voxel_map)
        offsets, depths = self._beam_samples(voxel_map)
        gains, _ = view.march(poses, self._outward(len(poses), anchor_index), offsets, depths,
                              np.empty(0, dtype=np.int64))
        return gains

    def _linear_step_gains(self, view: _MapView, xy: np.ndarray, yaw: float, anchor_index: int) -> np.ndarray:
        """step_gains for a row of upright poses, from the column pass: an upright image sees
        whole columns, so the sweep's new voxels are the new columns under its image lines."""
        voxel_map = view.map
        offsets, _ = self._beam_samples(voxel_map)
        seen = np.zeros(voxel_map.shape[:2], dtype=np.bool_)
        return _column_sweep(view.columns[1], voxel_map.origin[0], voxel_map.origin[1], 1.0 / voxel_map.voxel_size,
                             np.ascontiguousarray(xy), math.cos(yaw), math.sin(yaw), offsets,
                             self._outward(len(xy), anchor_index), seen)

    def sweep(self, voxel_map: VoxelMap, anchor: Candidate, kind: PathKind,
              view: _MapView | None = None) -> tuple[np.ndarray, float]:
        """Poses of a trimmed linear or fan sweep around the anchor pose, and their total gain.

        A linear sweep keeps the anchor's tilt (upright on a flat skin: gains from the column pass;
        otherwise the poses marched: on a curved skin an upright pose stands along the normal and
        images only where it touches, which the vertical columns do not know); a fan tilts on from
        the anchor's tilt, both ways up to max_tilt."""
        cfg = self.config
        view = view or _MapView(self, voxel_map)
        steps = np.arange(-cfg.sweep_steps, cfg.sweep_steps + 1)
        if kind == PathKind.LINEAR:
            # One voxel per step (thesis §5.1.3), as far as linear_reach: 15 one-voxel steps cover
            # ±15 mm at 1 mm, a fraction of what one hand movement can sweep.
            reach = max(cfg.sweep_steps, math.ceil(cfg.linear_reach / voxel_map.voxel_size - 1e-9))
            steps = np.arange(-reach, reach + 1)
            elevation = np.array([-math.sin(anchor.yaw), math.cos(anchor.yaw)])
            xy = np.array([anchor.x, anchor.y]) + steps[:, None] * voxel_map.voxel_size * elevation
            # In the workspace and over the region: an automatic region (node/roi_auto) may be
            # narrower than its square workspace.
            low, high = voxel_map.bounds()
            keep = self._in_workspace(xy[:, 0], xy[:, 1]) & np.all((xy >= low[:2]) & (xy <= high[:2]), axis=1)
            anchor_index = int(np.flatnonzero(steps[keep] == 0)[0])
            poses = self.surface_poses(xy[keep, 0], xy[keep, 1], anchor.yaw, voxel_map, anchor.tilt)
            if anchor.tilt == 0.0 and self.surface_of(voxel_map).is_flat:
                gains = self._linear_step_gains(view, xy[keep], anchor.yaw, anchor_index)
            else:
                gains = self.step_gains(voxel_map, poses, anchor_index, view)
        else:
            tilts = anchor.tilt + steps * cfg.fan_step
            keep = np.abs(tilts) <= cfg.max_tilt + 1e-9
            anchor_index = int(np.flatnonzero(steps[keep] == 0)[0])
            poses = self.surface_poses(anchor.x, anchor.y, anchor.yaw, voxel_map, tilts[keep])
            gains = self.step_gains(voxel_map, poses, anchor_index, view)
        useful = np.flatnonzero(gains > 0.0)
        if useful.size == 0:
            return poses[anchor_index:anchor_index + 1], 0.0
        first, last = min(useful[0], anchor_index), max(useful[-1], anchor_index)
        return poses[first:last + 1], float(gains.sum())

    def _in_workspace(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        cx, cy = self.config.workspace_center
        half = self.config.workspace_size / 2.0 + 1e-9
        return (np.abs(x - cx) <= half) & (np.abs(y - cy) <= half)

    def next_path(self, voxel_map: VoxelMap, path_id: int, start_pose: np.ndarray | None = None,
                  multi_resolution: bool = True) -> ScanPath | None:
        """The next sweep to suggest, or None when no sweep gains at least min_gain voxels.

        ``start_pose`` is where the probe is (None: unknown); the continuity term of the search
        counts from it. Of the sweeps grown from the best anchors, the one with the most expected
        gain per second of the operator's time wins (issue 18), each run from whichever of its
        ends is nearer in time."""
        view = _MapView(self, voxel_map)
        previous = None if start_pose is None else np.asarray(start_pose)[:2, 3]

        def sweeps(anchor: Candidate) -> list[tuple]:
            # The best image need not anchor the best sweep: each anchor grows both sweeps.
            options = []
            for kind in (PathKind.LINEAR, PathKind.FAN):
                poses, gain = self.sweep(voxel_map, anchor, kind, view)
                duration, poses = min(((path_duration(p, start_pose, self.operator_time), p)
                                       for p in (poses, poses[::-1])), key=lambda timed: timed[0])
                options.append((gain / duration, gain, duration, anchor, kind, poses))
            return options

        tilted = None
        if self.tilts.size:
            # The tilted search and its sweeps on a second core (their kernels release the GIL).
            view.fine                                       # shared by both: built once, first
            tilted = self._background().submit(
                lambda: sweeps(self._tilted_candidate(view, previous, multi_resolution)))
        options = sweeps(self._upright_candidate(view, previous, multi_resolution))
        if tilted is not None:
            options += tilted.result()
        _, gain, duration, best, kind, poses = max(options, key=lambda option: option[0])
        if gain < self.config.min_gain:
            return None
        poses = np.ascontiguousarray(poses)
        normals = self.surface_of(voxel_map).normal(poses[:, 0, 3], poses[:, 1, 3])
        return ScanPath(id=path_id, kind=kind, poses=poses,
                        anchor=self.surface_pose(best.x, best.y, best.yaw, voxel_map, best.tilt),
                        expected_gain=gain, description=describe(kind, poses, normals), expected_duration=duration)

    def initial_scan(self, voxel_map: VoxelMap, path_id: int = 0) -> ScanPath:
        """Parallel linear sweeps along map y that together cover the region of interest, and,
        where the region reaches beyond the workspace along y (the sweeps' ends), one crosswise
        sweep along x at each such end, imaging along y out to the region's edge."""
        cfg = self.config
        (cx, cy), half = cfg.workspace_center, cfg.workspace_size / 2.0
        lo = voxel_map.origin[:2]
        hi = lo + np.asarray(voxel_map.shape[:2]) * voxel_map.voxel_size
        lane = self.geometry.width * (1.0 - cfg.initial_overlap)
        lanes = max(1, math.ceil((hi[0] - lo[0]) / lane))
        xs = np.clip(0.5 * (lo[0] + hi[0]) + (np.arange(lanes) - (lanes - 1) / 2.0) * lane, cx - half, cx + half)
        # One image per voxel row (column, crosswise), through the row centres: a plane on a voxel
        # boundary would leave it to rounding which of the two rows it marks.
        centres = voxel_map.axis_centers()
        columns = self._candidate_columns(voxel_map)
        ys, cross_xs = centres[1][columns[1]], centres[0][columns[0]]
        # A crosswise sweep's image reaches the region's edge with initial_overlap of its width to spare.
        inset = self.geometry.width * (0.5 - cfg.initial_overlap)
        ends = {end: float(np.clip(edge + sign * inset, cy - half, cy + half))
                for end, edge, sign in (("low", lo[1], 1.0), ("high", hi[1], -1.0))
                if abs(edge - (ys[0] if end == "low" else ys[-1])) > voxel_map.voxel_size}
        # Order: the low end, the first lane up, the high end, the other lanes back and forth.
        lane_order = [0] + (list(range(lanes - 1, 0, -1)) if "high" in ends else list(range(1, lanes)))
        segments = []                                  # (x, y, yaw) per pose

        def lane_sweep(index: int, upward: bool) -> None:
            segments.append((np.full(len(ys), xs[index]), ys if upward else ys[::-1], 0.0))

        def cross_sweep(end: str, rightward: bool) -> None:
            segments.append((cross_xs if rightward else cross_xs[::-1], np.full(len(cross_xs), ends[end]), math.pi / 2))

        if "low" in ends:
            cross_sweep("low", rightward=False)
        lane_sweep(lane_order[0], upward=True)
        if "high" in ends:
            cross_sweep("high", rightward=True)
        for k, index in enumerate(lane_order[1:]):
            lane_sweep(index, upward=k % 2 == 1)
        poses = np.concatenate([self.surface_poses(x, y, yaw, voxel_map) for x, y, yaw in segments])
        crosswise = f" and {len(ends)} along ±x at the region's ends beyond the workspace" if ends else ""
        return ScanPath(id=path_id, kind=PathKind.INITIAL, poses=poses, anchor=poses[0],
                        expected_gain=float(voxel_map.size),
                        description=f"initial scan: {lanes} linear sweeps of {cfg.workspace_size * 1000:.0f} mm "
                                    f"along ±y{crosswise}")


@numba.njit(cache=True, nogil=True)
def _line_sums(padded, pad, i, j, yaw_index, lines, out):
    """out[c]: sum of padded[pad + (i, j)[c] + lines[yaw_index[c], s]] over the samples s."""
    for c in range(i.size):
        total = 0.0
        line = lines[yaw_index[c]]
        for s in range(line.shape[0]):
            total += padded[pad + i[c] + line[s, 0], pad + j[c] + line[s, 1]]
        out[c] = total


@numba.njit(cache=True, nogil=True)
def _pool_pairs(codes, weights, blocking, sums, covered):
    """Sums over blocks of 2³ voxels of ``weights[codes]``; and for each pooled grid
    ``covered[q]`` (factor 2^(q+1)) the number of fine columns of each pooled voxel that hold an
    obstacle (``blocking[code]``). Layers are pooled from the top of the map (the bottom padded)."""
    nx, ny, nz = codes.shape
    last = np.empty(len(covered), np.int64)
    pad = 2 * sums.shape[2] - nz
    for ix in range(nx):
        for iy in range(ny):
            last[:] = -1
            for iz in range(nz):
                code = codes[ix, iy, iz]
                sums[ix >> 1, iy >> 1, (iz + pad) >> 1] += weights[code]
                if blocking[code]:
                    for q in range(len(covered)):
                        grid = covered[q]
                        shift = q + 1
                        layer = (iz + (grid.shape[2] << shift) - nz) >> shift
                        if layer != last[q]:          # a column counts once per pooled voxel
                            grid[ix >> shift, iy >> shift, layer] += 1.0
                            last[q] = layer


@numba.njit(cache=True, nogil=True)
def _direction_scores(codes, table, top, templates, starts, tilt_count, lines, pad, ci, cj, obstacle_score, out):
    """out[c, d]: sum of the beam gains (``scoring.beam_gain``) of direction d from the columns
    under cell c's image line (the line of d's yaw). Each direction's beams are marched once from
    every column some line reaches (``pad`` > the longest line offset), all beams a step at a
    time, and shared by all cells."""
    nx, ny, _ = codes.shape
    lo_i, lo_j = ci.min() - pad, cj.min() - pad
    na, nb = ci.max() + pad + 1 - lo_i, cj.max() + pad + 1 - lo_j
    first = np.empty((na, nb), np.int64)               # each beam's top tissue layer
    for a in range(na):
        for b in range(nb):
            first[a, b] = top[min(max(a + lo_i, 0), nx - 1), min(max(b + lo_j, 0), ny - 1)]
    beams = np.empty((na, nb))
    alive = np.empty((na, nb), np.bool_)
    for d in range(starts.size - 1):
        beams[:] = 0.0
        alive[:] = True
        for k in range(starts[d], starts[d + 1]):
            dx, dy, dz = templates[k, 0], templates[k, 1], templates[k, 2]
            for a in range(max(0, -lo_i - dx), min(na, nx - lo_i - dx)):
                ix = a + lo_i + dx
                for b in range(max(0, -lo_j - dy), min(nb, ny - lo_j - dy)):
                    if alive[a, b]:
                        iz = first[a, b] + dz
                        if iz < 0:
                            alive[a, b] = False
                            continue
                        weight = table[codes[ix, b + lo_j + dy, iz]]
                        if weight < 0.0:
                            beams[a, b] += obstacle_score
                            alive[a, b] = False
                        else:
                            beams[a, b] += weight
        line = lines[d // tilt_count]
        for c in range(ci.size):
            total = 0.0
            for s in range(line.shape[0]):
                total += beams[ci[c] - lo_i + line[s, 0], cj[c] - lo_j + line[s, 1]]
            out[c, d] = total


@numba.njit(cache=True, nogil=True)
def _candidate_scores(codes, table, top, templates, starts, tilt_count, lines, pad, ci, cj, directions,
                      obstacle_score, out):
    """out[c]: sum of the beam gains of direction directions[c] from the columns under the image
    line of candidate c at column (ci[c], cj[c]). Candidates come sorted by direction; a beam
    shared by candidates of one direction (neighbouring lines overlap) is marched once."""
    nx, ny, _ = codes.shape
    memo = np.full((nx + 2 * pad, ny + 2 * pad), np.nan)
    touched = np.empty(memo.size, np.int64)
    count = 0
    current = -1
    for c in range(ci.size):
        d = directions[c]
        if d != current:
            for t in range(count):
                memo.flat[touched[t]] = np.nan
            count = 0
            current = d
        line = lines[d // tilt_count]
        total = 0.0
        for s in range(line.shape[0]):
            a, b = ci[c] + line[s, 0], cj[c] + line[s, 1]
            value = memo[a + pad, b + pad]
            if np.isnan(value):
                value = beam_gain(codes, table, top, templates, starts[d], starts[d + 1], a, b, obstacle_score)
                memo[a + pad, b + pad] = value
                touched[count] = (a + pad) * memo.shape[1] + b + pad
                count += 1
            total += value
        out[c] = total


@numba.njit(cache=True, nogil=True)
def _column_sweep(visible, origin_x, origin_y, inv_voxel, xy, cos_yaw, sin_yaw, offsets, order, seen):
    """Per upright pose (centre xy[p], image line along (cos, sin)): the visible weight of the
    columns under its line not yet seen by the poses before it in ``order``."""
    nx, ny = visible.shape
    gains = np.zeros(xy.shape[0])
    for p in order:
        total = 0.0
        for k in range(offsets.size):
            ix = int(math.floor((xy[p, 0] + offsets[k] * cos_yaw - origin_x) * inv_voxel))
            iy = int(math.floor((xy[p, 1] + offsets[k] * sin_yaw - origin_y) * inv_voxel))
            if 0 <= ix < nx and 0 <= iy < ny and not seen[ix, iy]:
                seen[ix, iy] = True
                total += visible[ix, iy]
        gains[p] = total
    return gains


@numba.njit(cache=True, nogil=True)
def _march_poses(poses, order, offsets, depths, codes, table, origin, inv_voxel, touching, seen, found):
    """March the image columns of each pose (probe x = lateral, −z = beam) through the map in
    ``order``; a column stops after its first obstacle voxel (seen, worth nothing), and one whose
    element does not touch the skin (``touching[pose, column]`` false) sees nothing. A voxel weighs
    ``table[codes[voxel]]``, negative for an obstacle (the full-resolution grid of the tilted
    search: one byte read per sample, where state, priority and skin were three). Returns the
    new weight per pose and how many new voxels were written to ``found`` (when it has room)."""
    nx, ny, nz = codes.shape
    gains = np.zeros(poses.shape[0])
    count = 0
    for p in order:
        pose = poses[p]
        total = 0.0
        for a in range(offsets.size):
            if not touching[p, a]:
                continue
            sx = pose[0, 3] + offsets[a] * pose[0, 0] - origin[0]
            sy = pose[1, 3] + offsets[a] * pose[1, 0] - origin[1]
            sz = pose[2, 3] + offsets[a] * pose[2, 0] - origin[2]
            entered = False
            last = -1
            for b in range(depths.size):
                ix = int(math.floor((sx - depths[b] * pose[0, 2]) * inv_voxel))
                iy = int(math.floor((sy - depths[b] * pose[1, 2]) * inv_voxel))
                iz = int(math.floor((sz - depths[b] * pose[2, 2]) * inv_voxel))
                if ix < 0 or ix >= nx or iy < 0 or iy >= ny or iz < 0 or iz >= nz:
                    if entered:
                        break
                    continue
                entered = True
                flat = (ix * ny + iy) * nz + iz
                if flat == last:
                    continue
                last = flat
                weight = table[codes[ix, iy, iz]]
                if not seen[flat]:
                    seen[flat] = True
                    if count < found.size:
                        found[count] = flat
                        count += 1
                    if weight > 0.0:
                        total += weight
                if weight < 0.0:
                    break
        gains[p] = total
    return gains, count


def normal_frames(normals: np.ndarray) -> np.ndarray:
    """(..., 3, 3) the shortest rotations taking map z onto upward unit ``normals`` (..., 3): the
    frame in which a probe pose on a curved skin takes its yaw and tilt (Rodrigues, axis z × n)."""
    n = np.asarray(normals, dtype=float)
    frames = np.zeros(n.shape[:-1] + (3, 3))
    scale = 1.0 / (1.0 + n[..., 2])          # the normal of a skin is never downward
    frames[..., 0, 0] = 1.0 - n[..., 0] ** 2 * scale
    frames[..., 0, 1] = frames[..., 1, 0] = -n[..., 0] * n[..., 1] * scale
    frames[..., 1, 1] = 1.0 - n[..., 1] ** 2 * scale
    frames[..., :, 2] = n
    frames[..., 2, 0] = -n[..., 0]
    frames[..., 2, 1] = -n[..., 1]
    return frames


def describe(kind: PathKind, poses: np.ndarray, normals: np.ndarray | None = None) -> str:
    """The next action in the operator's words; tilts from the skin's normals at the poses
    (``normals``, one per pose; None: a flat skin)."""
    normals = np.tile([0.0, 0.0, 1.0], (len(poses), 1)) if normals is None else np.asarray(normals, dtype=float)
    if kind == PathKind.FAN:
        tilts = [math.degrees(tilt_angle(poses[k], normals[k])) for k in (0, -1)]
        return f"fan sweep: tilt from {tilts[0]:+.0f}° to {tilts[1]:+.0f}° about the contact line"
    if kind == PathKind.LINEAR:
        delta = poses[-1][:3, 3] - poses[0][:3, 3]
        axis = "x" if abs(delta[0]) >= abs(delta[1]) else "y"
        sign = "+" if delta[0 if axis == "x" else 1] >= 0 else "−"
        tilt = math.degrees(tilt_angle(poses[0], normals[0]))
        tilted = f"tilted {tilt:+.0f}° about the contact line" if round(tilt) else ""
        if len(poses) == 1:                     # a sweep cut to its anchor: one image plane to take
            return "hold the probe still" + (f", {tilted}" if tilted else "")
        held = f", probe held {tilted}" if tilted else ""
        return f"linear sweep: {np.linalg.norm(delta) * 1000:.0f} mm along {sign}{axis}{held}"
    if kind == PathKind.REFINE:
        return "refine: hold the probe along the blurred surface's normal"
    return "initial scan"


def tilt_angle(probe_pose: np.ndarray, normal=(0.0, 0.0, 1.0)) -> float:
    """Tilt of the probe about its contact line (its x axis) from the skin's ``normal`` (map z:
    a flat skin), 0 when the probe stands along it."""
    x_axis, z_axis, normal = probe_pose[:3, 0], probe_pose[:3, 2], np.asarray(normal, dtype=float)
    elevation = np.cross(normal, x_axis)
    return math.atan2(-float(z_axis @ elevation), float(z_axis @ normal))
