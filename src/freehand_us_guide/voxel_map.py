"""Voxel map of the region of interest: what each voxel is, whether its view was reliable
(blurred: a boundary seen at grazing incidence; weak: under the noise floor), and where the
operator's attention is wanted (priority)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import voxel_state
from .validation import check_range


@dataclass(frozen=True)
class RoiConfig:
    """Axis-aligned box in the map frame (thesis §5.1.3: 120×120×60 mm around [0, 0, −0.13] m)."""

    center: tuple[float, float, float] = (0.0, 0.0, -0.13)
    size: tuple[float, float, float] = (0.12, 0.12, 0.06)
    voxel_size: float = 0.002
    # Boxes [xmin, ymin, zmin, xmax, ymax, zmax] in map whose unknown voxels score higher.
    priority_boxes: tuple = ()

    def validate(self) -> None:
        if len(self.center) != 3 or len(self.size) != 3:
            raise ValueError("parameters 'roi/center' and 'roi/size' need 3 values each (m)")
        for axis, value in zip("xyz", self.size):
            check_range(f"roi/size/{axis}", value, 1e-3, 2.0)
        check_range("roi/voxel_size", self.voxel_size, 2e-4, 0.05)
        cells = np.prod(np.round(np.asarray(self.size) / self.voxel_size))
        check_range("roi/size ÷ roi/voxel_size (voxel count)", int(cells), 1, 200_000_000)
        for box in self.priority_boxes:
            if len(box) != 6:
                raise ValueError(f"parameter 'roi/priority_boxes' entry {box} needs 6 values "
                                 "[xmin, ymin, zmin, xmax, ymax, zmax] (m)")


class VoxelMap:
    """Dense grid indexed [ix, iy, iz]; x, y, z along the map axes, iz = 0 at the bottom."""

    def __init__(self, config: RoiConfig):
        self.config = config
        self.voxel_size = float(config.voxel_size)
        size = np.asarray(config.size, dtype=float)
        self.shape = tuple(int(n) for n in np.maximum(np.round(size / self.voxel_size), 1))
        self.origin = np.asarray(config.center, dtype=float) - 0.5 * np.asarray(self.shape) * self.voxel_size
        self.state = np.zeros(self.shape, dtype=np.uint8)
        self.blurred = np.zeros(self.shape, dtype=bool)
        self.weak = np.zeros(self.shape, dtype=bool)
        self.priority = self._box_priority()

    def _box_priority(self) -> np.ndarray:
        """The voxels inside the configured priority boxes."""
        priority = np.zeros(self.shape, dtype=bool)
        centers = self.axis_centers()
        for box in self.config.priority_boxes:
            lo, hi = np.asarray(box[:3]), np.asarray(box[3:])
            inside = [(c >= lo[a]) & (c <= hi[a]) for a, c in enumerate(centers)]
            priority[np.ix_(*inside)] = True
        return priority

    def update_priority(self, inclusion_margin: float) -> None:
        """The priority map of the thesis's Algorithm 2, for the map as it is now: the priority
        boxes, and the unknown voxels that are likely worth a view — in a known obstacle's
        acoustic shadow (below an obstacle voxel of their column: the beams that found it were
        stopped there) and within ``inclusion_margin`` (m, at least one voxel, a cube) of a found
        inclusion, where the target's surface goes on. Recomputed whole, so voxels that became
        known or lost their reason drop out; array operations only (5 ms at 1 mm, see
        docs/benchmarks.md)."""
        unknown = self.state == voxel_state.UNKNOWN
        obstacle = self.state == voxel_state.OBSTACLE
        # Layer index (iz = 0 at the bottom) of each column's highest obstacle voxel, −1 without one.
        highest = np.where(obstacle.any(axis=2), self.shape[2] - 1 - np.argmax(obstacle[..., ::-1], axis=2), -1)
        shadow = np.arange(self.shape[2])[None, None, :] < highest[..., None]
        near = np.zeros(self.shape, dtype=bool)
        inclusion = self.state == voxel_state.INCLUSION
        if inclusion.any():
            # Grown within the inclusions' bounding box widened by the margin only: most of the map has none.
            reach = max(1, int(round(inclusion_margin / self.voxel_size)))
            box = []
            for axis in range(3):
                present = np.flatnonzero(inclusion.any(axis=tuple(a for a in range(3) if a != axis)))
                box.append(slice(max(present[0] - reach, 0), present[-1] + reach + 1))
            grown = inclusion[tuple(box)]
            for axis in range(3):
                seed = grown
                grown = seed.copy()
                for shift in range(1, min(reach, seed.shape[axis] - 1) + 1):
                    ahead, behind = [slice(None)] * 3, [slice(None)] * 3
                    ahead[axis], behind[axis] = slice(shift, None), slice(None, -shift)
                    grown[tuple(ahead)] |= seed[tuple(behind)]
                    grown[tuple(behind)] |= seed[tuple(ahead)]
            near[tuple(box)] = grown
        self.priority = self._box_priority() | (unknown & (shadow | near))

    @property
    def size(self) -> int:
        return self.state.size

    @property
    def top_z(self) -> float:
        return float(self.origin[2] + self.shape[2] * self.voxel_size)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The map's lowest and highest corners (m): the region of interest as voxelised."""
        return self.origin.copy(), self.origin + np.asarray(self.shape) * self.voxel_size

    def axis_centers(self) -> list[np.ndarray]:
        return [self.origin[a] + (np.arange(self.shape[a]) + 0.5) * self.voxel_size for a in range(3)]

    def index_of(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flat voxel index of each point and whether it lies inside the map."""
        ijk = np.floor((np.asarray(points, dtype=float) - self.origin) / self.voxel_size).astype(np.int64)
        inside = np.all((ijk >= 0) & (ijk < np.asarray(self.shape)), axis=-1)
        ijk = np.where(inside[..., None], ijk, 0)
        flat = (ijk[..., 0] * self.shape[1] + ijk[..., 1]) * self.shape[2] + ijk[..., 2]
        return flat, inside

    def centers_of(self, flat: np.ndarray) -> np.ndarray:
        ijk = np.stack(np.unravel_index(np.asarray(flat), self.shape), axis=-1)
        return self.origin + (ijk + 0.5) * self.voxel_size

    def counts(self) -> dict[str, int]:
        """Voxels per state name, plus the blurred and the weak ones."""
        # One comparison a state: np.bincount would widen the grid to int64 (55 MB at 0.5 mm; bench soak).
        counts = {name: int(np.count_nonzero(self.state == value)) for value, name in voxel_state.NAMES.items()}
        counts["blurred"] = int(np.count_nonzero(self.blurred))
        counts["weak"] = int(np.count_nonzero(self.weak))
        return counts

    def coverage(self) -> float:
        """Fraction of voxels that are known (any state but unknown)."""
        return 1.0 - np.count_nonzero(self.state == voxel_state.UNKNOWN) / self.size

    def inclusion_boundary(self) -> np.ndarray:
        """Centres of inclusion voxels with a known non-inclusion 6-neighbour: the inner surface."""
        inclusion = self.state == voxel_state.INCLUSION
        other = (self.state != voxel_state.INCLUSION) & (self.state != voxel_state.UNKNOWN)
        padded = np.pad(other, 1)
        touches = np.zeros_like(inclusion)
        for axis in range(3):
            for shift in (-1, 1):
                touches |= np.roll(padded, shift, axis=axis)[1:-1, 1:-1, 1:-1]
        return self.centers_of(np.flatnonzero(inclusion & touches))

    def copy(self) -> "VoxelMap":
        other = VoxelMap.__new__(VoxelMap)
        other.__dict__.update(self.__dict__)
        other.state = self.state.copy()
        other.blurred = self.blurred.copy()
        other.weak = self.weak.copy()
        other.priority = self.priority.copy()
        return other
