"""evaluation.prediction: the planner's predicted voxels of a path against those it revealed."""
import json
import pathlib

import numpy as np

from freehand_us_guide import voxel_state
from freehand_us_guide.evaluation import prediction
from freehand_us_guide.geometry import ImageGeometry, make_pose, rot_x
from freehand_us_guide.io.map_io import save_map
from freehand_us_guide.planner import Planner, PlannerConfig
from freehand_us_guide.voxel_map import RoiConfig, VoxelMap

PLANNER = Planner(ImageGeometry(), PlannerConfig(tilted=False))


def maps_around_a_view():
    """An unknown 5 mm map, one upright pose, and the map after it with half the predicted voxels
    and one voxel outside the view known; the first predicted voxel is priority."""
    before = VoxelMap(RoiConfig(voxel_size=0.005))
    pose = PLANNER.surface_pose(0.0, 0.0, 0.0, before)
    seen = PLANNER.visible_indices(before, pose)
    before.priority.flat[seen[0]] = True
    after = before.copy()
    after.state.flat[seen[: len(seen) // 2]] = voxel_state.BACKGROUND
    outside = np.setdiff1d(np.arange(before.size), seen)[0]
    after.state.flat[outside] = voxel_state.BACKGROUND
    return before, after, pose, seen


def test_counts_predicted_revealed_and_hit_voxels():
    before, after, pose, seen = maps_around_a_view()
    assert len(seen) > 100
    counts = prediction.path_prediction(PLANNER, before, after, pose[None])
    assert counts == {"predicted": len(seen), "predicted_priority": 1, "new": len(seen) // 2 + 1,
                      "hit": len(seen) // 2, "priority_hit": 1}
    before.state.flat[seen[:10]] = voxel_state.BACKGROUND                # known before: not predicted, not new
    assert prediction.path_prediction(PLANNER, before, after, pose[None])["predicted"] == len(seen) - 10


def test_path_kinds():
    upright = np.eye(4)[None]
    tilted = make_pose(rot_x(np.radians(20.0)), np.zeros(3))[None]
    assert [prediction.path_kind(kind, poses) for kind, poses in
            [("LINEAR", upright), ("LINEAR", tilted), ("FAN", upright), ("INITIAL", upright), ("REFINE", tilted)]] \
        == ["upright", "tilted", "fan", None, None]


def test_run_folder_rows_and_summary(tmp_path: pathlib.Path):
    before, after, pose, seen = maps_around_a_view()
    (tmp_path / "maps").mkdir()
    save_map(tmp_path / "maps" / "map_after_path_000.npz", before)
    save_map(tmp_path / "maps" / "map_after_path_001.npz", after)       # path 2 has no map after it: left out
    np.savez(tmp_path / "paths.npz", path_000=pose[None], path_001=pose[None], path_002=pose[None])
    records = [{"id": 0, "kind": "INITIAL"}, {"id": 1, "kind": "LINEAR"}, {"id": 2, "kind": "LINEAR"}]
    (tmp_path / "summary.json").write_text(json.dumps({"paths": records}))
    rows = prediction.run_predictions(tmp_path, PLANNER)
    assert [(row["id"], row["kind"], row["hit"]) for row in rows] == [(1, "upright", len(seen) // 2)]
    table = prediction.summarize(rows)
    assert list(table) == ["upright"]
    assert table["upright"]["hit_share"] == (len(seen) // 2) / len(seen)
    assert table["upright"]["priority_hit_share"] == 1.0
    assert table["upright"]["other_hit_share"] == (len(seen) // 2 - 1) / (len(seen) - 1)
