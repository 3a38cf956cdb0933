"""Every parameter a node reads is in the README's tables, and the scan-plane estimator's copies of
guide.yaml/probe.yaml values are equal to them (they are separate YAMLs for separate nodes)."""
import dataclasses
import math
import pathlib
import re
import typing

import pytest
import yaml

from freehand_us_guide.ros.igtl_bridge import IgtlBridgeConfig
from freehand_us_guide.ros.params import CalculationConfig
from freehand_us_guide.ros.replay import ReplayConfig
from freehand_us_guide.ros.simulation_node import SimulationParameters
from freehand_us_guide.ros.tcp_stream import TcpStreamConfig
from freehand_us_guide.ros.video_source import VideoSourceConfig

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
# Names in the README's code spans: `a`, `group/{a, b}`, `a/b`.
DOCUMENTED = set(re.findall(r"[A-Za-z_][A-Za-z0-9_]*", " ".join(re.findall(r"`([^`]*)`", README))))


def leaves(cls, prefix=""):
    """Parameter names of a config dataclass, nested sections as ``section/name``."""
    hints = typing.get_type_hints(cls)
    for field in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[field.name]):
            yield from leaves(hints[field.name], f"{prefix}{field.name}/")
        else:
            yield prefix + field.name


@pytest.mark.parametrize("config", [CalculationConfig, SimulationParameters, IgtlBridgeConfig, ReplayConfig,
                                    VideoSourceConfig, TcpStreamConfig], ids=lambda c: c.__name__)
def test_every_python_node_parameter_is_in_the_readme(config):
    missing = [name for name in leaves(config) if name.rsplit("/", 1)[-1] not in DOCUMENTED]
    assert missing == []


def test_the_recorder_and_estimator_parameters_are_in_the_readme():
    recorder = re.findall(r'get_param\("~(\w+)"', (ROOT / "src/freehand_us_guide/ros/session_recorder.py").read_text())
    estimator = re.findall(r'readParam\(private_nh, "(\w+)"', (ROOT / "src/scan_plane_estimator_node.cpp").read_text())
    assert len(recorder) == 3 and len(estimator) >= 10
    assert [name for name in recorder + estimator if name not in DOCUMENTED] == []
    shipped = yaml.safe_load((ROOT / "config/scan_plane_estimator.yaml").read_text())
    assert set(shipped) <= set(estimator)


def test_the_estimator_repeats_guide_and_probe_values_exactly():
    guide = yaml.safe_load((ROOT / "config/guide.yaml").read_text())
    probe = yaml.safe_load((ROOT / "config/probe.yaml").read_text())
    estimator = yaml.safe_load((ROOT / "config/scan_plane_estimator.yaml").read_text())
    roi, planner, image = guide["roi"], guide["planner"], probe["image"]
    assert estimator["skin_height"] == pytest.approx(roi["center"][2] + 0.5 * roi["size"][2])
    assert estimator["workspace_half_size"] == pytest.approx(0.5 * planner["workspace_size"])
    assert [estimator["workspace_centre_x"], estimator["workspace_centre_y"]] == pytest.approx(
        planner["workspace_center"])
    assert estimator["image_depth"] == pytest.approx((image["rows"] - 1) * image["spacing_v"])   # ImageGeometry.depth
    assert estimator["max_tilt"] == pytest.approx(float(planner["max_tilt"]), abs=1e-12)
    assert 0 < estimator["max_tilt"] < math.pi / 2
