"""Fast B-mode image simulation from a phantom and a probe pose, and the ground truth of which
voxels a pose can see.

Per frame the renderer gathers the phantom's region index along every scan line from a grid
built once, accumulates two-way attenuation and interface transmission with cumulative sums,
adds volume backscatter modulated by a speckle field fixed in the map frame and interface
echoes scaled by the impedance step and the incidence angle (normals from the analytic
shapes), reverberation ghosts of the interface echoes, side-lobe leakage across beams and
receiver noise, applies time-gain compensation (with a per-simulator gain offset) and log
compression, and scan-converts the lines to the image (see docs/simulation.md).
"""
from __future__ import annotations

import functools
import zlib
from dataclasses import dataclass

import numba
import numpy as np

from ..geometry import ImageGeometry
from ..voxel_map import VoxelMap
from .phantom import Phantom, STATES

_OBSTACLE = STATES["obstacle"]


@dataclass(frozen=True)
class RendererConfig:
    """Image formation parameters; defaults give the appearance the planner's image analysis
    expects (background speckle ≈ 25 grey, cube interior ≥ 90, rod surface ≥ 200)."""

    frequency: float = 5.0e6            # Hz, centre frequency for attenuation
    scan_lines: int = 128               # beams rendered; interpolated to the image columns
    voxel_size: float = 2.5e-4          # m, cell of the precomputed region grid
    tgc_attenuation: float = 0.5        # dB/cm/MHz compensated by time-gain control
    gain: float = 61.5                  # dB added before log compression
    dynamic_range: float = 60.0         # dB mapped onto grey 0..255
    resolution_cell: float = 3.0e-4     # m, axial length of scatterers summed into one echo sample
    specular_exponent: float = 16.0     # specular lobe cos^n of the incidence angle
    coupling_gap: float = 1.0e-3        # m, an element further above the skin receives nothing
    image_speed_of_sound: float = 1540.0  # m/s the scanner assumes to convert echo time to depth
    speckle_cell: float = 2.0e-4        # m, cell of the scatterer field in the map frame
    speckle_lateral: float = 4.0e-4     # m, correlation length of the scatterer field along map x, y
    speckle_axial: float = 2.0e-4       # m, correlation length along map z
    # Realism measured on real frames (docs/simulation.md, "Realism against real frames").
    noise_floor: float = 0.0            # dB above grey 0 (at nominal gain) of the receiver noise after TGC
    thermal_noise_depth: float = 0.075  # m, depth where TGC-amplified thermal noise reaches noise_floor
    noise_averaging: int = 32           # independent noise looks averaged per sample (persistence, filters)
    face_reflection: float = -40.0      # dB, intensity reflected by the probe face: reverberation ghosts
    reverberations: int = 2             # ghosts of each interface echo at 2, 3, ... times its range
    side_lobe: float = -35.0            # dB, intensity each beam picks up from the neighbouring beams
    side_lobe_width: float = 2.0e-3     # m, half-width across the array over which side lobes reach
    gain_jitter: float = 3.0            # dB, the session's gain offset is uniform in ±gain_jitter
    tgc_jitter: float = 0.25            # dB/cm, the session's TGC slope error is uniform in ±tgc_jitter
    gain_seed: int = 0                  # with the phantom's speckle_seed, draws the offset and slope error

    def validate(self) -> None:
        checks = [("frequency", 1e5 <= self.frequency <= 1e8, "[1e5, 1e8] Hz"),
                  ("scan_lines", 2 <= self.scan_lines <= 4096, "[2, 4096]"),
                  ("voxel_size", 5e-5 <= self.voxel_size <= 2e-3, "[5e-5, 2e-3] m"),
                  ("tgc_attenuation", 0.0 <= self.tgc_attenuation <= 10.0, "[0, 10] dB/cm/MHz"),
                  ("gain", -50.0 <= self.gain <= 200.0, "[-50, 200] dB"),
                  ("dynamic_range", 10.0 <= self.dynamic_range <= 120.0, "[10, 120] dB"),
                  ("resolution_cell", 1e-5 <= self.resolution_cell <= 1e-2, "[1e-5, 1e-2] m"),
                  ("specular_exponent", 1.0 <= self.specular_exponent <= 1000.0, "[1, 1000]"),
                  ("coupling_gap", 0.0 <= self.coupling_gap <= 0.01, "[0, 0.01] m"),
                  ("image_speed_of_sound", 1000.0 <= self.image_speed_of_sound <= 2000.0, "[1000, 2000] m/s"),
                  ("speckle_cell", 2e-5 <= self.speckle_cell <= 2e-3, "[2e-5, 2e-3] m"),
                  ("speckle_lateral", 0.0 <= self.speckle_lateral <= 5e-3, "[0, 5e-3] m"),
                  ("speckle_axial", 0.0 <= self.speckle_axial <= 5e-3, "[0, 5e-3] m"),
                  ("noise_floor", -60.0 <= self.noise_floor <= 30.0, "[-60, 30] dB"),
                  ("thermal_noise_depth", 0.0 < self.thermal_noise_depth <= 1.0, "(0, 1] m"),
                  ("noise_averaging", 1 <= self.noise_averaging <= 1024, "[1, 1024]"),
                  ("face_reflection", -200.0 <= self.face_reflection <= 0.0, "[-200, 0] dB"),
                  ("reverberations", 0 <= self.reverberations <= 8, "[0, 8]"),
                  ("side_lobe", -200.0 <= self.side_lobe <= -3.0, "[-200, -3] dB"),
                  ("side_lobe_width", 0.0 <= self.side_lobe_width <= 0.02, "[0, 0.02] m"),
                  ("gain_jitter", 0.0 <= self.gain_jitter <= 20.0, "[0, 20] dB"),
                  ("tgc_jitter", 0.0 <= self.tgc_jitter <= 2.0, "[0, 2] dB/cm"),
                  ("gain_seed", 0 <= self.gain_seed < 2 ** 32, "[0, 2^32)")]
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(f"renderer {name}={getattr(self, name)!r} must be in {allowed}")


@dataclass(frozen=True)
class ScanLineLayout:
    """Where the beams start and run in the probe frame, and how image pixels sample them."""

    origins: np.ndarray      # (L, 3) element position on the face
    directions: np.ndarray   # (L, 3) unit beam directions
    ranges: np.ndarray       # (S,) depth of each sample along the beam at the image speed of sound, m
    lift: np.ndarray         # (L,) element height above the face centre (curved face), m
    pixel_line: np.ndarray   # (rows, columns) fractional beam index of each pixel
    pixel_sample: np.ndarray  # (rows, columns) fractional sample index of each pixel
    pixel_mask: np.ndarray   # (rows, columns) pixels that carry data


def scan_line_layout(geometry: ImageGeometry, line_count: int, sample_step: float) -> ScanLineLayout:
    """Beams of a linear array (parallel, straight down the probe) or of a curvilinear one
    (radiating from the virtual apex ``radius`` above the face across ``fan_angle``)."""
    x = geometry.column_offsets()[None, :]
    depth = geometry.row_depths()[:, None]
    if geometry.kind == "linear":
        half = geometry.width / 2.0
        offsets = np.linspace(-half, half, line_count)
        origins = np.stack([offsets, np.zeros(line_count), np.zeros(line_count)], axis=1)
        directions = np.tile([0.0, 0.0, -1.0], (line_count, 1))
        ranges = np.arange(int(np.floor(geometry.depth / sample_step + 1e-9)) + 1) * sample_step
        pixel_line = np.broadcast_to((x + half) / max(geometry.width, 1e-12) * (line_count - 1),
                                     (geometry.rows, geometry.columns))
        pixel_sample = np.broadcast_to(depth / sample_step, (geometry.rows, geometry.columns))
        mask = np.ones((geometry.rows, geometry.columns), dtype=bool)
        lift = np.zeros(line_count)
    elif geometry.kind == "curvilinear":
        if geometry.radius <= 0.0 or not 0.0 < geometry.fan_angle < np.pi:
            raise ValueError("curvilinear geometry: radius must be > 0 m and fan_angle in (0, π) rad")
        radius, fan = geometry.radius, geometry.fan_angle
        angles = np.linspace(-fan / 2.0, fan / 2.0, line_count)
        directions = np.stack([np.sin(angles), np.zeros(line_count), -np.cos(angles)], axis=1)
        apex = np.array([0.0, 0.0, radius])
        origins = apex + radius * directions
        lift = origins[:, 2].copy()
        angle = np.arctan2(x, depth + radius)
        range_ = np.hypot(x, depth + radius)
        mask = geometry.fan_mask()
        max_range = float(range_[mask].max()) - radius if mask.any() else 0.0
        ranges = np.arange(int(np.ceil(max_range / sample_step)) + 2) * sample_step
        pixel_line = (angle + fan / 2.0) / fan * (line_count - 1)
        pixel_sample = (range_ - radius) / sample_step
    else:
        raise ValueError(f"geometry kind {geometry.kind!r} must be linear or curvilinear")
    return ScanLineLayout(origins, directions, ranges, lift, np.asarray(pixel_line, dtype=float),
                          np.asarray(pixel_sample, dtype=float), mask)


@functools.lru_cache(maxsize=4)
def _speckle_tiles(seed: int, cell: float, lateral: float, axial: float) -> tuple[np.ndarray, np.ndarray]:
    """Two periodic complex Gaussian scatterer fields of coprime sizes; their sum repeats only
    every 896 cells. Low-pass filtered (wrapping) to the speckle correlation lengths."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5EC1]))
    tiles = []
    for size in (128, 112):
        noise = rng.standard_normal((size, size, size, 2)).astype(np.float32)
        field = noise[..., 0] + 1j * noise[..., 1]
        k = np.fft.fftfreq(size)
        sigma = np.array([lateral, lateral, axial]) / cell
        transfer = [np.exp(-2.0 * (np.pi * k * s) ** 2) for s in sigma]
        spectrum = (np.fft.fftn(field) * transfer[0][:, None, None] * transfer[1][None, :, None]
                    * transfer[2][None, None, :])
        field = np.fft.ifftn(spectrum)
        field /= np.sqrt(np.mean(np.abs(field) ** 2) * 2.0)
        tiles.append(np.ascontiguousarray(field.astype(np.complex64)).ravel())
    return tiles[0], tiles[1]


@functools.lru_cache(maxsize=4)
def _noise_table(seed: int, looks: int) -> np.ndarray:
    """Receiver noise intensity, mean 1: the average of ``looks`` exponential (Rayleigh
    envelope) samples, i.e. Gamma(looks)/looks. A frame takes a contiguous stretch."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x4015E]))
    return (rng.standard_gamma(looks, 1 << 21) / looks).astype(np.float32)


@numba.njit(cache=True, nogil=True)
def _tile_value(tile, size, gx, gy, gz):
    """Trilinear interpolation of a periodic complex tile of ``size``³ at grid coordinates."""
    gx -= size * np.floor(gx / size)
    gy -= size * np.floor(gy / size)
    gz -= size * np.floor(gz / size)
    # Rounding can land exactly on ``size`` just below zero: wrap it.
    ix, iy, iz = np.int64(gx) % size, np.int64(gy) % size, np.int64(gz) % size
    wx, wy, wz = gx - np.floor(gx), gy - np.floor(gy), gz - np.floor(gz)
    jx = ix + 1 if ix + 1 < size else 0
    jy = iy + 1 if iy + 1 < size else 0
    jz = iz + 1 if iz + 1 < size else 0
    r00, r01 = (ix * size + iy) * size, (ix * size + jy) * size
    r10, r11 = (jx * size + iy) * size, (jx * size + jy) * size
    low = ((1.0 - wy) * ((1.0 - wz) * tile[r00 + iz] + wz * tile[r00 + jz])
           + wy * ((1.0 - wz) * tile[r01 + iz] + wz * tile[r01 + jz]))
    high = ((1.0 - wy) * ((1.0 - wz) * tile[r10 + iz] + wz * tile[r10 + jz])
            + wy * ((1.0 - wz) * tile[r11 + iz] + wz * tile[r11 + jz]))
    return (1.0 - wx) * low + wx * high


@numba.njit(cache=True, nogil=True)
def _speckle(tile_a, tile_b, gx, gy, gz):
    """Speckle intensity (mean ≈ 1, exponentially distributed) of the scatterer field."""
    field = _tile_value(tile_a, 128, gx, gy, gz) + _tile_value(tile_b, 112, gx, gy, gz)
    return field.real * field.real + field.imag * field.imag


@numba.njit(cache=True, nogil=True)
def _march(elements, directions, advance, volume, origin, inv_voxel, dims, tile_a, tile_b, inv_cell,
           transmission, backscatter, pair_transmission, pair_reflection, region_count, cutoff,
           volume_echo, pairs, incident, hits, hit_ranges):
    """Walk every beam through the region grid, one echo sample (a fixed time step) at a time:
    the beam advances ``advance[region]`` metres per sample (faster in faster materials), and
    each sample records the two-way transmitted intensity, the volume echo (backscatter ×
    speckle) and the region pair. Interface samples go to ``hits`` with the distance of the
    surface from the face in ``hit_ranges``; below ``cutoff`` nothing can show any more and
    the beam stops. Returns the number of interface samples."""
    nx, ny, nz = dims[0], dims[1], dims[2]
    lines, samples = volume_echo.shape
    count = 0
    for line in range(lines):
        ex, ey, ez = elements[line, 0], elements[line, 1], elements[line, 2]
        dx, dy, dz = directions[line, 0], directions[line, 1], directions[line, 2]
        intensity = 1.0
        previous = -1
        r = 0.0
        for sample in range(samples):
            px, py, pz = ex + r * dx, ey + r * dy, ez + r * dz
            fx = min(max((px - origin[0]) * inv_voxel, 0.0), nx - 1.0)
            fy = min(max((py - origin[1]) * inv_voxel, 0.0), ny - 1.0)
            fz = min(max((pz - origin[2]) * inv_voxel, 0.0), nz - 1.0)
            region = np.int64(volume[(np.int64(fx) * ny + np.int64(fy)) * nz + np.int64(fz)])
            pair = region * (region_count + 1) if previous < 0 else previous * region_count + region
            pairs[line, sample] = pair
            incident[line, sample] = intensity
            if pair_reflection[pair] > 0.0:
                hits[count] = line * samples + sample
                hit_ranges[count] = r - 0.5 * advance[previous]
                count += 1
            intensity *= pair_transmission[pair]
            if intensity > cutoff:
                speckle = _speckle(tile_a, tile_b, px * inv_cell, py * inv_cell, pz * inv_cell)
                volume_echo[line, sample] = intensity * backscatter[region] * speckle
                intensity *= transmission[region]
            else:
                intensity = 0.0
                volume_echo[line, sample] = 0.0
            previous = region
            r += advance[region]
    return count


@numba.njit(cache=True, nogil=True)
def _echo_lines(volume_echo, impulses, pairs, pair_decay, face_reflection, reverberations, cutoff,
                coupled, echo):
    """Spread interface echoes over their ring-down (decay of the material entered last), add
    the volume echo, and the reverberation ghosts of the ring: the echo of a surface whose
    primary intensity is p (per unit emitted) bounces off the probe face (``face_reflection``)
    and off the surface again, arriving once more after the surface's own delay with p ×
    face_reflection × p; writes ``echo`` (lines, samples)."""
    lines, samples = volume_echo.shape
    for line in range(lines):
        for sample in range(samples):
            echo[line, sample] = 0.0
        if not coupled[line]:
            continue
        ring = 0.0
        decay = 0.0
        start = 0
        primary = 0.0
        for sample in range(samples):
            impulse = impulses[line, sample]
            if impulse > 0.0:
                decay = pair_decay[pairs[line, sample]]
                if impulse > ring:  # a new, stronger surface: the ghosts follow it
                    start = sample
                    primary = impulse
            ring = impulse + decay * ring
            echo[line, sample] += volume_echo[line, sample] + ring
            ghost = ring
            factor = face_reflection * primary
            for bounce in range(1, reverberations + 1):
                ghost *= factor
                target = sample + bounce * start
                if ghost < cutoff or target >= samples or start == 0:
                    break
                echo[line, target] += ghost


@numba.njit(cache=True, nogil=True)
def _compress(echo, lobe, lobe_lines, noise, noise_start, noise_profile, tgc, scale, coupled, grey):
    """Side lobes (each beam picks up ``lobe`` × the echoes of the ``lobe_lines`` beams either
    side), receiver noise (``noise`` looks × the depth profile), TGC and log compression;
    writes grey levels as (samples, lines)."""
    lines, samples = echo.shape
    for line in range(lines):
        if not coupled[line]:
            for sample in range(samples):
                grey[sample, line] = 0.0
            continue
        low, high = max(line - lobe_lines, 0), min(line + lobe_lines, lines - 1)
        base = noise_start + line * samples
        for sample in range(samples):
            leak = 0.0
            for other in range(low, high + 1):
                leak += echo[other, sample]
            value = echo[line, sample] + lobe * (leak - echo[line, sample])
            value += noise[base + sample] * noise_profile[sample]
            level = (10.0 * np.log10(value + 1e-30) + tgc[sample]) * scale
            grey[sample, line] = min(max(level, 0.0), 255.0)


@numba.njit(cache=True, nogil=True)
def _scan_convert(grey, pixels, taps, weights, image):
    """Bilinear interpolation of the (sample, line) grid to the image pixels that carry data."""
    lines = grey.shape[1]
    flat = grey.ravel()
    for k in range(pixels.shape[0]):
        base = taps[k]
        value = (flat[base] * weights[k, 0] + flat[base + 1] * weights[k, 1]
                 + flat[base + lines] * weights[k, 2] + flat[base + lines + 1] * weights[k, 3])
        image[pixels[k]] = np.uint8(value + 0.5)


@numba.njit(cache=True, nogil=True)
def _scan_convert_linear(grey, first_line, weight, image):
    """Linear array: image row v is sample v, each column interpolates two neighbouring beams."""
    rows, columns = image.shape
    for v in range(rows):
        for u in range(columns):
            line = first_line[u]
            value = grey[v, line] * (1.0 - weight[u]) + grey[v, line + 1] * weight[u]
            image[v, u] = np.uint8(value + 0.5)


class BModeSimulator:
    """Renders uint8 B-mode images of a phantom for probe poses (probe in map, 4×4)."""

    def __init__(self, phantom: Phantom, geometry: ImageGeometry = ImageGeometry(),
                 config: RendererConfig = RendererConfig()):
        config.validate()
        self.phantom = phantom
        self.geometry = geometry
        self.config = config
        self.volume = phantom.region_volume(config.voxel_size)
        self._volume_flat = self.volume.data.ravel()
        self._volume_dims = np.array(self.volume.data.shape, dtype=np.int64)
        self.layout = scan_line_layout(geometry, config.scan_lines, geometry.spacing_v)
        self._step = geometry.spacing_v
        self._build_tables()
        self._build_scan_conversion()
        self._speckle = _speckle_tiles(phantom.speckle_seed, config.speckle_cell,
                                       config.speckle_lateral, config.speckle_axial)
        self._noise = _noise_table(phantom.speckle_seed, config.noise_averaging)

    def _build_tables(self) -> None:
        """Per-region and per-region-pair lookup tables so a frame only gathers."""
        phantom, config = self.phantom, self.config
        materials = [phantom.materials[m] for m in phantom.region_materials]
        n = len(materials)
        frequency_mhz = config.frequency * 1e-6
        # The scanner converts echo time to depth at image_speed_of_sound; in a material of
        # another speed one sample spans more or less tissue (speed-of-sound artefact).
        self._advance = np.array([self._step * m.speed_of_sound / config.image_speed_of_sound
                                  for m in materials])
        # Two-way intensity transmission through one sample of each region.
        self._transmission = 10.0 ** (-2.0 * np.array([m.attenuation for m in materials])
                                      * frequency_mhz * self._advance * 100.0 / 10.0)
        self._backscatter = np.array([m.backscatter * config.resolution_cell for m in materials])
        impedance = np.array([m.impedance for m in materials])
        label = phantom.region_materials
        za, zb = impedance[:, None], impedance[None, :]
        reflection = ((za - zb) / (za + zb)) ** 2
        reflection[label[:, None] == label[None, :]] = 0.0
        self._pair_reflection = reflection.ravel()
        self._pair_transmission = ((1.0 - reflection) ** 2).ravel()
        self._pair_specular = np.tile([m.specular for m in materials], n)
        self._pair_diffuse = np.tile([m.diffuse for m in materials], n)
        self._pair_decay = np.tile([10.0 ** (-self._step / m.echo_length) for m in materials], n)
        # The surface between two regions belongs to the later (overriding) shape.
        self._pair_owner = np.maximum(np.arange(n)[:, None], np.arange(n)[None, :]).ravel() - 1
        self._region_count = n
        ranges_cm = self.layout.ranges * 100.0
        # The session's gain: an offset and a TGC slope error drawn once per simulator.
        draw = np.random.default_rng(np.random.SeedSequence([phantom.speckle_seed, config.gain_seed, 0x6A1]))
        self.gain_offset = float(config.gain_jitter * draw.uniform(-1.0, 1.0))     # dB
        self.tgc_slope_error = float(config.tgc_jitter * draw.uniform(-1.0, 1.0))  # dB/cm
        compensation = 2.0 * config.tgc_attenuation * frequency_mhz * ranges_cm    # dB, the nominal TGC
        self._tgc = compensation + self.tgc_slope_error * ranges_cm + config.gain + self.gain_offset
        # An echo 10 dB below grey 0 at the deepest sample, even from a total reflection.
        self._cutoff = 10.0 ** (-(self._tgc.max() + 10.0) / 10.0)
        # Receiver noise referred to the input (before TGC and gain), mean power per sample:
        # a part that enters after the TGC amplifier (flat on the display at noise_floor dB
        # above grey 0) and thermal noise amplified by the TGC, equal to it at thermal_noise_depth.
        thermal_gain = 2.0 * config.tgc_attenuation * frequency_mhz * config.thermal_noise_depth * 100.0
        self._noise_profile = 10.0 ** ((config.noise_floor - config.gain) / 10.0) * (
            10.0 ** (-compensation / 10.0) + 10.0 ** (-thermal_gain / 10.0))
        self._face_reflection = 10.0 ** (config.face_reflection / 10.0)
        line_spacing = self.geometry.width / max(config.scan_lines - 1, 1) if self.geometry.kind == "linear" \
            else (self.geometry.radius * self.geometry.fan_angle / max(config.scan_lines - 1, 1))
        self._lobe_lines = int(round(config.side_lobe_width / max(line_spacing, 1e-12)))
        self._lobe = 10.0 ** (config.side_lobe / 10.0) / max(2 * self._lobe_lines, 1) if self._lobe_lines else 0.0

    def _build_scan_conversion(self) -> None:
        """Interpolation weights from the (sample, line) grid to every image pixel with data."""
        layout = self.layout
        lines, samples = len(layout.origins), len(layout.ranges)
        mask = layout.pixel_mask & (layout.pixel_sample <= samples - 1)
        line = np.clip(layout.pixel_line[mask], 0.0, lines - 1.0)
        sample = np.clip(layout.pixel_sample[mask], 0.0, samples - 1.0)
        l0 = np.minimum(np.floor(line).astype(np.int64), lines - 2)
        s0 = np.minimum(np.floor(sample).astype(np.int64), samples - 2)
        wl = line - l0
        ws = sample - s0
        self._pixels = np.flatnonzero(mask)
        self._taps = s0 * lines + l0
        self._weights = np.ascontiguousarray(np.stack([(1 - ws) * (1 - wl), (1 - ws) * wl,
                                                       ws * (1 - wl), ws * wl], axis=1))
        # Linear array: rows coincide with samples, so one pair of beams serves a whole column.
        self._separable = self.geometry.kind == "linear"
        self._column_line = l0.reshape(-1, self.geometry.columns)[0] if self._separable else None
        self._column_weight = wl.reshape(-1, self.geometry.columns)[0] if self._separable else None

    def render(self, probe_pose: np.ndarray) -> np.ndarray:
        """uint8 image (rows, columns) seen from ``probe_pose`` (probe in map)."""
        probe_pose = np.asarray(probe_pose, dtype=float)
        if probe_pose.shape != (4, 4) or not np.all(np.isfinite(probe_pose)) \
                or np.abs(probe_pose[:3, 3]).max() > 1e3:
            raise ValueError("probe_pose must be a finite 4×4 transform within 1 km of the map origin")
        geometry, config, layout = self.geometry, self.config, self.layout
        image = np.zeros((geometry.rows, geometry.columns), dtype=np.uint8)
        rotation, translation = probe_pose[:3, :3], probe_pose[:3, 3]
        elements = layout.origins @ rotation.T + translation
        coupled = coupled_elements(self.phantom, elements, layout.lift, config.coupling_gap)
        if coupled.any():
            directions = layout.directions @ rotation.T
            shape = (len(elements), len(layout.ranges))
            volume_echo = np.empty(shape)
            pairs = np.empty(shape, dtype=np.int32)
            incident = np.empty(shape)
            hits = np.empty(shape[0] * shape[1], dtype=np.int64)
            hit_ranges = np.empty(shape[0] * shape[1])
            count = _march(elements, directions, self._advance, self._volume_flat, self.volume.origin,
                           1.0 / self.volume.voxel_size, self._volume_dims, self._speckle[0], self._speckle[1],
                           1.0 / config.speckle_cell, self._transmission, self._backscatter,
                           self._pair_transmission, self._pair_reflection, self._region_count,
                           self._cutoff, volume_echo, pairs, incident, hits, hit_ranges)
            impulses = self._interface_echoes(elements, directions, pairs, incident, hits[:count],
                                              hit_ranges[:count])
            echo = np.empty(shape)
            _echo_lines(volume_echo, impulses, pairs, self._pair_decay, self._face_reflection,
                        config.reverberations, self._cutoff, coupled, echo)
            grey = np.empty((shape[1], shape[0]), dtype=np.float32)
            # Receiver noise changes from frame to frame but the same pose gives the same frame.
            start = zlib.crc32(probe_pose.tobytes()) % (self._noise.size - echo.size + 1)
            _compress(echo, self._lobe, self._lobe_lines, self._noise, start, self._noise_profile,
                      self._tgc, 255.0 / config.dynamic_range, coupled, grey)
            if self._separable:
                _scan_convert_linear(grey, self._column_line, self._column_weight, image)
            else:
                _scan_convert(grey, self._pixels, self._taps, self._weights, image.ravel())
        return image

    def _interface_echoes(self, elements, directions, pairs, incident, hits, hit_ranges) -> np.ndarray:
        """Echo impulses where the region changes: incident intensity × impedance reflection ×
        (specular lobe cos^n θ + diffuse cos θ), θ the incidence angle on the owning shape."""
        impulses = np.zeros(pairs.shape)
        if hits.size == 0:
            return impulses
        samples = pairs.shape[1]
        line = hits // samples
        beam = directions[line]
        surface_points = elements[line] + hit_ranges[:, None] * beam
        pair = pairs.ravel()[hits]
        owner = self._pair_owner[pair]
        cosine = np.empty(hits.size)
        shapes = self.phantom.shapes
        for shape_index in np.unique(owner):
            chosen = owner == shape_index
            points = surface_points[chosen]
            # the last region, above a curved skin, has the skin's normal
            normals = shapes[shape_index].normal(points) if shape_index < len(shapes) \
                else self.phantom.skin.normal(points[:, 0], points[:, 1])
            cosine[chosen] = np.abs(np.einsum("ij,ij->i", normals, beam[chosen]))
        lobe = (self._pair_specular[pair] * cosine ** self.config.specular_exponent
                + self._pair_diffuse[pair] * cosine)
        impulses.ravel()[hits] = incident.ravel()[hits] * self._pair_reflection[pair] * lobe
        return impulses


def coupled_elements(phantom: Phantom, elements: np.ndarray, lift: np.ndarray, coupling_gap: float) -> np.ndarray:
    """Elements (in map, (L, 3)) that touch the skin where they are: at most ``coupling_gap``
    above the skin height under them (``lift``: their height above the face centre)."""
    skin = phantom.skin.height(elements[:, 0], elements[:, 1])
    return elements[:, 2] - lift - skin <= coupling_gap


def visible_mask(phantom: Phantom, voxel_map: VoxelMap, probe_pose: np.ndarray,
                 geometry: ImageGeometry = ImageGeometry(), coupling_gap: float = 1.0e-3) -> np.ndarray:
    """Voxels of the map the image from ``probe_pose`` observes: inside the image footprint and
    reached by a beam before it enters obstacle material (the first obstacle sample counts,
    its bright top is seen) or leaves the body. Nothing is seen without coupling (face >
    ``coupling_gap`` above the skin). Bool array of ``voxel_map.shape``."""
    step = voxel_map.voxel_size / 2.0
    if geometry.kind == "linear":
        count = int(np.ceil(geometry.width / step)) + 1
    else:
        arc = (geometry.radius + geometry.depth + geometry.width) * geometry.fan_angle
        count = int(np.ceil(arc / step)) + 1
    layout = scan_line_layout(geometry, max(count, 2), step)
    rotation, translation = probe_pose[:3, :3], probe_pose[:3, 3]
    seen = np.zeros(voxel_map.shape, dtype=bool)
    elements = layout.origins @ rotation.T + translation
    coupled = coupled_elements(phantom, elements, layout.lift, coupling_gap)
    if not coupled.any():
        return seen
    local = layout.origins[:, None, :] + layout.ranges[None, :, None] * layout.directions[:, None, :]
    pixel = geometry.probe_to_pixel(local)
    in_image = ((pixel[..., 0] >= -0.5) & (pixel[..., 0] <= geometry.columns - 0.5)
                & (pixel[..., 1] >= 0.0) & (pixel[..., 1] <= geometry.rows - 1.0))
    points = local @ rotation.T + translation
    blocked = phantom.state_of_labels(phantom.material_at(points)) == _OBSTACLE
    reached = np.ones_like(blocked)
    reached[:, 1:] = np.cumsum(blocked, axis=1)[:, :-1] == 0
    use = reached & in_image & coupled[:, None]
    if not phantom.skin.is_flat:
        # The gel between face and skin shows nothing of the body; a beam that leaves the body
        # again (beside an arm, where the skin falls away) meets air and sends nothing back.
        below = points[..., 2] <= phantom.skin.height(points[..., 0], points[..., 1])
        left = np.cumsum(~below & (np.cumsum(below, axis=1) > 0), axis=1) > 0
        use &= below & ~left
    flat, inside = voxel_map.index_of(points[use])
    seen.ravel()[flat[inside]] = True
    return seen
