"""The image analysis on real B-mode from PLUS recordings, against a hand-made label set
(test/data/real_labels.json, made by looking at the frames; docs/image_analysis.md).

Per labelled frame: bone surfaces are found as obstacle, what lies under them and under the
water tank's bottom is not claimed as seen, tissue above bones and anechoic water are known,
and pixels outside the image region or sector are unknown. No ROS.
"""
from __future__ import annotations

import functools
import json
import pathlib

import numpy as np
import pytest

from freehand_us_guide import voxel_state
from freehand_us_guide.geometry import ImageGeometry
from freehand_us_guide.image_analysis import AnalysisConfig, ImageAnalyzer
from freehand_us_guide.image_region import detect_region, rectangle_mask
from freehand_us_guide.io.plus import plus_data_dir, read_plus_config, read_plus_sequence

DATA = plus_data_dir()
LABELS = json.loads((pathlib.Path(__file__).parent / "data" / "real_labels.json").read_text())
SPINE_CONFIG = "PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MEAN.xml"

pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason=f"PLUS recordings not found in {DATA}")


@functools.lru_cache(maxsize=None)
def _frames(name: str) -> np.ndarray:
    return read_plus_sequence(DATA / name).images


@functools.lru_cache(maxsize=None)
def _spacing() -> tuple[float, float]:
    """Pixel size of the Sonix 820 × 616 frames, from the spine config's Image → Probe calibration."""
    image_to_probe = read_plus_config(DATA / SPINE_CONFIG).coordinate_definitions[("Image", "Probe")]
    return float(np.linalg.norm(image_to_probe[:3, 0])), float(np.linalg.norm(image_to_probe[:3, 1]))


@functools.lru_cache(maxsize=None)
def _labels(name: str, kind: str = "linear", rectangle: tuple | None = None) -> tuple:
    """Labels of every frame with the region detected from the sequence (or the given rectangle)."""
    frames = _frames(name)
    spacing_u, spacing_v = _spacing()
    geometry = ImageGeometry(rows=frames.shape[1], columns=frames.shape[2], spacing_u=spacing_u,
                             spacing_v=spacing_v)
    if rectangle is None:
        region = detect_region(frames, kind)
    else:
        x0, y0, x1, y1 = rectangle
        region = rectangle_mask(frames.shape[1:], (x0, y0), (x1 - x0, y1 - y0))
    analyzer = ImageAnalyzer(geometry, AnalysisConfig(), region=region)
    return region, [analyzer.analyze(frame) for frame in frames]


def _surface_rows(polylines) -> dict[int, float]:
    """Row of the labelled surface at every column its polylines span."""
    rows = {}
    for line in polylines:
        points = np.array(line, dtype=float)
        points = points[np.argsort(points[:, 0])]
        for x in range(int(np.ceil(points[0, 0])), int(np.floor(points[-1, 0])) + 1):
            rows[x] = float(np.interp(x, points[:, 0], points[:, 1]))
    return rows


def _found(states: np.ndarray, surface: dict[int, float], tolerance_px: float) -> float:
    """Share of the surface's columns with an obstacle pixel within ``tolerance_px`` of it."""
    return float(np.mean([np.any(states[max(0, int(y - tolerance_px)):int(y + tolerance_px) + 1, x]
                                 == voxel_state.OBSTACLE) for x, y in surface.items()]))


def _below(states: np.ndarray, surface: dict[int, float], margin_px: float, bottom: int) -> np.ndarray:
    """States of the pixels more than ``margin_px`` below the surface, down to ``bottom``."""
    return np.concatenate([states[int(np.ceil(y + margin_px)):bottom, x] for x, y in surface.items()])


SPINE = LABELS["spine"]


def test_the_label_set_has_ten_frames_with_a_trusted_bone_surface():
    assert len(set(SPINE["frames"]) - set(SPINE["doubtful"])) >= 10


@pytest.mark.parametrize("frame", sorted(SPINE["frames"], key=int))
def test_bone_surfaces_are_obstacle_with_unknown_shadow_and_known_tissue_above(frame):
    region, labels = _labels(SPINE["file"])
    states = labels[int(frame)].states
    spacing_v = _spacing()[1]
    surface = _surface_rows(SPINE["frames"][frame])
    bottom = int(np.flatnonzero(region.any(axis=1))[-1]) + 1
    found = _found(states, surface, 1.5e-3 / spacing_v)
    # Where the labeller could not place the surface (rings), its position is not a reference.
    if frame not in SPINE["doubtful"]:
        assert found >= 0.8, f"frame {frame}: obstacle within ±1.5 mm in {found:.0%} of columns"

    under = _below(states, surface, 3e-3 / spacing_v, bottom)
    known_under = np.mean(under != voxel_state.UNKNOWN)
    assert known_under <= 0.10, f"frame {frame}: {known_under:.1%} of the pixels > 3 mm under bone are known"

    skin = SPINE["skin_row"] + 5e-3 / spacing_v
    above = np.concatenate([states[int(skin):max(int(skin), int(y - 3e-3 / spacing_v)), x]
                            for x, y in surface.items()])
    if above.size:
        assert np.mean(above != voxel_state.UNKNOWN) >= 0.8, \
            f"frame {frame}: {np.mean(above != voxel_state.UNKNOWN):.0%} of the tissue above bone is known"
        assert np.mean(above == voxel_state.OBSTACLE) <= 0.05, \
            f"frame {frame}: {np.mean(above == voxel_state.OBSTACLE):.1%} of the tissue above bone is obstacle"


TANK = LABELS["tank"]


@pytest.mark.parametrize("frame", sorted(TANK["frames"], key=int))
def test_tank_water_is_known_and_below_the_bottom_is_not(frame):
    region, labels = _labels(TANK["file"])
    states = labels[int(frame)].states
    spacing_v = _spacing()[1]
    bottom_line = _surface_rows(TANK["frames"][frame])
    rows = np.flatnonzero(region.any(axis=1))
    under = _below(states, bottom_line, 3e-3 / spacing_v, rows[-1] + 1)
    assert np.mean(under != voxel_state.UNKNOWN) <= 0.10, \
        f"frame {frame}: {np.mean(under != voxel_state.UNKNOWN):.1%} of the pixels > 3 mm under the bottom are known"
    water = np.concatenate([states[rows[0]:int(y - 1e-3 / spacing_v), x] for x, y in bottom_line.items()
                            if region[rows[0], x]])
    # Anechoic water under good signal is seen (the bottom's echo comes back through it).
    assert np.mean(water != voxel_state.UNKNOWN) >= 0.95, \
        f"frame {frame}: {np.mean(water != voxel_state.UNKNOWN):.1%} of the water above the bottom is known"
    found = _found(states, bottom_line, 1.5e-3 / spacing_v)
    assert found >= 0.8, f"frame {frame}: the bottom is obstacle in {found:.0%} of its columns"
    assert not np.any(states == voxel_state.INCLUSION), "a planar reflector is not an inclusion"


def test_frame_grabber_pixels_outside_the_image_region_are_unknown():
    grabber = LABELS["frame_grabber"]
    region, labels = _labels(grabber["file"], rectangle=tuple(grabber["image_region"]))
    for frame in (0, 50, 100, 150, 199):
        states = labels[frame].states
        assert np.all(states[~region] == voxel_state.UNKNOWN), f"frame {frame}"
        assert np.mean(states[region] != voxel_state.UNKNOWN) > 0.2, f"frame {frame}: the image region is evidence"


def _sector(shape, apex, inner, outer, angle_min, angle_max) -> np.ndarray:
    v, u = np.mgrid[:shape[0], :shape[1]]
    du, dv = u - apex[0], v - apex[1]
    radius = np.hypot(du, dv)
    angle = np.degrees(np.arctan2(du, dv))
    return (radius >= inner) & (radius <= outer) & (angle >= angle_min) & (angle <= angle_max)


def test_curvilinear_padding_is_unknown_and_the_sector_is_evidence():
    label = LABELS["curvilinear"]
    frames = _frames(label["file"])
    region, labels = _labels(label["file"], kind="curvilinear")
    fit = label["unshrunk_fit"]
    outside = ~_sector(frames.shape[1:], fit["apex"], fit["radius_inner"], fit["radius_outer"],
                       fit["angle_min_deg"], fit["angle_max_deg"])
    inside = _sector(frames.shape[1:], label["apex"], label["radius_inner"], label["radius_outer"],
                     label["angle_min_deg"], label["angle_max_deg"])
    states = labels[0].states
    assert np.all(states[outside] == voxel_state.UNKNOWN)
    assert np.mean(region[inside]) > 0.99
    assert np.mean(states[inside] != voxel_state.UNKNOWN) > 0.9
