"""Phantoms made of simple shapes with acoustic materials: what is where, for the B-mode
renderer and for ground truth (material at a point, true voxel states).

A phantom is a default ``medium`` below the skin, a list of shapes (later shapes override
earlier ones) and the material ``above`` the skin (air). The skin is flat at ``surface_z``, or a
curved ``skin`` (the top of a cylinder or an ellipsoid body, or a height map), held as a
``planner.Surface`` sampled finely. Outside its ``bounds`` the phantom repeats its boundary: the
medium continues sideways and whatever fills the bottom layer continues downwards.
"""
from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
import yaml

from .. import voxel_state
from ..config import from_mapping
from ..geometry import rot_x, rot_y, rot_z
from ..planner import Surface
from ..validation import check_range
from ..voxel_map import VoxelMap

STATES = {"background": voxel_state.BACKGROUND, "inclusion": voxel_state.INCLUSION,
          "obstacle": voxel_state.OBSTACLE}

Vector = tuple[float, float, float]

# Points evaluated at once when a shape is voxelised or queried (bounds temporary memory).
_CHUNK_POINTS = 1 << 20
# m of a curved skin's region grid above the skin that still holds the tissue below: the coupling
# gel. A flat skin's grid ends at the skin and a face just above it gathers the top layer; this
# gives a face on a curved skin the same (at least the renderer's default coupling_gap, 1 mm).
GEL_THICKNESS = 2.0e-3


@dataclass(frozen=True)
class Material:
    """Acoustic properties, named like the spatial models of PLUS's simulated US device."""

    name: str
    speed_of_sound: float = 1540.0  # m/s
    density: float = 1000.0         # kg/m³
    attenuation: float = 0.5        # dB/cm/MHz, intensity, absorption + scattering
    backscatter: float = 0.01       # 1/m: fraction of the local intensity scattered back per metre
    specular: float = 0.5           # fraction of the interface-reflected intensity in the specular lobe
    diffuse: float = 0.2            # fraction of the interface-reflected intensity returned diffusely
    echo_length: float = 3.0e-4     # m over which the echo of a surface entering it falls by 10 dB
    state: str = "background"       # ground-truth voxel state: background, inclusion or obstacle

    @property
    def impedance(self) -> float:
        """Acoustic impedance in rayl (kg/(m²·s))."""
        return self.density * self.speed_of_sound

    def validate(self) -> None:
        checks = [("speed_of_sound", self.speed_of_sound > 0.0, "> 0 m/s"),
                  ("density", self.density > 0.0, "> 0 kg/m³"),
                  ("attenuation", self.attenuation >= 0.0, ">= 0 dB/cm/MHz"),
                  ("backscatter", self.backscatter >= 0.0, ">= 0 1/m"),
                  ("specular", 0.0 <= self.specular <= 1.0, "in [0, 1]"),
                  ("diffuse", 0.0 <= self.diffuse <= 1.0, "in [0, 1]"),
                  ("echo_length", 1e-5 <= self.echo_length <= 1e-2, "in [1e-5, 1e-2] m"),
                  ("state", self.state in STATES, f"one of {sorted(STATES)}")]
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(f"parameter 'materials/{self.name}/{name}' = {getattr(self, name)!r}: {allowed}")


def rotation_from_rpy(rpy) -> np.ndarray:
    """Fixed-axis roll, pitch, yaw (REP-103): R = Rz(yaw) · Ry(pitch) · Rx(roll)."""
    roll, pitch, yaw = (float(a) for a in rpy)
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def _unit(vectors: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(vectors, axis=-1, keepdims=True)
    return vectors / np.maximum(norm, 1e-12)


def _in_frame(points, center: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Points in a shape's own frame (one matrix product over all points, whatever their shape)."""
    points = np.asarray(points, dtype=float)
    return ((points.reshape(-1, 3) - center) @ rotation).reshape(points.shape)


class Shape:
    """Closed solid: inside test, outward surface normal, approximate signed distance, bounds."""

    def contains(self, points: np.ndarray) -> np.ndarray:
        return self.signed_distance(points) <= 0.0

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def normal(self, points: np.ndarray) -> np.ndarray:
        """Outward unit normal of the nearest surface, for points on or near it."""
        raise NotImplementedError

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    @property
    def axis_aligned_box(self) -> bool:
        """True when the voxeliser may fill the shape's bounds directly."""
        return False


class Box(Shape):
    def __init__(self, center, size, rotation: np.ndarray | None = None):
        self.center = np.asarray(center, dtype=float)
        self.half = 0.5 * np.asarray(size, dtype=float)
        self.rotation = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)

    def _local(self, points):
        return _in_frame(points, self.center, self.rotation)

    def signed_distance(self, points):
        return np.max(np.abs(self._local(points)) - self.half, axis=-1)

    def normal(self, points):
        local = self._local(points)
        face = np.argmax(np.abs(local) - self.half, axis=-1)
        n_local = np.zeros_like(local)
        np.put_along_axis(n_local, face[..., None],
                          np.sign(np.take_along_axis(local, face[..., None], axis=-1)) + 0.0, axis=-1)
        n_local[np.all(n_local == 0.0, axis=-1), 2] = 1.0
        return n_local @ self.rotation.T

    def bounds(self):
        extent = np.abs(self.rotation) @ self.half
        return self.center - extent, self.center + extent

    @property
    def axis_aligned_box(self) -> bool:
        return bool(np.allclose(self.rotation, np.eye(3)))


class Ellipsoid(Shape):
    def __init__(self, center, radii, rotation: np.ndarray | None = None):
        self.center = np.asarray(center, dtype=float)
        self.radii = np.asarray(radii, dtype=float)
        self.rotation = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)

    def _local(self, points):
        return _in_frame(points, self.center, self.rotation)

    def signed_distance(self, points):
        scaled = np.linalg.norm(self._local(points) / self.radii, axis=-1)
        return (scaled - 1.0) * self.radii.min()

    def normal(self, points):
        gradient = self._local(points) / self.radii ** 2
        gradient[np.all(gradient == 0.0, axis=-1), 2] = 1.0
        return _unit(gradient @ self.rotation.T)

    def bounds(self):
        extent = np.sqrt((self.rotation ** 2) @ (self.radii ** 2))
        return self.center - extent, self.center + extent


class Cylinder(Shape):
    """Rod between two end points (flat caps)."""

    def __init__(self, start, end, radius: float):
        self.start = np.asarray(start, dtype=float)
        self.end = np.asarray(end, dtype=float)
        self.radius = float(radius)
        axis = self.end - self.start
        self.length = float(np.linalg.norm(axis))
        self.axis = axis / self.length

    def _parts(self, points):
        relative = np.asarray(points, dtype=float) - self.start
        along = (relative.reshape(-1, 3) @ self.axis).reshape(relative.shape[:-1])
        radial = relative - along[..., None] * self.axis
        return along, radial

    def signed_distance(self, points):
        along, radial = self._parts(points)
        side = np.linalg.norm(radial, axis=-1) - self.radius
        return np.maximum(side, np.maximum(-along, along - self.length))

    def normal(self, points):
        along, radial = self._parts(points)
        side = np.linalg.norm(radial, axis=-1) - self.radius
        cap = np.maximum(-along, along - self.length)
        cap_normal = np.where((along < 0.5 * self.length)[..., None], -self.axis, self.axis)
        return np.where((side >= cap)[..., None], _unit(radial), cap_normal)

    def bounds(self):
        extent = self.radius * np.sqrt(np.clip(1.0 - self.axis ** 2, 0.0, 1.0))
        lo = np.minimum(self.start, self.end) - extent
        hi = np.maximum(self.start, self.end) + extent
        return lo, hi


class Union(Shape):
    def __init__(self, members: list[Shape]):
        if not members:
            raise ValueError("union: members must hold at least one shape")
        self.members = list(members)

    def signed_distance(self, points):
        return np.min([m.signed_distance(points) for m in self.members], axis=0)

    def normal(self, points):
        distances = np.stack([m.signed_distance(points) for m in self.members])
        nearest = np.argmin(np.abs(distances), axis=0)
        normals = np.stack([m.normal(points) for m in self.members])
        return np.take_along_axis(normals, nearest[None, ..., None], axis=0)[0]

    def bounds(self):
        lows, highs = zip(*(m.bounds() for m in self.members))
        return np.min(lows, axis=0), np.max(highs, axis=0)


@dataclass(frozen=True, kw_only=True)
class _ShapeSpec:
    """Keys of every shape entry of the phantom YAML: its type and, for a top-level entry, its
    region name and material (union members take their union's)."""

    type: str
    name: str = ""
    material: str = ""


@dataclass(frozen=True, kw_only=True)
class _BoxSpec(_ShapeSpec):
    center: Vector
    size: Vector
    rpy: Vector = (0.0, 0.0, 0.0)

    def build(self, section: str) -> Shape:
        _check_positive(f"{section}/size", self.size)
        return Box(self.center, self.size, rotation_from_rpy(self.rpy))


@dataclass(frozen=True, kw_only=True)
class _EllipsoidSpec(_ShapeSpec):
    center: Vector
    radii: Vector
    rpy: Vector = (0.0, 0.0, 0.0)

    def build(self, section: str) -> Shape:
        _check_positive(f"{section}/radii", self.radii)
        return Ellipsoid(self.center, self.radii, rotation_from_rpy(self.rpy))


@dataclass(frozen=True, kw_only=True)
class _SphereSpec(_ShapeSpec):
    center: Vector
    radius: float

    def build(self, section: str) -> Shape:
        _check_positive(f"{section}/radius", (self.radius,))
        return Ellipsoid(self.center, [self.radius] * 3)


@dataclass(frozen=True, kw_only=True)
class _CylinderSpec(_ShapeSpec):
    start: Vector
    end: Vector
    radius: float

    def build(self, section: str) -> Shape:
        _check_positive(f"{section}/radius", (self.radius,))
        if self.start == self.end:
            raise ValueError(f"parameter '{section}/end' = {list(self.end)}: a point other than start")
        return Cylinder(self.start, self.end, self.radius)


@dataclass(frozen=True, kw_only=True)
class _UnionSpec(_ShapeSpec):
    members: tuple[dict, ...]

    def build(self, section: str) -> Shape:
        if not self.members:
            raise ValueError(f"parameter '{section}/members' = []: at least one shape")
        names = [f"{section}/members/{i}" for i in range(len(self.members))]
        return Union([_shape_spec(member, name, member=True).build(name) for member, name in zip(self.members, names)])


_SHAPES = {"box": _BoxSpec, "ellipsoid": _EllipsoidSpec, "sphere": _SphereSpec,
           "cylinder": _CylinderSpec, "rod": _CylinderSpec, "union": _UnionSpec}


def _check_positive(name: str, values: tuple) -> None:
    if not all(v > 0.0 for v in values):
        given, allowed = (values[0], "> 0 m") if len(values) == 1 else (list(values), "> 0 m each")
        raise ValueError(f"parameter '{name}' = {given}: {allowed}")


def _shape_spec(spec: dict, section: str, member: bool) -> _ShapeSpec:
    """The checked keys of one shape entry (type box, ellipsoid, sphere, cylinder/rod or union)."""
    kind = spec.get("type")
    if not isinstance(kind, str) or kind not in _SHAPES:
        raise ValueError(f"parameter '{section}/type' = {kind!r}: one of {', '.join(_SHAPES)}")
    entry = from_mapping(_SHAPES[kind], spec, section)
    for key in ("name", "material") if member else ():
        if key in spec:
            raise ValueError(f"parameter '{section}/{key}' = {spec[key]!r}: not for a union member "
                             "(it takes the union's)")
    if not member and not entry.material:
        raise ValueError(f"parameter '{section}/material' is missing: the name of one of the materials")
    return entry


@dataclass(frozen=True, kw_only=True)
class _CylinderSkinSpec:
    """The top of a cylindrical body (a forearm): its axis runs horizontally through ``center``
    along ``axis``; beyond the body's sides the skin stays at the axis height."""

    type: str
    center: Vector
    axis: Vector
    radius: float
    spacing: float = 5.0e-4

    def heights(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        _check_positive("skin/radius", (self.radius,))
        axis = np.asarray(self.axis, dtype=float)
        if abs(axis[2]) > 1e-12 or np.hypot(axis[0], axis[1]) < 1e-12:
            raise ValueError(f"parameter 'skin/axis' = {list(self.axis)}: a horizontal direction (z = 0)")
        axis /= np.linalg.norm(axis)
        across = (x - self.center[0]) * -axis[1] + (y - self.center[1]) * axis[0]
        return self.center[2] + np.sqrt(np.maximum(self.radius ** 2 - across ** 2, 0.0))


@dataclass(frozen=True, kw_only=True)
class _EllipsoidSkinSpec:
    """The top of an axis-aligned ellipsoidal body (a neck, a belly); beyond its outline the skin
    stays at the centre's height."""

    type: str
    center: Vector
    radii: Vector
    spacing: float = 5.0e-4

    def heights(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        _check_positive("skin/radii", self.radii)
        inside = 1.0 - ((x - self.center[0]) / self.radii[0]) ** 2 - ((y - self.center[1]) / self.radii[1]) ** 2
        return self.center[2] + self.radii[2] * np.sqrt(np.maximum(inside, 0.0))


@dataclass(frozen=True, kw_only=True)
class _HeightMapSkinSpec:
    """Heights (m) on a grid: heights[i][j] at x = origin[0] + i·spacing, y = origin[1] + j·spacing."""

    type: str
    origin: tuple[float, float]
    spacing: float
    heights: tuple


_SKINS = {"cylinder": _CylinderSkinSpec, "ellipsoid": _EllipsoidSkinSpec, "height_map": _HeightMapSkinSpec}


def _skin_surface(spec: Mapping[str, Any], bounds_min: np.ndarray, bounds_max: np.ndarray) -> Surface:
    """The curved skin of the phantom YAML's ``skin`` section; a cylinder or an ellipsoid is
    sampled every ``spacing`` over the bounds (at 0.5 mm the bilinear heights of a 40 mm cylinder
    lie within 1 µm of it: spacing² / (8 radius))."""
    kind = spec.get("type") if isinstance(spec, Mapping) else None
    if not isinstance(kind, str) or kind not in _SKINS:
        raise ValueError(f"parameter 'skin/type' = {kind!r}: one of {', '.join(_SKINS)}")
    entry = from_mapping(_SKINS[kind], spec, "skin")
    if isinstance(entry, _HeightMapSkinSpec):
        check_range("skin/spacing", entry.spacing, 1e-5, 1.0)
        heights = np.asarray(entry.heights, dtype=float)
        if heights.ndim != 2 or min(heights.shape) < 2 or not np.isfinite(heights).all():
            raise ValueError("parameter 'skin/heights': a grid (list of rows) of at least 2 × 2 finite heights, m")
        return Surface(heights, entry.origin, entry.spacing)
    check_range("skin/spacing", entry.spacing, 1e-5, 0.01)
    count = np.ceil((bounds_max[:2] - bounds_min[:2]) / entry.spacing - 1e-9).astype(int) + 1
    x, y = (bounds_min[a] + np.arange(count[a]) * entry.spacing for a in range(2))
    return Surface(entry.heights(x[:, None], y[None, :]), tuple(bounds_min[:2]), entry.spacing)


@dataclass(frozen=True)
class _Bounds:
    min: Vector
    max: Vector


@dataclass(frozen=True)
class _PhantomSpec:
    """The phantom YAML's top level (see config/phantom_thesis.yaml); materials and shapes are
    checked entry by entry."""

    bounds: _Bounds
    medium: str
    materials: dict
    surface_z: float = math.nan       # m, the flat skin; or
    skin: dict = field(default_factory=dict)   # a curved one (type cylinder, ellipsoid or height_map)
    shapes: tuple[dict, ...] = ()
    above: str = "air"
    speckle_seed: int = 0
    name: str = "phantom"


@dataclass(frozen=True)
class RegionVolume:
    """Region index of every cell centre of a regular grid over the phantom's bounds."""

    data: np.ndarray      # (nx, ny, nz) uint8, 0 = medium, i = shape i − 1
    origin: np.ndarray    # corner of cell (0, 0, 0), m
    voxel_size: float     # m


class Phantom:
    """Materials placed by shapes. Region 0 is the medium, region i the i-th shape and the
    last region the material above the skin; material labels index ``materials``."""

    def __init__(self, materials: list[Material], medium: str, shapes: list[tuple[str, Shape, str]],
                 surface_z: float, bounds_min, bounds_max, above: str = "air", speckle_seed: int = 0,
                 name: str = "phantom", skin: Surface | None = None):
        """``skin`` None: flat at ``surface_z``; else ``surface_z`` is ignored and becomes the skin's
        highest point."""
        self.name = name
        self.materials = tuple(materials)
        for material in self.materials:
            material.validate()
        index = {m.name: i for i, m in enumerate(self.materials)}
        needed = [("medium", medium), ("above", above)]
        needed += [(f"shapes/{i}/material", material) for i, (_, _, material) in enumerate(shapes)]
        for key, material in needed:
            if material not in index:
                raise ValueError(f"parameter '{key}' = {material!r}: one of the materials {sorted(index)}")
        if len(shapes) > 250:
            raise ValueError(f"parameter 'shapes' (phantom {name!r}): at most 250 shapes, got {len(shapes)}")
        self.skin = Surface.flat(surface_z) if skin is None else skin
        self.surface_z = self.skin.top
        self.bounds_min = np.asarray(bounds_min, dtype=float)
        self.bounds_max = np.asarray(bounds_max, dtype=float)
        if not np.all(self.bounds_max > self.bounds_min):
            raise ValueError(f"parameter 'bounds/max' = {list(self.bounds_max)}: above bounds/min "
                             f"{list(self.bounds_min)} on every axis")
        # a sampled skin's top may round a hair above the bounds it was meant to touch
        if not self.bounds_min[2] < self.surface_z <= self.bounds_max[2] + (0.0 if self.skin.is_flat else 1e-9):
            key = "surface_z" if self.skin.is_flat else "skin (its highest point)"
            raise ValueError(f"parameter '{key}' = {self.surface_z}: in (bounds/min z, bounds/max z] = "
                             f"({self.bounds_min[2]}, {self.bounds_max[2]}]")
        self.speckle_seed = int(speckle_seed)
        self.region_names = ["medium"] + [n for n, _, _ in shapes] + ["above"]
        self.shapes = [shape for _, shape, _ in shapes]
        self.region_materials = np.array([index[medium]] + [index[m] for _, _, m in shapes] + [index[above]])
        self.above_region = len(self.region_names) - 1
        self._volumes: dict[float, RegionVolume] = {}

    @classmethod
    def from_dict(cls, spec: Mapping[str, Any] | None) -> "Phantom":
        """Phantom from the structure of the phantom YAML files (see config/phantom_thesis.yaml):
        unknown keys and values of the wrong type are refused at every level, naming the key."""
        layout = from_mapping(_PhantomSpec, spec, "")
        if not layout.materials:
            raise ValueError("parameter 'materials' = {}: at least one material")
        materials = [from_mapping(Material, properties, f"materials/{name}", name=str(name))
                     for name, properties in layout.materials.items()]
        shapes = []
        for i, entry in enumerate(layout.shapes):
            shape = _shape_spec(entry, f"shapes/{i}", member=False)
            shapes.append((shape.name or f"shape{i}", shape.build(f"shapes/{i}"), shape.material))
        flat = not math.isnan(layout.surface_z)
        if flat == bool(layout.skin):
            raise ValueError("parameter 'surface_z' / 'skin': give one of them, a flat skin's height (m) or a "
                             "curved skin")
        skin = None if flat else _skin_surface(layout.skin, np.asarray(layout.bounds.min, dtype=float),
                                               np.asarray(layout.bounds.max, dtype=float))
        return cls(materials, layout.medium, shapes, layout.surface_z if flat else 0.0, layout.bounds.min,
                   layout.bounds.max, above=layout.above, speckle_seed=layout.speckle_seed, name=layout.name,
                   skin=skin)

    def material_label(self, name: str) -> int:
        """Label of a material by name, to compare with ``material_at``."""
        return next(i for i, m in enumerate(self.materials) if m.name == name)

    def region_at(self, points: np.ndarray) -> np.ndarray:
        """Region index at each point, evaluated on the analytic shapes."""
        points = np.asarray(points, dtype=float)
        flat = points.reshape(-1, 3)
        regions = np.zeros(len(flat), dtype=np.int32)
        for start in range(0, len(flat), _CHUNK_POINTS):
            chunk = np.clip(flat[start:start + _CHUNK_POINTS], self.bounds_min, self.bounds_max)
            out = regions[start:start + _CHUNK_POINTS]
            for region, shape in enumerate(self.shapes, start=1):
                lo, hi = shape.bounds()
                near = np.flatnonzero(np.all((chunk >= lo) & (chunk <= hi), axis=1))
                if near.size:
                    out[near[shape.contains(chunk[near])]] = region
            chunk = flat[start:start + _CHUNK_POINTS]
            out[chunk[:, 2] > self.skin.height(chunk[:, 0], chunk[:, 1])] = self.above_region
        return regions.reshape(points.shape[:-1])

    def material_at(self, points: np.ndarray) -> np.ndarray:
        """Material label (index into ``materials``) at each point of a (..., 3) array."""
        return self.region_materials[self.region_at(points)]

    def state_of_labels(self, labels: np.ndarray) -> np.ndarray:
        """Ground-truth voxel state of material labels."""
        table = np.array([STATES[m.state] for m in self.materials], dtype=np.uint8)
        return table[labels]

    def voxel_states(self, voxel_map: VoxelMap, samples_per_axis: int = 2) -> np.ndarray:
        """True voxel state of every voxel of the map (shape ``voxel_map.shape``).

        Each voxel takes the state held by most of its ``samples_per_axis``³ sub-samples
        (ties go to the higher state, as in registration): obstacle for materials marked
        obstacle (the rod), inclusion for the cube, background for everything else.
        """
        if samples_per_axis < 1:
            raise ValueError(f"samples_per_axis={samples_per_axis} must be >= 1")
        offsets = (np.arange(samples_per_axis) + 0.5) / samples_per_axis * voxel_map.voxel_size
        sub = np.stack(np.meshgrid(offsets, offsets, offsets, indexing="ij"), axis=-1).reshape(-1, 3)
        counts = np.zeros(voxel_map.shape + (len(voxel_state.NAMES),), dtype=np.int32)
        corners = np.stack(np.meshgrid(*[voxel_map.origin[a] + np.arange(voxel_map.shape[a]) * voxel_map.voxel_size
                                         for a in range(3)], indexing="ij"), axis=-1)
        state_values = np.arange(len(voxel_state.NAMES), dtype=np.uint8)
        for offset in sub:
            states = self.state_of_labels(self.material_at(corners + offset))
            counts += states[..., None] == state_values
        # argmax over reversed states picks the highest state among ties.
        return (len(voxel_state.NAMES) - 1 - np.argmax(counts[..., ::-1], axis=-1)).astype(np.uint8)

    def region_volume(self, voxel_size: float) -> RegionVolume:
        """Region index on a grid of cell size ``voxel_size`` over the bounds, built once per size
        (the renderer gathers from it instead of testing shapes per frame)."""
        key = float(voxel_size)
        if key not in self._volumes:
            self._volumes[key] = self._voxelise(key)
        return self._volumes[key]

    def _voxelise(self, voxel_size: float) -> RegionVolume:
        # The grid ends at the skin: the renderer treats a thin gap above it as coupling gel. A
        # curved skin's grid ends GEL_THICKNESS above its highest point; cells further above the
        # local skin are the material above.
        top = self.bounds_max.copy()
        top[2] = self.surface_z + (0.0 if self.skin.is_flat else GEL_THICKNESS)
        shape = tuple(int(n) for n in np.ceil((top - self.bounds_min) / voxel_size - 1e-9))
        origin = self.bounds_min.copy()
        origin[2] = top[2] - shape[2] * voxel_size
        data = np.zeros(shape, dtype=np.uint8)
        centers = [origin[a] + (np.arange(shape[a]) + 0.5) * voxel_size for a in range(3)]
        for region, solid in enumerate(self.shapes, start=1):
            lo, hi = solid.bounds()
            ranges = [np.flatnonzero((c >= lo[a]) & (c <= hi[a])) for a, c in enumerate(centers)]
            if any(r.size == 0 for r in ranges):
                continue
            (i0, i1), (j0, j1), (k0, k1) = [(r[0], r[-1] + 1) for r in ranges]
            if solid.axis_aligned_box:
                data[i0:i1, j0:j1, k0:k1] = region
                continue
            yz = np.stack(np.meshgrid(centers[1][j0:j1], centers[2][k0:k1], indexing="ij"), axis=-1)
            step = max(1, _CHUNK_POINTS // yz[..., 0].size)
            for i in range(i0, i1, step):
                xs = centers[0][i:min(i + step, i1)]
                points = np.concatenate([np.broadcast_to(xs[:, None, None, None], (len(xs),) + yz.shape[:2] + (1,)),
                                         np.broadcast_to(yz, (len(xs),) + yz.shape)], axis=-1)
                inside = solid.contains(points)
                block = data[i:i + len(xs), j0:j1, k0:k1]
                block[inside] = region
        if not self.skin.is_flat:
            skin = self.skin.height(centers[0][:, None], centers[1][None, :]) + GEL_THICKNESS
            data[centers[2][None, None, :] > skin[:, :, None]] = self.above_region
        return RegionVolume(data=data, origin=origin, voxel_size=voxel_size)


def load_phantom(path: str | pathlib.Path) -> Phantom:
    """Phantom from a YAML file (see config/phantom_thesis.yaml for the format); a bad value is
    a ValueError naming the file and the key."""
    with open(path, encoding="utf-8") as stream:
        text = stream.read()
    try:
        return Phantom.from_dict(yaml.safe_load(text))
    except yaml.YAMLError as error:
        raise ValueError(f"phantom {path}: not valid YAML: {' '.join(str(error).split())}") from error
    except ValueError as error:
        raise ValueError(f"phantom {path}: {error}") from error
