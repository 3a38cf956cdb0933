"""Parameters of the wrong type or shape are one line naming the parameter, unknown keys are
refused, and every shipped config still loads (config.from_mapping and the configs built with it)."""
import copy
import dataclasses
import functools
import json
import pathlib

import pytest
import rospy
import yaml

from freehand_us_guide.config import from_mapping
from freehand_us_guide.io.map_io import load_map, save_map
from freehand_us_guide.probe import ProbeSetup
from freehand_us_guide.ros.params import calculation_config, read_config
from freehand_us_guide.ros.simulation_node import simulation_parameters
from freehand_us_guide.simulation import load_simulation_config
from freehand_us_guide.simulation.phantom import load_phantom
from freehand_us_guide.voxel_map import RoiConfig, VoxelMap

ROOT = pathlib.Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
GUIDE = yaml.safe_load((CONFIG / "guide.yaml").read_text())


@dataclasses.dataclass(frozen=True)
class Inner:
    gain: float = 1.0


@dataclasses.dataclass(frozen=True)
class Sample:
    rate: float = 2.0
    count: int = 3
    enabled: bool = False
    folder: str = ""
    point: tuple[float, float, float] = (0.0, 0.0, 0.0)
    layers: tuple[int, ...] = (2, 1)
    boxes: tuple = ()
    inner: Inner = dataclasses.field(default_factory=Inner)


@dataclasses.dataclass(frozen=True)
class Needs:
    name: str
    size: float


def refusal(builder, *args, **kwargs) -> str:
    """The message of the ValueError ``builder(*args, **kwargs)`` raises; it must be one line."""
    with pytest.raises(ValueError) as error:
        builder(*args, **kwargs)
    message = str(error.value)
    assert "\n" not in message
    return message


def guide_with(section: str, value) -> dict:
    """config/guide.yaml with ``section`` replaced, or updated when ``value`` is a non-empty dict."""
    values = copy.deepcopy(GUIDE)
    if isinstance(value, dict) and value:
        values[section].update(value)
    else:
        values[section] = value
    return values


@pytest.mark.parametrize("section, value, message", [
    # The tester's cases (issue 17).
    ("node", {"results_dir": 20240115}, "parameter 'node/results_dir' = 20240115: a text"),
    ("roi", [], "parameter 'roi' = []: a section with keys center, priority_boxes, size, voxel_size"),
    ("roi", {"center": 5}, "parameter 'roi/center' = 5: a list of 3 numbers"),
    ("roi", {"size": ["a", "b", "c"]}, "parameter 'roi/size' = ['a', 'b', 'c']: a list of 3 numbers"),
    ("roi", {}, "parameter 'roi' = {}: an empty section"),
    ("roi", None, "parameter 'roi' = None: a section with keys"),
    ("node", {"tf_timeout": True}, "parameter 'node/tf_timeout' = True: a number"),
    # Neighbours of those.
    ("node", {"tf_timout": 0.3}, "parameter 'node/tf_timout' = 0.3: unknown; known: "),
    ("node", {"roi_auto": "false"}, "parameter 'node/roi_auto' = 'false': true or false"),
    ("node", {"queue_size": 2.5}, "parameter 'node/queue_size' = 2.5: a whole number"),
    ("session", {"strategy": 3}, "parameter 'session/strategy' = 3: a text"),
    ("session", {"completion": []}, "parameter 'session/completion' = []: a section with keys angle_tolerance"),
    ("session", {"completion": {"required_fraction": "most"}},
     "parameter 'session/completion/required_fraction' = 'most': a number"),
    ("roi", {"priority_boxes": [[0, 0, 0, 1, 1, "x"]]}, "parameter 'roi/priority_boxes' = [[0, 0, 0, 1, 1, 'x']]"),
    ("planner", {"layers": [4, 2, True]}, "parameter 'planner/layers' = [4, 2, True]: a list of whole numbers"),
    # Lengths and element types the annotations now give (tuple[float, float, float], tuple[int, ...]).
    ("roi", {"center": [0.0, 0.0]}, "parameter 'roi/center' = [0.0, 0.0]: a list of 3 numbers"),
    ("roi", {"size": [0.1, 0.1, 0.05, 0.01]}, "parameter 'roi/size' = [0.1, 0.1, 0.05, 0.01]: a list of 3 numbers"),
    ("planner", {"workspace_center": [0.0, 0.0, 0.0]},
     "parameter 'planner/workspace_center' = [0.0, 0.0, 0.0]: a list of 2 numbers"),
    ("planner", {"workspace_center": 0.0}, "parameter 'planner/workspace_center' = 0.0: a list of 2 numbers"),
    ("planner", {"layers": [4, 2.5, 1]}, "parameter 'planner/layers' = [4, 2.5, 1]: a list of whole numbers"),
    ("planner", {"keep": [256, "all"]}, "parameter 'planner/keep' = [256, 'all']: a list of whole numbers"),
    # Ranges name 'section/key' as the type checks do.
    ("session", {"target_coverage": 1.5},
     "parameter 'session/target_coverage' = 1.5 is outside the allowed range [0.0, 1.0]"),
    ("session", {"max_paths": -1}, "parameter 'session/max_paths' = -1 is outside the allowed range"),
    ("session", {"completion": {"required_fraction": 2.0}},
     "parameter 'session/completion/required_fraction' = 2.0 is outside the allowed range"),
    ("planner", {"workspace_size": 0.0}, "parameter 'planner/workspace_size' = 0.0 is outside the allowed range"),
    ("planner", {"layers": [4, 3, 1]}, "parameter 'planner/layers' = (4, 3, 1) must decrease strictly"),
    ("planner", {"keep": [256]}, "parameter 'planner/keep' = (256,) needs 2 values >= 1"),
    ("analysis", {"inclusion_contrast": 0.5},
     "parameter 'analysis/inclusion_contrast' = 0.5 is outside the allowed range [1.0, 20.0]"),
    ("analysis", {"shadow_level": 0.01}, "parameter 'analysis/shadow_level' = 0.01 is outside the allowed range"),
])
def test_calculation_node_parameters_of_the_wrong_type_or_shape_are_named(section, value, message):
    assert refusal(calculation_config, guide_with(section, value)).startswith(message)


def test_the_failing_node_logs_one_line_and_exits_2(monkeypatch):
    logged = []
    monkeypatch.setattr(rospy, "get_param", lambda name, default=None: guide_with("node", {"results_dir": 20240115}))
    monkeypatch.setattr(rospy, "get_name", lambda: "/calculation_node")
    monkeypatch.setattr(rospy, "logfatal", logged.append)
    with pytest.raises(SystemExit) as exit_:
        read_config(calculation_config)
    assert exit_.value.code == 2
    assert len(logged) == 1 and "\n" not in logged[0]
    assert logged[0].startswith("/calculation_node: parameter 'node/results_dir' = 20240115: a text")
    assert 'type="str"' in logged[0]          # how to pass a numeric name from a launch file


def test_values_roslaunch_and_yaml_give_are_taken_as_meant():
    config = calculation_config(guide_with("node", {"time_offset": 0, "results_dir": "20240115",
                                                    "tf_timeout": "1e-1", "queue_size": 300.0}))
    assert config.node.time_offset == 0.0 and isinstance(config.node.time_offset, float)
    assert config.node.results_dir == "20240115"
    assert config.node.tf_timeout == pytest.approx(0.1)     # roslaunch and YAML 1.1 read 1e-1 as text
    assert config.node.queue_size == 300 and isinstance(config.node.queue_size, int)
    assert config.roi.center == (0.0, 0.0, -0.13) and config.planner.layers == (4, 2, 1)


@pytest.mark.parametrize("values, message", [
    ({"rate": False}, "parameter 's/rate' = False: a number"),
    ({"rate": "0.5"}, "parameter 's/rate' = '0.5': a number"),       # quoted: text, not YAML's misreading
    ({"rate": "nan"}, "parameter 's/rate' = 'nan': a number"),
    ({"count": True}, "parameter 's/count' = True: a whole number"),
    ({"count": "3"}, "parameter 's/count' = '3': a whole number"),
    ({"enabled": 1}, "parameter 's/enabled' = 1: true or false"),
    ({"folder": 1.5e3}, "parameter 's/folder' = 1500.0: a text"),
    ({"point": [1.0, 2.0]}, "parameter 's/point' = [1.0, 2.0]: a list of 3 numbers"),
    ({"point": (1.0, 2.0, None)}, "parameter 's/point' = (1.0, 2.0, None): a list of 3 numbers"),
    ({"layers": [2, 1.5]}, "parameter 's/layers' = [2, 1.5]: a list of whole numbers"),
    ({"boxes": [[0, 1], "b"]}, "parameter 's/boxes' = [[0, 1], 'b']: a list of numbers (or of lists of numbers)"),
    ({"inner": {"gain": [1]}}, "parameter 's/inner/gain' = [1]: a number"),
    ({"inner": 3}, "parameter 's/inner' = 3: a section with keys gain"),
    ({"rate": 1, "speed": 2, "cuont": 3}, "parameters 's/cuont' = 3, 's/speed' = 2: unknown; known: boxes, count"),
])
def test_each_annotation_takes_only_its_own_values(values, message):
    assert refusal(from_mapping, Sample, values, "s").startswith(message)


def test_accepted_values_take_their_fields_types():
    sample = from_mapping(Sample, {"rate": 3, "count": 4.0, "enabled": True, "folder": "0123",
                                   "point": [1, 2, "3e-3"], "layers": [8, 4, 2, 1], "boxes": [[0, 1.5], 2],
                                   "inner": {"gain": 2}}, "s")
    assert sample == Sample(3.0, 4, True, "0123", (1.0, 2.0, 0.003), (8, 4, 2, 1), ((0, 1.5), 2), Inner(2.0))
    assert type(sample.rate) is float and type(sample.count) is int and type(sample.point[0]) is float
    assert from_mapping(Sample, None, "s") == from_mapping(Sample, {}, "s") == Sample()


def test_required_fields_fixed_fields_and_the_root():
    assert refusal(from_mapping, Needs, {"size": 1.0}, "~").startswith("parameter 'name' is missing: a text")
    assert from_mapping(Needs, {"size": 2}, "materials/agar", name="agar") == Needs("agar", 2.0)
    # A fixed field is not a key of the mapping.
    assert refusal(from_mapping, Needs, {"size": 2, "name": "b"}, "materials/agar", name="agar").startswith(
        "parameter 'materials/agar/name' = 'b': unknown; known: size")
    assert refusal(from_mapping, Needs, [1, 2], "").startswith("parameter '(top level)' = [1, 2]: a section")


def test_an_annotation_it_cannot_check_is_a_programming_error():
    @dataclasses.dataclass(frozen=True)
    class Odd:
        when: complex = 0j

    with pytest.raises(TypeError, match="cannot check"):
        from_mapping(Odd, {"when": 1j}, "odd")


# --- the simulator's nodes: simulation_node and operator_node share config/simulation.yaml ------
def node_parameters(simulation_yaml: str, **launch) -> dict:
    """A node's private parameters as guide.launch gives them: the YAML plus its <param>s."""
    return {**yaml.safe_load((CONFIG / simulation_yaml).read_text()), **launch}


@pytest.mark.parametrize("simulation_yaml", ["simulation.yaml", "simulation_evaluation.yaml"])
def test_both_simulator_nodes_take_their_launch_parameters(simulation_yaml):
    simulation = simulation_parameters(node_parameters(simulation_yaml, phantom=str(CONFIG / "phantom_thesis.yaml")))
    operator = simulation_parameters(node_parameters(simulation_yaml, seed=1))
    renderer, operator_config = load_simulation_config(CONFIG / simulation_yaml)
    assert simulation.renderer == operator.renderer == renderer
    assert simulation.operator == operator.operator == operator_config
    assert simulation.publish_rate == 20.0 and operator.seed == 1
    assert operator.start_position == (0.0, 0.0, -0.10) and operator.true_frame == "sim_probe"


@pytest.mark.parametrize("change, message", [
    ({"seed": "1"}, "parameter 'seed' = '1': a whole number"),
    ({"start_position": [0.0, -0.1]}, "parameter 'start_position' = [0.0, -0.1]: a list of 3 numbers"),
    ({"true_frame": 5}, "parameter 'true_frame' = 5: a text"),
    ({"phantom": 20240115}, "parameter 'phantom' = 20240115: a text"),
    ({"publish_rate": 500.0}, "parameter 'publish_rate' = 500.0 is outside the allowed range [0.1, 200.0]"),
    ({"confirm_dealy": 1.0}, "parameter 'confirm_dealy' = 1.0: unknown; known: confirm_delay"),
    ({"renderer": {}}, "parameter 'renderer' = {}: an empty section"),
    ({"operator": {"speed": "fast"}}, "parameter 'operator/speed' = 'fast': a number"),
])
def test_simulator_node_parameters_of_the_wrong_type_are_named(change, message):
    assert refusal(simulation_parameters, node_parameters("simulation.yaml", **change)).startswith(message)


# --- every shipped config still loads ------------------------------------------------------------
def test_the_shipped_configs_load():
    node = calculation_config(GUIDE).node
    assert node.results_dir == "" and node.tf_timeout == 0.3
    probe = ProbeSetup.from_mapping(yaml.safe_load((CONFIG / "probe.yaml").read_text()))
    assert (probe.image.rows, probe.image.columns, probe.image.data_region) == (459, 394, ())
    assert probe.camera_to_probe.translation == (-0.0398, -0.0175, -0.1065)
    phantoms = sorted(CONFIG.glob("phantom_*.yaml")) + sorted((ROOT / "test").rglob("phantom_*.yaml"))
    assert len(phantoms) >= 4
    names = {load_phantom(path).name for path in phantoms}
    assert {"thesis", "ribs", "oblique", "slab"} <= names


def test_a_saved_region_of_interest_loads_as_it_was_configured(tmp_path):
    """Session states and map snapshots keep the RoiConfig as JSON; from_mapping reads it back."""
    roi = from_mapping(RoiConfig, {"center": [0, 0.01, -0.12], "size": [0.05, 0.04, 0.03], "voxel_size": 0.001,
                                   "priority_boxes": [[-0.01, -0.01, -0.13, 0.01, 0.01, -0.11]]}, "roi")
    saved = json.loads(json.dumps(dataclasses.asdict(roi)))
    assert from_mapping(RoiConfig, saved, "roi") == roi
    assert roi.priority_boxes == ((-0.01, -0.01, -0.13, 0.01, 0.01, -0.11),)
    save_map(tmp_path / "map.npz", VoxelMap(roi))
    assert load_map(tmp_path / "map.npz").config == roi
    saved_roi = functools.partial(from_mapping, RoiConfig, section="roi")
    assert refusal(saved_roi, {**saved, "colour": 1}).startswith("parameter 'roi/colour' = 1: unknown")
    assert refusal(saved_roi, {**saved, "center": [0, 0]}).startswith(
        "parameter 'roi/center' = [0, 0]: a list of 3 numbers")


def test_probe_parameters_are_checked_like_the_others():
    assert refusal(ProbeSetup.from_mapping, {"image": {"data_region": [0, 0, 100.5, 100]}}).startswith(
        "parameter 'probe/image/data_region' = [0, 0, 100.5, 100]: a list of whole numbers")
    assert ProbeSetup.from_mapping({"image": {"data_region": [0, 0, 100.0, 100]}}).image.data_region == \
        (0, 0, 100, 100)
    assert refusal(ProbeSetup.from_mapping, {"image": {"rows": "459"}}).startswith(
        "parameter 'probe/image/rows' = '459': a whole number")
    assert refusal(ProbeSetup.from_mapping, {"camera_to_probe": {"rpy": [0.0, 0.0]}}).startswith(
        "parameter 'probe/camera_to_probe/rpy' = [0.0, 0.0]: a list of 3 numbers")
    assert refusal(ProbeSetup.from_mapping, {"imgae": {}}).startswith("parameter 'probe/imgae' = {}: unknown")
    assert refusal(ProbeSetup.from_mapping, {"image": {"rows": 4}}).startswith(
        "parameter 'probe/image/rows' = 4 is outside the allowed range [8, 8192]")
