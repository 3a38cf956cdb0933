import numpy as np
import pytest

from freehand_us_guide import voxel_state
from freehand_us_guide.geometry import ImageGeometry
from freehand_us_guide.planner import Planner
from freehand_us_guide.scan_path import PathKind
from freehand_us_guide.session import GuideSession, Phase, SessionConfig
from freehand_us_guide.strategies import STRATEGIES, Raster, RandomPoses, make_strategy
from freehand_us_guide.voxel_map import RoiConfig, VoxelMap

GEOMETRY = ImageGeometry()


def test_raster_sweeps_cross_the_workspace_both_ways_then_stop():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.005))
    raster = Raster(Planner(GEOMETRY), lanes=5)
    paths = []
    while (path := raster.next_path(voxel_map, len(paths), None)) is not None:
        paths.append(path)
    assert len(paths) == 10 and all(p.kind == PathKind.LINEAR for p in paths)
    spans = [np.ptp(p.poses[:, :2, 3], axis=0) for p in paths]
    assert all(s[1] == pytest.approx(0.1) and s[0] == 0 for s in spans[:5])
    assert all(s[0] == pytest.approx(0.1) and s[1] == 0 for s in spans[5:])
    lanes_x = sorted(p.poses[0, 0, 3] for p in paths[:5])
    np.testing.assert_allclose(np.diff(lanes_x), 0.02)
    directions = [np.sign(p.poses[-1, 1, 3] - p.poses[0, 1, 3]) for p in paths[:5]]
    assert directions == [1, -1, 1, -1, 1]                    # back and forth, no empty return transits


def test_random_is_reproducible_under_a_seed():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.005))

    def first(seed):
        return RandomPoses(Planner(GEOMETRY), seed=seed, max_paths=3).next_path(voxel_map, 0, None).anchor

    np.testing.assert_allclose(first(4), first(4))
    assert not np.allclose(first(4), first(5))


def test_baselines_skip_the_blurred_phase_and_unknown_names_are_refused():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.005))
    session = GuideSession(voxel_map, Planner(GEOMETRY), SessionConfig(strategy="initial_only"))
    session.start()
    assert session.complete_current("operator") is None and session.phase == Phase.DONE
    with pytest.raises(ValueError, match="session/strategy"):
        SessionConfig(strategy="expert").validate()
    for name in STRATEGIES:
        make_strategy(name, Planner(GEOMETRY))


def test_single_resolution_finds_a_pose_at_least_as_good():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.005))
    voxel_map.state[:] = voxel_state.BACKGROUND
    voxel_map.state[4:8, 10:14, :] = voxel_state.UNKNOWN
    planner = Planner(GEOMETRY)
    multi = make_strategy("guided", planner).next_path(voxel_map, 1, None)
    single = make_strategy("single_resolution", planner).next_path(voxel_map, 1, None)
    assert single.expected_gain >= 0.95 * multi.expected_gain > 0
