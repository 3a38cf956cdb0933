"""Skin estimate: contact points of simulated images fused into a height map that matches the
true skin; the planner's candidates on it, along its normal."""
import pathlib

import numpy as np
import pytest

from freehand_us_guide.geometry import ImageGeometry, rot_z
from freehand_us_guide.planner import Planner, PlannerConfig, normal_frames
from freehand_us_guide.simulation import BModeSimulator
from freehand_us_guide.simulation.phantom import load_phantom
from freehand_us_guide.skin import SkinConfig, SkinEstimate, contact_points
from freehand_us_guide.voxel_map import RoiConfig, VoxelMap

CONFIG = pathlib.Path(__file__).resolve().parents[1] / "config"
RADIUS, AXIS_Z = 0.04, -0.14           # config/phantom_forearm.yaml: a cylinder along map y


def true_height(x):
    return AXIS_Z + np.sqrt(RADIUS ** 2 - np.asarray(x) ** 2)


def true_normal(x):
    x = np.asarray(x, dtype=float)
    return np.stack([x, np.zeros_like(x), true_height(x) - AXIS_Z], axis=-1) / RADIUS


def pose_on_skin(x, y, yaw):
    pose = np.eye(4)
    pose[:3, :3] = normal_frames(true_normal(x)) @ rot_z(yaw)
    pose[:3, 3] = [x, y, true_height(x)]
    return pose


@pytest.fixture(scope="module")
def estimate():
    """Images along the arm every 2.5 mm across it (the 59 mm face along the 60 mm of arm) and a
    few across it (18 mm of their face touch), rendered on the forearm phantom."""
    simulator = BModeSimulator(load_phantom(CONFIG / "phantom_forearm.yaml"))
    skin = SkinEstimate((0.0, 0.0), (0.06, 0.06), -0.10, SkinConfig(spacing=0.002))
    rng = np.random.default_rng(4)
    poses = [pose_on_skin(x, rng.uniform(-1e-3, 1e-3), np.pi / 2) for x in np.arange(-0.025, 0.0251, 0.0025)]
    poses += [pose_on_skin(x, y, 0.0) for x in (-0.02, 0.0, 0.02) for y in (-0.02, 0.0, 0.02)]
    for pose in poses:
        skin.add_image(simulator.render(pose), pose, simulator.geometry)
    return skin


def test_contact_points_are_the_touching_part_of_the_face():
    simulator = BModeSimulator(load_phantom(CONFIG / "phantom_forearm.yaml"))
    # Across the arm 17.9 mm of the face are within the 1 mm coupling gap; its middle half is
    # within a quarter of it.
    pose = pose_on_skin(0.0, 0.0, 0.0)
    points = contact_points(simulator.render(pose), pose, simulator.geometry, 1.0, 5e-4)
    assert np.ptp(points[:, 0]) == pytest.approx(np.sqrt(2.0 * RADIUS * 1e-3), abs=1e-3)
    assert np.abs(points[:, 2] - true_height(points[:, 0])).max() < 0.3e-3
    along = pose_on_skin(0.01, 0.0, np.pi / 2)      # along it the whole face touches, edge to edge
    points = contact_points(simulator.render(along), along, simulator.geometry, 1.0, 5e-4)
    assert np.ptp(points[:, 1]) == pytest.approx(simulator.geometry.width, abs=1e-3)


def test_the_estimate_matches_the_cylinder_within_1_mm(estimate):
    nodes = estimate.node_points()
    inside = (np.abs(nodes[:, 0]) <= 0.025) & (np.abs(nodes[:, 1]) <= 0.029)
    assert inside.sum() == 25 * 29                     # every node of the 50 × 58 mm patch is fitted
    assert np.abs(nodes[inside, 2] - true_height(nodes[inside, 0])).max() < 1e-3
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-0.025, 0.025, 2000), rng.uniform(-0.03, 0.03, 2000)
    error = estimate.surface().height(x, y) - true_height(x)
    assert np.abs(error).max() < 1e-3


def test_candidates_lie_on_the_estimate_along_its_normal(estimate):
    surface = estimate.surface()
    planner = Planner(ImageGeometry(), PlannerConfig(workspace_size=0.05), surface=surface)
    voxel_map = VoxelMap(RoiConfig(center=(0.0, 0.0, -0.13), size=(0.12, 0.12, 0.06), voxel_size=0.002))
    rng = np.random.default_rng(2)
    # Within the outermost contact lines (±25 mm) by a node, so the central differences of the
    # normals see fitted nodes on both sides.
    x, y, yaw = rng.uniform(-0.022, 0.022, 500), rng.uniform(-0.028, 0.028, 500), rng.uniform(0, np.pi, 500)
    poses = planner.surface_poses(x, y, yaw, voxel_map)
    assert np.abs(poses[:, 2, 3] - surface.height(x, y)).max() < 1e-12
    assert np.abs(poses[:, 2, 3] - true_height(x)).max() < 1e-3
    beam_angle = np.degrees(np.arccos(np.clip(np.sum(poses[:, :3, 2] * true_normal(x), axis=1), -1.0, 1.0)))
    assert beam_angle.max() < 2.0
    # A tilt is about the contact line, from the normal; the array stays on the skin.
    tilted = planner.surface_poses(x, y, yaw, voxel_map, 0.5)
    normal = surface.normal(x, y)
    angle = np.arccos(np.clip(np.sum(tilted[:, :3, 2] * normal, axis=1), -1.0, 1.0))
    assert np.abs(angle - 0.5).max() < 1e-9
    assert np.abs(np.sum(tilted[:, :3, 0] * normal, axis=1)).max() < 1e-9


def test_no_points_is_a_flat_default_and_a_cloud_point_counts_by_its_weight():
    skin = SkinEstimate((0.0, 0.0), (0.02, 0.02), -0.1, SkinConfig(spacing=0.002, cloud_weight=3.0, min_points=6))
    assert skin.surface().height(0.0, 0.0) == pytest.approx(-0.1)
    assert skin.node_points().shape == (0, 3)
    grid = np.stack(np.meshgrid(np.linspace(-0.01, 0.01, 21), np.linspace(-0.01, 0.01, 21)), -1).reshape(-1, 2)
    skin.add_points(np.column_stack([grid, np.full(len(grid), -0.12)]))
    skin.add_cloud(np.column_stack([grid, np.full(len(grid), -0.11)]))
    assert skin.surface().height(0.003, -0.004) == pytest.approx(-0.1125)     # (1·−0.12 + 3·−0.11) / 4
    assert skin.surface().height(0.5, 0.5) == pytest.approx(-0.1125)         # beyond: the nearest node
    with pytest.raises(ValueError, match="'skin/spacing'"):
        SkinConfig(spacing=0.5).validate()


def test_predicted_images_leave_out_the_elements_off_the_skin(estimate):
    """Across the 40 mm arm a flat 59 mm face touches within 1 mm over 2·sqrt(2 r · 1 mm) ≈ 17.9 mm;
    along it, everywhere; a flat skin touches the whole face."""
    geometry = ImageGeometry()
    planner = Planner(geometry, PlannerConfig(workspace_size=0.05), surface=estimate.surface())
    voxel_map = VoxelMap(RoiConfig(center=(0.0, 0.0, -0.13), size=(0.12, 0.12, 0.06), voxel_size=0.002))
    offsets = np.linspace(-geometry.width / 2.0, geometry.width / 2.0, 394)
    across, along = planner.surface_poses([0.0, 0.01], [0.0, 0.0], [0.0, np.pi / 2], voxel_map)[[0, 1]]
    touching = planner.touching(np.stack([across, along]), offsets, voxel_map)
    assert np.ptp(offsets[touching[0]]) == pytest.approx(2.0 * np.sqrt(2.0 * RADIUS * 1e-3), abs=1e-3)
    assert touching[1].all()
    flat = Planner(geometry, PlannerConfig(), skin_height=-0.1)
    assert flat.touching(flat.surface_poses([0.0], [0.0], [0.0], voxel_map), offsets, voxel_map).all()


def test_beyond_the_touched_skin_the_estimate_falls_away_with_it_but_never_rises(estimate):
    """Across the arm the probe touched |x| ≤ 26 mm; beyond, the nodes continue the edge's
    plane down (the arm's sides), staying above the true skin (a tangent plane lies above a
    convex one), where the nearest node's height had held the air beside the arm for tissue.
    Along the arm, where the skin is level, the estimate stays level."""
    heights, fitted = estimate.heights()
    x = estimate.origin[0] + np.arange(heights.shape[0]) * estimate.config.spacing
    middle = heights.shape[1] // 2
    row, touched = heights[:, middle], fitted[:, middle]
    outside = ~touched & (np.abs(x) < RADIUS)
    assert outside.sum() >= 6 and touched[np.abs(x) < 0.024].all()
    assert np.all(row[outside] >= true_height(x[outside]) - 1e-4)
    edge = row[touched][[0, -1]]
    assert row[0] < edge[0] - 0.01 and row[-1] < edge[1] - 0.01         # 12 mm down at x = ±40 mm
    assert np.ptp(heights[np.abs(x) < 0.01]) < 1e-3                      # level along the arm
