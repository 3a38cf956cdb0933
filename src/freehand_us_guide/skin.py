"""The skin as the probe finds it (ROS-free): a height map fused from contact points and,
optionally, a depth camera's points, for the planner's candidates (a ``planner.Surface``).

While the probe is in contact, each registered image tells where the skin is: the transducer
face, the image's top row, lies on it wherever its column returns an echo (a black column is an
element that does not touch). Points go into the cells of a regular grid in map x, y as the
moments of a weighted plane fit; a node's height is the plane fitted to the points of its
3 × 3 cells, evaluated at the node. Nodes without enough points continue the nearest fitted
node's plane where it falls away and keep that node's height where it would rise: a body
curves down beyond where the probe touched (an arm's sides; a tangent plane stays above a
convex skin), and a skin rising out of sight is not guessed. Before any point the skin is flat
at a default height.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from .geometry import ImageGeometry
from .planner import Surface
from .validation import check_range

# Moments kept per cell, of points relative to the cell's node: w, wx, wy, wz, wxx, wxy, wyy, wxz, wyz.
_MOMENTS = 9


@dataclass(frozen=True)
class SkinConfig:
    estimate: bool = False          # the planner's skin is the estimate (false: flat at the map's top)
    depth_camera: bool = False      # fuse a depth camera's skin points (calculation_node: guide/skin_surface)
    spacing: float = 0.002          # m between the height map's nodes
    margin: float = 0.01            # m the map reaches beyond the region of interest's footprint
    min_points: int = 6             # points around a node for its plane fit
    cloud_weight: float = 1.0       # weight of one depth-camera point against one contact point
    contact_min_mean: float = 1.0   # grey: a column darker than this on average does not touch

    def validate(self) -> None:
        check_range("skin/spacing", self.spacing, 5e-4, 0.02)
        check_range("skin/margin", self.margin, 0.0, 0.1)
        check_range("skin/min_points", self.min_points, 3, 10000)
        check_range("skin/cloud_weight", self.cloud_weight, 0.0, 1e3)
        check_range("skin/contact_min_mean", self.contact_min_mean, 0.0, 255.0)


def touching_columns(image: np.ndarray, min_mean: float) -> np.ndarray:
    """Columns of the face that touch the skin: each run of columns whose mean grey reaches
    ``min_mean``, less the outer quarter of its length at an end that is not the image's edge.

    A flat face on a convex skin couples where it is within the coupling gap of it: the run's
    ends are the gap above the skin, its middle touches. The gap grows with the square of the
    distance from the touching point, so the middle half is within a quarter of it."""
    coupled = np.asarray(image, dtype=float).mean(axis=0) >= min_mean
    edges = np.flatnonzero(np.diff(np.concatenate([[0], coupled.astype(np.int8), [0]])))
    keep = np.zeros_like(coupled)
    for start, stop in zip(edges[::2], edges[1::2]):
        quarter = (stop - start) // 4
        keep[start + (quarter if start > 0 else 0):stop - (quarter if stop < coupled.size else 0)] = True
    return np.flatnonzero(keep)


def contact_points(image: np.ndarray, probe_pose: np.ndarray, geometry: ImageGeometry,
                   min_mean: float, step: float) -> np.ndarray:
    """(n, 3) skin points in map of one image: the face (the top row, probe z = 0) under the
    columns that touch (``touching_columns``), about every ``step`` metres."""
    columns = touching_columns(image, min_mean)
    if columns.size == 0:
        return np.zeros((0, 3))
    stride = max(1, int(step / geometry.spacing_u))
    columns = columns[::stride]
    face = geometry.pixel_to_probe(columns.astype(float), np.zeros(columns.size))
    if geometry.kind == "curvilinear":       # the face is the arc the beams start from
        face = face.copy()
        angle = np.arcsin(np.clip(face[:, 0] / geometry.radius, -1.0, 1.0))
        face[:, 0] = geometry.radius * np.sin(angle)
        face[:, 2] = geometry.radius * (1.0 - np.cos(angle))
    return face @ probe_pose[:3, :3].T + probe_pose[:3, 3]


class SkinEstimate:
    """Skin points fused into a height map over a footprint (centre and size in map x, y)."""

    def __init__(self, center: tuple[float, float], size: tuple[float, float], default_height: float,
                 config: SkinConfig = SkinConfig()):
        config.validate()
        self.config = config
        self.default_height = float(default_height)
        half = np.asarray(size, dtype=float) / 2.0 + config.margin
        count = np.ceil(2.0 * half / config.spacing - 1e-9).astype(int) + 1
        self.origin = np.asarray(center, dtype=float) - (count - 1) * config.spacing / 2.0
        self._moments = np.zeros((count[0], count[1], _MOMENTS))
        self.points = 0
        self._surface: Surface | None = None

    def add_points(self, points: np.ndarray, weight: float = 1.0) -> int:
        """Add skin points (n, 3) in map; those outside the grid are left out. Returns how many went in."""
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        points = points[np.isfinite(points).all(axis=1)]
        spacing = self.config.spacing
        nx, ny = self._moments.shape[:2]
        index = np.rint((points[:, :2] - self.origin) / spacing).astype(np.int64)
        inside = (index[:, 0] >= 0) & (index[:, 0] < nx) & (index[:, 1] >= 0) & (index[:, 1] < ny)
        points, index = points[inside], index[inside]
        if weight <= 0.0 or len(points) == 0:
            return 0
        x, y = (points[:, :2] - self.origin - index * spacing).T
        z = points[:, 2]
        w = np.full(len(points), float(weight))
        flat = index[:, 0] * ny + index[:, 1]
        moments = self._moments.reshape(-1, _MOMENTS)       # a view: the array is contiguous
        for k, value in enumerate((w, w * x, w * y, w * z, w * x * x, w * x * y, w * y * y, w * x * z, w * y * z)):
            moments[:, k] += np.bincount(flat, value, minlength=nx * ny)
        self.points += len(points)
        self._surface = None
        return len(points)

    def add_image(self, image: np.ndarray, probe_pose: np.ndarray, geometry: ImageGeometry) -> int:
        """Add the contact points of one registered in-contact image; returns how many went in."""
        return self.add_points(contact_points(image, probe_pose, geometry, self.config.contact_min_mean,
                                              self.config.spacing / 4.0))

    def add_cloud(self, points: np.ndarray) -> int:
        """Add a depth camera's skin points (map frame), weighed by ``cloud_weight``."""
        return self.add_points(points, self.config.cloud_weight)

    def _neighbourhood(self) -> np.ndarray:
        """Moments of each node's 3 × 3 cells, relative to the node (the cells' shifted to it)."""
        m = np.pad(self._moments, ((1, 1), (1, 1), (0, 0)))
        spacing = self.config.spacing
        total = np.zeros_like(self._moments)
        nx, ny = self._moments.shape[:2]
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                w, wx, wy, wz, wxx, wxy, wyy, wxz, wyz = np.moveaxis(m[1 + di:1 + di + nx, 1 + dj:1 + dj + ny], -1, 0)
                a, b = di * spacing, dj * spacing          # the cell's node seen from this node
                total += np.stack([w, wx + a * w, wy + b * w, wz, wxx + 2 * a * wx + a * a * w,
                                   wxy + a * wy + b * wx + a * b * w, wyy + 2 * b * wy + b * b * w,
                                   wxz + a * wz, wyz + b * wz], axis=-1)
        return total

    def heights(self) -> tuple[np.ndarray, np.ndarray]:
        """(heights, fitted): each node's height and whether its own plane fit made it; the
        others continue the nearest fitted node's plane, but never above that node."""
        nx, ny = self._moments.shape[:2]
        heights = np.full((nx, ny), self.default_height)
        if self.points == 0:
            return heights, np.zeros((nx, ny), dtype=bool)
        w, wx, wy, wz, wxx, wxy, wyy, wxz, wyz = np.moveaxis(self._neighbourhood(), -1, 0)
        # Points along one line leave the slope across it open: a weak pull to level (0.1 % of
        # the spread of points over the neighbourhood) picks the level plane through them.
        ridge = 1e-3 * np.maximum(w, 1e-12) * self.config.spacing ** 2
        normal = np.stack([np.stack([w, wx, wy], -1), np.stack([wx, wxx + ridge, wxy], -1),
                           np.stack([wy, wxy, wyy + ridge], -1)], -2)
        fitted = w >= self.config.min_points
        if fitted.any():
            rhs = np.stack([wz, wxz, wyz], -1)[fitted]
            planes = np.zeros((nx, ny, 3))          # height at the node, slopes along x and y
            planes[fitted] = np.linalg.solve(normal[fitted], rhs[..., None])[..., 0]
            i, j = ndimage.distance_transform_edt(~fitted, return_distances=False, return_indices=True)
            height, slope_x, slope_y = np.moveaxis(planes[i, j], -1, 0)
            spacing = self.config.spacing
            extended = height + slope_x * (np.arange(nx)[:, None] - i) * spacing \
                + slope_y * (np.arange(ny)[None, :] - j) * spacing
            heights = np.minimum(height, extended)
        return heights, fitted

    def surface(self) -> Surface:
        """The skin as it stands (kept until the next points)."""
        if self._surface is None:
            self._surface = Surface(self.heights()[0], tuple(self.origin), self.config.spacing)
        return self._surface

    def node_points(self, fitted_only: bool = True) -> np.ndarray:
        """(n, 3) the map's nodes in map (those of a plane fit, unless ``fitted_only`` is False)."""
        heights, fitted = self.heights()
        nx, ny = heights.shape
        i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        keep = fitted if fitted_only else np.ones_like(fitted)
        xy = self.origin + np.stack([i[keep], j[keep]], axis=1) * self.config.spacing
        return np.column_stack([xy, heights[keep]])
