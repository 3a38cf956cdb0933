"""Evaluation metrics on hand-made phantoms and maps (no ROS)."""
import math

import numpy as np
import pytest

from freehand_us_guide import voxel_state
from freehand_us_guide.evaluation import metrics, report
from freehand_us_guide.geometry import ImageGeometry, make_pose, rot_x, rot_z, upright_probe_pose
from freehand_us_guide.planner import PlannerConfig
from freehand_us_guide.simulation.bmode import visible_mask
from freehand_us_guide.simulation.phantom import Phantom
from freehand_us_guide.voxel_map import RoiConfig, VoxelMap

# A small linear probe: 20 mm wide, 25 mm deep.
GEOMETRY = ImageGeometry(rows=100, columns=81, spacing_u=2.5e-4, spacing_v=2.5e-4)
ROI = RoiConfig(center=(0.0, 0.0, -0.01), size=(0.04, 0.04, 0.02), voxel_size=0.002)
MATERIALS = {"gel": {}, "bone": {"attenuation": 20.0, "state": "obstacle"}, "air": {"attenuation": 50.0}}


def plate_spec(half_x: float, half_y: float, top: float, bottom: float) -> dict:
    """A horizontal obstacle plate with faces on the 0.25 mm region grid (so the grid the
    reachable set looks obstacles up on and the analytic shapes agree exactly)."""
    return {"name": "plate", "surface_z": 0.0, "bounds": {"min": [-0.05, -0.05, -0.04], "max": [0.05, 0.05, 0.0]},
            "medium": "gel", "above": "air", "materials": MATERIALS,
            "shapes": [{"name": "plate", "type": "box", "material": "bone",
                        "center": [0.0, 0.0, (top + bottom) / 2], "size": [2 * half_x, 2 * half_y, top - bottom]}]}


def poses(tilts=(0.0,), size=0.04) -> metrics.AdmissiblePoses:
    return metrics.AdmissiblePoses((0.0, 0.0), size, tuple(np.arange(0.0, math.pi - 1e-9, math.radians(30))), tilts)


def test_admissible_poses_are_the_planner_candidates():
    admissible = metrics.AdmissiblePoses.from_planner(PlannerConfig())
    assert len(admissible.yaws) == 30 and admissible.yaws[1] == pytest.approx(math.radians(6))
    assert len(admissible.tilts) == 25
    assert max(admissible.tilts) == pytest.approx(math.radians(60)) and min(admissible.tilts) == pytest.approx(
        math.radians(-60))


def test_upright_poses_cannot_see_under_a_plate_tilted_ones_see_under_its_edge():
    phantom = Phantom.from_dict(plate_spec(0.008, 0.008, -0.004, -0.006))
    voxel_map = VoxelMap(ROI)
    upright = metrics.reachable_voxels(phantom, voxel_map, GEOMETRY, poses())
    tilted = metrics.reachable_voxels(phantom, voxel_map, GEOMETRY, poses(tuple(np.radians([-60, -30, 0, 30, 60]))))
    states = phantom.voxel_states(voxel_map)
    under = metrics.under_obstacles(states)
    # 16 × 16 mm plate over 2 mm voxels: 8 × 8 columns, 2 mm thick (one layer) at depth 4..6 mm.
    assert (states == voxel_state.OBSTACLE).sum() == 64
    assert under.sum() == 64 * 7                     # the 7 layers below depth 6 mm
    assert not (upright & under).any()               # straight down, the plate hides all of it
    assert upright[~under].all()                     # and nothing else is hidden
    assert upright.sum() == voxel_map.size - under.sum()
    assert tilted.sum() > upright.sum() and (tilted | upright).sum() == tilted.sum()
    # Right under the plate's centre, 2 mm down, tan 60° · 2 mm < 8 mm: still hidden.
    centre = voxel_map.index_of(np.array([[0.001, 0.001, -0.007]]))[0][0]
    assert not tilted.ravel()[centre]
    # Under its edge, deep down, a 60° view passes beside the plate.
    edge = voxel_map.index_of(np.array([[0.007, 0.001, -0.017]]))[0][0]
    assert under.ravel()[edge] and tilted.ravel()[edge]


def test_reachable_holds_what_every_admissible_pose_sees():
    phantom = Phantom.from_dict(plate_spec(0.006, 0.01, -0.005, -0.00775))
    voxel_map = VoxelMap(ROI)
    admissible = poses(tuple(np.radians([-45, -15, 0, 15, 45])))
    reachable = metrics.reachable_voxels(phantom, voxel_map, GEOMETRY, admissible)
    rng = np.random.default_rng(3)
    seen = np.zeros(voxel_map.shape, dtype=bool)
    for _ in range(150):
        x, y = rng.uniform(-0.02, 0.02, 2)
        yaw, tilt = rng.choice(admissible.yaws), rng.choice(admissible.tilts)
        pose = make_pose(rot_z(yaw) @ rot_x(tilt), [x, y, 0.0])
        seen |= visible_mask(phantom, voxel_map, pose, GEOMETRY)
    assert seen.sum() > 0.8 * voxel_map.size
    assert not (seen & ~reachable).any()
    # A face centre outside the workspace is not admissible: what only it sees is not reachable.
    wide = VoxelMap(RoiConfig(center=(0.0, 0.0, -0.01), size=(0.08, 0.08, 0.02), voxel_size=0.002))
    narrow = metrics.reachable_voxels(phantom, wide, GEOMETRY, poses(size=0.02))
    far = visible_mask(phantom, wide, upright_probe_pose(0.035, 0.035, 0.0, 0.0), GEOMETRY)
    assert far.sum() > 50 and not (far & narrow).any()


def test_under_obstacles_is_the_column_below_an_obstacle():
    states = np.full((3, 3, 6), voxel_state.BACKGROUND, dtype=np.uint8)
    states[1, 1, 4] = voxel_state.OBSTACLE
    states[0, 2, 0] = voxel_state.OBSTACLE           # at the bottom: nothing under it
    states[1, 1, 1] = voxel_state.INCLUSION
    under = metrics.under_obstacles(states)
    expected = np.zeros_like(under)
    expected[1, 1, :4] = True
    np.testing.assert_array_equal(under, expected)


def truth_of(shape, reachable=None, under=None) -> metrics.GroundTruth:
    states = np.full(shape, voxel_state.BACKGROUND, dtype=np.uint8)
    return metrics.GroundTruth(states, np.ones(shape, bool) if reachable is None else reachable,
                               np.zeros(shape, bool) if under is None else under)


def small_map() -> VoxelMap:
    return VoxelMap(RoiConfig(center=(0.0, 0.0, 0.0), size=(0.01, 0.01, 0.004), voxel_size=0.002))


def test_map_metrics_counts_known_voxels_inside_each_region():
    voxel_map = small_map()                          # 5 × 5 × 2 = 50 voxels
    reachable = np.ones(voxel_map.shape, bool)
    reachable[0] = False                             # 10 unreachable
    under = np.zeros(voxel_map.shape, bool)
    under[4] = True                                  # 10 under an obstacle
    voxel_map.state[1:4] = voxel_state.BACKGROUND    # 30 known, all reachable
    voxel_map.state[4, :, 0] = voxel_state.INCLUSION  # 5 known under the obstacle
    voxel_map.state[0, 0, 0] = voxel_state.OBSTACLE  # 1 known outside the reachable set
    voxel_map.blurred[2, 2, :] = True
    result = metrics.map_metrics(voxel_map, truth_of(voxel_map.shape, reachable, under))
    assert result["coverage"] == pytest.approx(36 / 50)
    assert result["coverage_reachable"] == pytest.approx(35 / 40)
    assert result["coverage_under_obstacles"] == pytest.approx(5 / 10)
    assert result["coverage_under_obstacles_reachable"] == pytest.approx(5 / 10)
    assert result["known_unreachable"] == 1 and result["known_unreachable_obstacle"] == 0
    assert result["blurred"] == 2
    # Truth is all background: no inclusion or obstacle label is right, none is there to find.
    assert result["inclusion_precision"] == 0.0 and result["inclusion_recall"] is None
    assert result["obstacle_precision"] == 0.0 and result["obstacle_recall"] is None


def test_label_precision_and_recall_against_true_states():
    voxel_map = small_map()
    truth = truth_of(voxel_map.shape)
    truth.states[0, :, :] = voxel_state.OBSTACLE      # 10 true obstacle voxels
    voxel_map.state[0, :2, :] = voxel_state.OBSTACLE  # 4 found
    voxel_map.state[1, 0, :] = voxel_state.OBSTACLE   # 2 false
    result = metrics.map_metrics(voxel_map, truth)
    assert result["obstacle_precision"] == pytest.approx(4 / 6) and result["obstacle_recall"] == pytest.approx(0.4)
    assert result["inclusion_precision"] is None


def test_map_metrics_without_obstacles_has_no_under_obstacle_coverage():
    voxel_map = small_map()
    result = metrics.map_metrics(voxel_map, truth_of(voxel_map.shape))
    assert result["coverage_under_obstacles"] is None and result["coverage_reachable"] == 0.0
    with pytest.raises(ValueError, match="shape"):
        metrics.map_metrics(voxel_map, truth_of((2, 2, 2)))


def pose_at(x, y, z=0.0):
    return upright_probe_pose(x, y, z, 0.0)


def test_probe_travel_follows_waypoints_and_transits():
    paths = [np.array([pose_at(0.01, 0.0), pose_at(0.03, 0.0)]), np.array([pose_at(0.03, 0.04)]),
             np.array([pose_at(0.03, 0.04), pose_at(0.03, 0.04, -0.002)])]
    assert metrics.probe_travel(paths, np.zeros(3)) == pytest.approx(0.01 + 0.02 + 0.04 + 0.002)
    assert metrics.probe_travel([], np.zeros(3)) == 0.0


def test_value_after_keeps_the_last_value_of_a_finished_session():
    assert metrics.value_after([0.5, 0.7, 0.8], 2) == 0.7
    assert metrics.value_after([0.5, 0.7, 0.8], 10) == 0.8
    with pytest.raises(ValueError):
        metrics.value_after([0.5], 0)


def test_session_metrics_curve_and_counts():
    truth = truth_of(small_map().shape)
    snapshots = []
    for known in (10, 30, 45):
        voxel_map = small_map()
        voxel_map.state.reshape(-1)[:known] = voxel_state.BACKGROUND
        snapshots.append(voxel_map)
    summary = {"duration": 120.0, "paths": [
        {"kind": "INITIAL", "completed_at": 40.0, "completed_by": "tracking", "planning_time": 0.0},
        {"kind": "FAN", "completed_at": 80.0, "completed_by": "operator", "planning_time": 0.5},
        {"kind": "LINEAR", "completed_at": 120.0, "completed_by": "tracking", "planning_time": 0.25}],
        "dropped_inputs": {"no_tf": 2, "queue_full": 1}, "before_refine": None}
    paths = [np.array([pose_at(0.0, 0.0), pose_at(0.0, 0.01)])] * 3
    result = metrics.session_metrics(summary, snapshots, truth, paths, np.zeros(3))
    assert result["curve_coverage_reachable"] == pytest.approx([0.2, 0.6, 0.9])
    assert result["coverage_reachable"] == pytest.approx(0.9)
    assert result["actions"] == 3 and result["actions_by_kind"] == {"FAN": 1, "INITIAL": 1, "LINEAR": 1}
    assert result["completed_by_operator"] == 1
    assert result["planning_time"] == pytest.approx(0.75) and result["planning_time_max"] == 0.5
    assert result["probe_travel"] == pytest.approx(0.01 + 2 * (0.01 + 0.01))
    assert result["dropped_inputs"] == 3 and result["session_time"] == 120.0
    untimed = metrics.session_metrics(summary, snapshots, truth, None, np.zeros(3))
    assert untimed["probe_travel"] is None and untimed["curve_operator_time"] is None
    assert untimed["actions_to_90"] == 3 and untimed["operator_time_to_90"] is None
    # Each path: 0.5 s reaction and 10 mm at 8 mm/s; the first starts at the start pose, the later
    # ones 10 mm back at 16 mm/s (0.625 s).
    assert result["curve_operator_time"] == pytest.approx([1.75, 4.125, 6.5])
    assert result["operator_time"] == pytest.approx(6.5) and result["operator_time_to_90"] == pytest.approx(6.5)
    assert result["actions_to_95"] is None and result["curve_kind"] == ["INITIAL", "FAN", "LINEAR"]
    assert result["curve_gain_rate"] == [None, None, None]      # records without expected_duration
    with pytest.raises(ValueError, match="snapshot"):
        metrics.session_metrics(summary, [], truth, None, np.zeros(3))
    with pytest.raises(ValueError, match="3 completed paths but 2 map snapshots"):
        metrics.session_metrics(summary, snapshots[:2], truth, None, np.zeros(3))


def test_operator_time_counts_only_completed_paths_at_the_products_speed():
    truth = truth_of(small_map().shape)                        # 50 voxels
    snapshots = [small_map(), small_map()]
    summary = {"paths": [
        {"kind": "INITIAL", "completed_at": 10.0, "expected_gain": 50.0, "expected_duration": 5.0},
        {"kind": "FAN", "completed_at": None, "expected_gain": 20.0, "expected_duration": 2.0},   # not done
        {"kind": "FAN", "completed_at": 30.0, "expected_gain": 10.0, "expected_duration": 4.0}]}
    fan = np.array([pose_at(0.016, 0.0), upright_probe_pose(0.016, 0.0, 0.0, 0.0, 0.35)])
    paths = [np.array([pose_at(0.008, 0.0), pose_at(0.016, 0.0)]), np.array([pose_at(0.1, 0.1)]), fan]
    result = metrics.session_metrics(summary, snapshots, truth, paths, np.zeros(3))
    # Initial: 0.5 s reaction + 8 mm transit at 16 mm/s + 8 mm at 8 mm/s = 2.0 s; the fan from where the
    # initial scan ended: 0.5 s + 0.35 rad at 0.35 rad/s = 1.5 s. The skipped path costs nothing.
    assert result["curve_operator_time"] == pytest.approx([2.0, 3.5])
    assert result["curve_gain_rate"] == pytest.approx([50 / 50 / 5.0, 10 / 50 / 4.0])
    slow = metrics.session_metrics(summary, snapshots, truth, paths, np.zeros(3),
                                   metrics.OperatorTimeConfig(speed=0.004))
    assert slow["curve_operator_time"] == pytest.approx([3.0, 4.5])


def test_path_operator_times_chain_from_the_start_pose():
    start = upright_probe_pose(0.0, 0.0, 0.0, 0.0)
    paths = [np.array([pose_at(0.0, 0.016), pose_at(0.0, 0.032)]), np.array([pose_at(0.0, 0.032)])]
    times = metrics.path_operator_times(paths, start)
    assert times == pytest.approx([0.5 + 1.0 + 2.0, 0.5])     # the second path starts where the first ended
    assert metrics.path_operator_times(paths, np.zeros(3)) == pytest.approx(times)
    assert metrics.path_operator_times([], start) == []


def test_level_crossings_first_action_at_or_above_each_level():
    coverage = [0.5, 0.91, 0.949, 0.95, 0.99]
    crossings = metrics.level_crossings(coverage, [10.0, 20.0, 30.0, 40.0, 50.0])
    assert crossings == {"actions_to_90": 2, "operator_time_to_90": 20.0, "actions_to_95": 4,
                         "operator_time_to_95": 40.0, "actions_to_98": 5, "operator_time_to_98": 50.0}
    short = metrics.level_crossings(coverage[:3], None)
    assert short["actions_to_90"] == 2 and short["operator_time_to_90"] is None
    assert short["actions_to_95"] is None and short["operator_time_to_95"] is None


def test_value_at_time_steps_after_each_completed_action():
    curve, times = [0.5, 0.8, 0.9], [30.0, 70.0, 200.0]
    assert [metrics.value_at_time(curve, times, t) for t in (20.0, 60.0, 70.0, 199.0, 300.0)] == \
        [0.0, 0.5, 0.8, 0.8, 0.9]


def test_gain_rate_as_the_session_computes_it():
    assert metrics.gain_rate(100.0, 10.0, 1000) == pytest.approx(0.01)
    assert metrics.gain_rate(1.0, 0.0, 1000) == pytest.approx(1.0)        # durations floored at 1 ms


def replay_metrics() -> dict:
    return {"curve_kind": ["INITIAL", "FAN", "LINEAR", "FAN", "REFINE"],
            "curve_gain_rate": [0.0, 0.003, 0.001, 0.002, None],
            "curve_coverage_reachable": [0.6, 0.8, 0.9, 0.95, 0.96],
            "curve_operator_time": [50.0, 60.0, 80.0, 90.0, 95.0]}


def test_stop_replay_stops_before_the_first_guided_path_below_the_rate():
    m = replay_metrics()
    stop = metrics.stop_replay(m, 0.0015)                 # the LINEAR path (0.001/s) is not suggested
    assert stop["stopped"] and stop["actions"] == 2
    assert stop["coverage_reachable"] == 0.8 and stop["operator_time"] == 60.0
    assert stop["coverage_lost"] == pytest.approx(0.95 - 0.8) and stop["operator_time_saved"] == pytest.approx(30.0)
    never = metrics.stop_replay(m, 0.0)                   # the initial scan's rate 0 is not judged
    assert not never["stopped"] and never["actions"] == 4 and never["coverage_lost"] == 0.0
    assert metrics.stop_replay(m, 0.01)["actions"] == 1
    assert metrics.stop_replay(m, 0.0025)["actions"] == 2    # the first FAN (0.003/s) passes
    assert metrics.stop_replay(m, 0.003)["actions"] == 2     # at the threshold it passes too, as in the session
    untimed = metrics.stop_replay({**m, "curve_operator_time": None}, 0.0015)
    assert untimed["operator_time"] is None and untimed["actions"] == 2


def test_ground_truth_is_cached_per_phantom_and_voxel_size(tmp_path):
    spec = plate_spec(0.008, 0.008, -0.004, -0.006)
    admissible = poses()
    first = metrics.ground_truth(spec, ROI, GEOMETRY, admissible, tmp_path)
    files = list(tmp_path.glob("*.npz"))
    assert len(files) == 1 and files[0].name.startswith("plate-2mm-")
    again = metrics.ground_truth(spec, ROI, GEOMETRY, admissible, tmp_path)
    for name in ("states", "reachable", "under_obstacle"):
        np.testing.assert_array_equal(getattr(first, name), getattr(again, name))
    coarse = RoiConfig(center=ROI.center, size=ROI.size, voxel_size=0.005)
    metrics.ground_truth(spec, coarse, GEOMETRY, admissible, tmp_path)
    metrics.ground_truth(plate_spec(0.006, 0.008, -0.004, -0.006), ROI, GEOMETRY, admissible, tmp_path)
    assert len(list(tmp_path.glob("*.npz"))) == 3
    assert first.counts()["under_obstacle"] == 64 * 7


def run_record(strategy, seed, under_curve, status="ok"):
    metrics_ = None
    if status == "ok":
        metrics_ = {"coverage_reachable": 0.9, "coverage_under_obstacles": under_curve[-1], "blurred": 3,
                    "actions": len(under_curve), "probe_travel": 1.0, "session_time": 100.0, "planning_time": 1.0,
                    "curve_coverage_reachable": [0.9] * len(under_curve),
                    "curve_coverage_under_obstacles": under_curve, "ground_truth": {"reachable": 1000}}
    return {"key": f"thesis-{strategy}-2mm-seed{seed}", "phantom": "thesis", "strategy": strategy,
            "voxel_size": 0.002, "seed": seed, "status": status, "reason": None if status == "ok" else "timeout",
            "metrics": metrics_, "previous_failures": []}


def test_report_compares_after_the_same_number_of_actions(tmp_path):
    records = [run_record("guided", 1, [0.2, 0.5, 0.6]), run_record("raster", 1, [0.2, 0.3, 0.4, 0.7, 0.8]),
               run_record("guided", 2, [0.2, 0.25]), run_record("raster", 2, [0.2, 0.3, 0.4]),
               run_record("raster", 3, [], status="failed")]
    pairs = report.matched_pairs(records)
    assert [(p["seed"], p["actions"], p["guided"], p["raster"]) for p in pairs] == [(1, 3, 0.6, 0.4),
                                                                                    (2, 2, 0.25, 0.3)]
    text = report.under_obstacle_goal(records)
    assert "| +20.0 | yes |" in text and "| -5.0 | no |" in text
    assert "short of 99 % by" in report.coverage_goal(records)
    markdown = tmp_path / "evaluation.md"
    markdown.write_text(f"# Method\n\n{report.BEGIN}\nold\n{report.END}\n\n## Shortfalls\n")
    report.write_report(records, markdown, tmp_path / "evaluation", into_markers=True)
    text = markdown.read_text()
    assert text.startswith("# Method") and text.rstrip().endswith("## Shortfalls") and "old" not in text
    assert "| thesis | 2 | raster | 2/3 |" in text and "timeout" in text
    assert (tmp_path / "evaluation" / "coverage_thesis_2mm.png").stat().st_size > 0


def test_map_quality_table_marks_each_goal_per_phantom():
    records = [run_record("guided", seed, [0.5]) for seed in (1, 2, 3)] + [run_record("raster", 1, [0.5])]
    for record, (inclusion, obstacle) in zip(records, ((0.90, 0.70), (0.86, 0.85), (0.80, 0.90))):
        record["metrics"].update(inclusion_precision=inclusion, inclusion_recall=0.9,
                                 obstacle_precision=obstacle, obstacle_recall=None)
    table = report.map_quality_table(records)
    rows = [line for line in table.splitlines() if line.startswith("| thesis")]
    assert rows == ["| thesis | 2 | 3/3 | 0.86 (0.80–0.90) ✓ | 0.90 (0.90–0.90) ✓ | 0.85 (0.70–0.90) ✓ | — |"]
    records[1]["metrics"]["obstacle_precision"] = 0.5
    assert "0.70 (0.50–0.90) (goal 0.8)" in report.map_quality_table(records)
