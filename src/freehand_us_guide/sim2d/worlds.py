"""The two 2D worlds of thesis Chapter 3: analytic shapes (for the wave simulation and the
brute-force reachability check) and their rasterised truth (for the straight beam).

Coordinates: x lateral in [−width/2, width/2], z depth below the top edge in [0, width], both in
metres; the map is indexed [row = depth, column = lateral], so it prints the way it is seen.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import voxel_state
from ..scoring import blocked_after_obstacle
from ..validation import check_range


@dataclass(frozen=True)
class Grid:
    """Square pixel map of the world, top edge at z = 0."""

    width: float = 0.04        # m, side of the square (thesis §3.2)
    pixel_size: float = 1e-4   # m (thesis §3.2)

    def validate(self) -> None:
        check_range("width", self.width, 1e-3, 1.0)
        check_range("pixel_size", self.pixel_size, 1e-5, self.width / 10.0)
        cells = self.width / self.pixel_size
        if abs(cells - round(cells)) > 1e-6:
            raise ValueError(f"parameter 'pixel_size' = {self.pixel_size} must divide 'width' = {self.width}")

    @property
    def cells(self) -> int:
        return int(round(self.width / self.pixel_size))

    @property
    def shape(self) -> tuple[int, int]:
        return self.cells, self.cells

    @property
    def size(self) -> int:
        return self.cells * self.cells

    @property
    def x_min(self) -> float:
        return -0.5 * self.width

    def centers(self) -> tuple[np.ndarray, np.ndarray]:
        """(x, z) of every pixel centre, each shaped like the map."""
        axis = (np.arange(self.cells) + 0.5) * self.pixel_size
        z, x = np.meshgrid(axis, self.x_min + axis, indexing="ij")
        return x, z


@dataclass(frozen=True)
class Ellipse:
    center: tuple   # (x, z) m
    semi_axes: tuple  # (along x, along z) m

    def contains(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        return ((x - self.center[0]) / self.semi_axes[0]) ** 2 + ((z - self.center[1]) / self.semi_axes[1]) ** 2 <= 1.0


@dataclass(frozen=True)
class Rectangle:
    x_range: tuple  # (min, max) m
    z_range: tuple  # (min, max) m

    def contains(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        return ((x >= self.x_range[0]) & (x <= self.x_range[1])
                & (z >= self.z_range[0]) & (z <= self.z_range[1]))

    def entry(self, origin: np.ndarray, direction: np.ndarray) -> np.ndarray:
        """Distance along each ray to where it first enters the rectangle (slab test); inf if never."""
        with np.errstate(divide="ignore", invalid="ignore"):
            near, far = [], []
            for axis, (low, high) in enumerate((self.x_range, self.z_range)):
                t1 = (low - origin[:, axis]) / direction[:, axis]
                t2 = (high - origin[:, axis]) / direction[:, axis]
                parallel = direction[:, axis] == 0.0
                inside = (origin[:, axis] >= low) & (origin[:, axis] <= high)
                t1 = np.where(parallel, np.where(inside, -np.inf, np.inf), t1)
                t2 = np.where(parallel, np.where(inside, np.inf, -np.inf), t2)
                near.append(np.minimum(t1, t2))
                far.append(np.maximum(t1, t2))
        t_near = np.maximum(np.maximum(near[0], near[1]), 0.0)
        t_far = np.minimum(far[0], far[1])
        return np.where(t_near <= t_far, t_near, np.inf)


@dataclass(frozen=True)
class World:
    """A target seen through a transmissive background, and an opaque obstacle that shades it."""

    name: str
    target: Ellipse
    obstacle: Rectangle
    grid: Grid = field(default_factory=Grid)
    target_density_ratio: float = 1.1   # ρ_target / ρ_background (thesis §3.3)

    def validate(self) -> None:
        self.grid.validate()
        check_range("target_density_ratio", self.target_density_ratio, 0.5, 2.0)

    def truth(self) -> np.ndarray:
        """Voxel state of every pixel: background, inclusion (target) or obstacle."""
        x, z = self.grid.centers()
        state = np.full(self.grid.shape, voxel_state.BACKGROUND, dtype=np.uint8)
        state[self.target.contains(x, z)] = voxel_state.INCLUSION
        state[self.obstacle.contains(x, z)] = voxel_state.OBSTACLE
        return state


def straight_world(pixel_size: float = 1e-4) -> World:
    """§3.2 / Fig. 3-1: an elliptical target in the middle, entirely behind a long thin obstacle, so
    the initial scan of straight-down beams misses it. Edges are multiples of 0.4 mm so that 0.1,
    0.2 and 0.4 mm pixels rasterise the obstacle exactly. The obstacle is shallow enough that the
    θ limits, not the width of the top edge, shape its blind spot (Fig. 3-8)."""
    world = World("straight", target=Ellipse((0.0, 0.02), (0.008, 0.005)),
                  obstacle=Rectangle((-0.01, 0.01), (0.004, 0.0052)), grid=Grid(pixel_size=pixel_size))
    world.validate()
    return world


def ultrasound_world(pixel_size: float = 1e-4) -> World:
    """§3.3 / Fig. 3-6: a centred circle of half the square's diameter at 1.1× density, under a
    high-attenuation strip; the strip's blind spot ends above the circle."""
    world = World("ultrasound", target=Ellipse((0.0, 0.02), (0.01, 0.01)),
                  obstacle=Rectangle((-0.0072, 0.0072), (0.004, 0.0052)), grid=Grid(pixel_size=pixel_size))
    world.validate()
    return world


WORLDS = {"straight": straight_world, "ultrasound": ultrasound_world}


class StraightBeamScanner:
    """The §3.2 sensor: a beam that reports the true state of every pixel it crosses, up to and
    including the first obstacle pixel (the obstacle's boundary); what lies behind stays unknown."""

    def __init__(self, world: World):
        self.truth = np.append(world.truth().ravel(), voxel_state.BACKGROUND)   # + sentinel
        self.size = world.grid.size

    def images(self, x: np.ndarray, theta: np.ndarray, traces: np.ndarray) -> np.ndarray:
        states = self.truth[traces]
        shadow = blocked_after_obstacle(states == voxel_state.OBSTACLE)
        return np.where(shadow | (traces >= self.size), voxel_state.UNKNOWN, states)
