"""Pixel-based reconstruction and PLUS import, checked against PLUS's own reference volumes
(issue 7 acceptance) and on small synthetic frames whose result is known by hand."""
import dataclasses
import pathlib

import numpy as np
import pytest

from freehand_us_guide import voxel_state
from freehand_us_guide.geometry import ImageGeometry
from freehand_us_guide.io.metaimage import MetaImage, read_metaimage, write_metaimage
from freehand_us_guide.io.plus import frame_transforms, plus_data_dir, read_plus_config, read_plus_sequence
from freehand_us_guide.reconstruction import (HoleFillingElement, ReconstructionConfig, VolumeCompounder,
                                              VolumeGrid, fill_holes, grid_from_frames, labelled_point_cloud,
                                              pixel_mask, pixel_to_probe_matrix, reconstruct)

PLUS_DATA = plus_data_dir()
SEQUENCE = PLUS_DATA / "SpinePhantomFreehand.igs.mha"
CASES = {"NN_MEAN": "NNMEAN", "LN_MAXI": "LNMAXI"}
needs_plus = pytest.mark.skipif(not SEQUENCE.exists(), reason=f"PLUS regression data not found at {PLUS_DATA}")


def config_path(name: str) -> pathlib.Path:
    return PLUS_DATA / f"PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_{name}.xml"


@pytest.fixture(scope="module")
def plus_results():
    """Our reconstruction and PLUS's reference (both [x, y, z], grid in mm) for each config."""
    sequence = read_plus_sequence(SEQUENCE)
    results = {}
    for name, reference_name in CASES.items():
        config = read_plus_config(config_path(name))
        matrices, valid = frame_transforms(sequence, config)
        ours = reconstruct(sequence.images, matrices, config.reconstruction, valid=valid)
        reference = read_metaimage(PLUS_DATA / f"vtkVolumeReconstructorTest{reference_name}volumeRef.mha")
        results[name] = (ours, reference)
    return results


# --- acceptance: PLUS regression data ------------------------------------------------------------

@needs_plus
@pytest.mark.parametrize("name", CASES)
def test_output_grid_equals_plus_reference(plus_results, name):
    ours, reference = plus_results[name]
    grid = ours.volume.grid
    assert grid.shape == tuple(reversed(reference.data.shape)) == (147, 106, 105)
    np.testing.assert_allclose(np.array(grid.spacing) * 1e3, reference.spacing, atol=1e-9)
    # The reference header rounds the origin to 6 significant digits.
    np.testing.assert_allclose(np.array(grid.origin) * 1e3, reference.offset, atol=1e-3)


@needs_plus
@pytest.mark.parametrize("name", CASES)
def test_voxel_values_correlate_with_plus_reference(plus_results, name):
    ours, reference = plus_results[name]
    a = ours.volume.data.astype(float)
    b = reference.data.transpose(2, 1, 0).astype(float)
    both = (a > 0) & (b > 0)
    assert both.sum() > 200_000
    assert np.corrcoef(a[both], b[both])[0, 1] >= 0.99


@needs_plus
@pytest.mark.parametrize("name", CASES)
def test_our_bright_voxels_are_non_zero_in_plus_reference(plus_results, name):
    ours, reference = plus_results[name]
    bright = ours.volume.data >= 3
    assert bright.sum() > 100_000
    assert (reference.data.transpose(2, 1, 0)[bright] > 0).mean() >= 0.98


@needs_plus
def test_nn_mean_hole_filled_mask_matches_plus_reference(plus_results):
    ours, reference = plus_results["NN_MEAN"]
    assert ours.voxels_filled > 100_000  # hole filling is on in this config
    mask = ours.volume.data >= 3
    theirs = reference.data.transpose(2, 1, 0) > 0
    dice = 2.0 * np.count_nonzero(mask & theirs) / (np.count_nonzero(mask) + np.count_nonzero(theirs))
    assert dice >= 0.85


# --- PLUS import ----------------------------------------------------------------------------------

@needs_plus
def test_reads_both_plus_configs():
    nn = read_plus_config(config_path("NN_MEAN"))
    ln = read_plus_config(config_path("LN_MAXI"))
    assert nn.reconstruction.spacing == pytest.approx((5e-4, 5e-4, 5e-4))
    assert (nn.reconstruction.interpolation, nn.reconstruction.compounding) == ("nearest", "mean")
    assert nn.reconstruction.fill_holes
    assert nn.reconstruction.hole_filling == (HoleFillingElement("stick", stick_length_limit=9, sticks_to_use=1),)
    assert (ln.reconstruction.interpolation, ln.reconstruction.compounding) == ("linear", "max")
    assert not ln.reconstruction.fill_holes
    assert nn.reconstruction.clip_size == (820, 616) and nn.reconstruction.clip_origin == (0, 0)
    assert nn.reconstruction.origin is None  # no OutputExtent: bounding box of the frames
    image_to_probe = nn.coordinate_definitions[("Image", "Probe")]
    # Pixel → probe scales pixels to metres: about 0.085 mm per column.
    assert np.linalg.norm(image_to_probe[:3, 0]) == pytest.approx(8.54e-5, rel=1e-2)
    assert image_to_probe[0, 3] == pytest.approx(0.0153978)


@needs_plus
def test_image_to_reference_is_the_plus_chain():
    sequence = read_plus_sequence(SEQUENCE)
    config = read_plus_config(config_path("NN_MEAN"))
    matrices, valid = frame_transforms(sequence, config)
    assert valid.all() and matrices.shape == (21, 4, 4)
    fields = read_metaimage(SEQUENCE).fields
    scale = np.diag([1e-3, 1e-3, 1e-3, 1.0])
    for frame in (0, 13):
        probe = np.array(fields[f"Seq_Frame{frame:04d}_ProbeToTrackerTransform"].split(), float).reshape(4, 4)
        ref = np.array(fields[f"Seq_Frame{frame:04d}_ReferenceToTrackerTransform"].split(), float).reshape(4, 4)
        image = np.array([[-0.00157821, 0.0785919, -0.00803285, 15.3978],
                          [-0.0839128, 0.00372697, 0.0153803, 49.5705],
                          [0.0159024, 0.00714276, 0.0803604, -8.63446], [0, 0, 0, 1]])
        expected = scale @ np.linalg.inv(ref) @ probe @ image  # pixels → metres
        np.testing.assert_allclose(matrices[frame], expected, atol=1e-12)


def write_sequence(path, images, probe_to_tracker, statuses, orientation="MF"):
    fields = {"UltrasoundImageOrientation": orientation}
    for index, (matrix, status) in enumerate(zip(probe_to_tracker, statuses)):
        fields[f"Seq_Frame{index:04d}_ProbeToTrackerTransform"] = " ".join(map(str, np.ravel(matrix)))
        fields[f"Seq_Frame{index:04d}_ProbeToTrackerTransformStatus"] = status
        fields[f"Seq_Frame{index:04d}_ReferenceToTrackerTransform"] = " ".join(map(str, np.eye(4).ravel()))
        fields[f"Seq_Frame{index:04d}_Timestamp"] = str(0.1 * index)
    write_metaimage(path, MetaImage(data=images, fields=fields), compress=False)


def write_config(path, extra=""):
    path.write_text(f"""<PlusConfiguration version="2.1"><CoordinateDefinitions>
      <Transform From="Image" To="Probe" Matrix="1 0 0 0  0 1 0 0  0 0 1 0  0 0 0 1"/>
    </CoordinateDefinitions>
    <VolumeReconstruction OutputSpacing="1 1 1" OutputOrigin="0 0 -1" OutputExtent="0 3 0 2 0 2"
      Interpolation="NEAREST_NEIGHBOR" CompoundingMode="LATEST" {extra}/></PlusConfiguration>""")


def test_frames_whose_transform_status_is_not_ok_are_skipped(tmp_path):
    images = np.stack([np.full((3, 4), 10, np.uint8), np.full((3, 4), 200, np.uint8)])
    moved = np.eye(4)
    moved[2, 3] = 1.0  # second frame 1 mm higher: would overwrite plane z = 1 mm
    write_sequence(tmp_path / "s.mha", images, [np.eye(4), moved], ["OK", "INVALID"])
    write_config(tmp_path / "c.xml")
    sequence = read_plus_sequence(tmp_path / "s.mha")
    config = read_plus_config(tmp_path / "c.xml")
    assert config.reconstruction.origin == pytest.approx((0.0, 0.0, -1e-3))
    assert config.reconstruction.shape == (4, 3, 3)
    matrices, valid = frame_transforms(sequence, config)
    np.testing.assert_array_equal(valid, [True, False])
    assert sorted(sequence.transforms) == ["ProbeToTracker", "ReferenceToTracker"]
    np.testing.assert_allclose(sequence.timestamps, [0.0, 0.1])
    to_tracker, _ = frame_transforms(sequence, config, target="Tracker")
    np.testing.assert_allclose(to_tracker[1][:3, 3], [0.0, 0.0, 1e-3])  # the 1 mm shift, in metres
    result = reconstruct(sequence.images, matrices, config.reconstruction, valid=valid)
    assert result.frames_used == 1
    np.testing.assert_array_equal(result.volume.data[:, :, 1], np.full((4, 3), 10))
    assert not result.volume.data[:, :, 2].any()


def test_unknown_orientation_flip_and_unsupported_settings(tmp_path):
    images = np.arange(12, dtype=np.uint8).reshape(1, 3, 4)
    write_sequence(tmp_path / "u.mha", images, [np.eye(4)], ["OK"], orientation="UN")
    flipped = read_plus_sequence(tmp_path / "u.mha").images
    np.testing.assert_array_equal(flipped[0], images[0, ::-1, ::-1])
    write_config(tmp_path / "c.xml", 'FillHoles="ON"')
    with pytest.raises(ValueError, match="HoleFilling"):
        read_plus_config(tmp_path / "c.xml")
    (tmp_path / "d.xml").write_text(
        '<PlusConfiguration><VolumeReconstruction OutputSpacing="1 1 1" CompoundingMode="IMPORTANCE_MASK"/>'
        '</PlusConfiguration>')
    with pytest.raises(ValueError, match="CompoundingMode"):
        read_plus_config(tmp_path / "d.xml")
    write_config(tmp_path / "e.xml", 'PixelRejectionThreshold="20" SkipInterval="2"')
    with pytest.raises(ValueError, match="PixelRejectionThreshold, SkipInterval"):
        read_plus_config(tmp_path / "e.xml")


def test_fan_parameters_are_read_in_radians_and_pixels(tmp_path):
    write_config(tmp_path / "c.xml", 'FanAnglesDeg="-30 30" FanOriginPixel="410 -20" '
                                     'FanRadiusStartPixel="50" FanRadiusStopPixel="600" '
                                     'ClipRectangleOrigin="10 20" ClipRectangleSize="800 500"')
    config = read_plus_config(tmp_path / "c.xml").reconstruction
    assert config.fan_angles == pytest.approx((np.radians(-30), np.radians(30)))
    assert config.fan_origin == (410.0, -20.0)
    assert (config.fan_radius_start, config.fan_radius_stop) == (50.0, 600.0)
    assert config.clip_origin == (10, 20) and config.clip_size == (800, 500)


# --- synthetic frames -----------------------------------------------------------------------------

MM = 1e-3


def in_plane(z: float = 0.0, shift=(0.0, 0.0), spacing: float = MM) -> np.ndarray:
    """Pixel (u, v) → (u + shift_u, v + shift_v, z) × spacing: a frame lying on a voxel plane."""
    matrix = np.diag([spacing, spacing, 1.0, 1.0])
    matrix[:3, 3] = [shift[0] * spacing, shift[1] * spacing, z * spacing]
    return matrix


GRID = VolumeGrid(origin=(0.0, 0.0, 0.0), spacing=(MM, MM, MM), shape=(6, 5, 3))  # 1 mm voxels


def paste(values, matrices, **changes):
    config = dataclasses.replace(ReconstructionConfig(spacing=(MM,) * 3), **changes)
    frames = np.asarray(values, dtype=np.uint8)
    compounder = VolumeCompounder(GRID, config, frames.shape[1], frames.shape[2])
    compounder.add(frames, np.asarray(matrices))
    return compounder.result()


def test_nearest_puts_each_pixel_in_the_voxel_of_its_centre():
    image = np.arange(1, 21, dtype=np.uint8).reshape(4, 5)
    result = paste([image], [in_plane(1.0, shift=(0.4, 0.6))], compounding="latest")
    # u + 0.4 rounds to u, v + 0.6 rounds to v + 1 (ties round up in PLUS).
    np.testing.assert_array_equal(result.volume.data[:5, 1:5, 1], image.T)
    assert (result.accumulation[:5, 1:5, 1] == 256).all()
    assert result.volume.data.sum() == image.sum()


def test_mean_keeps_plus_integer_rounding_and_max_latest_differ():
    frames = [np.full((2, 2), v, np.uint8) for v in (10, 11, 14)]
    at_same_place = [in_plane(0.0)] * 3
    mean = paste(frames, at_same_place, compounding="mean").volume.data[0, 0, 0]
    # PLUS: out = (256 in + out acc) // (acc + 256) → 10, then (11 + 10) // 2 = 10, (14 + 20) // 3 = 11.
    assert mean == 11
    assert paste(frames, at_same_place, compounding="max").volume.data[0, 0, 0] == 14
    assert paste(frames[::-1], at_same_place, compounding="latest").volume.data[0, 0, 0] == 10


def test_mean_past_255_hits_follows_plus_overflow_rule():
    frames = [np.full((1, 1), 10, np.uint8)] * 255 + [np.full((1, 1), 200, np.uint8)]
    result = paste(frames, [in_plane(0.0)] * len(frames), compounding="mean")
    assert result.accumulation[0, 0, 0] == 255 * 256  # saturated: no further weight
    assert result.volume.data[0, 0, 0] == int(0.99609375 * 200 + 0.00390625 * 10)  # PLUS's recursive filter


def test_linear_splats_with_trilinear_weights():
    frame = np.zeros((1, 1), np.uint8) + 100
    result = paste([frame], [in_plane(1.0, shift=(2.25, 1.0))], interpolation="linear", compounding="mean")
    np.testing.assert_array_equal(result.volume.data[2:4, 1, 1], [100, 100])
    np.testing.assert_array_equal(result.accumulation[2:4, 1, 1], [192, 64])  # 0.75 and 0.25 of 256
    assert np.count_nonzero(result.accumulation) == 2
    # Maximum: a corner below PLUS's 1/8 minimum weight is not touched.
    split = paste([frame], [in_plane(1.5, shift=(2.9, 1.5))], interpolation="linear", compounding="max")
    assert split.volume.data[3, 1, 1] == 100 and split.volume.data[2, 1, 1] == 0  # weight 0.05 < 0.125
    assert split.accumulation[3, 1, 1] == round(0.9 * 0.25 * 256)


def test_linear_mean_blends_overlapping_pixels_by_weight():
    frames = [np.full((1, 1), 100, np.uint8), np.full((1, 1), 200, np.uint8)]
    result = paste(frames, [in_plane(0.0, shift=(1.0, 0.0)), in_plane(0.0, shift=(1.5, 0.0))],
                   interpolation="linear", compounding="mean")
    # Voxel 1: weight 1 of 100, then weight 0.5 of 200 → round((0.5·200 + 1·100) / 1.5) = 133.
    assert result.volume.data[1, 0, 0] == 133 and result.volume.data[2, 0, 0] == 200
    assert result.accumulation[1, 0, 0] == 384


def test_pixels_outside_the_grid_are_dropped():
    frame = np.full((3, 3), 50, np.uint8)
    result = paste([frame], [in_plane(1.0, shift=(4.0, 3.0))])
    assert np.count_nonzero(result.accumulation) == 4  # only u, v ∈ {0, 1} land inside 6 × 5
    outside = paste([frame], [in_plane(7.0)])
    assert not outside.accumulation.any()


def test_chunks_give_the_same_volume_as_one_pass():
    rng = np.random.default_rng(3)
    frames = rng.integers(0, 255, size=(6, 4, 5), dtype=np.uint8)
    matrices = [in_plane(z % 3, shift=(0.3 * z, 0.2)) for z in range(6)]
    whole = paste(frames, matrices)
    compounder = VolumeCompounder(GRID, ReconstructionConfig(spacing=(MM,) * 3), 4, 5)
    compounder.add(frames[:4], np.asarray(matrices[:4]))
    compounder.add(frames[4:], np.asarray(matrices[4:]))
    np.testing.assert_array_equal(compounder.result().volume.data, whole.volume.data)


def test_stick_hole_filling_interpolates_between_hits():
    data = np.zeros((9, 1, 1), np.uint8)
    acc = np.zeros_like(data, dtype=np.uint16)
    data[1], data[5] = 10, 51
    acc[1], acc[5] = 256, 256
    filled, count = fill_holes(data, acc, (HoleFillingElement("stick", stick_length_limit=9),))
    # Hole at x = 2: forward 3 steps to 51, back 1 step to 10: (1 + 1)/5 of 51 + 3/5 of 10, truncated.
    assert filled[2, 0, 0] == int(0.4 * 51 + 0.6 * 10)
    assert filled[3, 0, 0] == int(0.6 * 51 + 0.4 * 10) and filled[4, 0, 0] == int(0.8 * 51 + 0.2 * 10)
    assert filled[0, 0, 0] == 0 and filled[6:, 0, 0].tolist() == [0, 0, 0]  # one end only: not filled
    assert count == 3 and filled[1, 0, 0] == 10 and filled[5, 0, 0] == 51
    short = fill_holes(data, acc, (HoleFillingElement("stick", stick_length_limit=4),))[0]
    assert not short[2:5].any()  # the stick 1 → 5 spans 5 voxels, longer than 4


def test_neighbourhood_kernels_fill_in_order_and_respect_the_known_ratio():
    data = np.zeros((5, 5, 5), np.uint8)
    acc = np.zeros(data.shape, np.uint16)
    data[1, 2, 2], data[3, 2, 2] = 40, 80
    acc[1, 2, 2] = acc[3, 2, 2] = 256
    nearest = HoleFillingElement("nearest_neighbor", size=3, min_known_ratio=0.0)
    filled, _ = fill_holes(data, acc, (nearest,))
    assert filled[2, 2, 2] == 60 and filled[0, 2, 2] == 40 and filled[4, 4, 4] == 0
    strict = HoleFillingElement("gaussian", size=3, stdev=1.0, min_known_ratio=0.5)
    gaussian = HoleFillingElement("gaussian", size=3, stdev=1.0, min_known_ratio=0.0)
    filled, count = fill_holes(data, acc, (strict, gaussian))
    assert filled[2, 2, 2] == 60  # the strict kernel fails (2 of 27 known), the next one succeeds
    assert filled[2, 3, 2] == 60 and count == np.count_nonzero(filled) - 2


def test_clip_rectangle_and_fan_mask():
    config = ReconstructionConfig(clip_origin=(1, 2), clip_size=(3, 4))
    mask = pixel_mask(10, 8, config)
    assert mask[2:7, 1:5].all() and mask.sum() == 5 * 4  # PLUS keeps origin … origin + size
    fan = ReconstructionConfig(fan_angles=(np.radians(-30), np.radians(30)), fan_origin=(50.0, 0.0),
                               fan_radius_start=10.0, fan_radius_stop=40.0)
    mask = pixel_mask(60, 101, fan)
    v, u = np.nonzero(mask)
    radius = np.hypot(u - 50.0, v)
    angle = np.degrees(np.arctan2(u - 50.0, v))
    # PLUS narrows the kept span and the skipped near-field span by one pixel at each end.
    assert radius.max() <= 40.0 and radius.min() >= 9.0 and np.abs(angle).max() <= 30.0
    assert mask[25, 50] and not mask[5, 50] and not mask[25, 70] and not mask[45, 50]


def test_grid_is_the_bounding_box_with_rounded_voxel_count():
    config = ReconstructionConfig(spacing=(MM, MM, MM))
    grid = grid_from_frames(np.array([in_plane(0.0), in_plane(2.6, shift=(-1.0, 0.0))]), 4, 6, config)
    np.testing.assert_allclose(grid.origin, (-MM, 0.0, 0.0))
    # Columns 0…5 span x ∈ [−1, 5] mm → 6 + 1 voxels; z ∈ [0, 2.6] mm → round(2.6) + 1.
    assert grid.shape == (7, 4, 4)


def test_config_validation_names_the_parameter():
    for changes, word in (({"interpolation": "cubic"}, "interpolation"), ({"compounding": "sum"}, "compounding"),
                          ({"spacing": (0.0, 1e-3, 1e-3)}, "spacing"), ({"origin": (0.0, 0.0, 0.0)}, "together"),
                          ({"fan_radius_start": 5.0, "fan_radius_stop": 1.0}, "fan radii")):
        with pytest.raises(ValueError, match=word):
            dataclasses.replace(ReconstructionConfig(), **changes).validate()
    with pytest.raises(ValueError, match="size"):
        HoleFillingElement("gaussian", size=4).validate()


def test_labelled_point_cloud_places_pixels_and_thins():
    geometry = ImageGeometry(rows=4, columns=5, spacing_u=1e-3, spacing_v=2e-3)
    labels = np.full((1, 4, 5), voxel_state.BACKGROUND, np.uint8)
    labels[0, 3, 4] = voxel_state.INCLUSION
    labels[0, 0, 0] = voxel_state.OBSTACLE
    pose = np.eye(4)
    pose[:3, 3] = [0.105, 0.205, 0.309]  # mid-cell, so the 1 cm thinning keeps one point
    matrices = (pose @ pixel_to_probe_matrix(geometry))[None]
    points, point_labels = labelled_point_cloud(labels, matrices)
    assert sorted(point_labels.tolist()) == [int(voxel_state.INCLUSION), int(voxel_state.OBSTACLE)]
    inclusion = points[point_labels == voxel_state.INCLUSION][0]
    np.testing.assert_allclose(inclusion, pose[:3, 3] + geometry.pixel_to_probe(4, 3), atol=1e-12)
    labels[0, :, :] = voxel_state.INCLUSION
    thinned, thinned_labels = labelled_point_cloud(labels, matrices, thinning=0.01)
    assert len(thinned) == 1 and thinned_labels[0] == voxel_state.INCLUSION
    np.testing.assert_allclose(thinned[0], pose[:3, 3] + geometry.pixel_to_probe(2, 1.5), atol=1e-12)


def test_pixel_to_probe_matrix_matches_image_geometry():
    geometry = ImageGeometry(rows=7, columns=9, spacing_u=2e-4, spacing_v=3e-4)
    u, v = np.meshgrid(np.arange(9.0), np.arange(7.0))
    pixels = np.stack([u, v, np.zeros_like(u), np.ones_like(u)], axis=-1)
    np.testing.assert_allclose((pixels @ pixel_to_probe_matrix(geometry).T)[..., :3],
                               geometry.pixel_to_probe(u, v), atol=1e-15)


# --- command line -----------------------------------------------------------------------------

@needs_plus
def test_cli_reconstructs_plus_with_overrides(tmp_path, capsys):
    from freehand_us_guide.io.volume_export import load_volume
    from freehand_us_guide.reconstruct_cli import main

    out = tmp_path / "ln.nii.gz"
    assert main(["--plus-seq", str(SEQUENCE), "--plus-config", str(config_path("LN_MAXI")), "--out", str(out),
                 "--spacing", "0.001", "--interpolation", "nearest", "--compounding", "mean",
                 "--fill-holes", "--points", str(tmp_path / "p.pcd")]) == 0
    volume = load_volume(out)
    assert volume.grid.spacing == pytest.approx((1e-3,) * 3)
    assert volume.grid.shape == (74, 54, 53)  # the 0.5 mm grid's box at 1 mm
    np.testing.assert_allclose(volume.grid.origin, (-0.0745217, 0.165573, 0.029072), atol=1e-6)
    plus = read_plus_config(config_path("LN_MAXI"))
    config = dataclasses.replace(plus.reconstruction, spacing=(1e-3,) * 3, interpolation="nearest",
                                 compounding="mean", fill_holes=True, hole_filling=(HoleFillingElement(),))
    sequence = read_plus_sequence(SEQUENCE)
    matrices, valid = frame_transforms(sequence, plus)
    direct = reconstruct(sequence.images, matrices, config, valid=valid)
    np.testing.assert_array_equal(volume.data, direct.volume.data)  # the file holds what the core computed
    assert direct.voxels_filled > 0
    printed = capsys.readouterr().out
    assert "21/21 frames" in printed and "filled" in printed and "points" in printed
    assert (tmp_path / "p.pcd").read_text().startswith("# .PCD v0.7")


def test_cli_rejects_bad_arguments(tmp_path):
    from freehand_us_guide.reconstruct_cli import main

    with pytest.raises(SystemExit):
        main(["--plus-seq", "s.mha", "--out", str(tmp_path / "v.vtk"), "--plus-config", "c.xml"])
    with pytest.raises(SystemExit, match="plus-config"):
        main(["--plus-seq", "s.mha", "--out", str(tmp_path / "v.mha")])
    with pytest.raises(SystemExit):
        main(["--plus-seq", "s.mha", "--bag", "b.bag", "--out", str(tmp_path / "v.mha")])
    assert main(["--plus-seq", str(tmp_path / "missing.mha"), "--plus-config", "c.xml",
                 "--out", str(tmp_path / "v.mha")]) == 1  # reported, not a traceback


def write_session_bag(path, rows: int, columns: int, count: int):
    """A recorded session: map → camera_link from the tracker, static camera_link → probe → us_image,
    and mono8 images; the probe moves 1 mm along map y per frame. The first image predates tf."""
    rosbag = pytest.importorskip("rosbag")
    import rospy
    from geometry_msgs.msg import TransformStamped
    from sensor_msgs.msg import Image
    from tf2_msgs.msg import TFMessage

    def transform(parent, child, stamp, y=0.0):
        message = TransformStamped()
        message.header.frame_id, message.child_frame_id = parent, child
        message.header.stamp = stamp
        message.transform.translation.y = y
        message.transform.rotation.w = 1.0
        return message

    images = []
    with rosbag.Bag(str(path), "w") as bag:
        start = rospy.Time(100)
        bag.write("/tf_static", TFMessage([transform("camera_link", "probe", start),
                                           transform("probe", "us_image", start)]), start)
        early = rospy.Time(99)
        image = Image(height=rows, width=columns, encoding="mono8", step=columns)
        image.header.stamp = early
        image.data = bytes(np.full(rows * columns, 255, np.uint8))
        bag.write("/us/image", image, early)
        for k in range(count):
            stamp = rospy.Time(100) + rospy.Duration(0.1 * k)
            bag.write("/tf", TFMessage([transform("map", "camera_link", stamp, y=1e-3 * k)]), stamp)
            pixels = (np.arange(rows * columns).reshape(rows, columns) + 7 * k) % 250 + 1
            images.append(pixels.astype(np.uint8))
            message = Image(height=rows, width=columns, encoding="mono8", step=columns)
            message.header.stamp = stamp
            message.data = images[-1].tobytes()
            bag.write("/us/image", message, stamp)
    return images


def test_cli_reconstructs_a_session_bag(tmp_path, capsys):
    # Bag reading goes through ros/conversions.py, which needs the generated messages.
    pytest.importorskip("freehand_us_guide.msg", reason="generated messages: run inside the catkin workspace")
    from freehand_us_guide.io.volume_export import load_volume
    from freehand_us_guide.reconstruct_cli import main

    rows, columns, count = 20, 30, 5
    images = write_session_bag(tmp_path / "session.bag", rows, columns, count)
    probe = tmp_path / "probe.yaml"
    probe.write_text(f"frames: {{map: map, probe: probe}}\nimage: {{rows: {rows}, columns: {columns}, "
                     "spacing_u: 0.001, spacing_v: 0.001, kind: linear}\n")
    out = tmp_path / "session.mha"
    assert main(["--bag", str(tmp_path / "session.bag"), "--probe-config", str(probe), "--out", str(out),
                 "--spacing", "0.001", "--compounding", "latest"]) == 0
    assert f"{count}/{count + 1} frames" in capsys.readouterr().out  # the image before any tf is skipped
    volume = load_volume(out)
    assert volume.grid.shape == (columns, count, rows)
    # Probe frame: x along the columns from the image centre, image depth along −z.
    np.testing.assert_allclose(volume.grid.origin, (-(columns - 1) / 2 * 1e-3, 0.0, -(rows - 1) * 1e-3),
                               atol=1e-12)
    for k, image in enumerate(images):
        np.testing.assert_array_equal(volume.data[:, k, ::-1], image.T)
