"""Real sources in the product's frames: a pixel → metres affine split into spacing and the probe
pose, the sweep's region of interest, and the PLUS spine recording read that way."""

import numpy as np
import pytest

from freehand_us_guide.geometry import ImageGeometry, make_pose, rot_x, rot_z
from freehand_us_guide.io.tracked_frames import affine_image_pose, image_corners, plus_tracked_frames, sweep_roi
from freehand_us_guide.io.plus import plus_data_dir

PLUS_DATA = plus_data_dir()


def test_affine_split_gives_the_product_pixel_positions():
    rng = np.random.default_rng(3)
    pose = make_pose(rot_z(0.3) @ rot_x(-0.7), [0.01, -0.02, 0.05])
    geometry = ImageGeometry(rows=50, columns=81, spacing_u=8e-5, spacing_v=9e-5)
    # An affine in the PLUS style: pixel (i, j) → the product's probe position, as a matrix.
    affine = np.eye(4)
    affine[:3, 0] = pose[:3, 0] * geometry.spacing_u
    affine[:3, 1] = -pose[:3, 2] * geometry.spacing_v
    affine[:3, 3] = pose[:3, 3] - (geometry.columns - 1) / 2 * affine[:3, 0]
    found, s_u, s_v, skew = affine_image_pose(affine, geometry.columns)
    assert (s_u, s_v) == pytest.approx((8e-5, 9e-5))
    assert skew == pytest.approx(0.0, abs=1e-9)
    u, v = rng.uniform(0, 80, 20), rng.uniform(0, 49, 20)
    by_affine = (affine @ np.stack([u, v, np.zeros(20), np.ones(20)]))[:3].T
    by_product = geometry.pixel_to_probe(u, v) @ found[:3, :3].T + found[:3, 3]
    np.testing.assert_allclose(by_product, by_affine, atol=1e-12)
    np.testing.assert_allclose(found[:3, :3] @ found[:3, :3].T, np.eye(3), atol=1e-12)
    assert np.linalg.det(found[:3, :3]) == pytest.approx(1.0)


def test_affine_refuses_zero_spacing_and_nan():
    with pytest.raises(ValueError):
        affine_image_pose(np.diag([0.0, 1.0, 1.0, 1.0]), 10)
    with pytest.raises(ValueError):
        affine_image_pose(np.full((4, 4), np.nan), 10)


def test_sweep_roi_holds_every_corner_in_whole_voxels():
    geometry = ImageGeometry(rows=100, columns=80, spacing_u=2e-4, spacing_v=2e-4)
    poses = [make_pose(rot_z(a), [0.01 * a, 0.0, -0.1]) for a in np.linspace(0, 1, 5)]
    roi = sweep_roi(poses, geometry, 0.002, margin=0.003)
    lo = np.array(roi.center) - np.array(roi.size) / 2
    hi = np.array(roi.center) + np.array(roi.size) / 2
    corners = np.concatenate([image_corners(p, geometry) for p in poses])
    assert np.all(corners >= lo + 0.003 - 1e-12) and np.all(corners <= hi - 0.003 + 1e-12)
    np.testing.assert_allclose(np.array(roi.size) / 0.002, np.round(np.array(roi.size) / 0.002), atol=1e-9)


@pytest.mark.skipif(not (PLUS_DATA / "SpinePhantomFreehand.igs.mha").exists(), reason="PLUS data not present")
def test_spine_recording_pixel_size_and_chain():
    frames = plus_tracked_frames(PLUS_DATA / "SpinePhantomFreehand.igs.mha",
                                 PLUS_DATA / "PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MEAN.xml")
    assert frames.images.shape == (21, 616, 820)
    assert frames.valid.all()
    # |ImageToProbe columns| of the calibration: 0.0854 and 0.0790 mm per pixel.
    assert frames.geometry.spacing_u == pytest.approx(8.542e-5, rel=1e-3)
    assert frames.geometry.spacing_v == pytest.approx(7.900e-5, rel=1e-3)
    assert np.degrees(frames.skew) < 3.0
    assert np.all(np.diff(frames.stamps) > 0)


@pytest.mark.skipif(not (PLUS_DATA / "USTC_FrameGrabber_ProbeTranslationData.igs.mha").exists(),
                    reason="PLUS data not present")
def test_recording_without_config_uses_the_given_spacing():
    frames = plus_tracked_frames(PLUS_DATA / "USTC_FrameGrabber_ProbeTranslationData.igs.mha", None,
                                 spacing=(1.5e-4, 1.5e-4))
    assert (frames.geometry.rows, frames.geometry.columns) == (480, 640)
    assert frames.geometry.spacing_u == pytest.approx(1.5e-4)
    # the recording translates the probe 32.3 mm along x
    assert frames.poses[-1, 0, 3] - frames.poses[0, 0, 3] == pytest.approx(-0.03232, abs=1e-5)


def test_the_plus_data_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("FREEHAND_US_GUIDE_PLUS_DATA", str(tmp_path))
    assert plus_data_dir() == tmp_path
    monkeypatch.delenv("FREEHAND_US_GUIDE_PLUS_DATA")
    assert plus_data_dir().parts[-3:] == ("shared", "data", "plus")
