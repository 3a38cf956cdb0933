"""Volume, point-cloud and voxel-map files: geometry that 3D Slicer reads in place, round trips."""
import json

import nibabel
import numpy as np
import pytest

from freehand_us_guide import voxel_state
from freehand_us_guide.io.map_io import load_map, save_map
from freehand_us_guide.io.metaimage import read_metaimage
from freehand_us_guide.io.nrrd import Nrrd, read_nrrd, write_nrrd
from freehand_us_guide.io.volume_export import (LABELMAP_LABELS, export_guidance_labelmap, load_point_cloud,
                                                load_volume, read_colour_table, save_point_cloud, save_volume)
from freehand_us_guide.reconstruction import Volume, VolumeGrid
from freehand_us_guide.voxel_map import RoiConfig, VoxelMap

ROTATION = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90° about z


def sample_volume(direction=np.eye(3)) -> Volume:
    grid = VolumeGrid(origin=(0.012, -0.034, 0.056), spacing=(5e-4, 1e-3, 2e-3), shape=(4, 5, 6),
                      direction=tuple(map(tuple, direction)))
    data = (np.arange(4 * 5 * 6) % 251).astype(np.uint8).reshape(4, 5, 6)
    return Volume(data=data, grid=grid)


@pytest.mark.parametrize("suffix", [".nii", ".nii.gz", ".mha", ".mhd", ".nrrd"])
@pytest.mark.parametrize("rotated", [False, True])
def test_volume_round_trip(tmp_path, suffix, rotated):
    volume = sample_volume(ROTATION if rotated else np.eye(3))
    path = tmp_path / f"volume{suffix}"
    save_volume(path, volume)
    back = load_volume(path)
    np.testing.assert_array_equal(back.data, volume.data)
    assert back.data.dtype == np.uint8
    np.testing.assert_allclose(back.grid.origin, volume.grid.origin, atol=1e-12)
    np.testing.assert_allclose(back.grid.spacing, volume.grid.spacing, atol=1e-12)
    np.testing.assert_allclose(back.grid.direction, volume.grid.direction, atol=1e-12)


def test_metaimage_is_reference_frame_in_lps_millimetres(tmp_path):
    volume = sample_volume()
    save_volume(tmp_path / "v.mha", volume)
    meta = read_metaimage(tmp_path / "v.mha")
    assert meta.offset == pytest.approx((12.0, -34.0, 56.0))
    assert meta.spacing == pytest.approx((0.5, 1.0, 2.0))
    assert meta.fields["DimSize"] == "4 5 6" and meta.fields["AnatomicalOrientation"] == "RAI"
    # File order is x fastest: voxel [i, j, k] sits at data[k, j, i].
    assert meta.data[5, 4, 3] == volume.data[3, 4, 5]


def test_nifti_affine_is_the_same_place_in_ras(tmp_path):
    volume = sample_volume(ROTATION)
    save_volume(tmp_path / "v.nii.gz", volume)
    save_volume(tmp_path / "v.mha", volume)
    image = nibabel.load(str(tmp_path / "v.nii.gz"))
    assert image.header.get_xyzt_units()[0] == "mm"
    assert int(image.header["qform_code"]) == 1 and int(image.header["sform_code"]) == 1
    np.testing.assert_allclose(image.header.get_qform(), image.affine, atol=1e-6)
    voxel = np.array([3, 1, 4, 1.0])
    ras = image.affine @ voxel
    meta = read_metaimage(tmp_path / "v.mha")
    lps = np.asarray(meta.offset) + meta.direction @ (np.asarray(meta.spacing) * voxel[:3])
    np.testing.assert_allclose(ras[:3], [-lps[0], -lps[1], lps[2]], atol=1e-9)
    expected_m = np.asarray(volume.grid.origin) + ROTATION @ (np.asarray(volume.grid.spacing) * voxel[:3])
    np.testing.assert_allclose(lps, expected_m * 1000.0, atol=1e-9)


def nrrd_header(path) -> dict:
    """The header fields of a .nrrd file, parsed here independently of io.nrrd."""
    raw = path.read_bytes()
    lines = raw[:raw.index(b"\n\n")].decode("latin-1").splitlines()
    assert lines[0].startswith("NRRD000")
    return dict(line.split(": ", 1) for line in lines[1:] if not line.startswith("#") and ": " in line)


def test_nrrd_is_reference_frame_in_lps_millimetres(tmp_path):
    """The header a Slicer user sees: LPS, mm, the voxel centre of [0, 0, 0] as space origin, one
    direction vector per axis with the spacing in it, gzip data with the first axis fastest."""
    import gzip

    volume = sample_volume(ROTATION)
    save_volume(tmp_path / "v.nrrd", volume)
    header = nrrd_header(tmp_path / "v.nrrd")
    assert header["space"] == "left-posterior-superior"
    assert header["type"] == "uint8" and header["sizes"] == "4 5 6" and header["encoding"] == "gzip"
    assert header["space origin"] == "(12,-34,56)"
    # Axis i goes along ROTATION's first column (map +y) with 0.5 mm, j along −x with 1 mm, k along z.
    assert header["space directions"] == "(0,0.5,0) (-1,0,0) (0,0,2)"
    raw = (tmp_path / "v.nrrd").read_bytes()
    payload = gzip.decompress(raw[raw.index(b"\n\n") + 2:])
    assert np.frombuffer(payload, np.uint8)[3 + 4 * (4 + 5 * 5)] == volume.data[3, 4, 5]
    meta_path = tmp_path / "v.mha"
    save_volume(meta_path, volume)
    meta = read_metaimage(meta_path)   # the same place as the MetaImage
    np.testing.assert_allclose(meta.direction * np.asarray(meta.spacing), read_nrrd(tmp_path / "v.nrrd").directions)


def test_nrrd_float_volume_raw_encoding_and_ras_files(tmp_path):
    volume = sample_volume()
    volume.data = volume.data.astype(np.float32) / 7.0
    save_volume(tmp_path / "f.nrrd", volume, compress=False)
    assert nrrd_header(tmp_path / "f.nrrd")["type"] == "float"
    assert nrrd_header(tmp_path / "f.nrrd")["encoding"] == "raw"
    back = load_volume(tmp_path / "f.nrrd")
    assert back.data.dtype == np.float32
    np.testing.assert_array_equal(back.data, volume.data)
    # A RAS file (e.g. from another tool): x and y are negated on the way in.
    write_nrrd(tmp_path / "ras.nrrd", Nrrd(data=volume.data, directions=np.diag([-0.5, -1.0, 2.0]),
                                           origin=(-12.0, 34.0, 56.0), space="RAS"))
    assert nrrd_header(tmp_path / "ras.nrrd")["space"] == "right-anterior-superior"
    ras = load_volume(tmp_path / "ras.nrrd")
    np.testing.assert_allclose(ras.grid.origin, volume.grid.origin, atol=1e-12)
    np.testing.assert_allclose(ras.grid.spacing, volume.grid.spacing, atol=1e-12)
    np.testing.assert_allclose(ras.grid.direction, np.eye(3), atol=1e-12)


def test_nrrd_reader_refuses_damaged_files(tmp_path):
    save_volume(tmp_path / "v.nrrd", sample_volume())
    raw = (tmp_path / "v.nrrd").read_bytes()
    (tmp_path / "cut.nrrd").write_bytes(raw[:-20])
    with pytest.raises(ValueError, match="damaged"):
        read_nrrd(tmp_path / "cut.nrrd")
    (tmp_path / "not.nrrd").write_bytes(b"P5 hello")
    with pytest.raises(ValueError, match="not a NRRD"):
        read_nrrd(tmp_path / "not.nrrd")


def test_guidance_labelmap_reads_back_with_map_geometry_labels_and_colours(tmp_path):
    voxel_map = VoxelMap(RoiConfig(center=(0.01, -0.02, -0.13), size=(0.012, 0.008, 0.006), voxel_size=0.002))
    assert voxel_map.shape == (6, 4, 3)
    voxel_map.state[0, 0, 0] = voxel_state.BACKGROUND
    voxel_map.state[1, 2, 0] = voxel_state.INCLUSION
    voxel_map.state[5, 3, 2] = voxel_state.OBSTACLE
    voxel_map.state[2, 1, 1] = voxel_state.INCLUSION
    voxel_map.blurred[2, 1, 1] = True                 # a known voxel seen at grazing incidence → 4
    voxel_map.state[3, 1, 1] = voxel_state.BACKGROUND
    voxel_map.weak[3, 1, 1] = True                    # a known voxel seen under the noise floor → 5
    voxel_map.blurred[4, 0, 0] = True                 # unknown stays unknown
    nrrd_path, table_path = export_guidance_labelmap(voxel_map, tmp_path / "session")
    assert nrrd_path.name == "session-label.nrrd" and table_path.name == "session-label_ColorTable.ctbl"

    image = read_nrrd(nrrd_path)
    assert image.space == "LPS" and image.data.dtype == np.uint8 and image.data.shape == (6, 4, 3)
    np.testing.assert_allclose(image.directions, np.diag([2.0, 2.0, 2.0]))   # mm
    # Centre of voxel [0, 0, 0]: the map's corner (centre − size / 2) plus half a voxel, in mm.
    np.testing.assert_allclose(image.origin, (10.0 - 6.0 + 1.0, -20.0 - 4.0 + 1.0, -130.0 - 3.0 + 1.0))
    expected = np.zeros((6, 4, 3), np.uint8)
    expected[0, 0, 0], expected[1, 2, 0], expected[5, 3, 2] = 1, 2, 3
    expected[2, 1, 1], expected[3, 1, 1] = 4, 5
    np.testing.assert_array_equal(image.data, expected)
    # The voxel centres in the file are the map's own voxel centres (× 1000).
    flat = np.ravel_multi_index((5, 3, 2), voxel_map.shape)
    np.testing.assert_allclose(np.asarray(image.origin) + image.directions @ [5, 3, 2],
                               voxel_map.centers_of(flat) * 1000.0, atol=1e-9)

    table = read_colour_table(table_path)
    assert table_path.read_text().startswith("# Color table file")
    assert sorted(table) == sorted(np.unique(np.r_[expected.ravel(), [v[0] for v in LABELMAP_LABELS]]))
    assert table[0][0] == "unknown" and table[0][4] == 0                      # transparent
    assert table[1][:4] == ("background", 128, 128, 128)
    assert table[2][:4] == ("inclusion", 255, 0, 0)
    assert table[3][:4] == ("obstacle", 255, 255, 0)
    assert table[4][0] == "blurred" and table[5][0] == "weak"
    assert len({rgba[1:4] for rgba in table.values()}) == len(table)           # all colours differ


def test_volume_rejects_unknown_suffix_and_bad_shape(tmp_path):
    with pytest.raises(ValueError, match="file type"):
        save_volume(tmp_path / "v.vtk", sample_volume())
    broken = sample_volume()
    broken.data = broken.data[:, :, :2]
    with pytest.raises(ValueError, match="grid"):
        save_volume(tmp_path / "v.mha", broken)


@pytest.mark.parametrize("suffix", [".pcd", ".ply"])
def test_point_cloud_round_trip_with_labels(tmp_path, suffix):
    rng = np.random.default_rng(7)
    points = rng.uniform(-0.1, 0.1, size=(50, 3))
    labels = rng.choice([voxel_state.INCLUSION, voxel_state.OBSTACLE], size=50)
    path = tmp_path / f"cloud{suffix}"
    save_point_cloud(path, points, labels)
    back, back_labels = load_point_cloud(path)
    np.testing.assert_allclose(back, points, atol=1e-7)
    np.testing.assert_array_equal(back_labels, labels)
    unlabelled = tmp_path / f"plain{suffix}"
    save_point_cloud(unlabelled, points[:3])
    plain, none = load_point_cloud(unlabelled)
    assert none is None and plain.shape == (3, 3)


def test_pcd_header_is_pcl_point_xyzl_in_metres(tmp_path):
    save_point_cloud(tmp_path / "c.pcd", [[0.01, -0.02, 0.03], [0.5, 0.25, -1.0]], [2, 3])
    lines = (tmp_path / "c.pcd").read_text().splitlines()
    header = dict(line.split(" ", 1) for line in lines[1:11])
    assert header["FIELDS"] == "x y z label" and header["TYPE"] == "F F F U"
    assert header["POINTS"] == "2" and header["WIDTH"] == "2" and header["DATA"] == "ascii"
    assert lines[11].split() == ["0.01", "-0.02", "0.03", "2"]


def test_ply_is_lps_millimetres_coloured_by_label(tmp_path):
    save_point_cloud(tmp_path / "c.ply", [[0.01, -0.02, 0.03]], [voxel_state.INCLUSION])
    lines = (tmp_path / "c.ply").read_text().splitlines()
    assert "comment SPACE=LPS" in lines and "element vertex 1" in lines
    values = lines[lines.index("end_header") + 1].split()
    assert [float(v) for v in values[:3]] == [10.0, -20.0, 30.0]
    assert values[3:] == ["255", "0", "0", "2"]  # inclusion red


def test_point_cloud_rejects_mismatched_labels(tmp_path):
    with pytest.raises(ValueError, match="labels"):
        save_point_cloud(tmp_path / "c.pcd", np.zeros((3, 3)), [1, 2])


def test_voxel_map_snapshot_round_trip(tmp_path):
    config = RoiConfig(center=(0.01, 0.0, -0.1), size=(0.02, 0.03, 0.01), voxel_size=0.002,
                       priority_boxes=((0.0, -0.01, -0.105, 0.01, 0.01, -0.1),))
    original = VoxelMap(config)
    rng = np.random.default_rng(1)
    original.state[:] = rng.integers(0, 4, size=original.shape)
    original.blurred[:] = rng.random(original.shape) < 0.2
    original.weak[:] = ~original.blurred & (rng.random(original.shape) < 0.2)
    path = tmp_path / "map.npz"
    save_map(path, original)
    restored = load_map(path)
    assert restored.config == config
    assert restored.shape == original.shape
    np.testing.assert_array_equal(restored.state, original.state)
    np.testing.assert_array_equal(restored.blurred, original.blurred)
    np.testing.assert_array_equal(restored.weak, original.weak)
    np.testing.assert_array_equal(restored.priority, original.priority)
    assert restored.priority.any()
    assert restored.counts() == original.counts() and restored.coverage() == original.coverage()


def test_voxel_map_snapshot_of_format_1_loads_without_weak_grid(tmp_path):
    original = VoxelMap(RoiConfig(size=(0.02, 0.02, 0.02), voxel_size=0.002))
    original.blurred[1, 2, 3] = True
    save_map(tmp_path / "map.npz", original)
    with np.load(tmp_path / "map.npz") as archive:
        contents = {key: value for key, value in archive.items() if key != "weak"}
    np.savez(tmp_path / "old.npz", **{**contents, "format_version": np.int64(1)})
    restored = load_map(tmp_path / "old.npz")
    assert restored.blurred[1, 2, 3] and restored.blurred.sum() == 1 and not restored.weak.any()


def test_voxel_map_snapshot_refuses_other_versions_and_shapes(tmp_path):
    original = VoxelMap(RoiConfig(size=(0.02, 0.02, 0.02), voxel_size=0.002))
    save_map(tmp_path / "map.npz", original)
    with np.load(tmp_path / "map.npz") as archive:
        contents = dict(archive)
    np.savez(tmp_path / "future.npz", **{**contents, "format_version": np.int64(99)})
    with pytest.raises(ValueError, match="format 99"):
        load_map(tmp_path / "future.npz")
    np.savez(tmp_path / "cut.npz", **{**contents, "state": contents["state"][:2]})
    with pytest.raises(ValueError, match="state grid"):
        load_map(tmp_path / "cut.npz")
    fields = json.loads(str(contents["roi_config"]))
    fields["colour"] = "blue"
    np.savez(tmp_path / "odd.npz", **{**contents, "roi_config": np.array(json.dumps(fields))})
    with pytest.raises(ValueError, match="colour"):
        load_map(tmp_path / "odd.npz")
