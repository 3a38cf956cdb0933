import numpy as np
import pytest

from freehand_us_guide import voxel_state
from freehand_us_guide.geometry import ImageGeometry, make_pose, rot_x, rot_z
from freehand_us_guide.image_analysis import FrameLabels
from freehand_us_guide.operator_time import path_duration
from freehand_us_guide.planner import Planner
from freehand_us_guide.registration import Registrar
from freehand_us_guide.scan_path import CompletionConfig, PathKind, PathProgress, ScanPath
from freehand_us_guide.session import GuideSession, Phase, SessionConfig
from freehand_us_guide.voxel_map import RoiConfig, VoxelMap

GEOMETRY = ImageGeometry()


def noisy(pose, rng, position_sigma, angle_sigma, drift):
    rotation = rot_z(rng.normal(0, angle_sigma)) @ rot_x(rng.normal(0, angle_sigma))
    return make_pose(pose[:3, :3] @ rotation, pose[:3, 3] + rng.normal(0, position_sigma, 3) + drift)


def test_path_completes_under_noise_and_drift_but_not_when_half_done():
    planner = Planner(GEOMETRY)
    path = planner.initial_scan(VoxelMap(RoiConfig(voxel_size=0.002)))
    rng = np.random.default_rng(0)
    progress = PathProgress(path, CompletionConfig())
    for i, pose in enumerate(path.poses[: len(path.poses) // 2]):
        progress.update(noisy(pose, rng, 0.001, np.radians(2), drift=np.array([0.003, 0, 0]) * i / len(path.poses)))
    assert not progress.complete
    for i, pose in enumerate(path.poses[len(path.poses) // 2:]):
        progress.update(noisy(pose, rng, 0.001, np.radians(2), drift=np.array([0.003, 0.0, 0.0])))
    assert progress.complete and progress.fraction > 0.95


def test_skipping_the_end_of_a_path_is_not_complete():
    poses = [make_pose(np.eye(3), [x, 0, -0.1]) for x in np.linspace(-0.03, 0.03, 31)]
    path = ScanPath(id=1, kind=PathKind.LINEAR, poses=poses, anchor=poses[15])
    progress = PathProgress(path)
    for pose in poses[:-6]:
        progress.update(pose)
    assert progress.fraction > 0.8 and not progress.complete
    # Orientation matters too: the right place at 30° off is not a reached waypoint.
    progress.update(make_pose(rot_z(np.radians(30)), poses[-1][:3, 3]))
    assert not progress.complete


def test_session_runs_initial_guided_and_ends():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.005))
    session = GuideSession(voxel_map, Planner(GEOMETRY), SessionConfig(target_coverage=0.99))
    registrar = Registrar(GEOMETRY, voxel_map)
    shape = (GEOMETRY.rows, GEOMETRY.columns)
    clear = FrameLabels(np.full(shape, voxel_state.BACKGROUND, np.uint8), np.zeros(shape, bool), np.zeros(shape, bool),
                        np.zeros(shape, bool))
    path = session.start()
    assert path.kind == PathKind.INITIAL and session.phase == Phase.INITIAL
    kinds = []
    for _ in range(30):
        complete = False
        for pose in path.poses:
            registrar.register(clear, pose)
            complete = session.observe_pose(pose) or complete
        assert complete
        path = session.complete_current("tracking")
        if path is None:
            break
        kinds.append(path.kind)
        assert session.phase == Phase.GUIDING
        assert session.last_planning_time > 0
    assert session.phase == Phase.BLURRED
    # It ended for a reason: the threshold, or no sweep left that gains min_gain voxels.
    assert voxel_map.coverage() >= 0.99 or Planner(GEOMETRY).next_path(voxel_map, 99) is None
    assert len(kinds) >= 1
    session.start_refine([], [])
    assert session.phase == Phase.DONE
    assert all(r.completed_by == "tracking" for r in session.records)
    coverages = [r.coverage_at_end for r in session.records]
    assert coverages == sorted(coverages)


def test_refine_paths_are_queued_and_done_after():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.005))
    session = GuideSession(voxel_map, Planner(GEOMETRY))
    session.phase = Phase.BLURRED
    poses = [make_pose(np.eye(3), [0.0, 0.0, -0.1]), make_pose(np.eye(3), [0.02, 0.0, -0.1])]
    first = session.start_refine(poses, [5.0, 3.0])
    assert first.kind == PathKind.REFINE and len(first.poses) == 3
    second = session.complete_current("operator")
    assert second.kind == PathKind.REFINE
    assert session.complete_current("operator") is None and session.phase == Phase.DONE


def test_the_blurred_phase_asks_about_sampled_targets_and_keeps_views_along_the_normal():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.005))
    voxel_map.state[10:14, 10:14, 5] = voxel_state.INCLUSION
    voxel_map.blurred[10:14, 10:14, 5] = True                      # 16 blurred voxels
    voxel_map.weak[0, 0, 0] = True
    session = GuideSession(voxel_map, Planner(GEOMETRY), SessionConfig(max_refine_paths=2))
    session.phase = Phase.BLURRED
    chosen = session.refine_queries(max_queries=5)
    assert chosen.shape == (5, 3)
    assert session.before_refine == {"blurred": 16, "weak": 1} and session.refine_targets.sum() == 16
    assert session.refine_queries(max_queries=100).shape == (16, 3)
    up = np.tile([0.0, 0.0, 1.0], (5, 1))
    skin = chosen + [0.0, 0.0, 0.03]                               # straight above: along the normal
    skin[:2] = chosen[:2] + [0.03, 0.0, 0.0]                       # beside: 90° off the normal
    poses = np.array([make_pose(np.eye(3), p) for p in skin])
    valid = np.array([True, True, True, True, False])
    path = session.refine_from_estimates(chosen, valid, up, skin, poses)
    assert path.kind == PathKind.REFINE
    # Voxels 2 and 3 (one group: their poses lie within 1 cm) are what remains after the filters.
    assert np.allclose(path.anchor[:3, 3], skin[2]) or np.allclose(path.anchor[:3, 3], skin[3])
    assert path.expected_gain == 2.0 and session.refine_queue == []
    aimed_at = voxel_map.index_of(chosen[2:4])[0]                  # the voxels the one path serves
    assert np.flatnonzero(session.refine_aimed).tolist() == sorted(aimed_at.tolist())
    none_valid = GuideSession(voxel_map, Planner(GEOMETRY))
    none_valid.phase = Phase.BLURRED
    assert none_valid.refine_from_estimates(chosen, np.zeros(5, bool), up, skin, poses) is None
    assert none_valid.phase == Phase.DONE


def test_a_refine_pose_at_the_tilt_limit_rocks_only_back_from_it():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.005))
    planner = Planner(GEOMETRY)
    session = GuideSession(voxel_map, planner)
    session.phase = Phase.BLURRED
    limit = planner.config.max_tilt
    path = session.start_refine([make_pose(rot_z(0.4) @ rot_x(limit), [0.0, 0.0, -0.1])], [5.0])
    tilts = [np.arccos(np.clip(p[2, 2], -1.0, 1.0)) for p in path.poses]
    assert len(path.poses) == 2
    assert max(tilts) == pytest.approx(limit) and min(tilts) == pytest.approx(limit - session.config.refine_tilt)


def test_session_config_is_validated():
    with pytest.raises(ValueError, match="target_coverage"):
        SessionConfig(target_coverage=1.5).validate()


def test_a_probe_resting_at_the_end_of_a_short_fan_does_not_complete_it():
    from freehand_us_guide.geometry import upright_probe_pose
    poses = [upright_probe_pose(0.0, 0.0, -0.1, 0.0, np.radians(t)) for t in (-10, -5, 0)]
    progress = PathProgress(ScanPath(id=1, kind=PathKind.FAN, poses=poses, anchor=poses[-1]))
    for _ in range(10):
        progress.update(poses[-1])
    assert not progress.complete and progress.fraction == pytest.approx(1 / 3)
    for pose in poses:
        progress.update(pose)
    assert progress.complete


def test_voxels_a_path_failed_to_reveal_stop_attracting_the_planner():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.005))
    voxel_map.state[:] = voxel_state.BACKGROUND
    voxel_map.state[10:14, 10:14, 2:6] = voxel_state.UNKNOWN   # hidden for real: images never reveal it
    session = GuideSession(voxel_map, Planner(GEOMETRY), SessionConfig(target_coverage=1.0, max_attempts=2))
    path = session.start()
    anchors = []
    for _ in range(4):
        for pose in path.poses:
            session.observe_pose(pose)
        path = session.complete_current("tracking")
        if path is None:
            break
        anchors.append(path.anchor[:3, 3])
    # The initial scan and one guided path predicted it visible; then it is given up and guidance ends.
    assert len(anchors) == 1
    assert session.phase == Phase.BLURRED
    assert session.given_up.sum() == 4 * 4 * 4
    assert voxel_map.coverage() < 1.0     # coverage still counts them as unknown


@pytest.mark.parametrize("kind", [PathKind.LINEAR, PathKind.FAN])
@pytest.mark.parametrize("seed", [1, 4])
def test_a_simulated_operator_completes_paths_despite_hand_noise_and_tracker_drift(kind, seed):
    from freehand_us_guide.planner import Candidate
    from freehand_us_guide.simulation.operator import OperatorConfig, SimulatedOperator
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.002))
    planner = Planner(GEOMETRY)
    voxel_map.state[:] = voxel_state.UNKNOWN
    poses, _ = planner.sweep(voxel_map, Candidate(0.01, -0.02, np.radians(30), 0.0), kind)
    path = ScanPath(id=1, kind=kind, poses=poses, anchor=poses[len(poses) // 2])
    # Three times the default drift: a few millimetres and degrees off by the end of the path.
    config = OperatorConfig(tracker_drift_position=6e-4, tracker_drift_angle=3e-3)
    operator = SimulatedOperator(config, seed, planner.surface_pose(0.0, 0.0, 0.0, voxel_map))
    operator.follow(path, 0.0)
    progress = PathProgress(path)
    times = np.arange(0.0, 60.0, 1.0 / 30.0)
    end = next(t for t in times if operator.finished(t))
    fractions = []
    for t in times[times <= end + 1.0]:
        progress.update(operator.tracked_pose(t))
        fractions.append((t, progress.complete, progress.fraction))
    halfway = next(f for f in fractions if f[0] >= 0.5 * (config.reaction_lag + end))
    assert not halfway[1] and halfway[2] < 0.8
    assert progress.complete


def test_the_last_waypoint_counts_only_within_a_few_waypoints_of_the_probe():
    """A 40 mm sweep at 1 mm steps: 5 mm before its end the probe is within position_tolerance
    of the end, but the sweep is not done (counted from there, its last 5 mm went unimaged)."""
    poses = [make_pose(np.eye(3), [x, 0, -0.1]) for x in np.linspace(-0.02, 0.02, 41)]
    progress = PathProgress(ScanPath(id=1, kind=PathKind.LINEAR, poses=poses, anchor=poses[20]))
    for pose in poses[:-5]:
        progress.update(pose)
    assert progress.fraction > 0.8 and not progress.reached[-1] and not progress.complete
    progress.update(poses[-4])                         # 3 waypoints (PathProgress.bridge) from the end
    assert progress.reached[-1] and progress.complete


def test_drift_along_the_path_does_not_hide_its_first_waypoint():
    poses = [make_pose(np.eye(3), [x, 0, -0.1]) for x in np.linspace(-0.03, 0.03, 31)]
    progress = PathProgress(ScanPath(id=1, kind=PathKind.LINEAR, poses=poses, anchor=poses[15]))
    for pose in poses:                          # the tracker reports every pose 3 mm further along
        progress.update(make_pose(np.eye(3), pose[:3, 3] + [0.003, 0.0, 0.0]))
    assert progress.reached[0] and progress.complete


def _clear_labels() -> FrameLabels:
    shape = (GEOMETRY.rows, GEOMETRY.columns)
    return FrameLabels(np.full(shape, voxel_state.BACKGROUND, np.uint8), np.zeros(shape, bool), np.zeros(shape, bool),
                       np.zeros(shape, bool))


def _run_initial(session: GuideSession, registrar: Registrar) -> ScanPath | None:
    path = session.start()
    for pose in path.poses:
        registrar.register(_clear_labels(), pose)
        session.observe_pose(pose)
    return session.complete_current("tracking")


def test_every_suggestion_carries_its_expected_operator_time_from_the_probe():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.005))
    planner = Planner(GEOMETRY)
    session = GuideSession(voxel_map, planner)
    path = _run_initial(session, Registrar(GEOMETRY, voxel_map))
    assert path is not None and session.remaining_coverage > 0.0
    assert path.expected_duration == pytest.approx(path_duration(path.poses, session.probe_pose,
                                                                 planner.operator_time))
    assert session.records[-1].expected_duration == path.expected_duration
    # The sweep starts at the end nearer the probe.
    first, last = (np.linalg.norm(p[:3, 3] - session.probe_pose[:3, 3]) for p in (path.poses[0], path.poses[-1]))
    assert first <= last + 1e-9


def test_target_coverage_of_the_achievable_voxels_ends_guidance():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.005))
    session = GuideSession(voxel_map, Planner(GEOMETRY), SessionConfig(target_coverage=0.5))
    # The initial scan leaves a part unknown; half of the achievable voxels known stops at once.
    assert _run_initial(session, Registrar(GEOMETRY, voxel_map)) is None
    assert session.coverage_of_achievable() >= 0.5
    assert session.phase == Phase.BLURRED and "target_coverage" in session.stop_reason


def test_min_gain_rate_ends_guidance_and_baselines_ignore_it():
    for strategy, expect_stop in (("guided", True), ("raster", False)):
        voxel_map = VoxelMap(RoiConfig(voxel_size=0.005))
        session = GuideSession(voxel_map, Planner(GEOMETRY), SessionConfig(strategy=strategy, min_gain_rate=1.0))
        path = _run_initial(session, Registrar(GEOMETRY, voxel_map))
        assert (path is None) == expect_stop
        assert ("min_gain_rate" in session.stop_reason) == expect_stop


def test_achievable_excludes_what_known_obstacles_hide():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.005))
    session = GuideSession(voxel_map, Planner(GEOMETRY))
    session.update_achievable()
    open_field = session.achievable.sum()
    assert open_field == voxel_map.size                   # nothing known: every voxel could be seen
    # A known plate over the whole RoI 5 mm under the skin: nothing below it is achievable.
    voxel_map.state[:, :, -2] = voxel_state.OBSTACLE
    session.update_achievable()
    assert not session.achievable[:, :, :-2].any()
    assert session.remaining_coverage == pytest.approx(session.achievable.sum() / voxel_map.size)
    # What becomes known after the plan leaves the remaining share at once.
    before = session.remaining_coverage
    voxel_map.state[:, :, -1] = voxel_state.BACKGROUND
    shown = voxel_map.shape[0] * voxel_map.shape[1] / voxel_map.size
    assert session.remaining_coverage == pytest.approx(before - shown)
