"""Bresenham ray tracing of a point sensor's beam through the pixel map (thesis Fig. 3-3).

The beam leaves the sensor tip (x, z = 0) at angle θ to the top edge, i.e. along
(cos θ, sin θ) with z pointing down. Bresenham's rule picks, at every pixel centre along the
major axis, the pixel whose minor-axis extent the line crosses; for integer end points this is
exactly the integer algorithm. It is evaluated here in closed form for many rays at once.
"""
from __future__ import annotations

import numpy as np

from .worlds import Grid


def trace(grid: Grid, x: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Flat pixel indices (row-major) along each beam from the tip outward, shape (rays, steps);
    steps past the map's edge hold ``grid.size``, a sentinel cell one past the map. The array is
    laid out step-major (its transpose is contiguous), which suits per-ray sums and prefix scans."""
    x = np.atleast_1d(np.asarray(x, dtype=float))
    theta = np.atleast_1d(np.asarray(theta, dtype=float))
    n = grid.cells
    u0 = (x - grid.x_min) / grid.pixel_size          # tip in pixel units; it lies at v = 0
    cos, sin = np.cos(theta), np.sin(theta)
    k = np.arange(n, dtype=float)[None, :]
    flat = np.empty((len(x), n), dtype=np.int32)
    steep = np.abs(sin) >= np.abs(cos)
    for group in (np.flatnonzero(steep), np.flatnonzero(~steep)):
        tip, c, s = u0[group, None], cos[group, None], sin[group, None]
        if group.size and steep[group[0]]:
            # z-major: row k, and the column the line crosses at the row's centre.
            rows = np.broadcast_to(k, (group.size, n))
            cols = np.floor(tip + (k + 0.5) * (c / s))
        else:
            # x-major: columns from the first centre ahead of the tip, and the row crossed at each.
            forward = c >= 0.0
            cols = np.where(forward, np.ceil(tip - 0.5), np.floor(tip - 0.5)) + np.where(forward, k, -k)
            rows = np.floor((cols + 0.5 - tip) * (s / c))
        inside = (rows >= 0) & (rows < n) & (cols >= 0) & (cols < n)
        leaves = np.where(inside.all(axis=1), n, np.argmin(inside, axis=1))   # and does not return
        flat[group] = np.where(k < leaves[:, None], rows * n + cols, grid.size)
    return np.ascontiguousarray(flat.T).T


def distances(grid: Grid, x: np.ndarray, theta: np.ndarray, flat: np.ndarray) -> np.ndarray:
    """Distance (m) from the tip to each traced pixel's centre, projected on the beam; NaN past the edge."""
    x = np.atleast_1d(np.asarray(x, dtype=float))[:, None]
    theta = np.atleast_1d(np.asarray(theta, dtype=float))[:, None]
    rows, cols = np.divmod(np.minimum(flat, grid.size - 1), grid.cells)
    px = grid.x_min + (cols + 0.5) * grid.pixel_size
    pz = (rows + 0.5) * grid.pixel_size
    s = (px - x) * np.cos(theta) + pz * np.sin(theta)
    return np.where(flat < grid.size, s, np.nan)
