"""ROS-free pieces of the real sources: calculation_node's new parameters, the level rotation of
a recording, the labelled voxel cloud, ASCII guidance texts, the venv import's message, and the
source nodes' private parameters (one checked dataclass a node: the shipped YAMLs and every
parameter the launch files pass are accepted; a wrong type, shape or name is one line)."""
import pathlib

import numpy as np
import pytest
import rospy
import yaml

pytest.importorskip("freehand_us_guide.msg", reason="generated messages: run inside the catkin workspace")

from freehand_us_guide.geometry import make_pose, rot_x, rot_y  # noqa: E402
from freehand_us_guide.ros.conversions import labelled_cloud  # noqa: E402
from freehand_us_guide.ros.igtl_bridge import IgtlBridgeConfig, ascii_text, igtl_bridge_config  # noqa: E402
from freehand_us_guide.ros.params import calculation_config, read_config  # noqa: E402
from freehand_us_guide.ros.replay import ReplayConfig, replay_config  # noqa: E402
from freehand_us_guide.ros.sources import ReferenceToMap, level_rotation  # noqa: E402
from freehand_us_guide.ros.tcp_stream import TcpStreamConfig, tcp_stream_config  # noqa: E402
from freehand_us_guide.ros.video_source import VideoSourceConfig, video_source_config  # noqa: E402
from freehand_us_guide.ros.venv import import_from_venv  # noqa: E402


def test_new_node_parameters_have_defaults_and_ranges():
    node = calculation_config({}).node
    assert (node.time_offset, node.roi_auto, node.roi_auto_frames, node.roi_auto_idle, node.roi_auto_margin,
            node.map_period) == (0.0, False, 300, 1.0, 0.01, 2.0)
    assert calculation_config({"node": {"time_offset": -0.25, "roi_auto": True}}).node.time_offset == -0.25
    for name, value in [("time_offset", 7.0), ("roi_auto_frames", 0), ("roi_auto_idle", 0.0),
                        ("roi_auto_margin", -0.1), ("map_period", -1.0)]:
        with pytest.raises(ValueError, match=f"node/{name}"):
            calculation_config({"node": {name: value}})
    with pytest.raises(ValueError, match="node/roi_auto"):
        calculation_config({"node": {"roi_auto": "yes"}})


@pytest.mark.parametrize("rotation", [np.eye(3), rot_x(np.pi), rot_x(2.5) @ rot_y(0.4), rot_y(-1.2)])
def test_level_rotation_turns_the_mean_handle_axis_up(rotation):
    poses = np.array([make_pose(rotation @ rot_x(t), [0, 0, 0]) for t in (-0.05, 0.0, 0.05)])
    level = level_rotation(poses)
    axis = (level[:3, :3] @ poses[:, :3, 2].T).mean(axis=1)
    np.testing.assert_allclose(axis / np.linalg.norm(axis), [0, 0, 1], atol=1e-9)
    np.testing.assert_allclose(level[:3, :3] @ level[:3, :3].T, np.eye(3), atol=1e-12)
    assert np.linalg.det(level[:3, :3]) == pytest.approx(1.0)


def test_labelled_cloud_carries_points_and_labels():
    points = np.array([[0.001, 0.002, -0.1], [0.003, 0.002, -0.1]])
    cloud = labelled_cloud(points, np.array([2, 5]), "map", 0)
    assert (cloud.width, cloud.point_step, [f.name for f in cloud.fields]) == (2, 16, ["x", "y", "z", "label"])
    data = np.frombuffer(cloud.data, dtype=np.float32).reshape(2, 4)
    np.testing.assert_allclose(data[:, :3], points, rtol=1e-6)
    assert data[:, 3].tolist() == [2.0, 5.0]


def test_guidance_text_is_ascii():
    assert ascii_text("linear sweep: 30 mm along +y/−y, 5° × 2 → ≤ 3") == \
        "linear sweep: 30 mm along +y/-y, 5 deg x 2 -> <= 3"
    assert ascii_text("naïve").isascii()


def test_missing_pypi_package_names_make_deps():
    with pytest.raises(ImportError, match="make deps"):
        import_from_venv("freehand_us_guide_no_such_package")


# --- the source nodes' private parameters: one checked dataclass a node -------------------------
ROOT = pathlib.Path(__file__).resolve().parents[1]
BUILDERS = {"igtl_bridge": igtl_bridge_config, "replay": replay_config, "video_source": video_source_config,
            "tcp_stream": tcp_stream_config}


def refusal(builder, params) -> str:
    with pytest.raises(ValueError) as error:
        builder(params)
    message = str(error.value)
    assert "\n" not in message
    return message


def test_the_shipped_source_configs_load_with_the_old_defaults():
    igtl = igtl_bridge_config(yaml.safe_load((ROOT / "config/igtl_bridge.yaml").read_text()))
    assert igtl == IgtlBridgeConfig()
    assert (igtl.port, igtl.image_devices, igtl.max_message_size, igtl.reference_to_map) == \
        (18944, (), 64 * 2 ** 20, ReferenceToMap())
    np.testing.assert_array_equal(igtl.reference_to_map.matrix(), np.eye(4))
    video = video_source_config(yaml.safe_load((ROOT / "config/video_source.yaml").read_text()))
    assert video == VideoSourceConfig() and video.device == "0" and video.crop == ()
    assert tcp_stream_config({}) == TcpStreamConfig()
    assert (TcpStreamConfig().port, TcpStreamConfig().max_senders, TcpStreamConfig().stall_timeout) == (18950, 4, 1.0)
    assert replay_config({"file": "a.bag"}) == ReplayConfig(file="a.bag")


def launch_parameters(launch, *args) -> dict[str, dict]:
    """The private parameters roslaunch gives each source node of ``launch``, typed as roslaunch types
    them (``value="0"`` is an int, ``value="false"`` a bool), as nested mappings by node type."""
    roslaunch_config = pytest.importorskip("roslaunch.config")
    try:
        config = roslaunch_config.load_config_default([(str(ROOT / launch), list(args))], None, verbose=False)
    except Exception as error:                   # roslaunch needs rospack to find the package
        pytest.skip(f"roslaunch cannot load {launch}: {error}")
    nodes = {}
    for node in config.nodes:
        if node.type not in BUILDERS:
            continue
        prefix = rospy.names.ns_join(node.namespace, node.name) + "/"
        params = {}
        for key, param in config.params.items():
            if key.startswith(prefix):
                *parents, leaf = key[len(prefix):].split("/")
                section = params
                for parent in parents:
                    section = section.setdefault(parent, {})
                section[leaf] = param.value
        nodes[node.type] = params
    return nodes


@pytest.mark.parametrize("launch, args, types", [
    ("test/igtl_bridge.test", (), {"igtl_bridge", "replay"}),
    ("test/igtl_fuzz.test", (), {"igtl_bridge"}),
    ("test/igtl_reference.test", (), {"igtl_bridge"}),
    ("test/replay_bag.test", (), {"replay"}),
    ("test/replay_framegrabber.test", (), {"replay"}),
    ("test/replay_spine.test", (), {"replay"}),
    ("test/tcp_stream.test", (), {"tcp_stream"}),
    ("test/video_source.test", (), {"video_source"}),
    ("launch/guide.launch", ("source:=igtl", "igtl_host:=192.168.1.20", "plus_config:=C.xml"), {"igtl_bridge"}),
    ("launch/guide.launch", ("source:=replay", "replay_file:=S.igs.mha", "replay_rate:=2", "replay_loop:=true"),
     {"replay"}),
    ("launch/guide.launch", ("source:=video",), {"video_source"}),
    ("launch/guide.launch", ("source:=video", "video_device:=/dev/video2"), {"video_source"}),
    ("launch/guide.launch", ("source:=tcp", "tcp_host:=0.0.0.0", "tcp_port:=19000"), {"tcp_stream"}),
])
def test_every_parameter_the_launch_files_pass_is_accepted(launch, args, types):
    nodes = launch_parameters(launch, *args)
    assert set(nodes) == types
    for kind, params in nodes.items():
        config = BUILDERS[kind](params)
        for key, value in params.items():
            if not isinstance(value, dict):
                assert getattr(config, key) == (tuple(value) if isinstance(value, list) else value) or \
                    (kind, key, value) == ("video_source", "device", 0)


def test_the_launch_files_values_arrive_as_meant():
    nodes = launch_parameters("test/video_source.test")
    video = video_source_config(nodes["video_source"])
    assert video.crop == (70, 120, 430, 280) and video.rate == 50.0 and video.spacing_u == 0.0002
    assert video_source_config(launch_parameters("launch/guide.launch", "source:=video")["video_source"]).device == "0"
    replay = replay_config(launch_parameters("launch/guide.launch", "source:=replay", "replay_file:=S.igs.mha",
                                             "replay_rate:=2")["replay"])
    assert (replay.file, replay.rate, replay.loop, replay.plus_config) == ("S.igs.mha", 2.0, False, "")
    igtl = igtl_bridge_config(launch_parameters("test/igtl_fuzz.test")["igtl_bridge"])
    assert (igtl.port, igtl.reconnect_min, igtl.reconnect_max, igtl.stall_timeout) == (18976, 0.05, 0.2, 0.5)


@pytest.mark.parametrize("builder, params, message", [
    # wrong type
    (igtl_bridge_config, {"port": "18944"}, "parameter 'port' = '18944': a whole number"),
    (igtl_bridge_config, {"host": 10}, "parameter 'host' = 10: a text"),
    (igtl_bridge_config, {"tracker_transform": 123}, "parameter 'tracker_transform' = 123: a text (quote it"),
    (igtl_bridge_config, {"restamp": "yes"}, "parameter 'restamp' = 'yes': true or false"),
    (igtl_bridge_config, {"send_guidance": 1}, "parameter 'send_guidance' = 1: true or false"),
    (igtl_bridge_config, {"max_message_size": "64M"}, "parameter 'max_message_size' = '64M': a whole number"),
    (igtl_bridge_config, {"map_period": [5.0]}, "parameter 'map_period' = [5.0]: a number"),
    (replay_config, {"file": 20240115}, "parameter 'file' = 20240115: a text"),
    (replay_config, {"file": "a.bag", "loop": "false"}, "parameter 'loop' = 'false': true or false"),
    (replay_config, {"file": "a.bag", "wait_for_node": 0}, "parameter 'wait_for_node' = 0: a text"),
    (video_source_config, {"device": 1.5}, "parameter 'device' = 1.5: a text"),
    (video_source_config, {"device": True}, "parameter 'device' = True: a text"),
    (video_source_config, {"spacing_u": "0.2 mm"}, "parameter 'spacing_u' = '0.2 mm': a number"),
    (tcp_stream_config, {"max_senders": 2.5}, "parameter 'max_senders' = 2.5: a whole number"),
    (tcp_stream_config, {"stall_timeout": None}, "parameter 'stall_timeout' = None: a number"),
    # wrong shape
    (igtl_bridge_config, {"image_devices": "Image_Reference"}, "parameter 'image_devices' = 'Image_Reference': "
                                                               "a list of texts"),
    (igtl_bridge_config, {"image_devices": [1]}, "parameter 'image_devices' = [1]: a list of texts"),
    (igtl_bridge_config, {"reference_to_map": {"rpy": [3.14, 0.0]}},
     "parameter 'reference_to_map/rpy' = [3.14, 0.0]: a list of 3 numbers"),
    (igtl_bridge_config, {"reference_to_map": [0.0, 0.0, 0.0]}, "parameter 'reference_to_map' = [0.0, 0.0, 0.0]: "
                                                                "a section with keys rpy, translation"),
    (igtl_bridge_config, {"reference_to_map": {}}, "parameter 'reference_to_map' = {}: an empty section"),
    (replay_config, {"file": "a.bag", "reference_to_map": {"translation": 0.1}},
     "parameter 'reference_to_map/translation' = 0.1: a list of 3 numbers"),
    (video_source_config, {"crop": [70, 120, 430]}, "parameter 'crop' = [70, 120, 430] must be [] or [x, y, width, "
                                                    "height]"),
    (video_source_config, {"crop": [70, 120, 430.5, 280]}, "parameter 'crop' = [70, 120, 430.5, 280]: a list of "
                                                           "whole numbers"),
    (video_source_config, {"crop": "70 120 430 280"}, "parameter 'crop' = '70 120 430 280': a list of whole numbers"),
    # unknown keys
    (igtl_bridge_config, {"image_device": ["Image"]}, "parameter 'image_device' = ['Image']: unknown; known: host,"),
    (igtl_bridge_config, {"reference_to_map": {"rotation": [0, 0, 0]}},
     "parameter 'reference_to_map/rotation' = [0, 0, 0]: unknown; known: rpy, translation"),
    (replay_config, {"file": "a.bag", "bag_topic": "/us/image"}, "parameter 'bag_topic' = '/us/image': unknown"),
    (video_source_config, {"open_timout": 5.0}, "parameter 'open_timout' = 5.0: unknown"),
    (tcp_stream_config, {"max_sender": 8}, "parameter 'max_sender' = 8: unknown; known: host, max_columns"),
    # the ranges, as before, now without the '~'
    (igtl_bridge_config, {"port": 0}, "parameter 'port' = 0 is outside the allowed range [1, 65535]"),
    (igtl_bridge_config, {"image_matrix": "image"}, "parameter 'image_matrix' = 'image' must be 'probe'"),
    (igtl_bridge_config, {"reconnect_min": 1.0, "reconnect_max": 0.5},
     "parameter 'reconnect_max' = 0.5 is outside the allowed range [1.0, 60.0]"),
    (igtl_bridge_config, {"reference_to_map": {"rpy": [0.0, 4.0, 0.0]}},
     "parameter 'reference_to_map/rpy/pitch' = 4.0 is outside the allowed range"),
    (replay_config, {}, "parameter 'file' is required"),
    (replay_config, {"file": "a.bag", "rate": 0.0}, "parameter 'rate' = 0.0 is outside the allowed range [0.01, 100"),
    (video_source_config, {"crop": [0, 0, 7, 100]}, "parameter 'crop' = [0, 0, 7, 100] must be"),
    (video_source_config, {"crop": [-1, 0, 100, 100]}, "parameter 'crop' = [-1, 0, 100, 100] must be"),
    (video_source_config, {"device": -1}, "parameter 'device' = -1: a text"),
    (video_source_config, {"spacing_v": 0.02}, "parameter 'spacing_v' = 0.02 is outside the allowed range"),
    (tcp_stream_config, {"max_rows": 4}, "parameter 'max_rows' = 4 is outside the allowed range [8, 8192]"),
    (tcp_stream_config, {"time_offset": -6}, "parameter 'time_offset' = -6.0 is outside the allowed range"),
])
def test_source_parameters_of_the_wrong_type_shape_or_name_are_one_line(builder, params, message):
    assert refusal(builder, params).startswith(message)


def test_source_parameters_take_their_fields_types():
    igtl = igtl_bridge_config({"port": 18944.0, "time_offset": -1, "image_devices": ["Image_Reference"],
                               "reference_to_map": {"rpy": [3.14159, 0, 0]}})
    assert type(igtl.port) is int and type(igtl.time_offset) is float and igtl.image_devices == ("Image_Reference",)
    np.testing.assert_allclose(igtl.reference_to_map.matrix()[:3, :3], rot_x(3.14159), atol=1e-12)
    shifted = igtl_bridge_config({"reference_to_map": {"translation": [0.1, 0, 0]}}).reference_to_map
    assert shifted.rpy == (0.0, 0.0, 0.0) and shifted.translation == (0.1, 0.0, 0.0)
    assert video_source_config({"device": 2}).device == "2"
    assert video_source_config({"device": "0123"}).device == "0123"     # text stays as given
    assert video_source_config({"crop": [1, 2, 8, 8.0]}).crop == (1, 2, 8, 8)
    assert tcp_stream_config({"stall_timeout": "1e-1"}).stall_timeout == pytest.approx(0.1)


@pytest.mark.parametrize("kind, params, message", [
    ("igtl_bridge", {"port": "x"}, "/igtl_bridge: parameter 'port' = 'x': a whole number"),
    ("replay", {}, "/replay: parameter 'file' is required"),
    ("video_source", {"crop": [1, 2]}, "/video_source: parameter 'crop' = [1, 2] must be"),
    ("tcp_stream", {"hots": "0.0.0.0"}, "/tcp_stream: parameter 'hots' = '0.0.0.0': unknown"),
])
def test_a_source_node_with_a_bad_parameter_logs_one_line_and_exits_2(monkeypatch, kind, params, message):
    logged = []
    monkeypatch.setattr(rospy, "get_param", lambda name, default=None: params if name == "~" else default)
    monkeypatch.setattr(rospy, "get_name", lambda: f"/{kind}")
    monkeypatch.setattr(rospy, "logfatal", logged.append)
    with pytest.raises(SystemExit) as exit_:
        read_config(BUILDERS[kind])
    assert exit_.value.code == 2
    assert len(logged) == 1 and "\n" not in logged[0] and logged[0].startswith(message)
