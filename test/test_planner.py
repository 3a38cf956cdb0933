import math
import pathlib

import numpy as np
import pytest

from freehand_us_guide import voxel_state
from freehand_us_guide.geometry import ImageGeometry, upright_probe_pose
from freehand_us_guide.planner import Planner, PlannerConfig, describe, tilt_angle
from freehand_us_guide.scan_path import PathKind
from freehand_us_guide.voxel_map import RoiConfig, VoxelMap

GEOMETRY = ImageGeometry()


def known_map(voxel_size=0.002):
    voxel_map = VoxelMap(RoiConfig(voxel_size=voxel_size))
    voxel_map.state[:] = voxel_state.BACKGROUND
    return voxel_map


def test_column_scores_follow_eq_3_1():
    voxel_map = known_map(0.005)
    planner = Planner(GEOMETRY)
    voxel_map.state[3, 4, :] = voxel_state.UNKNOWN                     # 12 unknown voxels: +12
    voxel_map.state[5, 5, 6:] = voxel_state.UNKNOWN                    # 6 unknown above an obstacle …
    voxel_map.state[5, 5, 5] = voxel_state.OBSTACLE                    # … then −100 and stop
    voxel_map.state[5, 5, :5] = voxel_state.UNKNOWN                    # hidden: not counted
    fine = planner.layers(voxel_map)[-1]
    assert fine.gain[3, 4] == pytest.approx(12.0)
    assert fine.gain[5, 5] == pytest.approx(6.0 - 100.0)
    assert fine.gain[0, 0] == 0.0


def test_priority_voxels_score_higher():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.005, priority_boxes=((0.0, 0.0, -0.16, 0.06, 0.06, -0.10),)))
    planner = Planner(GEOMETRY)
    fine = planner.layers(voxel_map)[-1]
    assert fine.gain[20, 20] == pytest.approx(2.0 * 12)
    assert fine.gain[2, 2] == pytest.approx(12)


def test_search_finds_the_unknown_slab():
    voxel_map = known_map()
    # An unknown slab along y at x ≈ 30 mm: the best image plane lies along it (yaw 90°).
    voxel_map.state[44:46, 10:50, :] = voxel_state.UNKNOWN
    planner = Planner(GEOMETRY)
    best = planner.best_candidate(voxel_map)
    assert best.x == pytest.approx(0.030, abs=0.003)
    assert abs(best.y) <= 0.0125                          # the 59 mm image fits inside the 80 mm slab
    assert abs(math.degrees(best.yaw) - 90.0) <= 6.0
    exhaustive = planner.best_candidate(voxel_map, multi_resolution=False)
    assert best.score >= 0.95 * exhaustive.score


def test_column_through_obstacle_scores_negative_and_search_avoids_it():
    voxel_map = known_map()
    voxel_map.state[:, :, :] = voxel_state.UNKNOWN
    voxel_map.state[:, 25:35, 25] = voxel_state.OBSTACLE   # a bar along x at y ≈ 0, 10 mm deep
    planner = Planner(GEOMETRY)
    fine = planner.layers(voxel_map)[-1]
    assert (fine.gain[:, 25:35] < 0).all()
    best = planner.best_candidate(voxel_map)
    assert abs(best.y) > 0.01                              # not on the bar


def test_continuity_prefers_the_nearer_of_two_equal_regions():
    voxel_map = known_map()
    voxel_map.state[10:12, 20:40, :] = voxel_state.UNKNOWN    # x ≈ −38 mm
    voxel_map.state[48:50, 20:40, :] = voxel_state.UNKNOWN    # x ≈ +38 mm
    planner = Planner(GEOMETRY)
    assert planner.best_candidate(voxel_map, previous=np.array([0.04, 0.0])).x > 0
    assert planner.best_candidate(voxel_map, previous=np.array([-0.04, 0.0])).x < 0


def slab_map():
    """Known tissue; a plate 32 mm wide (y) 19 mm deep across the map, unknown voxels right under it."""
    voxel_map = known_map()
    voxel_map.state[:, 22:38, 20] = voxel_state.OBSTACLE
    voxel_map.state[:, 26:34, 5:20] = voxel_state.UNKNOWN
    under = np.zeros(voxel_map.shape, dtype=bool)
    under[:, 26:34, 5:20] = True
    return voxel_map, under


def test_fan_beats_linear_where_only_tilted_beams_reach():
    # Upright candidates only: straight beams stop at the plate, a fan grown beside it passes.
    voxel_map, _ = slab_map()
    planner = Planner(GEOMETRY, PlannerConfig(tilted=False))
    path = planner.next_path(voxel_map, path_id=1)
    assert path is not None and path.kind == PathKind.FAN
    tilts = [abs(tilt_angle(p)) for p in path.poses]
    assert max(tilts) > math.radians(20)
    linear_poses, linear_gain = planner.sweep(voxel_map, planner.best_candidate(voxel_map), PathKind.LINEAR)
    assert path.expected_gain > linear_gain


def test_a_tilted_candidate_looks_under_the_plate_that_upright_beams_cannot_pass():
    voxel_map, under = slab_map()
    upright = Planner(GEOMETRY, PlannerConfig(tilted=False)).best_candidate(voxel_map)
    planner = Planner(GEOMETRY)
    best = planner.best_candidate(voxel_map)
    assert upright.score == 0.0                                   # nothing an upright image can reach
    assert abs(math.degrees(best.tilt)) >= 20.0 and best.score > 400.0
    seen = [under.reshape(-1)[planner.visible_indices(voxel_map, planner.surface_pose(
        c.x, c.y, c.yaw, voxel_map, c.tilt))].sum() for c in (upright, best)]
    assert seen[0] == 0 and seen[1] > 400                         # of the 7 200 under the plate
    # beside the plate (|y| > 16 mm), leaning towards it
    assert abs(best.y) > 0.016 and np.sign(best.y) == np.sign(best.tilt) * -np.sign(math.cos(best.yaw))
    path = planner.next_path(voxel_map, path_id=1)
    assert path.expected_gain > 1000.0 and abs(tilt_angle(path.anchor) - best.tilt) < 1e-9


def test_tilted_linear_sweep_keeps_the_tilt_and_a_fan_tilts_on_from_it():
    from freehand_us_guide.planner import Candidate
    voxel_map, _ = slab_map()
    planner = Planner(GEOMETRY)
    anchor = Candidate(0.0, 0.03, math.radians(24.0), 0.0, math.radians(-40.0))
    poses, gain = planner.sweep(voxel_map, anchor, PathKind.LINEAR)
    np.testing.assert_allclose([tilt_angle(p) for p in poses], math.radians(-40.0), atol=1e-9)
    np.testing.assert_allclose(poses[:, :3, :3], np.broadcast_to(poses[0, :3, :3], poses[:, :3, :3].shape))  # one yaw
    steps = np.diff(poses[:, :2, 3], axis=0)
    np.testing.assert_allclose(np.hypot(*steps.T), voxel_map.voxel_size)     # a voxel per step, along the elevation
    assert abs(steps @ poses[0, :2, 0]).max() < 1e-12 and gain > 0.0
    fan, _ = planner.sweep(voxel_map, anchor, PathKind.FAN)
    tilts = np.degrees([tilt_angle(p) for p in fan])
    np.testing.assert_allclose(np.diff(tilts), 5.0, atol=1e-9)
    assert -60.0 - 1e-9 <= tilts.min() and tilts.max() <= 60.0 + 1e-9
    np.testing.assert_allclose((tilts + 40.0) % 5.0, 0.0, atol=1e-9)


def test_sweep_counts_each_voxel_once_and_trims_empty_ends():
    voxel_map = known_map()
    voxel_map.state[28:32, 29:31, :] = voxel_state.UNKNOWN    # 4 × 2 × 30 = 240 voxels
    planner = Planner(GEOMETRY)
    best = planner.best_candidate(voxel_map)
    poses, gain = planner.sweep(voxel_map, best, PathKind.LINEAR)
    assert gain == pytest.approx(240.0)
    assert len(poses) < 2 * planner.config.sweep_steps + 1


def test_no_path_when_nothing_is_left():
    assert Planner(GEOMETRY).next_path(known_map(), path_id=3) is None


def test_initial_scan_covers_the_roi_width():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.002))
    path = Planner(GEOMETRY).initial_scan(voxel_map)
    lanes = np.abs(path.poses[:, 0, 0]) > 0.5                 # yaw 0: images along x, sweeps along y
    xs = np.unique(np.round(path.poses[lanes, 0, 3], 4))
    assert len(xs) == 3
    assert xs.min() - GEOMETRY.width / 2 <= -0.06 + 0.005 and xs.max() + GEOMETRY.width / 2 >= 0.06 - 0.005
    assert np.allclose(path.poses[:, 2, 3], voxel_map.top_z)


def test_initial_scan_reaches_the_region_ends_beyond_the_workspace():
    """The 120 mm RoI's ends along y lie 10 mm beyond the 100 mm workspace the lanes sweep: one
    crosswise sweep at each end images along y out past the region's edge, from inside the
    workspace, over the workspace's x range."""
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.002))
    planner = Planner(GEOMETRY)
    path = planner.initial_scan(voxel_map)
    cross = np.abs(path.poses[:, 1, 0]) > 0.5                 # yaw 90°: images along y
    ys = np.unique(np.round(path.poses[cross, 1, 3], 4))
    assert len(ys) == 2 and np.abs(ys).max() <= planner.config.workspace_size / 2
    assert ys.min() - GEOMETRY.width / 2 <= -0.06 and ys.max() + GEOMETRY.width / 2 >= 0.06
    assert np.ptp(path.poses[cross, 0, 3]) >= planner.config.workspace_size - voxel_map.voxel_size
    steps = np.linalg.norm(np.diff(path.poses[:, :2, 3], axis=0), axis=1)
    assert steps.max() < 0.06                 # from sweep to sweep a short move, never across the workspace
    # A region inside the workspace's sweep range needs no crosswise sweeps.
    small = VoxelMap(RoiConfig(size=(0.12, 0.09, 0.06), voxel_size=0.002))
    assert (np.abs(planner.initial_scan(small).poses[:, 0, 0]) > 0.5).all()


def test_config_validation_names_the_parameter():
    with pytest.raises(ValueError, match="layers"):
        PlannerConfig(layers=(1, 2)).validate()
    with pytest.raises(ValueError, match="fan_step"):
        PlannerConfig(fan_step=1.0).validate()


def random_map(seed, voxel_size=0.004):
    """Known tissue with unknown patches and obstacle blobs, as an initial scan leaves it."""
    rng = np.random.default_rng(seed)
    voxel_map = known_map(voxel_size)
    nx, ny, nz = voxel_map.shape
    for _ in range(6):
        x, y = rng.integers(0, nx, 2)
        w, h = rng.integers(2, 10, 2)
        voxel_map.state[x:x + w, y:y + h, : rng.integers(1, nz)] = voxel_state.UNKNOWN
    for _ in range(3):
        x, y, z = rng.integers(0, nx), rng.integers(0, ny), rng.integers(nz // 2, nz)
        voxel_map.state[x:x + 3, y:y + rng.integers(3, 15), z] = voxel_state.OBSTACLE
        voxel_map.state[x:x + 3, y:y + 3, :z] = voxel_state.UNKNOWN          # its shadow
    return voxel_map


@pytest.mark.parametrize("seed", range(6))
def test_multi_resolution_search_is_as_good_as_the_exhaustive_one(seed):
    voxel_map = random_map(seed)
    planner = Planner(GEOMETRY, PlannerConfig(tilted=False))
    previous = np.random.default_rng(seed).uniform(-0.05, 0.05, 2)
    best = planner.best_candidate(voxel_map, previous)
    exhaustive = planner.best_candidate(voxel_map, previous, multi_resolution=False)
    assert best.score >= 0.95 * exhaustive.score
    assert best.score == pytest.approx(exhaustive.score)      # the bounds make it exact here


@pytest.mark.parametrize("seed,voxel_size", [(s, 0.004) for s in range(8)] + [(s, 0.002) for s in range(2)])
def test_tilted_coarse_to_fine_search_matches_the_exhaustive_one(seed, voxel_size):
    voxel_map = random_map(seed, voxel_size)
    planner = Planner(GEOMETRY)
    previous = np.random.default_rng(seed).uniform(-0.05, 0.05, 2)
    best = planner.best_candidate(voxel_map, previous)
    exhaustive = planner.best_candidate(voxel_map, previous, multi_resolution=False)
    upright = Planner(GEOMETRY, PlannerConfig(tilted=False)).best_candidate(voxel_map, previous)
    assert exhaustive.tilt != 0.0 and exhaustive.score > upright.score     # tilting pays on these maps
    assert exhaustive.score >= best.score >= 0.99 * exhaustive.score


@pytest.mark.parametrize("decision", [1, 3])
def test_tilted_search_keeps_the_views_past_the_rods_rim(decision):
    """Maps of `bench planner` at 1 mm (thesis phantom, initial scan, then its guided decisions 1
    and 3) whose exhaustive best looks past the rod's rim; a 2 mm grid in the search kept 0.913
    and 0.551 of it (docs/planner.md, Tilted search)."""
    data = np.load(pathlib.Path(__file__).parent / "data" / "bench_maps_1mm.npz")
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.001))
    voxel_map.state[:] = data[f"state_{decision}"]
    voxel_map.priority[:] = data[f"priority_{decision}"]
    previous = data[f"probe_xy_{decision}"]
    planner = Planner(GEOMETRY)
    best = planner.candidates(voxel_map, previous)[1]
    exhaustive = planner.candidates(voxel_map, previous, multi_resolution=False)[1]
    assert exhaustive.tilt != 0.0
    assert exhaustive.score >= best.score >= 0.99 * exhaustive.score


def test_a_coarse_score_bounds_every_candidate_of_its_cell():
    voxel_map = random_map(11)
    planner = Planner(GEOMETRY)
    coarse, fine = planner.layers(voxel_map)[0], planner.layers(voxel_map)[-1]
    lines = planner.image_lines(voxel_map.voxel_size)
    rng = np.random.default_rng(0)
    i, j, k = rng.integers(0, 27, 200), rng.integers(0, 27, 200), rng.integers(0, len(planner.yaws), 200)
    bound = coarse.line_sums(i, j, k, lines)
    for di in range(coarse.factor):
        for dj in range(coarse.factor):
            assert (fine.line_sums(i + di, j + dj, k, lines) <= bound + 1e-9).all()


def test_candidates_lie_on_column_centres_inside_the_workspace():
    voxel_map = random_map(2, voxel_size=0.002)
    best = Planner(GEOMETRY).best_candidate(voxel_map)
    assert abs(best.x) <= 0.05 and abs(best.y) <= 0.05
    assert ((best.x + 0.06) / 0.002) % 1.0 == pytest.approx(0.5)
    assert ((best.y + 0.06) / 0.002) % 1.0 == pytest.approx(0.5)


def test_search_prefers_the_priority_region():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.002, priority_boxes=((-0.05, -0.05, -0.16, -0.03, 0.05, -0.10),)))
    voxel_map.state[:] = voxel_state.BACKGROUND
    voxel_map.state[10:12, 20:40, :] = voxel_state.UNKNOWN    # x ≈ −38 mm, inside the priority box
    voxel_map.state[48:50, 20:40, :] = voxel_state.UNKNOWN    # x ≈ +38 mm, the same amount
    planner = Planner(GEOMETRY)
    best = planner.best_candidate(voxel_map, previous=np.array([0.03, 0.0]))   # nearer the plain one
    assert best.x < -0.03
    assert best.score == pytest.approx(2.0 * 20 * 30 - 200.0 * np.hypot(best.x - 0.03, best.y), rel=0.05)


def test_linear_sweep_gains_from_columns_match_marching_the_map():
    voxel_map = random_map(4, voxel_size=0.002)
    planner = Planner(GEOMETRY)
    yaw = math.radians(36.0)
    steps = np.arange(-15, 16)[:, None] * 0.002 * np.array([-math.sin(yaw), math.cos(yaw)])
    xy = np.array([0.011, -0.007]) + steps
    poses = np.array([planner.surface_pose(x, y, yaw, voxel_map) for x, y in xy])
    from freehand_us_guide.planner import _MapView
    from_columns = planner._linear_step_gains(_MapView(planner, voxel_map), xy, yaw, 15)
    marched = planner.step_gains(voxel_map, poses, 15)
    np.testing.assert_allclose(from_columns, marched)
    assert marched.sum() > 100


def reference_visible(planner, voxel_map, pose):
    """The planner's earlier numpy implementation: sample the image plane at half a voxel."""
    from freehand_us_guide.scoring import blocked_after_obstacle
    half = 0.5 * voxel_map.voxel_size
    count = int(GEOMETRY.width / 2 // half)
    offsets = np.arange(-count, count + 1) * half
    depths = np.arange(0.0, GEOMETRY.depth, half)
    points = pose[:3, 3] + offsets[:, None, None] * pose[:3, 0] - depths[None, :, None] * pose[:3, 2]
    flat, inside = voxel_map.index_of(points)
    obstacle = inside & (voxel_map.state.reshape(-1)[flat] == voxel_state.OBSTACLE)
    return np.unique(flat[inside & ~blocked_after_obstacle(obstacle)])


@pytest.mark.parametrize("tilt", [0.0, 25.0, -50.0])
def test_the_visible_indices_stop_after_the_first_obstacle(tilt):
    voxel_map = random_map(5, voxel_size=0.002)
    voxel_map.state[25:35, 20:40, 20] = voxel_state.OBSTACLE
    planner = Planner(GEOMETRY)
    pose = planner.surface_pose(0.0, 0.0, math.radians(30.0), voxel_map, math.radians(tilt))
    visible = planner.visible_indices(voxel_map, pose)
    np.testing.assert_array_equal(visible, reference_visible(planner, voxel_map, pose))
    if tilt == 0.0:
        ijk = np.stack(np.unravel_index(visible, voxel_map.shape), axis=1)
        under = (ijk[:, 0] >= 25) & (ijk[:, 0] < 35) & (ijk[:, 1] >= 20) & (ijk[:, 1] < 40)
        assert under.any() and ijk[under, 2].min() == 20      # the plate is seen, nothing below it


def test_fan_sweep_is_trimmed_to_the_tilts_that_add_voxels():
    from freehand_us_guide.planner import Candidate
    voxel_map = known_map()
    # Unknown voxels 20–28 mm to one side of the contact line, 30–50 mm deep: only a fan tilted
    # 25°–40° that way reaches them.
    voxel_map.state[20:40, 40:44, 5:15] = voxel_state.UNKNOWN
    planner = Planner(GEOMETRY)
    poses, gain = planner.sweep(voxel_map, Candidate(0.0, 0.0, 0.0, 0.0), PathKind.FAN)
    tilts = np.degrees([tilt_angle(p) for p in poses])
    # From the anchor to the last useful tilt; the other side and the steps beyond are trimmed.
    np.testing.assert_allclose(tilts, np.arange(0.0, 41.0, 5.0), atol=1e-9)
    full = np.array([planner.surface_pose(0.0, 0.0, 0.0, voxel_map, math.radians(t)) for t in range(-60, 61, 5)])
    step_gains = planner.step_gains(voxel_map, full, 12)
    assert gain == step_gains.sum() and step_gains[:17].sum() == 0 and (step_gains[17:21] > 0).all()
    assert 0.5 * 800 < gain < 800                    # 5° apart, the planes pass between some voxels


def test_initial_scan_images_lie_on_voxel_row_centres():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.001))
    path = Planner(GEOMETRY).initial_scan(voxel_map)
    lanes = np.abs(path.poses[:, 0, 0]) > 0.5
    rows = (path.poses[lanes, 1, 3] + 0.06) / 0.001
    np.testing.assert_allclose(rows % 1.0, 0.5, atol=1e-6)
    assert len(np.unique(np.floor(rows))) == 100          # every row of the 100 mm workspace, once per lane
    columns = (path.poses[~lanes, 0, 3] + 0.06) / 0.001   # the crosswise sweeps: one image per column
    np.testing.assert_allclose(columns % 1.0, 0.5, atol=1e-6)
    assert len(columns) == 2 * len(np.unique(np.floor(columns))) == 200


def test_flat_skin_defaults_to_the_top_of_the_map():
    voxel_map = known_map()
    planner = Planner(GEOMETRY)
    assert planner.surface_pose(0.01, 0.02, 0.0, voxel_map)[2, 3] == pytest.approx(voxel_map.top_z)
    assert Planner(GEOMETRY, skin_height=-0.105).surface_pose(0.0, 0.0, 0.0, voxel_map)[2, 3] == pytest.approx(-0.105)


def sloped_skin():
    """Skin falling from −100 mm at x = −60 mm to −112 mm at x = +60 mm."""
    from freehand_us_guide.planner import Surface
    x = np.linspace(-0.06, 0.06, 13)
    heights = np.repeat((-0.100 - 0.1 * (x + 0.06))[:, None], 13, axis=1)
    return Surface(heights, origin=(-0.06, -0.06), spacing=0.01)


def test_height_map_skin_places_candidates_on_it_and_air_is_no_target():
    surface = sloped_skin()
    assert float(surface.height(0.0, 0.03)) == pytest.approx(-0.106)
    assert float(surface.height(0.5, 0.0)) == pytest.approx(-0.112)          # the edge holds beyond the grid
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.002))                      # all unknown
    planner = Planner(GEOMETRY, surface=surface)
    above = surface.above(voxel_map)
    assert above[0].sum() == 0 and above[-1].sum() == voxel_map.shape[1] * 6     # 0 mm, 11.8 mm of air
    weights = planner.voxel_weights(voxel_map)
    assert weights[above].sum() == 0.0 and (weights[~above] == 1.0).all()
    fine = planner.layers(voxel_map)[-1]
    assert fine.gain[0, 0] == 30 and fine.gain[-1, 0] == 24
    path = planner.next_path(voxel_map, 1)
    for pose in path.poses:
        x, y = pose[:2, 3]
        assert pose[2, 3] == pytest.approx(float(surface.height(x, y)))


def test_a_linear_sweep_on_a_curved_skin_expects_what_its_images_show():
    """On a curved skin an upright pose stands along the normal and images only where its face
    touches. Scored by the vertical columns, a 2-pose sweep at the corner of a neck session's
    workspace expected 16-18 voxels that its images could not show, and made up 28 of the
    session's last 30 paths (never counted as tried: the attempts count the images' voxels)."""
    from freehand_us_guide.planner import Candidate, Surface
    x = np.linspace(-0.06, 0.06, 25)
    heights = np.repeat((-0.14 + np.sqrt(0.04 ** 2 - np.clip(x, -0.039, 0.039) ** 2))[:, None], 25, axis=1)
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.005))                      # all unknown
    planner = Planner(GEOMETRY, PlannerConfig(workspace_size=0.05), surface=Surface(heights, (-0.06, -0.06), 0.005))
    weights = planner.voxel_weights(voxel_map).reshape(-1)                 # 1 in tissue, 0 in the air
    for anchor in (Candidate(0.02, 0.0, 0.0, 0.0), Candidate(0.025, -0.02, math.pi / 2, 0.0)):
        poses, gain = planner.sweep(voxel_map, anchor, PathKind.LINEAR)
        assert gain == weights[planner.visible_indices(voxel_map, poses)].sum() > 0


def test_voxels_above_the_skin_do_not_attract_the_planner():
    surface = sloped_skin()
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.002))
    voxel_map.state[~surface.above(voxel_map)] = voxel_state.BACKGROUND    # all tissue known, air not
    assert Planner(GEOMETRY, surface=surface).next_path(voxel_map, 1) is None
    assert Planner(GEOMETRY).next_path(voxel_map, 1) is not None          # a flat skin would call it tissue


def test_layer_factors_must_nest():
    with pytest.raises(ValueError, match="layers"):
        PlannerConfig(layers=(3, 2, 1), keep=(8, 8)).validate()
    PlannerConfig(layers=(6, 3, 1), keep=(8, 8)).validate()


def test_the_visible_indices_of_a_path_are_the_union_of_its_poses():
    voxel_map = random_map(7, voxel_size=0.002)
    planner = Planner(GEOMETRY)
    poses = np.array([planner.surface_pose(0.004 * s, 0.0, 0.3, voxel_map, math.radians(10 * s)) for s in range(-3, 4)])
    union = np.unique(np.concatenate([planner.visible_indices(voxel_map, p) for p in poses]))
    np.testing.assert_array_equal(planner.visible_indices(voxel_map, poses), union)


def test_a_one_pose_linear_path_says_hold_still():
    """The planner cuts sweeps to the poses that gain; one pose left is no sweep to the operator."""
    tilted = upright_probe_pose(0.0, 0.0, -0.1, 0.0, np.radians(-5.0))
    assert describe(PathKind.LINEAR, np.array([tilted])) == "hold the probe still, tilted -5° about the contact line"
    assert describe(PathKind.LINEAR, np.array([upright_probe_pose(0.0, 0.0, -0.1, 0.0)])) == "hold the probe still"
    two = np.array([upright_probe_pose(0.0, y, -0.1, 0.0) for y in (0.0, -0.03)])
    assert describe(PathKind.LINEAR, two) == "linear sweep: 30 mm along −y"
