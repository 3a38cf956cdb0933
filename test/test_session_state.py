import itertools
import zipfile

import numpy as np
import pytest

from freehand_us_guide import voxel_state
from freehand_us_guide.geometry import ImageGeometry, make_pose
from freehand_us_guide.image_analysis import FrameLabels
from freehand_us_guide.io.session_state import (FORMAT_VERSION, RoiMismatch, SessionStore, read_state, restore,
                                                snapshot)
from freehand_us_guide.planner import Planner
from freehand_us_guide.registration import Registrar
from freehand_us_guide.scan_path import PathKind
from freehand_us_guide.session import GuideSession, Phase, SessionConfig
from freehand_us_guide.voxel_map import RoiConfig, VoxelMap

GEOMETRY = ImageGeometry()
# 23 × 23 × 11 voxels: a count that is no multiple of 8, so the bit-packed grids must be cut back.
ROI = RoiConfig(size=(0.115, 0.115, 0.055), voxel_size=0.005)
ROI_SIZE = 23 * 23 * 11


def labels() -> FrameLabels:
    """Background with an inclusion band, its top rows blurred, some deep rows weak and a shadow that
    leaves voxels the planner predicted visible unknown: every grid and the attempts set."""
    shape = (GEOMETRY.rows, GEOMETRY.columns)
    states = np.full(shape, voxel_state.BACKGROUND, np.uint8)
    states[140:220] = voxel_state.INCLUSION
    blurred, weak, shadow = np.zeros(shape, bool), np.zeros(shape, bool), np.zeros(shape, bool)
    blurred[140:220] = True
    weak[300:] = True
    shadow[250:, 150:250] = True
    states[shadow] = voxel_state.UNKNOWN
    return FrameLabels(states, blurred, shadow, weak)


LABELS = labels()


def scan(session: GuideSession, registrar: Registrar, poses) -> None:
    for pose in poses:
        registrar.register(LABELS, pose)
        session.observe_pose(pose)


def new_session(strategy: str = "guided") -> GuideSession:
    clock = itertools.count(100.0, 0.5)   # both sessions of a comparison read the same times
    return GuideSession(VoxelMap(ROI), Planner(GEOMETRY), SessionConfig(strategy=strategy, seed=3),
                        clock=lambda: next(clock))


def half_way_through_a_guided_path(strategy: str = "guided") -> tuple[GuideSession, Registrar]:
    """The initial scan done, the first planned path half scanned."""
    session = new_session(strategy)
    registrar = Registrar(GEOMETRY, session.map)
    scan(session, registrar, session.start().poses)
    path = session.complete_current("tracking")
    assert path is not None and session.phase == Phase.GUIDING
    scan(session, registrar, path.poses[: len(path.poses) // 2])
    return session, registrar


def in_the_blurred_phase() -> GuideSession:
    """The first of three REFINE paths suggested, two queued."""
    session, _ = half_way_through_a_guided_path()
    session.phase = Phase.BLURRED
    session.current = session.progress = None
    poses = [make_pose(np.eye(3), [x, 0.0, -0.1]) for x in (-0.02, 0.0, 0.02)]
    assert session.start_refine(poses, [7.0, 5.0, 3.0]).kind == PathKind.REFINE
    return session


def extras() -> dict:
    return {"coverage_log": [(1.0 + i / 30, i / 1000) for i in range(90)],
            "drops": {"no_tf": 3, "queue_full": 0}, "images_registered": 90, "last_stamp": 4.0,
            "before_refine": {"blurred": 12, "weak": 40}, "refine_targets": np.arange(ROI_SIZE) % 3 == 0,
            "nested": [("a", 1, None), {"deep": (2.5, [True])}], "empty": []}


def equal(a, b) -> bool:
    """Deep equality that also compares arrays (dtype and values) and tells tuples from lists."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype
                and a.shape == b.shape and np.array_equal(a, b))
    if type(a) is not type(b) and not (isinstance(a, (int, float)) and isinstance(b, (int, float))):
        return False
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(equal(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(equal(x, y) for x, y in zip(a, b))
    return a == b


def states_equal(a, b) -> bool:
    return all(equal(getattr(a, name), getattr(b, name)) for name in ("roi", "grids", "session", "extras"))


def assert_sessions_equal(restored: GuideSession, original: GuideSession) -> None:
    assert restored.phase == original.phase
    for name in ("state", "blurred", "weak", "priority"):
        np.testing.assert_array_equal(getattr(restored.map, name), getattr(original.map, name))
    assert restored.map.config == original.map.config
    assert restored.map.coverage() == original.map.coverage()
    assert (restored.current is None) == (original.current is None)
    if original.current is not None:
        for name in ("id", "kind", "expected_gain", "description"):
            assert getattr(restored.current, name) == getattr(original.current, name)
        np.testing.assert_array_equal(restored.current.poses, original.current.poses)
        np.testing.assert_array_equal(restored.current.anchor, original.current.anchor)
        np.testing.assert_array_equal(restored.progress.reached, original.progress.reached)
        assert restored.progress._last == original.progress._last
        assert restored.progress.fraction == original.progress.fraction
    assert restored.records == original.records
    assert equal([p.state() for p in restored.refine_queue], [p.state() for p in original.refine_queue])
    np.testing.assert_array_equal(restored.attempts, original.attempts)
    assert restored._next_id == original._next_id
    assert restored.last_planning_time == original.last_planning_time
    assert equal(restored.strategy.state(), original.strategy.state())


@pytest.mark.parametrize("scenario", ["guiding", "blurred"])
def test_a_saved_session_comes_back_whole(tmp_path, scenario):
    session = half_way_through_a_guided_path()[0] if scenario == "guiding" else in_the_blurred_phase()
    assert session.attempts.any() and session.map.blurred.any() and session.map.weak.any()
    if scenario == "guiding":     # ids: 0 the initial scan, 1 the path half scanned
        poses = len(session.current.poses)
        assert (session.current.id, session._next_id) == (1, 2)
        assert session.progress.fraction == pytest.approx((poses // 2) / poses)
        assert session.progress._last is not None
    else:                         # ids 2, 3, 4 the REFINE paths
        assert (session.current.id, [p.id for p in session.refine_queue], session._next_id) == (2, [3, 4], 5)
    store = SessionStore(tmp_path)
    saved = store.save(snapshot(session, extras()))
    state, path = store.load_latest()
    assert path == saved == tmp_path / "state" / "000001.npz"
    assert equal(state.extras, extras())
    restored = restore(state, Planner(GEOMETRY), SessionConfig(seed=3), roi=ROI, clock=session.clock)
    assert_sessions_equal(restored, session)
    assert restored.map is not session.map and restored.map.blurred.dtype == bool


@pytest.mark.parametrize("strategy", ["guided", "raster", "random"])
def test_a_restored_session_suggests_the_path_the_uninterrupted_one_does(tmp_path, strategy):
    session, registrar = half_way_through_a_guided_path(strategy)
    state = snapshot(session, {})
    rest = session.current.poses[len(session.current.poses) // 2:]
    # The original goes on before the snapshot is written, as it does while a background save runs.
    scan(session, registrar, rest)
    expected = session.complete_current("tracking")
    SessionStore(tmp_path).save(state)
    resumed = restore(SessionStore(tmp_path).load_latest()[0], Planner(GEOMETRY),
                      SessionConfig(strategy=strategy, seed=3), roi=ROI)
    scan(resumed, Registrar(GEOMETRY, resumed.map), rest)
    assert resumed.progress.complete
    got = resumed.complete_current("tracking")
    assert expected is not None and got is not None
    assert got.id == expected.id == 2
    assert (got.kind, got.description, got.expected_gain) == (expected.kind, expected.description,
                                                              expected.expected_gain)
    np.testing.assert_array_equal(got.poses, expected.poses)
    assert resumed.phase == session.phase == Phase.GUIDING
    np.testing.assert_array_equal(resumed.attempts, session.attempts)


def test_a_snapshot_does_not_see_what_the_loop_changes_while_it_is_written(tmp_path):
    session, _ = half_way_through_a_guided_path()
    node = extras()
    grids = {name: getattr(session.map, name).copy() for name in ("state", "blurred", "weak", "priority")}
    attempts, reached = session.attempts.copy(), session.progress.reached.copy()
    coverage_log = list(node["coverage_log"])
    state = snapshot(session, node)
    for grid in grids:
        getattr(session.map, grid)[...] = 1
    session.attempts += 1
    session.progress.reached[:] = True
    node["coverage_log"].append((9.0, 1.0))
    node["drops"]["no_tf"] += 1
    node["before_refine"]["weak"] = 0
    node["refine_targets"][:] = False
    SessionStore(tmp_path).save(state)
    saved = SessionStore(tmp_path).load_latest()[0]
    assert all(np.array_equal(saved.grids[name], grid) for name, grid in grids.items())
    np.testing.assert_array_equal(saved.session["attempts"], attempts)
    np.testing.assert_array_equal(saved.session["progress"]["reached"], reached)
    assert equal(saved.extras, extras()) and saved.extras["coverage_log"] == coverage_log


def test_the_blurred_phase_resumes_its_refine_queue(tmp_path):
    session = in_the_blurred_phase()
    SessionStore(tmp_path).save(snapshot(session))
    resumed = restore(SessionStore(tmp_path).load_latest()[0], Planner(GEOMETRY), SessionConfig(seed=3))
    for _ in range(2):
        expected, got = session.complete_current("operator"), resumed.complete_current("operator")
        assert got.kind == PathKind.REFINE and got.id == expected.id
        np.testing.assert_array_equal(got.poses, expected.poses)
    assert resumed.complete_current("operator") is None and resumed.phase == Phase.DONE


def test_a_state_of_another_region_or_strategy_is_refused_unless_the_region_is_left_open(tmp_path):
    session, _ = half_way_through_a_guided_path()
    SessionStore(tmp_path).save(snapshot(session))
    state = SessionStore(tmp_path).load_latest()[0]
    with pytest.raises(RoiMismatch, match="region of interest"):
        restore(state, Planner(GEOMETRY), roi=RoiConfig(size=ROI.size, voxel_size=0.004))
    with pytest.raises(ValueError, match="session/strategy"):
        restore(state, Planner(GEOMETRY), SessionConfig(strategy="raster"), roi=ROI)
    # Lists from a parameter server are the same region; None takes the saved one (roi:=auto).
    as_lists = RoiConfig(center=list(ROI.center), size=list(ROI.size), voxel_size=ROI.voxel_size)
    assert restore(state, Planner(GEOMETRY), roi=as_lists).map.shape == (23, 23, 11)
    assert restore(state, Planner(GEOMETRY)).map.config == ROI


def three_saves(folder):
    """Three states told apart by images_registered (1, 2, 3); returns the store and their paths."""
    session, _ = half_way_through_a_guided_path()
    store = SessionStore(folder)
    paths = [store.save(snapshot(session, {"images_registered": n})) for n in (1, 2, 3)]
    return store, paths


def test_a_truncated_newest_state_is_skipped_for_the_one_before(tmp_path):
    store, paths = three_saves(tmp_path)
    whole = paths[-1].read_bytes()
    assert len(whole) > 3000
    for size in (0, 3, 30, 1000, len(whole) // 2, len(whole) - 100, len(whole) - 22, len(whole) - 1):
        paths[-1].write_bytes(whole[:size])
        skipped = []
        state, path = SessionStore(tmp_path, report=lambda p, reason: skipped.append((p, reason))).load_latest()
        assert path == paths[1] and state.extras == {"images_registered": 2}, size
        assert [p for p, _ in skipped] == [paths[-1]], size


def member_data(path) -> dict[str, tuple[int, int]]:
    """Where each zip member's compressed bytes lie in the file: (offset, length)."""
    with zipfile.ZipFile(path) as archive:
        with open(path, "rb") as file:
            spans = {}
            for info in archive.infolist():
                file.seek(info.header_offset + 26)
                name_length, extra_length = np.frombuffer(file.read(4), "<u2")
                spans[info.filename] = (info.header_offset + 30 + int(name_length) + int(extra_length),
                                        info.compress_size)
    return spans


def test_a_byte_flipped_in_any_entry_is_caught_and_the_previous_state_used(tmp_path):
    store, paths = three_saves(tmp_path)
    whole = paths[-1].read_bytes()
    spans = member_data(paths[-1])
    assert {"format_version.npy", "document.npy", "sha256.npy"} <= spans.keys() and len(spans) >= 10
    for name, (offset, length) in spans.items():
        # Not the last byte: its padding bits after the end of the deflate stream are read by nobody.
        for position in (offset, offset + length // 2):
            damaged = bytearray(whole)
            damaged[position] ^= 0x10
            paths[-1].write_bytes(bytes(damaged))
            skipped = []
            state, path = SessionStore(tmp_path, report=lambda p, reason: skipped.append(reason)).load_latest()
            assert path == paths[1] and state.extras == {"images_registered": 2}, (name, position)
            assert len(skipped) == 1


def test_a_flip_anywhere_never_yields_a_wrong_state(tmp_path):
    store, paths = three_saves(tmp_path)
    original = read_state(paths[-1])
    whole = paths[-1].read_bytes()
    outcomes = {"skipped": 0, "intact": 0}
    for position in np.linspace(0, len(whole) - 1, 300).astype(int):
        damaged = bytearray(whole)
        damaged[position] ^= 0x01
        paths[-1].write_bytes(bytes(damaged))
        state, path = store.load_latest()
        if path == paths[-1]:         # a byte zip does not read (a time stamp): the same state
            assert states_equal(state, original), position
            outcomes["intact"] += 1
        else:
            assert path == paths[1] and state.extras == {"images_registered": 2}
            outcomes["skipped"] += 1
    # Measured: 231 of 300 caught; the others hit zip header fields no reader uses (times, versions).
    assert outcomes["skipped"] > 200 and outcomes["intact"] > 0


def rewrite(path, change) -> None:
    """Rewrite a state file as a valid zip with ``change(entries)`` applied: only our checks can catch it."""
    with np.load(path) as archive:
        entries = {name: archive[name] for name in archive.files}
    change(entries)
    np.savez(path, **entries)


@pytest.mark.parametrize("change, reason", [
    (lambda e: e["a0"].reshape(-1).__setitem__(0, e["a0"].reshape(-1)[0] ^ 1), "checksum mismatch"),
    (lambda e: e.__setitem__("format_version", np.array(FORMAT_VERSION + 1)), f"state format {FORMAT_VERSION + 1}"),
    (lambda e: e.pop("sha256"), "no sha256 entry"),
    (lambda e: e.pop("document"), "no document entry"),
])
def test_a_well_formed_file_with_a_changed_or_missing_part_is_refused(tmp_path, change, reason):
    store, paths = three_saves(tmp_path)
    rewrite(paths[-1], change)
    skipped = []
    state, path = SessionStore(tmp_path, report=lambda p, r: skipped.append((p, r))).load_latest()
    assert path == paths[1]
    assert len(skipped) == 1 and skipped[0][0] == paths[-1] and reason in skipped[0][1]


def test_no_usable_state_gives_none_and_touches_nothing(tmp_path):
    assert SessionStore(tmp_path / "absent").load_latest() is None
    assert not (tmp_path / "absent").exists()
    (tmp_path / "state").mkdir()
    (tmp_path / "state" / "000001.npz").write_bytes(b"not a zip")
    skipped = []
    assert SessionStore(tmp_path, report=lambda p, r: skipped.append(p)).load_latest() is None
    assert skipped == [tmp_path / "state" / "000001.npz"]


def test_only_the_last_three_are_kept_and_numbers_go_on_after_a_restart(tmp_path):
    session, _ = half_way_through_a_guided_path()
    store = SessionStore(tmp_path)
    for n in range(5):
        store.save(snapshot(session, {"n": n}))
    assert [p.name for p in store.files()] == ["000003.npz", "000004.npz", "000005.npz"]
    (tmp_path / "state" / "000005.npz").write_bytes(b"damaged")
    (tmp_path / "state" / ".000009.npz.tmp").write_bytes(b"a write cut short")
    restarted = SessionStore(tmp_path)
    state, path = restarted.load_latest()
    assert state.extras == {"n": 3} and path.name == "000004.npz"
    # The damaged file is not overwritten and drops out in turn; the cut-short write is removed.
    assert restarted.save(snapshot(session, {"n": 5})).name == "000006.npz"
    assert sorted(p.name for p in (tmp_path / "state").iterdir()) == ["000004.npz", "000005.npz", "000006.npz"]


def test_background_saves_write_the_newest_state_and_failures_are_reported(tmp_path):
    session, _ = half_way_through_a_guided_path()
    store = SessionStore(tmp_path)
    for n in range(6):
        store.save_async(snapshot(session, {"n": n}))
    assert store.flush(timeout=30)
    assert store.load_latest()[0].extras == {"n": 5}
    assert 1 <= len(store.files()) <= 3

    # Snapshots go to disk in the order they were taken, whoever writes first.
    older, newer = snapshot(session, {"n": 6}), snapshot(session, {"n": 7})
    newest = store.save(newer)
    assert store.save(older) is None and store.files()[-1] == newest
    assert store.load_latest()[0].extras == {"n": 7}

    (tmp_path / "blocked").write_bytes(b"")        # a file where the session folder should be
    reports = []
    broken = SessionStore(tmp_path / "blocked", report=lambda p, r: reports.append(r))
    broken.save_async(snapshot(session))
    assert broken.flush(timeout=30)
    assert len(reports) == 1 and reports[0].startswith("save failed")


def test_extras_keys_must_be_plain_strings(tmp_path):
    session, _ = half_way_through_a_guided_path()
    for bad in ({"__array__": "a0"}, {1: 2}):
        with pytest.raises(TypeError, match="keys must be strings"):
            SessionStore(tmp_path).save(snapshot(session, {"bad": bad}))
    assert SessionStore(tmp_path).files() == []
