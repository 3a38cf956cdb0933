"""Curved skin phantoms: the skin in the YAML, air above it, coupling only where an element
touches it, the simulated operator's probe on it along its normal."""
import pathlib

import numpy as np
import pytest

from freehand_us_guide.geometry import rot_x, rot_z, upright_probe_pose
from freehand_us_guide.planner import normal_frames
from freehand_us_guide.scan_path import PathKind, ScanPath
from freehand_us_guide.simulation import BModeSimulator, OperatorConfig, SimulatedOperator, visible_mask
from freehand_us_guide.simulation.phantom import GEL_THICKNESS, Phantom, load_phantom
from freehand_us_guide.voxel_map import RoiConfig, VoxelMap

CONFIG = pathlib.Path(__file__).resolve().parents[1] / "config"
RADIUS, AXIS_Z = 0.04, -0.14


@pytest.fixture(scope="module")
def forearm():
    return load_phantom(CONFIG / "phantom_forearm.yaml")


@pytest.fixture(scope="module")
def forearm_sim(forearm):
    return BModeSimulator(forearm)


def cylinder_height(x):
    return AXIS_Z + np.sqrt(RADIUS ** 2 - np.asarray(x) ** 2)


def on_skin(phantom, x, y, yaw=0.0, tilt=0.0):
    pose = np.eye(4)
    pose[:3, :3] = normal_frames(phantom.skin.normal(x, y)) @ rot_z(yaw) @ rot_x(tilt)
    pose[:3, 3] = [x, y, float(phantom.skin.height(x, y))]
    return pose


def test_cylinder_skin_heights_normals_and_air_above(forearm):
    x = np.linspace(-0.035, 0.035, 15)
    assert np.abs(forearm.skin.height(x, 0.01) - cylinder_height(x)).max() < 1e-6
    expected = np.stack([x, np.zeros_like(x), cylinder_height(x) - AXIS_Z], axis=1) / RADIUS
    angle = np.degrees(np.arccos(np.clip(np.sum(forearm.skin.normal(x, 0.01) * expected, axis=1), -1, 1)))
    assert angle.max() < 0.5
    assert forearm.surface_z == pytest.approx(-0.10, abs=1e-9)
    air, tissue = forearm.material_label("air"), forearm.material_label("tissue")
    points = np.array([[0.03, 0.0, cylinder_height(0.03) + 5e-4], [0.03, 0.0, cylinder_height(0.03) - 5e-4]])
    assert forearm.material_at(points).tolist() == [air, tissue]
    assert forearm.material_at(np.array([0.03, 0.0, -0.105])) == air    # below the top, above the side


def test_region_grid_reaches_the_skin_top_and_air_above_the_gel(forearm):
    volume = forearm.region_volume(5e-4)
    top = volume.origin[2] + volume.data.shape[2] * volume.voxel_size
    assert forearm.surface_z + GEL_THICKNESS <= top < forearm.surface_z + GEL_THICKNESS + 5e-4
    index = np.floor((np.array([0.03, 0.0, cylinder_height(0.03) + GEL_THICKNESS + 1e-3]) - volume.origin)
                     / volume.voxel_size).astype(int)
    assert volume.data[tuple(index)] == forearm.above_region
    index[2] -= 4          # 2 mm lower: in the gel, the tissue below continues
    assert volume.data[tuple(index)] == 0


def test_spec_takes_a_flat_or_a_curved_skin_not_both(forearm):
    spec = {"bounds": {"min": [-0.02, -0.02, -0.14], "max": [0.02, 0.02, -0.10]}, "medium": "agar",
            "materials": {"agar": {}, "air": {"speed_of_sound": 343, "density": 1.2}}}
    with pytest.raises(ValueError, match="give one of them"):
        Phantom.from_dict(spec)
    with pytest.raises(ValueError, match="give one of them"):
        ellipsoid = {"type": "ellipsoid", "center": [0, 0, -0.15], "radii": [0.05, 0.05, 0.05]}
        Phantom.from_dict({**spec, "surface_z": -0.1, "skin": ellipsoid})
    with pytest.raises(ValueError, match="'skin/axis'"):
        Phantom.from_dict({**spec, "skin": {"type": "cylinder", "center": [0, 0, -0.14], "axis": [0, 1, 1],
                                            "radius": 0.04}})
    with pytest.raises(ValueError, match="'skin/type'"):
        Phantom.from_dict({**spec, "skin": {"type": "torus"}})
    heights = [[-0.11, -0.10], [-0.12, -0.11]]
    phantom = Phantom.from_dict({**spec, "skin": {"type": "height_map", "origin": [-0.02, -0.02],
                                                  "spacing": 0.04, "heights": heights}})
    assert phantom.skin.height(0.0, 0.0) == pytest.approx(-0.11)
    assert phantom.surface_z == pytest.approx(-0.10)


def test_elements_couple_only_where_they_touch_the_skin(forearm, forearm_sim):
    # Across the arm (array along x) a 59 mm flat face touches the 40 mm cylinder over
    # 2·sqrt(2·r·gap) = 17.9 mm (gap = 1 mm): the columns beyond stay black.
    image = forearm_sim.render(on_skin(forearm, 0.0, 0.0, yaw=0.0))
    columns = (image.max(axis=0) > 0).sum() * forearm_sim.geometry.spacing_u
    assert columns == pytest.approx(2.0 * np.sqrt(2.0 * RADIUS * 1e-3), abs=1.5e-3)
    # Along the arm the whole face touches it.
    along = forearm_sim.render(on_skin(forearm, 0.01, 0.0, yaw=np.pi / 2))
    assert (along.max(axis=0) > 0).all()
    lifted = on_skin(forearm, 0.01, 0.0, yaw=np.pi / 2)
    lifted[:3, 3] += 2e-3 * forearm.skin.normal(0.01, 0.0)
    assert forearm_sim.render(lifted).max() == 0


def test_the_visible_mask_follows_coupling_and_stays_below_the_skin(forearm):
    voxel_map = VoxelMap(RoiConfig(center=(0.0, 0.0, -0.13), size=(0.12, 0.12, 0.06), voxel_size=0.002))
    across = visible_mask(forearm, voxel_map, on_skin(forearm, 0.0, 0.0, yaw=0.0))
    xs = voxel_map.axis_centers()[0][np.flatnonzero(across.any(axis=(1, 2)))]
    assert xs.min() > -0.016 and xs.max() < 0.016          # the 18 mm that touch, beams converging
    along = visible_mask(forearm, voxel_map, on_skin(forearm, 0.01, 0.0, yaw=np.pi / 2))
    cx, cy, cz = voxel_map.axis_centers()
    ix, iy, iz = np.nonzero(along)
    assert np.all(cz[iz] - 0.001 <= forearm.skin.height(cx[ix], cy[iy]))    # no voxel wholly in the gel
    assert np.ptp(cy[iy]) > 0.05


def test_the_operator_keeps_the_probe_on_the_skin_along_its_normal(forearm):
    config = OperatorConfig(hand_noise_angle=0.0, hand_noise_press=0.0)
    poses = np.array([upright_probe_pose(x, 0.0, -0.10, 0.0, 0.2) for x in np.linspace(-0.02, 0.02, 5)])
    path = ScanPath(id=1, kind=PathKind.LINEAR, poses=poses, anchor=poses[0])
    operator = SimulatedOperator(config, seed=2, start_pose=poses[0], skin=forearm.skin)
    operator.follow(path, 0.0)
    for t in np.linspace(0.0, 8.0, 17):
        pose = operator.true_pose(t)
        x, y, z = pose[:3, 3]
        assert z == pytest.approx(float(forearm.skin.height(x, y)), abs=1e-9)
        normal = forearm.skin.normal(x, y)
        assert abs(pose[:3, 0] @ normal) < 1e-9                         # the array lies on the skin
        elevation = np.cross(normal, pose[:3, 0])
        tilt = np.arctan2(-pose[:3, 2] @ elevation, pose[:3, 2] @ normal)
        planned = operator.planned_pose(t)
        planned_tilt = np.arctan2(-planned[:3, 2] @ elevation, planned[:3, 2] @ normal)
        assert tilt == pytest.approx(planned_tilt, abs=1e-9)              # the beam as asked, about the array
    # A pose planned on this skin is kept as it is.
    start = on_skin(forearm, 0.015, 0.01, yaw=0.3, tilt=-0.25)
    still = SimulatedOperator(OperatorConfig(hand_noise_angle=0.0, hand_noise_press=0.0, hand_noise_position=0.0),
                              seed=1, start_pose=start, skin=forearm.skin)
    assert np.abs(still.true_pose(0.0) - start).max() < 1e-9


def test_reachable_set_on_a_curved_skin():
    """The per-pose marking of a curved skin gives the flat marking's set on a level height map
    (the ribs phantom: with the planner's 30 yaws and 25 tilts the same 6912 voxels; with these
    few, 34 more, the samples passing the ribs' edges elsewhere), and holds every voxel an
    admissible image on the forearm shows."""
    from freehand_us_guide import reach
    from freehand_us_guide.evaluation.metrics import obstacle_grid, reachable_voxels
    from freehand_us_guide.geometry import ImageGeometry
    from freehand_us_guide.planner import Surface
    from freehand_us_guide.reach import AdmissiblePoses

    voxel_map = VoxelMap(RoiConfig(center=(0.0, 0.0, -0.13), size=(0.12, 0.12, 0.06), voxel_size=0.005))
    yaws, tilts = tuple(np.radians([0.0, 36.0, 72.0, 108.0, 144.0])), tuple(np.radians([-30.0, 0.0, 30.0]))
    poses = AdmissiblePoses((0.0, 0.0), 0.1, yaws, tilts)
    ribs = load_phantom(CONFIG / "phantom_ribs.yaml")
    obstacle, origin = obstacle_grid(ribs, 2.5e-4)
    flat = reach.seen_from_admissible(obstacle, origin, 2.5e-4, voxel_map, ImageGeometry(), poses, -0.10)
    level = Surface(np.full((3, 3), -0.10), (-0.1, -0.1), 0.1)
    curved = reach._seen_on_curved_skin(obstacle, origin, 2.5e-4, voxel_map, ImageGeometry(), poses, level, 1e-3)
    assert flat.sum() > 5000 and not (flat & ~curved).any() and (curved & ~flat).sum() <= 0.01 * flat.sum()

    forearm = load_phantom(CONFIG / "phantom_forearm.yaml")
    poses = AdmissiblePoses((0.0, 0.0), 0.05, yaws, tilts)
    reachable = reachable_voxels(forearm, voxel_map, ImageGeometry(), poses)
    cx, cy, cz = voxel_map.axis_centers()
    ix, iy, iz = np.nonzero(reachable)
    assert np.all(cz[iz] - 0.0025 <= forearm.skin.height(cx[ix], cy[iy]))
    rng = np.random.default_rng(0)
    shown = np.zeros(voxel_map.shape, dtype=bool)
    for _ in range(20):
        x, y = rng.uniform(-0.025, 0.025, 2)
        shown |= visible_mask(forearm, voxel_map, on_skin(forearm, x, y, rng.choice(yaws), rng.choice(tilts)))
    assert shown.sum() > 500 and not (shown & ~reachable).any()


def test_the_neck_fits_the_default_region_and_workspace():
    neck = load_phantom(CONFIG / "phantom_neck.yaml")
    x, y = np.meshgrid(np.linspace(-0.05, 0.05, 21), np.linspace(-0.05, 0.05, 21))
    height = neck.skin.height(x, y)
    assert neck.surface_z == pytest.approx(-0.10, abs=1e-9) and height.min() > -0.114   # the RoI spans −0.16..−0.10
    slope = np.degrees(np.arccos(neck.skin.normal(x, y)[..., 2]))
    assert slope.max() < 28.5                   # 26.6° at x = ±50 mm, 28.1° at the corners
    names = {neck.materials[label].name for label in neck.material_at(np.array(
        [[0.0, 0.0, -0.1115], [0.0, 0.0, -0.122], [-0.022, 0.0, -0.124], [0.038, 0.0, -0.132]]))}
    assert names == {"cartilage", "air", "thyroid", "blood"}


def test_a_beam_that_leaves_the_arm_sees_nothing_of_the_bed_beside_it(forearm, forearm_sim):
    """A probe on the arm, its array along the arm and tilted 60° outward about it: its beams
    leave the arm through a wedge of air at its side and go on into the bed (skin z = −0.14 m
    beside the arm). The renderer's image is dark there; visible_mask and the evaluation's
    reachable set used to mark the bed (258 of the 4924 reachable voxels of the 5 mm forearm
    ground truth, 233 of them never seen in a closed-loop session)."""
    from freehand_us_guide import reach
    geometry = forearm_sim.geometry
    pose = on_skin(forearm, 0.015, 0.0, yaw=np.pi / 2, tilt=np.radians(-60.0))
    voxel_map = VoxelMap(RoiConfig(center=(0.0, 0.0, -0.13), size=(0.12, 0.02, 0.06), voxel_size=0.002))
    cx, _, cz = voxel_map.axis_centers()
    seen = visible_mask(forearm, voxel_map, pose, geometry)
    ix, _, iz = np.nonzero(seen)
    assert seen.sum() > 100 and np.abs(cx[ix]).max() < RADIUS
    # The image agrees: the analysis finds no signal beside the arm, echoes in it.
    from freehand_us_guide import voxel_state
    from freehand_us_guide.config import from_mapping, load_yaml
    from freehand_us_guide.image_analysis import AnalysisConfig, ImageAnalyzer
    analysis = from_mapping(AnalysisConfig, load_yaml(str(CONFIG / "guide.yaml"))["analysis"], "analysis")
    states = ImageAnalyzer(geometry, analysis).analyze(forearm_sim.render(pose)).states
    v, u = np.mgrid[0:geometry.rows, 0:geometry.columns]
    world = geometry.pixel_to_probe(u, v) @ pose[:3, :3].T + pose[:3, 3]
    beside = (np.abs(world[..., 0]) > RADIUS + 0.002) & (world[..., 2] < AXIS_Z - 0.002)
    inside = world[..., 2] < forearm.skin.height(world[..., 0], world[..., 1]) - 0.002
    assert beside.sum() > 1000 and inside.sum() > 1000
    unknown = states == voxel_state.UNKNOWN
    assert unknown[beside].mean() > 0.95 and unknown[inside & ~beside].mean() < 0.1
    # The evaluation's reachable set, from this one pose, stops its beams there too.
    from freehand_us_guide.evaluation.metrics import reachable_voxels
    reachable = reachable_voxels(forearm, voxel_map, geometry,
                                 reach.AdmissiblePoses((0.015, 0.0), 1e-3, (np.pi / 2,), (np.radians(-60.0),)))
    jx, _, _ = np.nonzero(reachable)
    assert reachable.sum() > 100 and np.abs(cx[jx]).max() < RADIUS
