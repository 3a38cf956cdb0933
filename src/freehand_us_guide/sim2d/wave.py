"""1D ultrasound along a beam (thesis §3.3): the damped wave equation by finite differences
(eq. 3.3–3.5), the receiver pressure from the equation of motion (eq. 3.6), a DFT low-pass and
envelope (Fig. 3-5), and the B-mode line classified into map states.

The medium may vary along the beam, so the solver integrates ρ y_tt = (B y_x)_x − ρβ y_t with ρ at
the nodes and B at the half nodes; an interface then reflects with (Z2 − Z1)/(Z2 + Z1),
Z = sqrt(ρB). With constant ρ and B each node's update is eq. 3.5 exactly. The pressure
P = −B y_x at the half nodes makes the update read ρ y_tt = −∂P/∂x (eq. 3.6); the receiver is the
first half node. Δx = c0·Δt puts the background at Courant number 1, where the 1D scheme is
exact: the source node is transparent to returning echoes and the far end absorbs.

Damping: β = 0.1·c² in SI units (s⁻¹) is about 2.4·10⁵ s⁻¹ in the background, an amplitude loss
of e^(−βt/2), about 54 dB over the 40 mm and back; time-gain compensation restores it. Read in
grid units (Δt = 1) the same formula would lose 5 % of the amplitude every step and kill the
echo within a few millimetres, which is why the factor is a parameter in s/m².
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from .. import voxel_state
from ..scoring import blocked_after_obstacle
from ..validation import check_range
from .raytrace import distances
from .worlds import World


@dataclass(frozen=True)
class WaveConfig:
    density: float = 1000.0            # kg/m³, background ρ (thesis §3.3)
    bulk_modulus: float = 2.3716e9     # Pa, B: c0 = sqrt(B/ρ) = 1540 m/s
    frequency: float = 1.0e6           # Hz, excitation
    sampling_rate: float = 20.0e6      # Hz, sets Δt; Δx = c0·Δt
    cycles: float = 2.0                # Hann-windowed tone burst
    damping_factor: float = 0.1        # s/m²: β = damping_factor·c² (thesis β = 0.1c²)
    cutoff: float = 2.0e6              # Hz, DFT low-pass before the envelope
    target_threshold: float = 0.01     # compensated envelope / transmitted amplitude: an echo
    obstacle_threshold: float = 0.3    # … this strong is the high-attenuation strip's surface

    def validate(self) -> None:
        check_range("density", self.density, 1.0, 1e5)
        check_range("bulk_modulus", self.bulk_modulus, 1e3, 1e12)
        check_range("frequency", self.frequency, 1e4, 1e8)
        check_range("sampling_rate", self.sampling_rate, 4.0 * self.frequency, 1e10)
        check_range("cycles", self.cycles, 0.5, 50.0)
        check_range("damping_factor", self.damping_factor, 0.0, 10.0)
        check_range("cutoff", self.cutoff, self.frequency, self.sampling_rate / 2.0)
        check_range("target_threshold", self.target_threshold, 1e-6, 1.0)
        check_range("obstacle_threshold", self.obstacle_threshold, self.target_threshold, 10.0)

    @property
    def speed(self) -> float:
        return math.sqrt(self.bulk_modulus / self.density)

    @property
    def dt(self) -> float:
        return 1.0 / self.sampling_rate

    @property
    def dx(self) -> float:
        return self.speed * self.dt

    def burst(self, samples: int) -> np.ndarray:
        """Source displacement s(t): a Hann-windowed sine of ``cycles`` periods from t = 0."""
        t = np.arange(samples) * self.dt
        duration = self.cycles / self.frequency
        window = np.where(t < duration, 0.5 - 0.5 * np.cos(2.0 * math.pi * t / duration), 0.0)
        return window * np.sin(2.0 * math.pi * self.frequency * t)

    @property
    def burst_centre(self) -> float:
        """Time zero of the line: the burst's envelope peak leaving the transducer face."""
        return 0.5 * self.cycles / self.frequency


def propagate(density: np.ndarray, config: WaveConfig, samples: int, wall: np.ndarray | None = None,
              bulk_modulus: np.ndarray | None = None, damping: bool = True) -> np.ndarray:
    """Receiver pressure (rays, samples) for media given per node (rays, nodes), node 0 at the
    transducer face and nodes ``Δx`` apart. Nodes from ``wall`` on are rigid (y = 0): the surface
    of the strip, through which no energy is followed. ``bulk_modulus`` defaults to the config's."""
    config.validate()
    density = np.atleast_2d(np.asarray(density, dtype=float))
    rays, nodes = density.shape
    bulk = (np.full_like(density, config.bulk_modulus) if bulk_modulus is None
            else np.broadcast_to(np.asarray(bulk_modulus, dtype=float), density.shape))
    dt, dx = config.dt, config.dx
    courant = float(np.sqrt(np.max(bulk / density))) * dt / dx
    if courant > 1.0 + 1e-9:
        raise ValueError(f"media along the beam: sound speed up to {courant * config.speed:.0f} m/s exceeds "
                         f"the grid's c0 = Δx/Δt = {config.speed:.0f} m/s (Courant number {courant:.3f} > 1)")
    bulk_half = 2.0 / (1.0 / bulk[:, 1:] + 1.0 / bulk[:, :-1])          # B at half nodes (harmonic)
    coupling = dt * dt / (density * dx * dx)
    beta = config.damping_factor * bulk / density if damping else np.zeros_like(density)
    half_loss = 0.5 * beta * dt                                           # ½βΔt of eq. 3.5
    wall = np.full(rays, nodes - 1) if wall is None else np.minimum(np.asarray(wall), nodes - 1)
    pressure = np.empty((rays, samples))
    _leapfrog(coupling, bulk_half, half_loss, wall.astype(np.int64), config.burst(samples + 1), dx, pressure)
    return pressure


@numba.njit(cache=True, nogil=True)
def _leapfrog(coupling, bulk_half, half_loss, wall, source, dx, pressure):
    """Eq. 3.5 in conservative form, ray by ray; nodes from ``wall`` on stay at rest."""
    rays, nodes = coupling.shape
    samples = pressure.shape[1]
    for ray in range(rays):
        previous = np.zeros(nodes)
        current = np.zeros(nodes)
        following = np.zeros(nodes)
        end = wall[ray]
        for n in range(samples):
            pressure[ray, n] = -bulk_half[ray, 0] * (current[1] - current[0]) / dx
            front = min(end, n + 2)                    # nothing has moved beyond the wave front
            for i in range(1, front):
                stress = (bulk_half[ray, i] * (current[i + 1] - current[i])
                          - bulk_half[ray, i - 1] * (current[i] - current[i - 1]))
                loss = half_loss[ray, i]
                following[i] = (2.0 * current[i] - (1.0 - loss) * previous[i]
                                + coupling[ray, i] * stress) / (1.0 + loss)
            # Transparent source: the outgoing burst plus whatever reached node 1 a step earlier.
            following[0] = source[n + 1] + current[1] - (source[n - 1] if n > 0 else 0.0)
            if end == nodes - 1:
                following[end] = current[end - 1]      # absorbing far end
            previous, current, following = current, following, previous


def lowpass(signal: np.ndarray, config: WaveConfig) -> np.ndarray:
    """DFT low-pass below ``cutoff``, per row: removes the grid's dispersive high frequencies."""
    frequency = np.fft.fftfreq(signal.shape[-1], config.dt)
    return np.real(np.fft.ifft(np.fft.fft(signal, axis=-1) * (np.abs(frequency) <= config.cutoff), axis=-1))


def envelope(signal: np.ndarray, config: WaveConfig) -> np.ndarray:
    """Envelope of the low-passed signal: the magnitude of its analytic signal, per row."""
    frequency = np.fft.fftfreq(signal.shape[-1], config.dt)
    keep = np.where((frequency > 0.0) & (frequency <= config.cutoff), 2.0, 0.0)
    keep[frequency == 0.0] = 1.0
    return np.abs(np.fft.ifft(np.fft.fft(signal, axis=-1) * keep, axis=-1))


def echo_times(config: WaveConfig, samples: int) -> np.ndarray:
    """Time of each receiver sample after the burst's centre left the transducer face (s)."""
    return np.arange(samples) * config.dt - config.burst_centre


@dataclass
class BModeLine:
    """Compensated envelope along the beam and its samples' depths (m)."""

    depth: np.ndarray
    amplitude: np.ndarray   # echo / transmitted amplitude, damping compensated


def bmode_lines(echo: np.ndarray, transmitted: float, config: WaveConfig) -> BModeLine:
    """Envelope of the echo pressure, normalised by the transmitted amplitude and compensated for
    the two-way damping in the background (time-gain compensation)."""
    times = echo_times(config, echo.shape[-1])
    background_beta = config.damping_factor * config.speed ** 2
    compensation = np.exp(0.5 * background_beta * np.maximum(times, 0.0))
    amplitude = envelope(echo, config) / transmitted * compensation
    depth = 0.5 * config.speed * times + 0.5 * config.dx      # the receiver sits half a node deep
    return BModeLine(depth, amplitude)


def classify(line: BModeLine, config: WaveConfig) -> tuple[np.ndarray, np.ndarray]:
    """States along each line and the depth of the obstacle (inf where none).

    An echo is a run of samples above ``target_threshold``; the first whose peak reaches
    ``obstacle_threshold`` is the strip's surface, beyond which nothing is known. Target echoes
    come in pairs (entering and leaving the convex target): the span between them is target; an
    unpaired last echo (a grazing beam) marks its own run as target."""
    amplitude = np.atleast_2d(line.amplitude)
    valid = line.depth >= 0.0
    states = np.full(amplitude.shape, voxel_state.BACKGROUND, dtype=np.uint8)
    obstacle_depth = np.full(amplitude.shape[0], np.inf)
    for row, values in enumerate(amplitude):
        above = np.concatenate([[False], (values >= config.target_threshold) & valid, [False]])
        edges = np.flatnonzero(np.diff(above.astype(np.int8)))
        runs = edges.reshape(-1, 2)                                  # [start, stop) of each echo
        peaks = [start + int(np.argmax(values[start:stop])) for start, stop in runs]
        target_runs = []
        for (start, stop), peak in zip(runs, peaks):
            if values[peak] >= config.obstacle_threshold:
                obstacle_depth[row] = line.depth[peak]
                break
            target_runs.append((start, stop, peak))
        for entry, leave in zip(target_runs[0::2], target_runs[1::2]):
            states[row, entry[2]:leave[2] + 1] = voxel_state.INCLUSION
        if len(target_runs) % 2:
            start, stop, _ = target_runs[-1]
            states[row, start:stop] = voxel_state.INCLUSION
    return states, obstacle_depth


class UltrasoundScanner:
    """The §3.3 sensor: simulates each beam through the world's analytic shapes and registers its
    classified B-mode line on the traced pixels (up to and including the obstacle's surface)."""

    def __init__(self, world: World, config: WaveConfig = WaveConfig()):
        config.validate()
        world.validate()
        self.world = world
        self.config = config

    def media(self, x: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Density per node (rays, nodes), the rigid wall's node (nodes where none) and the beam's
        length inside the square."""
        cfg, width = self.config, self.world.grid.width
        origin = np.stack([x, np.zeros_like(x)], axis=1)
        direction = np.stack([np.cos(theta), np.sin(theta)], axis=1)
        with np.errstate(divide="ignore"):
            to_side = np.where(direction[:, 0] > 0, width / 2 - x, -width / 2 - x) / direction[:, 0]
        length = np.minimum(np.abs(to_side), width / direction[:, 1])
        wall_distance = self.world.obstacle.entry(origin, direction)
        end = np.minimum(length, wall_distance)
        # Past the square the background goes on for a burst length, so that what the absorbing
        # end returns arrives after the last depth of interest.
        margin = int(np.ceil(2.0 * self.config.burst_centre / self.config.dt)) + 3
        nodes = int(np.ceil(end.max() / cfg.dx)) + margin
        s = np.arange(nodes) * cfg.dx
        px = x[:, None] + s[None, :] * direction[:, 0:1]
        pz = s[None, :] * direction[:, 1:2]
        density = np.where(self.world.target.contains(px, pz),
                           cfg.density * self.world.target_density_ratio, cfg.density)
        wall = np.where(np.isfinite(wall_distance), np.round(wall_distance / cfg.dx), nodes).astype(int)
        return density, wall, length

    def echoes(self, x: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
        """Echo pressure at the receiver (rays, samples) with the outgoing burst removed, the
        transmitted envelope amplitude, and each beam's length inside the square."""
        density, wall, length = self.media(x, theta)
        samples = 2 * density.shape[1] + int(np.ceil(2.0 * self.config.burst_centre / self.config.dt)) + 8
        # One extra homogeneous beam: the outgoing burst as the receiver sees it, subtracted.
        density = np.vstack([density, np.full(density.shape[1], self.config.density)])
        wall = np.append(wall, density.shape[1])
        pressure = propagate(density, self.config, samples, wall)
        reference = pressure[-1]
        return pressure[:-1] - reference, float(envelope(reference, self.config).max()), length

    def lines(self, x: np.ndarray, theta: np.ndarray) -> tuple[BModeLine, np.ndarray]:
        """B-mode lines of the beams and each beam's length inside the square."""
        echo, transmitted, length = self.echoes(x, theta)
        line = bmode_lines(echo, transmitted, self.config)
        line.amplitude[line.depth[None, :] > length[:, None]] = 0.0     # beyond the square
        return line, length

    def images(self, x: np.ndarray, theta: np.ndarray, traces: np.ndarray) -> np.ndarray:
        grid = self.world.grid
        # The lines of one wide beam share its pose: one simulated B-mode line covers them all.
        poses, line_of = np.unique(np.stack([np.asarray(x, dtype=float), np.asarray(theta, dtype=float)], axis=1),
                                   axis=0, return_inverse=True)
        line, _ = self.lines(poses[:, 0], poses[:, 1])
        states, obstacle_depth = classify(line, self.config)
        states, obstacle_depth = states[line_of], obstacle_depth[line_of]
        s = distances(grid, x, theta, traces)
        step = line.depth[1] - line.depth[0]
        index = np.clip(np.round((np.nan_to_num(s) - line.depth[0]) / step).astype(int), 0, len(line.depth) - 1)
        image = np.take_along_axis(states, index, axis=1)
        # The first traced pixel at the strip's echo depth is its surface; the rest is shadow.
        reached = np.nan_to_num(s, nan=-np.inf) >= obstacle_depth[:, None] - 0.5 * grid.pixel_size
        surface = reached & ~blocked_after_obstacle(reached)
        image = np.where(surface, voxel_state.OBSTACLE, image)
        return np.where(blocked_after_obstacle(reached) | ~np.isfinite(s), voxel_state.UNKNOWN, image)
