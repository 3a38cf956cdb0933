"""Algorithm 1 in 2D: an initial scan of straight-down beams, then greedy next-best poses scored
by the planner's eq. 3.1 rules along Bresenham rays, with the planner's continuity term.

A pose is (x, θ): the sensor tip's lateral position on the top edge and the beam's angle to it.
Its beam is ``beam_width`` wide: the pose's own ray and those of the neighbouring tips at the
same angle, each marched to its own first obstacle (as the 3D planner scores each column
of an image). So a wide beam reaches exactly the pixels the single rays reach, and the blind
spot is the same. The map holds voxel_state values; an image registers the latest state of
every pixel it saw.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy import ndimage

from .. import voxel_state
from ..scoring import cell_weights, ray_gain
from ..validation import check_range
from .raytrace import trace
from .worlds import Grid


class Scanner(Protocol):
    """Acquires 1D images: the observed state of every traced pixel, UNKNOWN where nothing was seen."""

    def images(self, x: np.ndarray, theta: np.ndarray, traces: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class GreedyConfig:
    position_step: float = 1e-4            # m, spacing of candidate tips on the top edge
    angle_step: float = math.radians(1.0)  # candidate beam angles
    min_angle: float = math.radians(30.0)  # θ limits of a sensor with thickness (thesis §3.2)
    max_angle: float = math.radians(150.0)
    initial_step: float = 1e-4             # m, spacing of the straight-down beams of the initial scan
    unknown_score: float = 1.0             # eq. 3.1
    priority_score: float = 2.0            # an unknown pixel near found target
    priority_radius: float = 1e-3          # m, how near
    obstacle_score: float = -100.0         # eq. 3.1: a beam that meets a known obstacle
    continuity_weight: float = 2000.0      # score lost per metre of pose distance
    rotation_lever: float = 0.01           # m of pose distance per radian of beam rotation
    known_goal: float = 0.96               # stop above this known fraction (thesis §3.2)
    min_gain: int = 10                     # stop when no pose reveals this many new pixels (§3.3)
    max_steps: int = 5000
    # m: about the 0.7 mm that 1° candidate steps leave between beams at the 40 mm far edge, so
    # beams of neighbouring angles tile the world; one position_step is the thesis's single line.
    beam_width: float = 7e-4

    def validate(self) -> None:
        check_range("position_step", self.position_step, 1e-6, 0.01)
        check_range("angle_step", self.angle_step, math.radians(0.05), math.radians(30.0))
        check_range("min_angle", self.min_angle, math.radians(1.0), math.radians(90.0))
        check_range("max_angle", self.max_angle, math.radians(90.0), math.radians(179.0))
        check_range("initial_step", self.initial_step, 1e-6, 0.01)
        check_range("priority_radius", self.priority_radius, 0.0, 0.05)
        check_range("obstacle_score", self.obstacle_score, -1e6, 0.0)
        check_range("continuity_weight", self.continuity_weight, 0.0, 1e9)
        check_range("rotation_lever", self.rotation_lever, 0.0, 1.0)
        check_range("known_goal", self.known_goal, 0.0, 1.0)
        check_range("min_gain", self.min_gain, 1, 10 ** 6)
        check_range("max_steps", self.max_steps, 0, 10 ** 6)
        check_range("beam_width", self.beam_width, self.position_step, 0.01)

    @property
    def beam_lines(self) -> int:
        """Rays per beam, one position_step apart and centred on the tip (an odd count)."""
        return 2 * int(round((self.beam_width / self.position_step - 1.0) / 2.0)) + 1

    def angles(self) -> np.ndarray:
        count = int(round((self.max_angle - self.min_angle) / self.angle_step))
        return np.linspace(self.min_angle, self.max_angle, count + 1)


def tip_positions(grid: Grid, step: float) -> np.ndarray:
    """Tips spaced ``step`` apart, centred on the top edge and inside it."""
    count = int(math.floor((grid.width - 1e-12) / step))
    offsets = (np.arange(count + 1) - count / 2.0) * step
    return offsets[np.abs(offsets) < grid.width / 2.0]


@dataclass
class GreedyResult:
    """The map after each acquisition, kept as changes so any step can be redrawn."""

    grid: Grid
    state: np.ndarray                       # final map
    initial_poses: np.ndarray               # (n, 2) x, θ of the initial scan
    poses: list = field(default_factory=list)   # (x, θ) of every greedy step
    gains: list = field(default_factory=list)   # new pixels each greedy step revealed
    stop_reason: str = ""
    _changes: list = field(default_factory=list, repr=False)  # per acquisition: (flat, old state)

    @property
    def steps(self) -> int:
        return len(self.poses)

    @property
    def known_fraction(self) -> float:
        return float(np.mean(self.state != voxel_state.UNKNOWN))

    @property
    def unknown_pixels(self) -> int:
        return int(np.count_nonzero(self.state == voxel_state.UNKNOWN))

    def state_after(self, acquisition: int) -> np.ndarray:
        """The map after ``acquisition`` acquisitions: 0 = nothing, 1 = initial scan, 1 + k = step k."""
        state = self.state.copy().ravel()
        for flat, old in reversed(self._changes[acquisition:]):
            state[flat] = old
        return state.reshape(self.grid.shape)


class GreedySearch:
    """Candidate beams are traced once; each step rescores them all on the current map."""

    def __init__(self, grid: Grid, config: GreedyConfig = GreedyConfig()):
        config.validate()
        grid.validate()
        self.grid = grid
        self.config = config
        tips = tip_positions(grid, config.position_step)
        angles = config.angles()
        self.x = np.repeat(tips, len(angles))
        self.theta = np.tile(angles, len(tips))
        # Ray b = tip · angles + angle; a beam's rays are b + o · angles for the offsets o.
        self._tip = np.repeat(np.arange(len(tips)), len(angles))
        self._tips, self._angles = len(tips), len(angles)
        self._offsets = np.arange(config.beam_lines) - config.beam_lines // 2
        steps = trace(grid, self.x, self.theta).T                # (steps, rays), contiguous
        used = int(np.max(np.count_nonzero(steps < grid.size, axis=0)))
        self._steps = steps[:used]
        self.traces = self._steps.T
        # Which rays cross each pixel (CSR over the flattened traces), to rescore only those.
        flat = self._steps.ravel()
        order = np.argsort(flat, kind="stable")
        self._ray_of_entry = (order % len(self.x)).astype(np.int32)
        self._priority = None     # (target mask, its priority neighbourhood), recomputed on change
        self._pixel_start = np.searchsorted(flat[order], np.arange(grid.size + 2)).astype(np.int64)

    def beam_rays(self, pose: int) -> np.ndarray:
        """The candidate rays that make up the beam of a pose (fewer at the ends of the edge)."""
        tips = self._tip[pose] + self._offsets
        return pose + self._offsets[(tips >= 0) & (tips < self._tips)] * self._angles

    def beam_sums(self, per_ray: np.ndarray) -> np.ndarray:
        """Per pose, the sum of a per-ray value over its beam's rays."""
        table = per_ray.reshape(self._tips, self._angles)
        total = np.zeros_like(table)
        for o in self._offsets:
            if o >= 0:
                total[:self._tips - o] += table[o:]
            else:
                total[-o:] += table[:o]
        return total.ravel()

    def revealed(self, terms: tuple, pose: int) -> int:
        """New pixels the pose's beam would reveal, each counted once (rays of neighbouring tips
        share pixels where a shallow line runs horizontally)."""
        _, obstacle, unknown = terms
        steps = self.traces[self.beam_rays(pose)]
        seen = steps[~np.logical_or.accumulate(obstacle[steps], axis=1)]
        return int(np.count_nonzero(unknown[np.unique(seen)]))

    def rays_through(self, pixels: np.ndarray) -> np.ndarray:
        """Candidate rays that cross any of the given flat pixel indices."""
        starts, ends = self._pixel_start[pixels], self._pixel_start[pixels + 1]
        counts = ends - starts
        if counts.sum() == 0:
            return np.zeros(0, dtype=np.int64)
        offsets = np.repeat(starts - np.cumsum(counts) + counts, counts) + np.arange(counts.sum())
        return np.unique(self._ray_of_entry[offsets])

    def weights(self, state: np.ndarray) -> np.ndarray:
        """Eq. 3.1 per pixel; unknown pixels within priority_radius of found target score higher."""
        target = state == voxel_state.INCLUSION
        if self._priority is None or not np.array_equal(target, self._priority[0]):
            radius = int(round(self.config.priority_radius / self.grid.pixel_size))
            near = ndimage.binary_dilation(target, iterations=radius) if radius and target.any() else None
            self._priority = (target, near)
        return cell_weights(state, self._priority[1], self.config.unknown_score, self.config.priority_score)

    def pixel_terms(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per pixel, with a neutral sentinel appended: eq. 3.1 weight, known obstacle, unknown."""
        weights = np.append(self.weights(state).ravel(), 0.0).astype(np.float32)
        obstacle = np.append(state.ravel() == voxel_state.OBSTACLE, False)
        unknown = np.append(state.ravel() == voxel_state.UNKNOWN, False)
        return weights, obstacle, unknown

    def ray_scores(self, terms: tuple, rays: np.ndarray | slice = slice(None)) -> tuple[np.ndarray, np.ndarray]:
        """Eq. 3.1 gain of the candidate rays and the new pixels each would reveal (before continuity)."""
        weights, obstacle, unknown = terms
        steps = self._steps[:, rays]          # (steps, rays): ray_gain's last axis is then the fast one
        blocked = obstacle[steps].T
        return (ray_gain(weights[steps].T, blocked, self.config.obstacle_score),
                ray_gain(unknown[steps].T, blocked, 0.0))

    def pose_distance(self, pose: tuple) -> np.ndarray:
        """Distance (m) of every candidate from a pose: tip travel plus the rotation at the lever."""
        return np.abs(self.x - pose[0]) + self.config.rotation_lever * np.abs(self.theta - pose[1])

    def run(self, scanner: Scanner, resume: GreedyResult | None = None,
            min_gain: int | None = None) -> GreedyResult:
        """Initial scan, then greedy steps until the known goal or no pose reveals ``min_gain``
        (default: the config's) new pixels. With ``resume`` the search goes on from that result.

        After each image only the rays through pixels whose terms changed are rescored, and only
        while they can still reveal min_gain pixels: images only make pixels known, so a ray's
        count of unknown pixels before a known obstacle does not grow (unless a later ultrasound
        line relabels a surface pixel; a ray dropped before that is not taken up again)."""
        cfg = self.config
        min_gain = cfg.min_gain if min_gain is None else min_gain
        check_range("min_gain", min_gain, 1, 10 ** 6)
        if resume is None:
            state = np.full(self.grid.shape, voxel_state.UNKNOWN, dtype=np.uint8)
            tips = tip_positions(self.grid, cfg.initial_step)
            initial = np.stack([tips, np.full_like(tips, math.pi / 2.0)], axis=1)
            result = GreedyResult(self.grid, state, initial)
            self._acquire(scanner, result, tips, initial[:, 1], trace(self.grid, tips, initial[:, 1]))
            previous = None
        else:
            result, state = resume, resume.state
            previous = result.poses[-1] if result.poses else None
        terms = self.pixel_terms(state)
        per_ray_gain, per_ray_new = self.ray_scores(terms)
        # Beam sums count a pixel shared by two rays twice, so they bound what a beam reveals
        # from above; the chosen beam's exact count decides whether it is taken.
        gain, new_pixels = self.beam_sums(per_ray_gain), self.beam_sums(per_ray_new)
        alive = new_pixels >= min_gain
        while True:
            if result.known_fraction > cfg.known_goal:
                result.stop_reason = f"known fraction above {cfg.known_goal:.0%}"
                break
            if result.steps >= cfg.max_steps:
                result.stop_reason = f"step limit {cfg.max_steps}"
                break
            if not alive.any():
                result.stop_reason = f"no pose reveals {min_gain} new pixels"
                break
            score = gain if previous is None else gain - cfg.continuity_weight * self.pose_distance(previous)
            best = int(np.argmax(np.where(alive, score, -np.inf)))
            revealed = self.revealed(terms, best)
            if revealed < min_gain:
                alive[best] = False          # pixels only become known: it stays below
                continue
            pose = (float(self.x[best]), float(self.theta[best]))
            result.poses.append(pose)
            result.gains.append(revealed)
            rays = self.beam_rays(best)
            self._acquire(scanner, result, np.full(len(rays), self.x[best]), np.full(len(rays), self.theta[best]),
                          self.traces[rays])
            previous = pose
            updated = self.pixel_terms(state)
            changed = np.zeros_like(updated[1])
            for old, new in zip(terms, updated):
                changed |= old != new
            terms = updated
            rays = self.rays_through(np.flatnonzero(changed[:-1]))
            per_ray_gain[rays], per_ray_new[rays] = self.ray_scores(terms, rays)
            poses = np.unique((rays[:, None] - self._offsets[None, :] * self._angles).ravel())
            poses = poses[(poses >= 0) & (poses < len(self.x))]
            poses = poses[alive[poses]]
            gain[poses] = self.beam_sums(per_ray_gain)[poses]
            new_pixels[poses] = self.beam_sums(per_ray_new)[poses]
            alive[poses] = new_pixels[poses] >= min_gain
        return result

    def _acquire(self, scanner: Scanner, result: GreedyResult, x, theta, traces) -> None:
        images = scanner.images(x, theta, traces)
        seen = (traces < self.grid.size) & (images != voxel_state.UNKNOWN)
        flat, values = traces[seen], images[seen]
        flat, last = np.unique(flat[::-1], return_index=True)   # latest image wins
        values = values[::-1][last]
        state = result.state.reshape(-1)
        result._changes.append((flat, state[flat].copy()))
        state[flat] = values
