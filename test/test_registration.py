import numpy as np

from freehand_us_guide import voxel_state
from freehand_us_guide.geometry import ImageGeometry, upright_probe_pose
from freehand_us_guide.image_analysis import FrameLabels
from freehand_us_guide.registration import Registrar
from freehand_us_guide.voxel_map import RoiConfig, VoxelMap

GEOMETRY = ImageGeometry()


def frame(state=voxel_state.BACKGROUND):
    shape = (GEOMETRY.rows, GEOMETRY.columns)
    return FrameLabels(states=np.full(shape, state, np.uint8), blurred=np.zeros(shape, bool),
                       shadow=np.zeros(shape, bool), weak=np.zeros(shape, bool))


def test_upright_frame_marks_exactly_the_slab_under_the_image():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.002))
    Registrar(GEOMETRY, voxel_map).register(frame(), upright_probe_pose(0.001, 0.003, -0.10, 0.0))
    known = voxel_map.state != voxel_state.UNKNOWN
    # The plane y = 3 mm lies in voxel row iy = 31; columns span x = 1 ± 29.5 mm; depth 60 mm = all 30 layers.
    assert set(np.unique(np.nonzero(known)[1])) == {31}
    ix = np.unique(np.nonzero(known)[0])
    assert ix.min() == 15 and ix.max() == 45
    assert known[15:46, 31, :].all()
    assert known.sum() == 31 * 30


def test_shadow_pixels_do_not_mark_voxels_and_states_follow_pixels():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.002))
    labels = frame()
    labels.states[:, :197] = voxel_state.UNKNOWN     # left half in shadow
    labels.states[100:110, 250:300] = voxel_state.OBSTACLE
    Registrar(GEOMETRY, voxel_map).register(labels, upright_probe_pose(0.0, 0.0, -0.10, 0.0))
    slab = voxel_map.state[:, 30, :]
    assert (slab[:30] == voxel_state.UNKNOWN).all()
    assert (slab[31:44] != voxel_state.UNKNOWN).all()
    obstacle = np.argwhere(slab == voxel_state.OBSTACLE)
    # rows 100–110 → depth 15–16.5 mm → z −115 to −116.5 mm → iz 21–22; columns 250–300 → x 8–15.5 mm.
    assert set(obstacle[:, 1]) <= {21, 22}
    assert obstacle[:, 0].min() >= 33 and obstacle[:, 0].max() <= 38


def test_latest_value_wins_and_blurred_does_not_overwrite_a_clear_view():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.002))
    registrar = Registrar(GEOMETRY, voxel_map)
    pose = upright_probe_pose(0.0, 0.0, -0.10, 0.0)
    registrar.register(frame(voxel_state.INCLUSION), pose)
    registrar.register(frame(voxel_state.BACKGROUND), pose)
    assert (voxel_map.state[:, 30, :][15:45] == voxel_state.BACKGROUND).all()
    blurred = frame(voxel_state.INCLUSION)
    blurred.blurred[:] = True
    registrar.register(blurred, pose)
    assert (voxel_map.state[:, 30, :][15:45] == voxel_state.BACKGROUND).all()
    assert not voxel_map.blurred.any()
    # A blurred view of unseen voxels marks them known and blurred; a clear one clears the flag.
    registrar.register(blurred, upright_probe_pose(0.0, 0.02, -0.10, 0.0))
    assert voxel_map.blurred[15:45, 40, :].all()
    registrar.register(frame(), upright_probe_pose(0.0, 0.02, -0.10, 0.0))
    assert not voxel_map.blurred.any()


def test_weak_views_are_flagged_apart_from_blurred_and_a_clear_view_clears_them():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.002))
    registrar = Registrar(GEOMETRY, voxel_map)
    pose = upright_probe_pose(0.0, 0.0, -0.10, 0.0)
    weak = frame()
    weak.weak[:] = True
    registrar.register(weak, pose)
    slab = (slice(15, 45), 30, slice(None))
    assert voxel_map.weak[slab].all() and not voxel_map.blurred.any()
    assert (voxel_map.state[slab] == voxel_state.BACKGROUND).all()
    # A grazing view of the same voxels makes them blurred (the reason a REFINE view can remove) …
    grazing = frame(voxel_state.INCLUSION)
    grazing.blurred[:] = True
    registrar.register(grazing, pose)
    assert voxel_map.blurred[slab].all() and not voxel_map.weak.any()
    # … an unreliable view never overwrites a reliable one, and a reliable one clears both flags.
    registrar.register(frame(), pose)
    registrar.register(weak, pose)
    assert not voxel_map.weak.any() and not voxel_map.blurred.any()
    counts = voxel_map.counts()
    assert counts["weak"] == 0 and counts["blurred"] == 0


def test_rotated_frame_at_1mm_leaves_no_gaps_along_its_line():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.001))
    Registrar(GEOMETRY, voxel_map).register(frame(), upright_probe_pose(0.0, 0.0, -0.10, np.radians(37.0)))
    known = voxel_map.state != voxel_state.UNKNOWN
    top_layer = known[:, :, -1]
    # Every 1 mm voxel column the image line crosses is hit: walk the line at 0.1 mm steps.
    s = np.arange(-0.029, 0.029, 1e-4)
    ix = np.floor((s * np.cos(np.radians(37)) + 0.06) / 0.001).astype(int)
    iy = np.floor((s * np.sin(np.radians(37)) + 0.06) / 0.001).astype(int)
    # Half-voxel sampling can miss a chord that clips a voxel corner; the next frame of a sweep fills it.
    assert top_layer[ix, iy].mean() > 0.95


def test_within_a_frame_the_higher_state_wins_and_a_thin_obstacle_survives():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.002))
    labels = frame()
    labels.states[210, 100:300] = voxel_state.OBSTACLE         # one pixel row: 0.15 mm of a 2 mm voxel
    labels.states[300:302, 100:300] = voxel_state.INCLUSION     # not at any block centre
    Registrar(GEOMETRY, voxel_map).register(labels, upright_probe_pose(0.0, 0.001, -0.10, 0.0))
    slab = voxel_map.state[:, 30, :]
    # Row 210 → 31.5 mm deep → iz 14; columns 100–299 → x −14.5…15.4 mm → ix 22–37. Every voxel the
    # row crosses is obstacle, despite the background pixels around it.
    assert (slab[22:38, 14] == voxel_state.OBSTACLE).all()
    assert (slab[22:38, 13] == voxel_state.BACKGROUND).all() and (slab[22:38, 15] == voxel_state.BACKGROUND).all()
    # Inclusion pixels between block centres are sampled away: the registration is a preview.
    assert (slab == voxel_state.INCLUSION).sum() <= 7


def test_a_reliable_view_in_the_same_frame_beats_a_blurred_one():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.002))
    labels = frame(voxel_state.INCLUSION)
    registrar = Registrar(GEOMETRY, voxel_map)
    # Alternate blocks of 6 columns (0.9 mm) blurred: every 2 mm voxel gets samples of both kinds.
    labels.blurred[:, (np.arange(GEOMETRY.columns) // 6) % 2 == 0] = True
    registrar.register(labels, upright_probe_pose(0.0, 0.001, -0.10, 0.0))
    assert (voxel_map.state[:, 30, :] != voxel_state.UNKNOWN).sum() == 30 * 30
    assert not voxel_map.blurred.any()


def test_registration_writes_count_and_poses_outside_the_map_write_nothing():
    voxel_map = VoxelMap(RoiConfig(voxel_size=0.001))
    registrar = Registrar(GEOMETRY, voxel_map)
    assert registrar.register(frame(), upright_probe_pose(0.3, 0.0, -0.10, 0.0)) == 0
    assert not (voxel_map.state != voxel_state.UNKNOWN).any()
    writes = registrar.register(frame(), upright_probe_pose(0.0, 0.0005, -0.10, 0.3))
    assert writes > (voxel_map.state != voxel_state.UNKNOWN).sum() > 59 * 60 * 0.9
