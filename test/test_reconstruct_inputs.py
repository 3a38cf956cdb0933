"""`reconstruct` on bad inputs: one line on stderr starting 'reconstruct: ', exit code 1, and no
work done (no progress line, no output file); and its progress lines while it works."""
import os
import subprocess
import sys
import zlib

import numpy as np
import pytest

from freehand_us_guide import voxel_state
from freehand_us_guide.io.map_io import save_map
from freehand_us_guide.io.metaimage import MetaImage, write_metaimage
from freehand_us_guide.io.nrrd import read_nrrd
from freehand_us_guide.io.volume_export import load_volume, read_colour_table
from freehand_us_guide.reconstruct_cli import main
from freehand_us_guide.voxel_map import RoiConfig, VoxelMap
from test_plus_reconstruction import write_config, write_sequence, write_session_bag

FRAMES = 20


def plus_inputs(tmp_path, compress=False):
    """A 20-frame PLUS sequence (frames 1 mm apart along z) and its config."""
    images = np.stack([np.full((3, 4), 10 + k, np.uint8) for k in range(FRAMES)])
    poses = []
    for k in range(FRAMES):
        pose = np.eye(4)
        pose[2, 3] = 0.1 * k
        poses.append(pose)
    sequence = tmp_path / "s.mha"
    write_sequence(sequence, images, poses, ["OK"] * FRAMES)
    if compress:  # the same file with zlib-compressed pixels, as PLUS writes .igs.mha
        from freehand_us_guide.io.metaimage import read_metaimage

        meta = read_metaimage(sequence)
        write_metaimage(sequence, MetaImage(data=meta.data, fields=meta.fields), compress=True)
    write_config(tmp_path / "c.xml")
    return sequence, tmp_path / "c.xml"


def probe_yaml(tmp_path, rows=20, columns=30):
    path = tmp_path / "probe.yaml"
    path.write_text(f"frames: {{map: map, probe: probe}}\nimage: {{rows: {rows}, columns: {columns}, "
                    "spacing_u: 0.001, spacing_v: 0.001, kind: linear}\n")
    return path


def run(capsys, argv):
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def assert_one_line(code, out, err, *words):
    assert code == 1
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("reconstruct: ")
    assert "Traceback" not in err
    for word in words:
        assert word in lines[0], lines[0]
    assert out == ""   # nothing was done: no progress, no summary


def test_truncated_compressed_mha(tmp_path, capsys):
    sequence, config = plus_inputs(tmp_path, compress=True)
    raw = sequence.read_bytes()
    sequence.write_bytes(raw[:-30])      # the end of the zlib stream is missing
    with pytest.raises(zlib.error):      # what the raw data does without the check
        zlib.decompress(raw[raw.index(b"ElementDataFile = LOCAL\n") + 24:-30])
    code, out, err = run(capsys, ["--plus-seq", sequence, "--plus-config", config, "--out", tmp_path / "v.mha"])
    assert_one_line(code, out, err, str(sequence), "cut short")
    assert not (tmp_path / "v.mha").exists()


def test_malformed_plus_xml(tmp_path, capsys):
    sequence, config = plus_inputs(tmp_path)
    config.write_text('<PlusConfiguration><VolumeReconstruction OutputSpacing="1 1 1"></PlusConfig')
    code, out, err = run(capsys, ["--plus-seq", sequence, "--plus-config", config, "--out", tmp_path / "v.mha"])
    assert_one_line(code, out, err, str(config), "XML")


def test_bad_yaml_probe_config(tmp_path, capsys):
    bag = tmp_path / "s.bag"
    bag.write_bytes(b"never opened: the YAML is read first")
    probe = tmp_path / "probe.yaml"
    probe.write_text("image: {rows: [20, columns: 30\n  spacing_u: : 0.001\n")
    code, out, err = run(capsys, ["--bag", bag, "--probe-config", probe, "--out", tmp_path / "v.mha"])
    assert_one_line(code, out, err, str(probe), "YAML")
    probe.write_text("image: {rows: 20, columns: 30, spacing_u: 0.001, spacing_v: 0.001, colour: red}\n")
    code, out, err = run(capsys, ["--bag", bag, "--probe-config", probe, "--out", tmp_path / "v.mha"])
    assert_one_line(code, out, err, str(probe), "image/colour")


def test_file_that_is_not_a_bag(tmp_path, capsys):
    pytest.importorskip("rosbag")
    bag = tmp_path / "s.bag"
    bag.write_text("#ROSBAG? no, a text file\n")
    code, out, err = run(capsys, ["--bag", bag, "--probe-config", probe_yaml(tmp_path), "--out", tmp_path / "v.mha"])
    assert_one_line(code, out, err, str(bag), "not a readable rosbag")


def test_unindexed_bag_gets_the_reindex_hint(tmp_path, capsys):
    pytest.importorskip("rosbag")
    bag = tmp_path / "s.bag"
    write_session_bag(bag, 20, 30, 5)
    raw = bag.read_bytes()
    bag.write_bytes(raw[: len(raw) * 3 // 4])   # a recording cut short: the index at the end is lost
    code, out, err = run(capsys, ["--bag", bag, "--probe-config", probe_yaml(tmp_path), "--out", tmp_path / "v.mha"])
    assert_one_line(code, out, err, str(bag), "no index", f"rosbag reindex {bag}")


def test_bag_without_the_image_topic(tmp_path, capsys):
    pytest.importorskip("rosbag")
    bag = tmp_path / "s.bag"
    write_session_bag(bag, 20, 30, 2)
    code, out, err = run(capsys, ["--bag", bag, "--probe-config", probe_yaml(tmp_path), "--out", tmp_path / "v.mha",
                                  "--image-topic", "/camera/image"])
    assert_one_line(code, out, err, "no topic /camera/image", "/us/image")


def test_bag_images_of_another_size_than_the_probe_config(tmp_path, capsys):
    pytest.importorskip("freehand_us_guide.msg", reason="generated messages: run inside the catkin workspace")
    bag = tmp_path / "s.bag"
    write_session_bag(bag, 20, 30, 3)
    code, out, err = run(capsys, ["--bag", bag, "--probe-config", probe_yaml(tmp_path, rows=40), "--out",
                                  tmp_path / "v.mha"])
    assert_one_line(code, out, err, "image 0 on /us/image", "20×30, expected 40×30")


def test_bag_progress_and_nrrd(tmp_path, capsys):
    pytest.importorskip("freehand_us_guide.msg", reason="generated messages: run inside the catkin workspace")
    bag = tmp_path / "s.bag"
    write_session_bag(bag, 20, 30, 11)     # 12 images, the first before any tf
    code, out, err = run(capsys, ["--bag", bag, "--probe-config", probe_yaml(tmp_path), "--out", tmp_path / "v.nrrd",
                                  "--spacing", "0.001"])
    assert code == 0 and err == ""
    progress = [line.split(": ")[1] for line in out.splitlines() if " % (" in line]
    assert progress == [f"{p} % ({-(-12 * p // 100)}/12 frames)" for p in range(10, 101, 10)]
    assert "11/12 frames" in out and load_volume(tmp_path / "v.nrrd").grid.shape == (30, 11, 20)


@pytest.mark.parametrize("missing", ["--plus-seq", "--plus-config", "--map"])
def test_missing_plus_files(tmp_path, capsys, missing):
    sequence, config = plus_inputs(tmp_path)
    paths = {"--plus-seq": sequence, "--plus-config": config, "--map": tmp_path / "map.npz"}
    save_map(paths["--map"], VoxelMap(RoiConfig(size=(0.01, 0.01, 0.01))))
    paths[missing] = tmp_path / "gone" / "x"
    argv = [a for key, path in paths.items() for a in (key, path)] + ["--out", tmp_path / "v.mha"]
    code, out, err = run(capsys, argv)
    assert_one_line(code, out, err, str(paths[missing]), "no such")


@pytest.mark.parametrize("missing", ["--bag", "--probe-config"])
def test_missing_bag_files(tmp_path, capsys, missing):
    paths = {"--bag": tmp_path / "s.bag", "--probe-config": probe_yaml(tmp_path)}
    paths["--bag"].write_bytes(b"")
    paths[missing] = tmp_path / "missing.file"
    argv = [a for key, path in paths.items() for a in (key, path)] + ["--out", tmp_path / "v.mha"]
    code, out, err = run(capsys, argv)
    assert_one_line(code, out, err, str(paths[missing]), "no such")


def test_a_folder_as_input(tmp_path, capsys):
    _, config = plus_inputs(tmp_path)
    code, out, err = run(capsys, ["--plus-seq", tmp_path, "--plus-config", config, "--out", tmp_path / "v.mha"])
    assert_one_line(code, out, err, "not a file")


def test_map_that_is_not_a_snapshot(tmp_path, capsys):
    sequence, config = plus_inputs(tmp_path)
    (tmp_path / "map.npz").write_text("not a zip")
    code, out, err = run(capsys, ["--plus-seq", sequence, "--plus-config", config, "--out", tmp_path / "v.mha",
                                  "--map", tmp_path / "map.npz"])
    assert_one_line(code, out, err, "map.npz")


@pytest.mark.parametrize("option", ["--out", "--points", "--labelmap"])
def test_output_folder_that_cannot_be_written(tmp_path, capsys, option):
    sequence, config = plus_inputs(tmp_path)
    save_map(tmp_path / "map.npz", VoxelMap(RoiConfig(size=(0.01, 0.01, 0.01))))
    (tmp_path / "a_file").write_text("")
    outputs = {"--out": tmp_path / "v.mha", "--points": tmp_path / "p.ply", "--labelmap": tmp_path / "guide"}
    outputs[option] = tmp_path / "a_file" / {"--out": "v.mha", "--points": "p.ply", "--labelmap": "guide"}[option]
    argv = ["--plus-seq", sequence, "--plus-config", config, "--map", tmp_path / "map.npz"]
    argv += [a for key, path in outputs.items() for a in (key, path)]
    code, out, err = run(capsys, argv)
    assert_one_line(code, out, err, "output folder", str(tmp_path / "a_file"))
    code, out, err = run(capsys, ["--plus-seq", sequence, "--plus-config", config,
                                  "--out", tmp_path / "no" / "such" / "v.mha"])
    assert_one_line(code, out, err, "does not exist")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_read_only_output_folder(tmp_path, capsys):
    sequence, config = plus_inputs(tmp_path)
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        code, out, err = run(capsys, ["--plus-seq", sequence, "--plus-config", config, "--out", folder / "v.mha"])
    finally:
        folder.chmod(0o755)
    assert_one_line(code, out, err, "cannot be written")


def test_the_installed_script_gives_one_line_and_a_non_zero_exit(tmp_path):
    """The whole process, as a user runs it (no traceback from anything around main)."""
    sequence, config = plus_inputs(tmp_path, compress=True)
    sequence.write_bytes(sequence.read_bytes()[:-30])
    script = os.path.join(os.path.dirname(__file__), "..", "scripts", "reconstruct")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([os.path.join(os.path.dirname(__file__), "..", "src"),
                                         env.get("PYTHONPATH", "")])
    done = subprocess.run([sys.executable, script, "--plus-seq", str(sequence), "--plus-config", str(config),
                           "--out", str(tmp_path / "v.nrrd")], capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode != 0
    assert done.stderr.count("\n") == 1 and done.stderr.startswith("reconstruct: "), done.stderr
    assert done.stdout == ""


def test_progress_every_ten_percent_and_nrrd_and_labelmap_outputs(tmp_path, capsys):
    sequence, config = plus_inputs(tmp_path)
    voxel_map = VoxelMap(RoiConfig(center=(0.0, 0.0, -0.13), size=(0.01, 0.008, 0.006), voxel_size=0.002))
    voxel_map.state[1, 1, 1] = voxel_state.INCLUSION
    voxel_map.state[2, 1, 1] = voxel_state.OBSTACLE
    save_map(tmp_path / "map.npz", voxel_map)
    code, out, err = run(capsys, ["--plus-seq", sequence, "--plus-config", config, "--out", tmp_path / "v.nrrd",
                                  "--map", tmp_path / "map.npz"])
    assert code == 0 and err == ""
    progress = [line for line in out.splitlines() if " % (" in line]
    assert progress == [f"reconstruct: {p} % ({p * FRAMES // 100}/{FRAMES} frames)" for p in range(10, 101, 10)]
    assert f"{FRAMES}/{FRAMES} frames → {tmp_path / 'v.nrrd'}" in out
    # The volume: the config's grid (origin 0 0 −1 mm, 1 mm voxels, 4 × 3 × 3), frame k at z = 0.1 k mm.
    volume = load_volume(tmp_path / "v.nrrd")
    assert volume.grid.shape == (4, 3, 3)
    np.testing.assert_allclose(volume.grid.origin, (0.0, 0.0, -1e-3), atol=1e-12)
    np.testing.assert_allclose(volume.grid.spacing, (1e-3,) * 3, atol=1e-12)
    assert volume.data.dtype == np.uint8
    assert volume.data[0, 0, 1] == 10 + 4   # LATEST: the last frame nearest to z = 0 (k = 4 at 0.4 mm)
    # The labelmap next to it, named after --out.
    labels = read_nrrd(tmp_path / "v-label.nrrd")
    assert labels.data[1, 1, 1] == 2 and labels.data[2, 1, 1] == 3 and labels.data.sum() == 5
    assert set(read_colour_table(tmp_path / "v-label_ColorTable.ctbl")) == {0, 1, 2, 3, 4, 5}
    assert "labelmap" in out
