"""The operator display's markers: chunked incremental voxel updates, rviz 1 marker practice,
colours by class, the suggested and ghost probes, the image plane and the status text."""
from dataclasses import dataclass

import genpy
import numpy as np
import pytest
from visualization_msgs.msg import Marker, MarkerArray

from freehand_us_guide import voxel_state
from freehand_us_guide.geometry import ImageGeometry, make_pose, rot_x, rot_z, upright_probe_pose
from freehand_us_guide.planner import Planner
from freehand_us_guide.probe import Frames
from freehand_us_guide.ros import markers
from freehand_us_guide.scan_path import PathKind, PathProgress, ScanPath
from freehand_us_guide.session import GuideSession, Phase
from freehand_us_guide.voxel_map import RoiConfig, VoxelMap

FRAMES = Frames()
NO_REFRESH = markers.DisplayConfig(refresh_points=0)


@dataclass
class Session:
    """The part of GuideSession the display reads."""

    phase: Phase = Phase.GUIDING
    current: ScanPath | None = None
    progress: PathProgress | None = None
    remaining_coverage: float = float("nan")
    stop_reason: str = ""


def small_map(voxel_size=0.004) -> VoxelMap:
    return VoxelMap(RoiConfig(size=(0.048, 0.048, 0.024), center=(0.0, 0.0, -0.112), voxel_size=voxel_size))


def fan_path(path_id=3) -> ScanPath:
    poses = [upright_probe_pose(0.01, 0.0, -0.1, 0.0, tilt) for tilt in np.radians(np.arange(-30, 31, 5))]
    return ScanPath(id=path_id, kind=PathKind.FAN, poses=poses, anchor=poses[6],
                    description="fan sweep: tilt from −30° to +30° about the contact line")


def stamp(t: float) -> genpy.Time:
    return genpy.Time.from_sec(t)


def voxel_markers(array) -> dict[tuple[str, int], Marker]:
    return {(m.ns, m.id): m for m in array.markers if m.ns.startswith("voxels/")}


def test_first_update_clears_the_display_once_and_sends_every_chunk():
    vm = small_map()
    vm.state[:] = voxel_state.INCLUSION
    display = markers.GuideDisplay(FRAMES, config=NO_REFRESH)
    first = display.markers(vm, Session(), stamp(1.0)).markers
    assert first[0].action == Marker.DELETEALL
    assert sum(m.action == Marker.DELETEALL for m in first) == 1
    # 48 mm / 12 mm tiles: 4 × 4 tiles, each holding part of the inclusion's surface.
    assert sorted(i for ns, i in voxel_markers(MarkerArray(first)) if ns == "voxels/inclusion") == list(range(16))
    second = display.markers(vm, Session(), stamp(1.5)).markers
    assert all(m.action != Marker.DELETEALL for m in second)
    assert voxel_markers(MarkerArray(second)) == {}      # nothing changed: no voxel chunk re-sent


def test_only_changed_chunks_are_sent_with_stable_namespace_and_id():
    vm = small_map()
    vm.state[:] = voxel_state.BACKGROUND
    display = markers.GuideDisplay(FRAMES, config=NO_REFRESH)
    first = voxel_markers(display.markers(vm, Session(), stamp(1.0)))
    vm.state[1, 1, 2] = voxel_state.OBSTACLE            # tile (0, 0)
    vm.state[10, 7, 3] = voxel_state.INCLUSION          # tile (3, 2) = id 3 * 4 + 2
    update = voxel_markers(display.markers(vm, Session(), stamp(1.5)))
    assert set(update) == {("voxels/obstacle", 0), ("voxels/inclusion", 14)}
    assert len(update["voxels/obstacle", 0].points) == 1
    point = update["voxels/inclusion", 14].points[0]
    assert np.allclose([point.x, point.y, point.z], vm.centers_of([np.ravel_multi_index((10, 7, 3), vm.shape)])[0])
    # A second change in the same tile reuses the same namespace and id.
    vm.state[11, 7, 3] = voxel_state.INCLUSION
    again = voxel_markers(display.markers(vm, Session(), stamp(2.0)))
    assert set(again) == {("voxels/inclusion", 14)} and len(again["voxels/inclusion", 14].points) == 2
    assert first.keys() >= {("voxels/background", i) for i in range(16)}


def test_a_chunk_that_became_empty_is_deleted_once():
    vm = small_map()
    vm.state[5, 5, 1] = voxel_state.OBSTACLE
    display = markers.GuideDisplay(FRAMES, config=NO_REFRESH)
    display.markers(vm, Session(), stamp(1.0))
    vm.state[5, 5, 1] = voxel_state.INCLUSION
    update = voxel_markers(display.markers(vm, Session(), stamp(1.5)))
    tile = (5 // 3) * 4 + 5 // 3
    assert update["voxels/obstacle", tile].action == Marker.DELETE
    assert update["voxels/inclusion", tile].action == Marker.ADD
    later = voxel_markers(display.markers(vm, Session(), stamp(2.0)))
    assert ("voxels/obstacle", tile) not in later


def test_colours_by_class_and_unknown_is_not_drawn():
    vm = small_map()
    vm.state[0:3, 0:3, 0:3] = voxel_state.INCLUSION
    vm.state[6, 6, 1] = voxel_state.OBSTACLE
    vm.state[9:12, 9:12, 4] = voxel_state.BACKGROUND
    vm.state[3, 9, 2] = voxel_state.INCLUSION
    vm.blurred[3, 9, 2] = True
    vm.blurred[0, 11, 0] = True                       # blurred but unknown: not drawn
    chunks = voxel_markers(markers.GuideDisplay(FRAMES, config=NO_REFRESH).markers(vm, Session(), stamp(1.0)))
    colours = {ns: (m.color.r, m.color.g, m.color.b, m.color.a) for (ns, _), m in chunks.items()}
    assert colours["voxels/inclusion"][0] > 0.8 and colours["voxels/inclusion"][1] < 0.2
    red, green, blue, _ = colours["voxels/obstacle"]
    assert red > 0.9 and green > 0.7 and blue < 0.1
    assert max(colours["voxels/background"][:3]) < 0.3 and colours["voxels/background"][3] < 0.6
    blurred = colours["voxels/blurred"]
    assert blurred not in (colours["voxels/inclusion"], colours["voxels/obstacle"], colours["voxels/background"])
    counts = {ns: sum(len(m.points) for (n, _), m in chunks.items() if n == ns) for ns in colours}
    # 27 inclusion voxels: the centre one is enclosed and hidden; 1 obstacle; 1 blurred;
    # background 3 × 3 at z index 4 on the every-2nd-voxel lattice: (10, 10, 4) only.
    assert counts == {"voxels/inclusion": 26, "voxels/obstacle": 1, "voxels/blurred": 1, "voxels/background": 1}


def test_background_is_a_sparse_lattice_of_small_cubes():
    vm = small_map(0.002)
    vm.state[:] = voxel_state.BACKGROUND
    chunks = voxel_markers(markers.GuideDisplay(FRAMES, config=NO_REFRESH).markers(vm, Session(), stamp(1.0)))
    drawn = sum(len(m.points) for m in chunks.values())
    assert drawn == vm.size // 8                      # 4 mm lattice at 2 mm voxels
    assert all(m.scale.x == pytest.approx(0.6 * 0.002) for m in chunks.values())


def test_late_viewers_get_every_chunk_within_a_few_updates():
    vm = small_map(0.002)
    vm.state[:] = voxel_state.INCLUSION
    display = markers.GuideDisplay(FRAMES, config=markers.DisplayConfig(refresh_points=500))
    everything = voxel_markers(display.markers(vm, Session(), stamp(1.0)))
    seen, sizes = set(), []
    for k in range(20):
        update = voxel_markers(display.markers(vm, Session(), stamp(2.0 + k)))
        sizes.append(sum(len(m.points) for m in update.values()))
        seen |= set(update)
    assert seen == set(everything)
    biggest = max(len(m.points) for m in everything.values())
    assert max(sizes) < 500 + biggest                 # the budget holds (one chunk may overshoot it)


def test_markers_follow_rviz_practice():
    vm = small_map()
    vm.state[:, :, :3] = voxel_state.BACKGROUND
    vm.state[4:8, 4:8, 1:3] = voxel_state.INCLUSION
    path = fan_path()
    session = Session(current=path, progress=PathProgress(path))
    display = markers.GuideDisplay(FRAMES)
    for t in (1.0, 1.5):
        array = display.markers(vm, session, stamp(t))
        keys = [(m.ns, m.id) for m in array.markers if m.action != Marker.DELETEALL]
        assert len(keys) == len(set(keys)), "a namespace/id pair twice in one update"
        for m in array.markers:
            q = m.pose.orientation
            assert q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2 == pytest.approx(1.0, abs=1e-9), (m.ns, m.id)
    by_key = {(m.ns, m.id): m for m in array.markers}
    assert by_key["tracked_probe", 0].frame_locked and by_key["tracked_probe", 0].header.frame_id == "probe"
    assert by_key["tracked_probe", 0].mesh_resource == "package://freehand_us_guide/meshes/probe.stl"
    for marker_id in (0, 1):
        assert by_key["image_plane", marker_id].frame_locked
        assert by_key["image_plane", marker_id].header.frame_id == "us_image"
    assert all(m.header.frame_id == "map" for (ns, _), m in by_key.items()
               if ns.startswith(("voxels/", "scan_path", "suggested_probe", "status", "roi")))


def rviz_marker_errors(marker: Marker) -> list[str]:
    """The point-count rules by which RViz 1.14 (marker_utils.cpp) puts a Marker display in Error."""
    n = len(marker.points)
    if marker.action != Marker.ADD:
        return []
    rules = {Marker.LINE_STRIP: n >= 2, Marker.LINE_LIST: n > 0 and n % 2 == 0,
             Marker.TRIANGLE_LIST: n > 0 and n % 3 == 0, Marker.ARROW: n in (0, 2),
             Marker.CUBE_LIST: n > 0, Marker.SPHERE_LIST: n > 0, Marker.POINTS: n > 0}
    return [] if rules.get(marker.type, True) else [f"{marker.ns}/{marker.id}: type {marker.type} with {n} points"]


@pytest.mark.parametrize("poses", [1, 2, 13])
def test_no_marker_puts_the_rviz_display_in_error(poses):
    """A path of one pose (hold the probe there) once sent a one-point LINE_STRIP: RViz showed the
    Guidance display in Error (seen in the rviz_screenshot test's capture)."""
    vm = small_map()
    vm.state[:, :, :3] = voxel_state.BACKGROUND
    vm.state[4:8, 4:8, 1:3] = voxel_state.INCLUSION
    full = fan_path().poses
    path = ScanPath(id=4, kind=PathKind.LINEAR, poses=full[:poses], anchor=full[0], description="hold")
    display = markers.GuideDisplay(FRAMES)
    errors = []
    for t in (1.0, 1.5, 2.0):
        errors += [e for m in display.markers(vm, Session(current=path, progress=PathProgress(path)),
                                              stamp(t)).markers for e in rviz_marker_errors(m)]
    assert errors == []


def test_suggested_probe_at_the_anchor_and_ghost_cycles_along_the_sweep():
    vm = small_map()
    path = fan_path()
    session = Session(current=path, progress=PathProgress(path))
    display = markers.GuideDisplay(FRAMES)
    config = markers.DisplayConfig()
    trace = markers.PathTrace(path, config.trace_height)
    period = max(1.0, trace.length / config.ghost_speed)
    display.markers(vm, session, stamp(10.0))         # the path appears: the ghost starts at its first pose
    ghost_positions = []
    for k in range(12):
        array = display.markers(vm, session, stamp(10.0 + (k + 0.1) * period / 6.0))
        by_key = {(m.ns, m.id): m for m in array.markers}
        anchor = by_key["suggested_probe", 0]
        assert (anchor.color.r, anchor.color.a) == (pytest.approx(1.0), pytest.approx(1.0))
        assert np.allclose([anchor.pose.position.x, anchor.pose.position.z], [0.01, -0.1])
        ghost = by_key["suggested_probe", 1]
        assert ghost.color.a < 0.5
        q = ghost.pose.orientation
        ghost_positions.append(round(float(np.degrees(2 * np.arctan2(q.x, q.w)))))   # tilt about x
    # One pass from −30° to +30° every period, then again.
    assert ghost_positions[:6] == [-30, -20, -10, 0, 10, 20]
    assert ghost_positions[6:] == ghost_positions[:6]


def test_path_line_shows_direction_and_progress_and_goes_away_without_a_path():
    vm = small_map()
    path = fan_path()
    progress = PathProgress(path)
    for pose in path.poses[:4]:
        progress.update(pose)
    display = markers.GuideDisplay(FRAMES)
    array = display.markers(vm, Session(current=path, progress=progress), stamp(1.0))
    by_key = {(m.ns, m.id): m for m in array.markers}
    line = by_key["scan_path", 0]
    assert line.type == Marker.LINE_STRIP and len(line.points) == len(path.poses)
    assert [c.a < 0.5 for c in line.colors] == [i < 4 for i in range(len(path.poses))]
    arrow = by_key["scan_path", 2]
    start, end = (np.array([p.x, p.y, p.z]) for p in arrow.points)
    last_step = line.points[-1].y - line.points[-2].y
    assert np.sign(end[1] - start[1]) == np.sign(last_step) != 0        # points the way the sweep goes
    chevrons = by_key["scan_path", 1]
    assert chevrons.type == Marker.LINE_LIST and len(chevrons.points) >= 8 and len(chevrons.points) % 4 == 0

    done = display.markers(vm, Session(phase=Phase.DONE), stamp(1.5)).markers
    deleted = {(m.ns, m.id) for m in done if m.action == Marker.DELETE}
    assert deleted == {("scan_path", 0), ("scan_path", 1), ("scan_path", 2), ("suggested_probe", 0),
                       ("suggested_probe", 1)}
    status = next(m for m in done if m.ns == "status")
    assert "DONE" in status.text and "scan complete" in status.text


def test_status_text_names_phase_coverage_and_next_action():
    vm = small_map()
    vm.state.reshape(-1)[: vm.size // 4] = voxel_state.BACKGROUND
    path = fan_path()
    text = next(m for m in markers.GuideDisplay(FRAMES).markers(
        vm, Session(current=path, progress=PathProgress(path)), stamp(1.0)).markers if m.ns == "status").text
    assert text.splitlines() == ["GUIDING | coverage 25.0 %",
                                 "next: fan sweep: tilt from -30° to +30° about the contact line",
                                 "path 3 (fan): 0 % done, about 0 s"]
    assert all(ord(c) < 256 for c in text)            # RViz's font is Latin-1


def test_status_text_shows_what_is_still_achievable_and_the_path_time():
    vm = small_map()
    path = fan_path()
    path.expected_duration = 12.4
    session = Session(current=path, progress=PathProgress(path), remaining_coverage=0.0317)
    text = next(m for m in markers.GuideDisplay(FRAMES).markers(vm, session, stamp(1.0)).markers
                if m.ns == "status").text
    assert text.splitlines()[0] == "GUIDING | coverage 0.0 % | 3.2 % more achievable"
    assert text.splitlines()[2] == "path 3 (fan): 0 % done, about 12 s"
    done = Session(phase=Phase.DONE, stop_reason="no path reveals enough voxels")
    text = next(m for m in markers.GuideDisplay(FRAMES).markers(vm, done, stamp(2.0)).markers
                if m.ns == "status").text
    assert text.splitlines()[1] == "scan complete: no path reveals enough voxels"


def test_image_plane_spans_the_image_width_and_depth():
    image = ImageGeometry()
    surface, outline = markers.image_plane_markers(image, "us_image", stamp(1.0))
    xyz = np.array([[p.x, p.y, p.z] for p in surface.points])
    assert len(xyz) % 3 == 0
    assert np.allclose(xyz.min(axis=0), [-image.width / 2, 0.0, 0.0])
    assert np.allclose(xyz.max(axis=0), [image.width / 2, image.depth, 0.0])
    assert 0.0 < surface.color.a < 0.5
    curved = ImageGeometry(kind="curvilinear", radius=0.04, fan_angle=np.radians(60))
    near, far = markers.image_outline(curved)
    assert np.allclose(np.hypot(near[:, 0], near[:, 1] + 0.04), 0.04)
    assert np.allclose(np.hypot(far[:, 0], far[:, 1] + 0.04), 0.04 + curved.depth)
    assert np.degrees(np.arctan2(far[-1, 0], far[-1, 1] + 0.04)) == pytest.approx(30.0)


def test_works_with_the_real_session_and_the_thesis_roi_at_1_mm():
    vm = VoxelMap(RoiConfig(voxel_size=0.001))
    session = GuideSession(vm, Planner(ImageGeometry()))
    session.start()
    display = markers.GuideDisplay(FRAMES, config=NO_REFRESH)
    display.markers(vm, session, stamp(1.0))
    vm.state[:] = voxel_state.BACKGROUND
    vm.state[60:92, 60:92, 5:37] = voxel_state.INCLUSION     # a 32 mm cube as in the thesis phantom
    full = voxel_markers(display.markers(vm, session, stamp(1.5)))
    points = sum(len(m.points) for m in full.values())
    assert points < 25_000                                   # of 864,000 voxels: surfaces and a lattice
    inclusion = sum(len(m.points) for (ns, _), m in full.items() if ns == "voxels/inclusion")
    assert inclusion == 32 ** 3 - 30 ** 3
    vm.state[70, 70, 37] = voxel_state.OBSTACLE             # on top of the cube
    update = voxel_markers(display.markers(vm, session, stamp(2.0)))
    assert set(update) == {("voxels/obstacle", 5 * 10 + 5)}  # 12 mm tiles: tile (5, 5) of 10 × 10


def test_config_is_validated():
    with pytest.raises(ValueError, match="display/tile_size"):
        markers.GuideDisplay(FRAMES, config=markers.DisplayConfig(tile_size=0.0))
    with pytest.raises(ValueError, match="display/ghost_speed"):
        markers.DisplayConfig(ghost_speed=-1.0).validate()


def test_displayable_maps_non_latin1_signs():
    assert markers.displayable("30 mm along −x → tilt ±30° ✓") == "30 mm along -x -> tilt ±30° ?"


def test_rotated_anchor_pose_is_a_unit_quaternion():
    pose = make_pose(rot_z(0.7) @ rot_x(-0.4), [0.0, 0.01, -0.1])
    q = markers._mesh("suggested_probe", 0, pose, markers.SUGGESTED_COLOUR, "map", stamp(0.0)).pose.orientation
    assert np.linalg.norm([q.x, q.y, q.z, q.w]) == pytest.approx(1.0)


def test_the_speed_warning_shows_under_the_status_while_it_holds():
    vm = small_map()
    display = markers.GuideDisplay(FRAMES, config=NO_REFRESH)
    text = [m.text for m in display.markers(vm, Session(), stamp(1.0), "tilting too fast").markers if m.ns == "status"]
    assert len(text) == 1 and text[0].splitlines()[-1] == "SLOW DOWN - tilting too fast"
    calm = [m.text for m in display.markers(vm, Session(), stamp(1.5)).markers if m.ns == "status"]
    assert "SLOW DOWN" not in calm[0]
