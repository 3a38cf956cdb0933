"""Offline pixel-based volume reconstruction from tracked B-mode frames (thesis §5.1.4, extended).

Each frame comes with a ``pixel_to_reference`` matrix: homogeneous pixel coordinates
(column u, row v, 0, 1) → reference-frame position in metres. Every pixel kept by the clip
rectangle and fan mask is pasted into a regular grid, the way PLUS's vtkPlusPasteSliceIntoVolume
does it, so that results can be checked against PLUS's reference volumes:

* nearest: the pixel goes to the voxel whose centre is nearest (ties round up);
* linear: the pixel is splatted onto the 8 surrounding voxel centres with trilinear weights;
* compounding mean keeps PLUS's fixed-point accumulation buffer (256 per whole pixel) and its
  per-insertion integer rounding, max keeps the brightest pixel, latest the last one;
* hole filling fills voxels that no pixel reached (accumulation 0) with PLUS's kernels.

The inner loops are numba kernels: PLUS's compounding is sequential (each insertion rounds), and
a scalar loop over the ~10⁷ pixels of a sweep is both exact and fast.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from . import voxel_state
from .geometry import ImageGeometry

INTERPOLATIONS = ("nearest", "linear")
COMPOUNDINGS = ("mean", "max", "latest")
HOLE_FILLING_KINDS = ("stick", "nearest_neighbor", "gaussian", "gaussian_accumulation",
                      "distance_weight_inverse")

# PLUS's fixed-point accumulation buffer (vtkPlusPasteSliceIntoVolumeHelperCommon.h).
ACCUMULATION_MULTIPLIER = 256
ACCUMULATION_MAXIMUM = 65535
ACCUMULATION_THRESHOLD = ACCUMULATION_MAXIMUM - ACCUMULATION_MULTIPLIER

_MEAN, _MAX, _LATEST = 0, 1, 2
_COMPOUNDING_CODES = {"mean": _MEAN, "max": _MAX, "latest": _LATEST}

# The 13 stick directions of PLUS's STICK hole filler (both senses are walked).
STICK_DIRECTIONS = np.array([
    [1, 0, 0], [0, 1, 0], [0, 0, 1],
    [1, 1, 0], [1, 0, 1], [0, 1, 1],
    [1, -1, 0], [1, 0, -1], [0, 1, -1],
    [1, 1, 1], [-1, 1, 1], [1, -1, 1], [-1, -1, 1],
], dtype=np.int64)


@dataclass(frozen=True)
class HoleFillingElement:
    """One hole-filling kernel; elements are tried in order until one fills the voxel.

    Sizes are in voxels: ``size`` is the cube edge of the neighbourhood kernels (odd),
    ``stick_length_limit`` the longest stick (hole plus both ends) the STICK kernel tries.
    """

    kind: str = "stick"
    size: int = 3
    stdev: float = 1.0
    min_known_ratio: float = 0.0
    stick_length_limit: int = 9
    sticks_to_use: int = 1

    def validate(self) -> None:
        if self.kind not in HOLE_FILLING_KINDS:
            raise ValueError(f"hole filling kind {self.kind!r} must be one of {HOLE_FILLING_KINDS}")
        if self.size < 1 or self.size % 2 == 0:
            raise ValueError(f"hole filling size {self.size} must be an odd integer ≥ 1")
        if not self.stdev > 0.0:
            raise ValueError(f"hole filling stdev {self.stdev} must be > 0 voxels")
        if not 0.0 <= self.min_known_ratio <= 1.0:
            raise ValueError(f"hole filling min_known_ratio {self.min_known_ratio} must be in [0, 1]")
        if not 3 <= self.stick_length_limit <= 255:
            raise ValueError(f"stick_length_limit {self.stick_length_limit} must be in [3, 255] voxels")
        if self.sticks_to_use < 1:
            raise ValueError(f"sticks_to_use {self.sticks_to_use} must be ≥ 1")


@dataclass(frozen=True)
class ReconstructionConfig:
    """How frames become a volume. Pixel quantities are in image pixels (column, row).

    ``clip_size`` (0, 0) keeps the whole image. Like PLUS, the clip rectangle keeps columns
    ceil(origin) … floor(origin + size) inclusive. Fan clipping is on when a fan angle is non-zero:
    ``fan_angles`` (rad) bound the beams left/right of the image's row axis from ``fan_origin``,
    and pixels must lie between ``fan_radius_start`` and ``fan_radius_stop`` from it.
    ``origin`` (m, centre of the first voxel) and ``shape`` (voxels) fix the grid together; when
    both are None it is the bounding box of the clipped frames, as in PLUS.
    """

    spacing: tuple = (5e-4, 5e-4, 5e-4)
    interpolation: str = "nearest"
    compounding: str = "mean"
    fill_holes: bool = False
    hole_filling: tuple = (HoleFillingElement(),)
    clip_origin: tuple = (0, 0)
    clip_size: tuple = (0, 0)
    fan_angles: tuple = (0.0, 0.0)
    fan_origin: tuple = (0.0, 0.0)
    fan_radius_start: float = 0.0
    fan_radius_stop: float = 500.0
    origin: tuple | None = None
    shape: tuple | None = None

    def validate(self) -> None:
        if len(self.spacing) != 3 or not all(0.0 < s <= 0.1 for s in self.spacing):
            raise ValueError(f"spacing {self.spacing} must be 3 values in (0, 0.1] m")
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(f"interpolation {self.interpolation!r} must be one of {INTERPOLATIONS}")
        if self.compounding not in COMPOUNDINGS:
            raise ValueError(f"compounding {self.compounding!r} must be one of {COMPOUNDINGS}")
        if len(self.clip_origin) != 2 or len(self.clip_size) != 2 or min(self.clip_size) < 0:
            raise ValueError(f"clip_size {self.clip_size} must be 2 values ≥ 0 pixels (0 = no clip)")
        if len(self.fan_angles) != 2 or not all(abs(a) < np.pi / 2 for a in self.fan_angles):
            raise ValueError(f"fan_angles {self.fan_angles} must be 2 values in (−π/2, π/2) rad")
        if not 0.0 <= self.fan_radius_start < self.fan_radius_stop:
            raise ValueError(f"fan radii must satisfy 0 ≤ fan_radius_start ({self.fan_radius_start}) "
                             f"< fan_radius_stop ({self.fan_radius_stop}) pixels")
        if (self.origin is None) != (self.shape is None):
            raise ValueError("origin and shape must be given together (or both None)")
        if self.origin is not None and len(self.origin) != 3:
            raise ValueError(f"origin {self.origin} must be 3 values in m")
        if self.shape is not None and (len(self.shape) != 3 or min(self.shape) < 1):
            raise ValueError(f"shape {self.shape} must be 3 voxel counts ≥ 1")
        if self.fill_holes and not self.hole_filling:
            raise ValueError("fill_holes needs at least one hole_filling element")
        for element in self.hole_filling:
            element.validate()


@dataclass(frozen=True)
class VolumeGrid:
    """Regular grid in the reference frame: voxel [i, j, k] has its centre at
    origin + direction · (spacing ⊙ [i, j, k]) (VTK / ITK / NIfTI convention)."""

    origin: tuple
    spacing: tuple
    shape: tuple
    direction: tuple = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))

    def affine(self) -> np.ndarray:
        """4×4 map from voxel index [i, j, k, 1] to reference position in metres."""
        affine = np.eye(4)
        affine[:3, :3] = np.asarray(self.direction, dtype=float) * np.asarray(self.spacing, dtype=float)
        affine[:3, 3] = self.origin
        return affine


@dataclass
class Volume:
    """Scalar volume indexed ``data[i, j, k]`` along the grid's x, y, z axes."""

    data: np.ndarray
    grid: VolumeGrid


@dataclass
class Reconstruction:
    volume: Volume
    accumulation: np.ndarray  # PLUS-style weights per voxel before hole filling (0 = never hit)
    frames_used: int = 0
    voxels_filled: int = 0


def pixel_to_probe_matrix(geometry: ImageGeometry) -> np.ndarray:
    """4×4 form of ImageGeometry.pixel_to_probe (thesis eq. 4.3): (u, v, 0, 1) → probe, metres."""
    corners = geometry.pixel_to_probe([0.0, 1.0, 0.0], [0.0, 0.0, 1.0])
    matrix = np.eye(4)
    matrix[:3, 0] = corners[1] - corners[0]
    matrix[:3, 1] = corners[2] - corners[0]
    matrix[:3, 2] = np.cross(matrix[:3, 0], matrix[:3, 1])
    matrix[:3, 3] = corners[0]
    return matrix


def pixel_mask(rows: int, columns: int, config: ReconstructionConfig) -> np.ndarray:
    """Pixels that PLUS would paste: the clip rectangle intersected with the fan (rows × columns)."""
    u = np.arange(columns)[None, :]
    v = np.arange(rows)[:, None]
    if config.clip_size[0] > 0 and config.clip_size[1] > 0:
        x0, y0 = config.clip_origin
        mask = ((u >= np.ceil(x0)) & (u <= np.floor(x0 + config.clip_size[0]))
                & (v >= np.ceil(y0)) & (v <= np.floor(y0 + config.clip_size[1])))
    else:
        mask = np.ones((rows, columns), dtype=bool)
    left, right = sorted(np.tan(config.fan_angles))
    if left == 0.0 and right == 0.0:
        return mask
    fx, fy = config.fan_origin
    y = v - fy
    start = np.ceil(left * y + fx + 1.0)
    end = np.floor(right * y + fx - 1.0)
    squared_stop = config.fan_radius_stop ** 2 - y * y
    half_stop = np.sqrt(np.maximum(squared_stop, 0.0))
    start = np.maximum(start, np.ceil(fx - half_stop + 1.0))
    end = np.minimum(end, np.floor(fx + half_stop - 1.0))
    fan = (u >= start) & (u <= end) & (squared_stop >= 0.0)
    squared_start = config.fan_radius_start ** 2 - y * y
    half_start = np.sqrt(np.maximum(squared_start, 0.0))
    near = ((squared_start > 0.0) & (u >= np.ceil(fx - half_start + 1.0))
            & (u <= np.floor(fx + half_start - 1.0)))
    return mask & fan & ~near


def grid_from_frames(pixel_to_reference: np.ndarray, rows: int, columns: int,
                     config: ReconstructionConfig) -> VolumeGrid:
    """Output grid: the config's origin/shape, else the bounding box of the clipped image corners
    (pixel centres) over all frames, origin at its minimum corner and round((max − min) / spacing)
    + 1 voxels per axis, so voxel cubes cover the box to within half a voxel. This reproduces the
    grids of PLUS's reference volumes (current PLUS uses ceil and snaps the origin to multiples of
    the spacing; the reference data predate that)."""
    spacing = tuple(float(s) for s in config.spacing)
    if config.origin is not None:
        return VolumeGrid(tuple(float(o) for o in config.origin), spacing,
                          tuple(int(n) for n in config.shape))
    u0, u1, v0, v1 = 0.0, columns - 1.0, 0.0, rows - 1.0
    if config.clip_size[0] > 0 and config.clip_size[1] > 0:
        u0 = max(u0, config.clip_origin[0])
        u1 = min(u1, config.clip_origin[0] + config.clip_size[0])
        v0 = max(v0, config.clip_origin[1])
        v1 = min(v1, config.clip_origin[1] + config.clip_size[1])
    corners = np.array([[u0, v0, 0, 1], [u0, v1, 0, 1], [u1, v0, 0, 1], [u1, v1, 0, 1]], dtype=float)
    points = np.einsum("fij,cj->fci", np.asarray(pixel_to_reference, dtype=float), corners)[..., :3]
    points = points.reshape(-1, 3)
    if len(points) == 0:
        raise ValueError("no frame with a valid pose: the output grid cannot be sized")
    low, high = points.min(axis=0), points.max(axis=0)
    shape = tuple(int(np.floor((hi - lo) / s + 0.5)) + 1 for lo, hi, s in zip(low, high, spacing))
    return VolumeGrid(tuple(float(x) for x in low), spacing, shape)


@numba.njit(cache=True, nogil=True)
def _paste_nearest(frames, matrices, valid, mask, out, acc, mode):
    n, rows, columns = frames.shape
    nx, ny, nz = out.shape
    for f in range(n):
        if not valid[f]:
            continue
        m = matrices[f]
        for v in range(rows):
            bx = m[0, 3] + v * m[0, 1]
            by = m[1, 3] + v * m[1, 1]
            bz = m[2, 3] + v * m[2, 1]
            for u in range(columns):
                if not mask[v, u]:
                    continue
                i = int(np.floor(bx + u * m[0, 0] + 0.5))
                j = int(np.floor(by + u * m[1, 0] + 0.5))
                k = int(np.floor(bz + u * m[2, 0] + 0.5))
                if i < 0 or j < 0 or k < 0 or i >= nx or j >= ny or k >= nz:
                    continue
                value = frames[f, v, u]
                if mode == _MEAN:
                    a = np.int64(acc[i, j, k])
                    if a <= ACCUMULATION_THRESHOLD:
                        new_a = a + ACCUMULATION_MULTIPLIER
                        out[i, j, k] = ((np.int64(value) * ACCUMULATION_MULTIPLIER + np.int64(out[i, j, k]) * a)
                                        // new_a)
                        acc[i, j, k] = new_a
                    else:
                        # PLUS's overflow branch: recursive filter, nearly 'latest'
                        out[i, j, k] = int(0.99609375 * value + 0.00390625 * out[i, j, k])
                elif mode == _MAX:
                    if value > out[i, j, k]:
                        out[i, j, k] = value
                    acc[i, j, k] = ACCUMULATION_MULTIPLIER
                else:
                    out[i, j, k] = value
                    acc[i, j, k] = ACCUMULATION_MULTIPLIER


@numba.njit(cache=True, nogil=True)
def _paste_linear(frames, matrices, valid, mask, out, acc, mode):
    n, rows, columns = frames.shape
    nx, ny, nz = out.shape
    for f in range(n):
        if not valid[f]:
            continue
        m = matrices[f]
        for v in range(rows):
            bx = m[0, 3] + v * m[0, 1]
            by = m[1, 3] + v * m[1, 1]
            bz = m[2, 3] + v * m[2, 1]
            for u in range(columns):
                if not mask[v, u]:
                    continue
                x = bx + u * m[0, 0]
                y = by + u * m[1, 0]
                z = bz + u * m[2, 0]
                x0 = np.floor(x)
                y0 = np.floor(y)
                z0 = np.floor(z)
                fx = x - x0
                fy = y - y0
                fz = z - z0
                i0 = int(x0)
                j0 = int(y0)
                k0 = int(z0)
                i1 = i0 + (1 if fx != 0.0 else 0)
                j1 = j0 + (1 if fy != 0.0 else 0)
                k1 = k0 + (1 if fz != 0.0 else 0)
                if i0 < 0 or j0 < 0 or k0 < 0 or i1 >= nx or j1 >= ny or k1 >= nz:
                    continue
                value = frames[f, v, u]
                for corner in range(7, -1, -1):
                    wx = fx if corner & 4 else 1.0 - fx
                    wy = fy if corner & 2 else 1.0 - fy
                    wz = fz if corner & 1 else 1.0 - fz
                    w = wx * wy * wz
                    if w == 0.0:
                        continue
                    i = i1 if corner & 4 else i0
                    j = j1 if corner & 2 else j0
                    k = k1 if corner & 1 else k0
                    a = acc[i, j, k] / ACCUMULATION_MULTIPLIER
                    if mode == _MEAN:
                        total = w + a
                        out[i, j, k] = int(np.floor((w * value + a * out[i, j, k]) / total + 0.5))
                        a = total * ACCUMULATION_MULTIPLIER
                    elif w >= 0.125 and (mode == _LATEST or value > out[i, j, k]):
                        # PLUS applies max / latest only to corners with at least 1/8 of the pixel.
                        out[i, j, k] = value
                        a = w * ACCUMULATION_MULTIPLIER
                    else:
                        continue
                    acc[i, j, k] = (ACCUMULATION_MAXIMUM if a >= ACCUMULATION_MAXIMUM
                                    else int(np.floor(a + 0.5)))


@numba.njit(cache=True, nogil=True, parallel=True)
def _hit_distances(acc, senses, limit, distances):
    """distances[s, x, y, z]: steps from voxel (x, y, z) along sense s to the first voxel with
    non-zero accumulation, or ``limit`` when there is none within limit − 1 steps (the walk stops
    at the volume's edge, as PLUS's does). One sequential sweep per sense: each voxel reuses the
    answer of its neighbour along the sense, so each axis runs against the sense's component."""
    nx, ny, nz = acc.shape
    for s in numba.prange(senses.shape[0]):
        dx, dy, dz = senses[s, 0], senses[s, 1], senses[s, 2]
        for a in range(nx):
            x = nx - 1 - a if dx > 0 else a
            for b in range(ny):
                y = ny - 1 - b if dy > 0 else b
                for c in range(nz):
                    z = nz - 1 - c if dz > 0 else c
                    xn, yn, zn = x + dx, y + dy, z + dz
                    if xn < 0 or yn < 0 or zn < 0 or xn >= nx or yn >= ny or zn >= nz:
                        distances[s, x, y, z] = limit
                    elif acc[xn, yn, zn] != 0:
                        distances[s, x, y, z] = 1
                    else:
                        distances[s, x, y, z] = min(distances[s, xn, yn, zn] + 1, limit)


@numba.njit(cache=True, nogil=True, parallel=True)
def _fill_sticks(volume, todo, out, done, distances, directions, length_limit, sticks_to_use):
    nx, ny, nz = volume.shape
    count = directions.shape[0]
    for x in numba.prange(nx):
        values = np.zeros(count)
        weights = np.zeros(count)
        for y in range(ny):
            for z in range(nz):
                if not todo[x, y, z]:
                    continue
                for s in range(count):
                    weights[s] = 0.0
                    # PLUS walks forward at most length_limit − 1 voxels, then backward at most
                    # length_limit − 1 − forward: the stick, hole included, fits the limit.
                    forward = np.int64(distances[s, x, y, z])
                    if forward >= length_limit:
                        continue
                    reverse = np.int64(distances[s + count, x, y, z])
                    if reverse > length_limit - 1 - forward:
                        continue
                    dx, dy, dz = directions[s, 0], directions[s, 1], directions[s, 2]
                    forward_value = volume[x + forward * dx, y + forward * dy, z + forward * dz]
                    reverse_value = volume[x - reverse * dx, y - reverse * dy, z - reverse * dz]
                    total = forward + reverse + 1.0
                    weight_forward = (reverse + 1.0) / total
                    # PLUS stores each stick's value in the voxel type (truncation).
                    values[s] = np.floor((1.0 - weight_forward) * reverse_value
                                         + weight_forward * forward_value)
                    weights[s] = 1.0 / (total * np.sqrt(dx * dx + dy * dy + dz * dz))
                used = 0
                weighted = 0.0
                total_weight = 0.0
                while used < sticks_to_use:
                    best = 0.0
                    for s in range(count):
                        if weights[s] > best:
                            best = weights[s]
                    if best == 0.0:
                        break
                    for s in range(count):
                        if weights[s] == best:
                            weighted += values[s] * weights[s]
                            total_weight += weights[s]
                            used += 1
                            weights[s] = 0.0
                if total_weight != 0.0:
                    out[x, y, z] = int(weighted / total_weight)
                    done[x, y, z] = True


@numba.njit(cache=True, nogil=True)
def _fill_kernel(volume, acc, todo, out, done, kernel, use_accumulation, min_known_ratio):
    nx, ny, nz = volume.shape
    size = kernel.shape[0]
    half = (size - 1) // 2
    cube = size * size * size
    for x in range(nx):
        for y in range(ny):
            for z in range(nz):
                if not todo[x, y, z]:
                    continue
                intensity = 0.0
                weight_sum = 0.0
                known = 0
                for a in range(size):
                    xs = x - half + a
                    if xs < 0 or xs >= nx:
                        continue
                    for b in range(size):
                        ys = y - half + b
                        if ys < 0 or ys >= ny:
                            continue
                        for c in range(size):
                            zs = z - half + c
                            if zs < 0 or zs >= nz or acc[xs, ys, zs] == 0:
                                continue
                            w = np.float64(kernel[a, b, c])
                            if use_accumulation:
                                w *= acc[xs, ys, zs]
                            intensity += volume[xs, ys, zs] * w
                            weight_sum += w
                            known += 1
                if weight_sum != 0.0 and known / cube > min_known_ratio:
                    out[x, y, z] = int(intensity / weight_sum)
                    done[x, y, z] = True


@numba.njit(cache=True, nogil=True)
def _fill_nearest(volume, acc, todo, out, done, max_range, min_known_ratio, size):
    nx, ny, nz = volume.shape
    cube = size * size * size
    for x in range(nx):
        for y in range(ny):
            for z in range(nz):
                if not todo[x, y, z]:
                    continue
                intensity = 0.0
                known = 0
                for r in range(1, max_range + 1):
                    for xs in range(max(x - r, 0), min(x + r, nx - 1) + 1):
                        for ys in range(max(y - r, 0), min(y + r, ny - 1) + 1):
                            for zs in range(max(z - r, 0), min(z + r, nz - 1) + 1):
                                if acc[xs, ys, zs] != 0:
                                    intensity += volume[xs, ys, zs]
                                    known += 1
                    if known > 0:
                        break
                if known > 0 and known / cube > min_known_ratio:
                    out[x, y, z] = int(intensity / known)
                    done[x, y, z] = True


def _neighbourhood_kernel(element: HoleFillingElement) -> np.ndarray:
    """float32 weights over the size³ cube, as PLUS allocates them."""
    offsets = np.arange(element.size) - (element.size - 1) / 2.0
    squared = (offsets[:, None, None] ** 2 + offsets[None, :, None] ** 2 + offsets[None, None, :] ** 2)
    if element.kind == "distance_weight_inverse":
        with np.errstate(divide="ignore"):
            kernel = np.where(squared > 0, 1.0 / np.sqrt(squared), 0.0)
    else:
        stdev = element.stdev
        kernel = np.exp(-squared / (2.0 * stdev * stdev)) / ((2.0 * np.pi) ** 1.5 * stdev ** 3)
    return kernel.astype(np.float32)


def fill_holes(data: np.ndarray, accumulation: np.ndarray,
               elements: tuple[HoleFillingElement, ...]) -> tuple[np.ndarray, int]:
    """PLUS's vtkPlusFillHolesInVolume: each voxel with zero accumulation gets the value of the
    first element that succeeds, computed from the unfilled volume; the rest become 0.
    Returns the filled copy and the number of voxels filled.

    STICK first tabulates, for each of its 26 walking senses, the distance from every voxel to the
    next hit voxel (26 bytes per voxel), which makes each stick an O(1) look-up instead of a walk."""
    out = data.copy()
    holes = accumulation == 0
    out[holes] = 0
    done = np.zeros(data.shape, dtype=bool)
    for element in elements:
        element.validate()
        todo = holes & ~done
        if element.kind == "stick":
            distances = np.empty((2 * len(STICK_DIRECTIONS),) + data.shape, dtype=np.uint8)
            _hit_distances(accumulation, np.concatenate([STICK_DIRECTIONS, -STICK_DIRECTIONS]),
                           element.stick_length_limit, distances)
            _fill_sticks(data, todo, out, done, distances, STICK_DIRECTIONS,
                         element.stick_length_limit, element.sticks_to_use)
        elif element.kind == "nearest_neighbor":
            _fill_nearest(data, accumulation, todo, out, done, (element.size - 1) // 2,
                          element.min_known_ratio, element.size)
        else:
            _fill_kernel(data, accumulation, todo, out, done, _neighbourhood_kernel(element),
                         element.kind == "gaussian_accumulation", element.min_known_ratio)
    return out, int(np.count_nonzero(done))


class VolumeCompounder:
    """Pastes frames into one grid; frames may come in chunks, so that a long recording need not
    be held in memory. Chunks must arrive in time order: mean and latest depend on it."""

    def __init__(self, grid: VolumeGrid, config: ReconstructionConfig, rows: int, columns: int,
                 dtype=np.uint8, mask: np.ndarray | None = None):
        config.validate()
        self.grid = grid
        self.config = config
        self.keep = pixel_mask(rows, columns, config)
        if mask is not None:
            self.keep &= np.asarray(mask, dtype=bool)
        self.data = np.zeros(grid.shape, dtype=dtype)
        self.accumulation = np.zeros(grid.shape, dtype=np.uint16)
        self.frames_used = 0
        self._reference_to_voxel = np.linalg.inv(grid.affine())

    def add(self, frames: np.ndarray, pixel_to_reference: np.ndarray,
            valid: np.ndarray | None = None) -> None:
        """Paste n frames (n × rows × columns) with their n × 4 × 4 pixel → reference matrices."""
        frames = np.asarray(frames)
        if frames.ndim != 3 or frames.shape[1:] != self.keep.shape or frames.dtype != self.data.dtype:
            raise ValueError(f"frames must be n × {self.keep.shape[0]} × {self.keep.shape[1]} "
                             f"{self.data.dtype}, got {frames.shape} {frames.dtype}")
        matrices = np.asarray(pixel_to_reference, dtype=float)
        if matrices.shape != (len(frames), 4, 4):
            raise ValueError(f"pixel_to_reference must be {len(frames)} × 4 × 4, got {matrices.shape}")
        valid = np.ones(len(frames), dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
        pixel_to_voxel = self._reference_to_voxel[None] @ matrices
        paste = _paste_linear if self.config.interpolation == "linear" else _paste_nearest
        paste(np.ascontiguousarray(frames), np.ascontiguousarray(pixel_to_voxel[:, :3, :]), valid,
              np.ascontiguousarray(self.keep), self.data, self.accumulation,
              _COMPOUNDING_CODES[self.config.compounding])
        self.frames_used += int(np.count_nonzero(valid))

    def result(self) -> Reconstruction:
        """The volume so far, hole-filled when the config asks for it."""
        data, filled = self.data.copy(), 0
        if self.config.fill_holes:
            data, filled = fill_holes(self.data, self.accumulation, self.config.hole_filling)
        return Reconstruction(volume=Volume(data, self.grid), accumulation=self.accumulation.copy(),
                              frames_used=self.frames_used, voxels_filled=filled)


def reconstruct(frames: np.ndarray, pixel_to_reference: np.ndarray, config: ReconstructionConfig,
                valid: np.ndarray | None = None, mask: np.ndarray | None = None,
                grid: VolumeGrid | None = None) -> Reconstruction:
    """Paste ``frames`` (n × rows × columns, integer pixels) into a volume.

    ``pixel_to_reference`` is n × 4 × 4 (pixel → metres); frames with ``valid`` False are skipped
    (PLUS skips frames whose transform status is not OK). ``mask`` (rows × columns) further limits
    the pixels, e.g. ImageGeometry.fan_mask(); the config's clip rectangle and fan always apply.
    ``grid`` defaults to :func:`grid_from_frames` over the valid frames.
    """
    frames = np.asarray(frames)
    if frames.ndim != 3 or not np.issubdtype(frames.dtype, np.integer):
        raise ValueError(f"frames must be an n × rows × columns integer array, got {frames.shape} "
                         f"{frames.dtype}")
    matrices = np.asarray(pixel_to_reference, dtype=float)
    valid = np.ones(len(frames), dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    rows, columns = frames.shape[1:]
    if grid is None:
        grid = grid_from_frames(matrices[valid], rows, columns, config)
    compounder = VolumeCompounder(grid, config, rows, columns, dtype=frames.dtype, mask=mask)
    compounder.add(frames, matrices, valid)
    return compounder.result()


def labelled_point_cloud(labels: np.ndarray, pixel_to_reference: np.ndarray,
                         keep: tuple = (voxel_state.INCLUSION, voxel_state.OBSTACLE),
                         valid: np.ndarray | None = None, mask: np.ndarray | None = None,
                         thinning: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Reference-frame points (metres) and labels of the pixels whose label is in ``keep``
    (thesis §5.1.4: each informative pixel becomes a point).

    ``labels`` is n × rows × columns of voxel_state values. With ``thinning`` (m) one point per
    label and thinning-sized cube is kept (the centroid of its pixels), which bounds the size of
    a dense sweep's cloud.
    """
    labels = np.asarray(labels)
    matrices = np.asarray(pixel_to_reference, dtype=float)
    if labels.ndim != 3 or matrices.shape != (len(labels), 4, 4):
        raise ValueError(f"labels {labels.shape} and pixel_to_reference {matrices.shape} do not match")
    if labels.size and not 0 <= int(labels.min()) <= int(labels.max()) <= 255:
        raise ValueError("labels must be voxel_state values in [0, 255]")
    valid = np.ones(len(labels), dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    keep_mask = np.ones(labels.shape[1:], dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    wanted = np.asarray(keep, dtype=labels.dtype)
    chunks, chunk_labels = [], []
    for frame in np.flatnonzero(valid):
        v, u = np.nonzero(np.isin(labels[frame], wanted) & keep_mask)
        m = matrices[frame]
        chunks.append(np.outer(u, m[:3, 0]) + np.outer(v, m[:3, 1]) + m[:3, 3])
        chunk_labels.append(labels[frame, v, u])
    points = np.concatenate(chunks) if chunks else np.zeros((0, 3))
    point_labels = np.concatenate(chunk_labels) if chunks else np.zeros(0, dtype=labels.dtype)
    if thinning is None or len(points) == 0:
        return points, point_labels
    if not thinning > 0.0:
        raise ValueError(f"thinning {thinning} must be > 0 m")
    cells = np.floor(points / thinning).astype(np.int64)
    cells -= cells.min(axis=0)
    extent = cells.max(axis=0) + 1
    keys = ((cells[:, 0] * extent[1] + cells[:, 1]) * extent[2] + cells[:, 2]) * 256 + point_labels
    unique, inverse = np.unique(keys, return_inverse=True)
    counts = np.bincount(inverse, minlength=len(unique))[:, None]
    sums = np.stack([np.bincount(inverse, weights=points[:, a], minlength=len(unique))
                     for a in range(3)], axis=1)
    return sums / counts, (unique % 256).astype(labels.dtype)
