import numpy as np

from freehand_us_guide.geometry import make_pose, rot_x
from freehand_us_guide.refine import group_poses, views_along_normal


def test_views_along_normal_rejects_oblique_answers():
    voxels = np.zeros((3, 3))
    normals = np.array([[0, 0, 1.0], [0, 0, 1.0], [0, 0, -1.0]])
    skin = np.array([[0, 0, 0.03], [0.03, 0, 0.03], [0, 0, 0.03]])     # along, 45° off, behind
    assert views_along_normal(voxels, normals, skin, np.radians(30)).tolist() == [True, False, False]


def test_group_poses_takes_the_best_supported_pose_first():
    near = [make_pose(rot_x(np.radians(a)), [0.001 * i, 0, -0.1]) for i, a in enumerate((0, 2, 4, 3))]
    far = [make_pose(np.eye(3), [0.04, 0, -0.1])]
    poses, members = group_poses(np.array(near + far), max_groups=3)
    assert [m.tolist() for m in members] == [[0, 1, 2, 3], [4]]
    assert np.linalg.norm(poses[0][:2, 3]) < 0.004 and poses[1][0, 3] == 0.04
    assert group_poses(np.zeros((0, 4, 4)), 3) == ([], [])
