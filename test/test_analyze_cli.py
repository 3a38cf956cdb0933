"""The `analyze` tool on small synthetic recordings (no ROS; the bag cases need rosbag and the
generated messages and are skipped without them) and on the real spine recording when present."""
import dataclasses
import json
import pathlib

import cv2
import numpy as np
import pytest

from freehand_us_guide import analyze_cli
from freehand_us_guide.image_analysis import AnalysisConfig
from freehand_us_guide.io.metaimage import MetaImage, read_metaimage, write_metaimage
from freehand_us_guide.io.plus import plus_data_dir

ROWS, COLUMNS = 120, 100
PLUS_DATA = plus_data_dir()
STATES = ("unknown", "background", "inclusion", "obstacle")


def frame(seed: int = 0) -> np.ndarray:
    """Speckled tissue with a bright shallow reflector over a dark run, zero-padded on the left
    (columns 0–9) and at the bottom (rows 110–119), in the file's pixel order."""
    rng = np.random.default_rng(seed)
    image = np.clip(rng.normal(45.0, 15.0, (ROWS, COLUMNS)), 1, 255)
    image[30:34, 35:75] = 230
    image[34:100, 35:75] = rng.uniform(1, 4, (66, 40))
    image[:, :10] = 0
    image[110:, :] = 0
    return image.astype(np.uint8)


def write_sequence(path, frames, orientation="MF", element=np.uint8, channels=1):
    data = np.asarray(frames).astype(element)
    fields = {"UltrasoundImageOrientation": orientation}
    for i in range(len(data)):
        fields[f"Seq_Frame{i:04d}_ProbeToTrackerTransform"] = "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1"
        fields[f"Seq_Frame{i:04d}_Timestamp"] = str(0.1 * i)
    if channels > 1:
        data = np.repeat(data[..., None], channels, axis=-1)
        fields["ElementNumberOfChannels"] = str(channels)
    write_metaimage(path, MetaImage(data=data, spacing=(1.0, 1.0, 1.0), offset=(0.0, 0.0, 0.0),
                                    direction=np.eye(3), fields=fields))
    return path


def run(argv, capsys):
    """(exit status, stderr lines) of analyze."""
    try:
        status = analyze_cli.main([str(a) for a in argv])
    except SystemExit as stop:   # argparse usage errors
        status = stop.code
    return status, capsys.readouterr().err.splitlines()


def check_summary(out: pathlib.Path, frames: int, analysed: int) -> dict:
    summary = json.loads((out / "summary.json").read_text())
    assert summary["input"]["frames"] == frames
    assert summary["frames_analysed"] == analysed == len(summary["per_frame"])
    for entry in summary["per_frame"]:
        for part in ("all", "region"):
            assert sum(entry[part][s] for s in STATES) == pytest.approx(1.0)
            assert all(0.0 <= entry[part][f] <= 1.0 for f in ("shadow", "blurred", "weak"))
    assert summary["frames_per_second"] > 0
    assert set(summary["geometry"]) >= {"rows", "columns", "spacing_u", "spacing_v", "kind"}
    assert len(summary["region"]["bbox_xywh"]) == 4
    assert set(summary["config"]) == {field.name for field in dataclasses.fields(AnalysisConfig)}
    return summary


def test_plus_sequence_labels_in_the_files_pixel_order(tmp_path, capsys):
    """UN: the file is mirrored in both axes relative to MF, the analysis's orientation; labels.mha
    must be in the file's order, so the file's zero padding (left columns, bottom rows) is unknown
    there, and the PLUS per-frame fields are kept."""
    frames = np.stack([frame(i) for i in range(3)])
    path = write_sequence(tmp_path / "seq.igs.mha", frames, orientation="UN")
    out = tmp_path / "out"
    status, errors = run(["--plus-seq", path, "--spacing", "0.15", "--out", out, "--overlays", 2], capsys)
    assert status == 0, errors
    labels = read_metaimage(out / "labels.mha")
    assert labels.fields["DimSize"].split() == [str(COLUMNS), str(ROWS), "3"]
    assert labels.fields["ElementType"] == "MET_UCHAR"
    assert labels.fields["UltrasoundImageOrientation"] == "UN"
    assert labels.fields["Seq_Frame0002_ProbeToTrackerTransform"].startswith("1 0 0 0")
    data = labels.data
    assert data.dtype == np.uint8 and data.shape == (3, ROWS, COLUMNS)
    assert set(np.unique(data)) <= {0, 1, 2, 3}
    padding = np.zeros(frames.shape, dtype=bool)
    padding[:, :, :10] = padding[:, 110:, :] = True
    assert np.all(data[padding] == 0)
    assert np.count_nonzero(data[~padding]) > 0.3 * np.count_nonzero(~padding)
    summary = check_summary(out, 3, 3)
    assert summary["geometry"]["spacing_u"] == pytest.approx(1.5e-4)
    assert summary["region"]["bbox_xywh"] == [0, 10, COLUMNS - 10, ROWS - 10]   # in MF
    assert len(list(out.glob("overlay_*.png"))) == 2
    overlay = cv2.imread(str(next(out.glob("overlay_*.png"))))
    assert overlay.shape[1] > 2 * COLUMNS


def test_every_nth_frame_and_region_rectangle(tmp_path, capsys):
    path = write_sequence(tmp_path / "seq.mha", np.stack([frame(i) for i in range(5)]))
    out = tmp_path / "out"
    status, errors = run(["--plus-seq", path, "--spacing", "0.15,0.15", "--every", 2,
                          "--region", "20,5,60,90", "--out", out], capsys)
    assert status == 0, errors
    data = read_metaimage(out / "labels.mha").data
    assert np.all(data[1] == 0) and np.all(data[3] == 0)
    outside = np.ones((ROWS, COLUMNS), dtype=bool)
    outside[5:95, 20:80] = False
    assert np.all(data[:, outside] == 0)
    summary = check_summary(out, 5, 3)
    assert [f["frame"] for f in summary["per_frame"]] == [0, 2, 4]
    assert summary["region"]["bbox_xywh"] == [20, 5, 60, 90]
    assert summary["region"]["pixels"] == 60 * 90


def test_png_images(tmp_path, capsys):
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(3):
        image = frame(i)
        cv2.imwrite(str(folder / f"f{i:02d}.png"), cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if i == 1 else image)
    out = tmp_path / "out"
    status, errors = run(["--images", folder / "*.png", "--spacing", "0.15", "--region", "none",
                          "--out", out], capsys)
    assert status == 0, errors
    labels = read_metaimage(out / "labels.mha")
    assert labels.data.shape == (3, ROWS, COLUMNS) and labels.data.dtype == np.uint8
    check_summary(out, 3, 3)


def test_curvilinear_sector_estimate():
    geometry = analyze_cli.ImageGeometry(rows=300, columns=400, spacing_u=2e-4, spacing_v=2e-4,
                                         kind="curvilinear", radius=0.01, fan_angle=np.radians(70.0))
    radius, angle = analyze_cli.estimate_fan(geometry.fan_mask(), 2e-4)
    assert radius == pytest.approx(0.01, rel=0.1)
    assert np.degrees(angle) == pytest.approx(70.0, abs=2.0)


def bad_inputs(tmp_path):
    good = write_sequence(tmp_path / "good.mha", np.stack([frame(0)]))
    folder = tmp_path / "png16"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), frame(0).astype(np.uint16) * 256)
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    not_a_bag = tmp_path / "not_a.bag"
    not_a_bag.write_text("hello")
    return {
        "missing file": (["--plus-seq", tmp_path / "missing.mha", "--spacing", "0.1"], "no such file"),
        "no pixel size": (["--plus-seq", good], "no pixel size"),
        "MET_SHORT": (["--plus-seq", write_sequence(tmp_path / "short.mha", np.stack([frame(0)]), element=np.int16),
                       "--spacing", "0.1"], "unsupported pixel type"),
        "RGB": (["--plus-seq", write_sequence(tmp_path / "rgb.mha", np.stack([frame(0)]), channels=3),
                 "--spacing", "0.1"], "unsupported pixel type"),
        "no frames": (["--plus-seq", write_sequence(tmp_path / "empty.mha", np.zeros((0, ROWS, COLUMNS))),
                       "--spacing", "0.1"], "empty sequence"),
        "empty glob": (["--images", tmp_path / "nothing" / "*.png", "--spacing", "0.1"], "empty sequence"),
        "16-bit PNG": (["--images", folder / "*.png", "--spacing", "0.1"], "unsupported pixel type"),
        "not writable": (["--plus-seq", good, "--spacing", "0.1"], "not writable"),
        "not a bag": (["--bag", not_a_bag, "--image-topic", "/us/image", "--spacing", "0.1"], "bag"),
        "bad spacing": (["--plus-seq", good, "--spacing", "-1"], "--spacing"),
        "no source": (["--spacing", "0.1"], "analyze: "),
    }, blocker


@pytest.mark.parametrize("case", ["missing file", "no pixel size", "MET_SHORT", "RGB", "no frames", "empty glob",
                                  "16-bit PNG", "not writable", "not a bag", "bad spacing", "no source"])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, case):
    if case == "not a bag":
        pytest.importorskip("rosbag")
    cases, blocker = bad_inputs(tmp_path)
    argv, expected = cases[case]
    out = blocker / "out" if case == "not writable" else tmp_path / "out"
    status, errors = run(argv + ["--out", out], capsys)
    assert status == 2
    assert len(errors) == 1 and errors[0].startswith("analyze: "), errors
    assert expected in errors[0]
    assert not (tmp_path / "out").exists()   # refused before any work


def write_bag(path, frames, topic="/us/image", encoding="mono8"):
    rosbag = pytest.importorskip("rosbag")
    rospy = pytest.importorskip("rospy")
    pytest.importorskip("freehand_us_guide.msg", reason="generated messages: run inside the catkin workspace")
    from sensor_msgs.msg import Image

    with rosbag.Bag(str(path), "w") as bag:
        for i, image in enumerate(frames):
            channels = 3 if encoding in ("rgb8", "bgr8") else 1
            data = np.repeat(image[..., None], channels, axis=-1) if channels > 1 else image
            message = Image(height=image.shape[0], width=image.shape[1], encoding=encoding,
                            step=image.shape[1] * channels * (2 if encoding == "mono16" else 1),
                            data=np.ascontiguousarray(data).tobytes() * (2 if encoding == "mono16" else 1))
            message.header.stamp = rospy.Time(1.0 + 0.1 * i)
            bag.write(topic, message, message.header.stamp)
    return path


def test_bag(tmp_path, capsys):
    bag = write_bag(tmp_path / "s.bag", [frame(i) for i in range(3)], encoding="rgb8")
    out = tmp_path / "out"
    status, errors = run(["--bag", bag, "--image-topic", "/us/image", "--spacing", "0.15", "--out", out], capsys)
    assert status == 0, errors
    labels = read_metaimage(out / "labels.mha")
    assert labels.fields["DimSize"].split() == [str(COLUMNS), str(ROWS), "3"]
    check_summary(out, 3, 3)


@pytest.mark.parametrize("case", ["topic absent", "mono16"])
def test_bad_bag(tmp_path, capsys, case):
    bag = write_bag(tmp_path / "s.bag", [frame(0)], encoding="mono16" if case == "mono16" else "mono8")
    topic = "/other" if case == "topic absent" else "/us/image"
    status, errors = run(["--bag", bag, "--image-topic", topic, "--spacing", "0.15", "--out", tmp_path / "out"],
                         capsys)
    assert status == 2
    assert len(errors) == 1 and errors[0].startswith("analyze: "), errors
    assert ("no topic /other" if case == "topic absent" else "mono16") in errors[0]
    assert not (tmp_path / "out").exists()


@pytest.mark.skipif(not (PLUS_DATA / "SpinePhantomFreehand.igs.mha").is_file(), reason="no PLUS data")
def test_real_spine_recording(tmp_path, capsys):
    out = tmp_path / "spine"
    status, errors = run(["--plus-seq", PLUS_DATA / "SpinePhantomFreehand.igs.mha", "--plus-config",
                          PLUS_DATA / "PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MEAN.xml",
                          "--overlays", 1, "--out", out], capsys)
    assert status == 0, errors
    labels = read_metaimage(out / "labels.mha")
    assert labels.fields["DimSize"].split() == ["820", "616", "21"]
    assert labels.data.dtype == np.uint8 and set(np.unique(labels.data)) <= {0, 1, 2, 3}
    summary = check_summary(out, 21, 21)
    assert summary["spacing_mm"] == pytest.approx([0.0854, 0.0790], abs=2e-4)
