"""RViz markers of the operator display (thesis §5.1.2, Fig. 5-2 and 5-4).

The operator reads the screen, not numbers: voxels by class, the suggested probe and its sweep,
the tracked probe with its image plane and one status text. RViz 1 rebuilds a marker each time
it is sent, so the voxels travel in chunks (one CUBE_LIST per xy tile of the map and class) and
an update carries only the chunks whose content changed, plus a few unchanged ones in turn so
that a viewer started late fills in within seconds. See docs/display.md.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import Point, Pose, Quaternion, Vector3
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import InteractiveMarker, InteractiveMarkerControl, Marker, MarkerArray

from .. import voxel_state
from ..geometry import ImageGeometry
from ..probe import Frames
from ..scan_path import ScanPath
from ..session import GuideSession, Phase
from ..validation import check_range
from ..voxel_map import VoxelMap
from .conversions import matrix_to_pose

PROBE_MESH = "package://freehand_us_guide/meshes/probe.stl"

# Voxel layers: one CUBE_LIST namespace each; NOT_DRAWN covers unknown voxels and hidden ones.
NOT_DRAWN = -1
BACKGROUND, INCLUSION, OBSTACLE, BLURRED = range(4)
LAYER_NAMES = ("background", "inclusion", "obstacle", "blurred")
LAYER_OF_STATE = np.full(256, NOT_DRAWN, dtype=np.int8)
LAYER_OF_STATE[[voxel_state.BACKGROUND, voxel_state.INCLUSION, voxel_state.OBSTACLE]] = [BACKGROUND, INCLUSION,
                                                                                         OBSTACLE]
# Hues far apart, so that the screenshot test (and the operator) can tell them apart: inclusion
# red at 0°, the suggested probe a raspberry red at about 340°, obstacle yellow, tracked probe teal.
LAYER_COLOURS = (ColorRGBA(0.12, 0.12, 0.12, 0.45),   # background: dark grey, sparse lattice
                 ColorRGBA(0.85, 0.07, 0.05, 1.0),    # inclusion
                 ColorRGBA(1.0, 0.82, 0.0, 1.0),      # obstacle
                 ColorRGBA(0.6, 0.3, 1.0, 0.9))       # blurred, whatever its class
BACKGROUND_CUBE = 0.6   # background voxels are drawn as smaller cubes: a dust that marks known space
SUGGESTED_COLOUR = ColorRGBA(1.0, 0.05, 0.35, 1.0)
GHOST_COLOUR = ColorRGBA(1.0, 0.05, 0.35, 0.35)
TRACKED_COLOUR = ColorRGBA(0.05, 0.75, 0.8, 1.0)
IMAGE_PLANE_COLOUR = ColorRGBA(0.85, 0.9, 1.0, 0.3)
ROI_COLOUR = ColorRGBA(0.9, 0.9, 0.9, 0.6)
TEXT_COLOUR = ColorRGBA(1.0, 1.0, 1.0, 1.0)


@dataclass(frozen=True)
class DisplayConfig:
    tile_size: float = 0.012           # m, xy edge of a voxel chunk (the thesis RoI: 10 × 10 tiles)
    background_spacing: float = 0.004  # m, lattice of the background voxels drawn (every 2nd voxel at least)
    refresh_points: int = 4000         # unchanged voxels re-sent per update for viewers that joined late
    ghost_speed: float = 0.04          # m/s of the handle point of the probe moving along the sweep
    trace_height: float = 0.08         # m up the handle where the path line is drawn
    chevron_spacing: float = 0.015     # m between the direction marks along the path line
    text_height: float = 0.007         # m, height of a capital letter of the status text

    def validate(self) -> None:
        check_range("display/tile_size", self.tile_size, 1e-3, 1.0)
        check_range("display/background_spacing", self.background_spacing, 0.0, 0.1)
        check_range("display/refresh_points", self.refresh_points, 0, 10_000_000)
        check_range("display/ghost_speed", self.ghost_speed, 1e-3, 10.0)
        check_range("display/trace_height", self.trace_height, 0.0, 0.5)
        check_range("display/chevron_spacing", self.chevron_spacing, 1e-3, 1.0)
        check_range("display/text_height", self.text_height, 1e-3, 0.1)


def voxel_layers(voxel_map: VoxelMap, background_stride: int) -> np.ndarray:
    """Layer drawn for each voxel (NOT_DRAWN for unknown and hidden voxels).

    Inclusion, obstacle and blurred voxels whose six neighbours all share their layer cannot be
    seen, so only the surface of a solid region is sent; background voxels are drawn on a
    lattice of ``background_stride`` voxels only, so that the inclusions show through.
    """
    state = voxel_map.state
    layers = LAYER_OF_STATE[state]
    layers[voxel_map.blurred & (state != voxel_state.UNKNOWN)] = BLURRED
    padded = np.pad(layers, 1, constant_values=NOT_DRAWN - 1)   # outside the map: always different
    inner = (slice(1, -1),) * 3
    enclosed = np.ones(layers.shape, dtype=bool)
    for axis in range(3):
        for lo, hi in ((0, -2), (2, None)):
            neighbour = list(inner)
            neighbour[axis] = slice(lo, hi)
            enclosed &= padded[tuple(neighbour)] == layers
    hidden = enclosed & (layers > BACKGROUND)
    off_lattice = np.ones(layers.shape, dtype=bool)
    off_lattice[::background_stride, ::background_stride, ::background_stride] = False
    hidden |= (layers == BACKGROUND) & off_lattice
    layers[hidden] = NOT_DRAWN
    return layers


def _at(position=(0.0, 0.0, 0.0)) -> Pose:
    """Identity orientation (a zero quaternion would make RViz warn and drop the marker)."""
    return Pose(position=Point(*map(float, position)), orientation=Quaternion(0.0, 0.0, 0.0, 1.0))


def _marker(ns: str, marker_id: int, kind: int, frame: str, stamp, colour: ColorRGBA,
            scale=(1.0, 1.0, 1.0)) -> Marker:
    return Marker(header=Header(frame_id=frame, stamp=stamp), ns=ns, id=marker_id, type=kind, action=Marker.ADD,
                  pose=_at(), scale=Vector3(*scale), color=colour)


def _delete(ns: str, marker_id: int, frame: str, stamp) -> Marker:
    return Marker(header=Header(frame_id=frame, stamp=stamp), ns=ns, id=marker_id, action=Marker.DELETE,
                  pose=_at())


def _points(xyz: np.ndarray) -> list[Point]:
    return [Point(x, y, z) for x, y, z in np.asarray(xyz, dtype=float).reshape(-1, 3).tolist()]


def _mesh(ns: str, marker_id: int, pose: np.ndarray, colour: ColorRGBA, frame: str, stamp) -> Marker:
    marker = _marker(ns, marker_id, Marker.MESH_RESOURCE, frame, stamp, colour)
    marker.pose = matrix_to_pose(pose)
    marker.mesh_resource = PROBE_MESH
    return marker


def image_outline(image: ImageGeometry, arc_steps: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Near and far edges of the imaged region in us_image (x lateral, y depth), each (k, 2)."""
    if image.kind == "linear":
        half = image.width / 2.0
        return np.array([[-half, 0.0], [half, 0.0]]), np.array([[-half, image.depth], [half, image.depth]])
    angles = np.linspace(-image.fan_angle / 2.0, image.fan_angle / 2.0, arc_steps)
    direction = np.stack([np.sin(angles), np.cos(angles)], axis=1)
    apex = np.array([0.0, -image.radius])        # the virtual apex lies above the face
    return apex + image.radius * direction, apex + (image.radius + image.depth) * direction


def image_plane_markers(image: ImageGeometry, frame: str, stamp) -> list[Marker]:
    """The imaged region as a translucent surface and its outline, frame-locked to us_image."""
    near, far = image_outline(image)
    near3, far3 = np.pad(near, ((0, 0), (0, 1))), np.pad(far, ((0, 0), (0, 1)))
    triangles = []
    for k in range(len(near) - 1):
        triangles += [near3[k], far3[k], far3[k + 1], near3[k], far3[k + 1], near3[k + 1]]
    surface = _marker("image_plane", 0, Marker.TRIANGLE_LIST, frame, stamp, IMAGE_PLANE_COLOUR)
    surface.points = _points(np.array(triangles))
    outline = _marker("image_plane", 1, Marker.LINE_STRIP, frame, stamp,
                      ColorRGBA(IMAGE_PLANE_COLOUR.r, IMAGE_PLANE_COLOUR.g, IMAGE_PLANE_COLOUR.b, 0.9),
                      (0.0005, 0.0, 0.0))
    outline.points = _points(np.concatenate([near3, far3[::-1], near3[:1]]))
    for marker in (surface, outline):
        marker.frame_locked = True
    return [surface, outline]


def roi_marker(voxel_map: VoxelMap, frame: str, stamp) -> Marker:
    """The edges of the region of interest, so that the map has a shape before any voxel is known."""
    lo, hi = voxel_map.bounds()
    corners = np.array([[(lo, hi)[(c >> a) & 1][a] for a in range(3)] for c in range(8)])
    edges = [(c, c | 1 << a) for c in range(8) for a in range(3) if not c >> a & 1]
    marker = _marker("roi", 0, Marker.LINE_LIST, frame, stamp, ROI_COLOUR, (0.0005, 0.0, 0.0))
    marker.points = _points(corners[np.array(edges).ravel()])
    return marker


class PathTrace:
    """The handle point of the probe along a path: where the line, the chevrons and the ghost go."""

    def __init__(self, path: ScanPath, height: float):
        self.path = path
        self.points = path.poses[:, :3, 3] + height * path.poses[:, :3, 2]
        steps = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        self.arc = np.concatenate([[0.0], np.cumsum(steps)])

    @property
    def length(self) -> float:
        return float(self.arc[-1])

    def point_at(self, s: float) -> np.ndarray:
        return np.array([np.interp(s, self.arc, self.points[:, a]) for a in range(3)])

    def index_at(self, s: float) -> int:
        """The waypoint nearest to arc length s."""
        return int(np.argmin(np.abs(self.arc - s)))

    def chevrons(self, spacing: float, size: float) -> np.ndarray:
        """Segment end points (2k, 3) of '>' marks pointing along the path every ``spacing``."""
        segments = []
        for s in np.arange(spacing / 2.0, self.length, spacing):
            tip = self.point_at(s)
            direction = tip - self.point_at(max(0.0, s - size))
            norm = np.linalg.norm(direction)
            if norm < 1e-9:
                continue
            direction /= norm
            side = np.cross(direction, [0.0, 0.0, 1.0])
            if np.linalg.norm(side) < 1e-6:
                side = np.cross(direction, [1.0, 0.0, 0.0])
            side /= np.linalg.norm(side)
            for sign in (-1.0, 1.0):
                segments += [tip - size * direction + sign * 0.6 * size * side, tip]
        return np.array(segments).reshape(-1, 3)


class GuideDisplay:
    """Everything the operator sees in RViz, as one MarkerArray per update (at most 5 Hz).

    The first update after ``reset`` starts with DELETEALL, which in RViz 1 clears every marker of
    the display, and sends all; later ones send what changed (see the module docstring).
    """

    def __init__(self, frames: Frames, image: ImageGeometry = ImageGeometry(),
                 config: DisplayConfig = DisplayConfig()):
        config.validate()
        self.frames = frames
        self.image = image
        self.config = config
        self.reset()

    def reset(self) -> None:
        """Forget what was sent: the next update clears the display and draws everything anew."""
        self._cleared = False
        self._layers: np.ndarray | None = None
        self._sent: dict[int, Marker] = {}    # chunk key → the CUBE_LIST last sent for it
        self._refresh_after = -1
        self._trace: PathTrace | None = None
        self._trace_start = 0.0

    def markers(self, voxel_map: VoxelMap, session: GuideSession, stamp, notice: str = "") -> MarkerArray:
        """The display; ``notice`` (the scanning-speed warning) goes under the status text."""
        frame = self.frames.map
        items = []
        if not self._cleared:
            items.append(Marker(header=Header(frame_id=frame, stamp=stamp), action=Marker.DELETEALL, pose=_at()))
            self._cleared = True
        items += self._voxel_updates(voxel_map, stamp)
        items.append(roi_marker(voxel_map, frame, stamp))
        items.append(self._tracked_probe(stamp))
        items += image_plane_markers(self.image, self.frames.image, stamp)
        items += self._path_markers(session, stamp)
        items.append(self._status(voxel_map, session, stamp, notice))
        return MarkerArray(markers=items)

    # --- voxels ----------------------------------------------------------------------------------
    def _tiling(self, voxel_map: VoxelMap) -> tuple[int, int, int]:
        """Voxels per tile edge, tiles along y, tiles in all."""
        edge = max(1, round(self.config.tile_size / voxel_map.voxel_size))
        nx, ny = (math.ceil(n / edge) for n in voxel_map.shape[:2])
        return edge, ny, nx * ny

    def _voxel_updates(self, voxel_map: VoxelMap, stamp) -> list[Marker]:
        stride = max(2, round(self.config.background_spacing / voxel_map.voxel_size))
        layers = voxel_layers(voxel_map, stride)
        previous = self._layers if self._layers is not None else np.full_like(layers, NOT_DRAWN)
        self._layers = layers
        edge, tiles_y, tiles = self._tiling(voxel_map)
        changed = np.flatnonzero(layers != previous)
        i, j, _ = np.unravel_index(changed, layers.shape)
        tile = (i // edge) * tiles_y + j // edge
        keys = set()
        for values in (previous.reshape(-1)[changed], layers.reshape(-1)[changed]):
            drawn = values != NOT_DRAWN
            keys.update(np.unique(values[drawn].astype(np.int64) * tiles + tile[drawn]).tolist())
        updates = []
        for key in sorted(keys):
            marker = self._chunk(voxel_map, layers, key, edge, tiles_y, tiles, stamp)
            if marker is not None:
                self._sent[key] = marker
                updates.append(marker)
            elif self._sent.pop(key, None) is not None:
                updates.append(_delete(f"voxels/{LAYER_NAMES[key // tiles]}", key % tiles, self.frames.map, stamp))
        return updates + self._refresh(keys, stamp)

    def _chunk(self, voxel_map, layers, key, edge, tiles_y, tiles, stamp) -> Marker | None:
        """The CUBE_LIST of one layer in one tile, None when it holds no voxel."""
        layer, tile = divmod(key, tiles)
        x0, y0 = (tile // tiles_y) * edge, (tile % tiles_y) * edge
        ijk = np.argwhere(layers[x0:x0 + edge, y0:y0 + edge, :] == layer)
        if len(ijk) == 0:
            return None
        size = voxel_map.voxel_size
        cube = BACKGROUND_CUBE * size if layer == BACKGROUND else size
        marker = _marker(f"voxels/{LAYER_NAMES[layer]}", tile, Marker.CUBE_LIST, self.frames.map, stamp,
                         LAYER_COLOURS[layer], (cube, cube, cube))
        marker.points = _points(voxel_map.origin + (ijk + [x0, y0, 0] + 0.5) * size)
        return marker

    def _refresh(self, just_sent: set[int], stamp) -> list[Marker]:
        """Unchanged chunks in turn, up to refresh_points voxels (at least one chunk)."""
        if self.config.refresh_points == 0 or not self._sent:
            return []
        keys = sorted(self._sent)
        start = bisect.bisect_right(keys, self._refresh_after)
        refreshed, points = [], 0
        for key in keys[start:] + keys[:start]:
            if points >= self.config.refresh_points:
                break
            if key in just_sent:
                continue
            marker = self._sent[key]
            marker.header.stamp = stamp
            refreshed.append(marker)
            points += len(marker.points)
            self._refresh_after = key
        return refreshed

    # --- probes and path --------------------------------------------------------------------------
    def _tracked_probe(self, stamp) -> Marker:
        """The probe mesh at the tracked pose: frame-locked to the probe frame, so RViz moves it with tf."""
        marker = _mesh("tracked_probe", 0, np.eye(4), TRACKED_COLOUR, self.frames.probe, stamp)
        marker.frame_locked = True
        return marker

    def _path_markers(self, session: GuideSession, stamp) -> list[Marker]:
        """Path line with its progress, direction chevrons and end arrow, suggested and ghost probes."""
        frame, path, cfg = self.frames.map, session.current, self.config
        now = stamp.to_sec()
        names = [("scan_path", 0), ("scan_path", 1), ("scan_path", 2), ("suggested_probe", 0),
                 ("suggested_probe", 1)]
        if path is None:
            self._trace = None
            return [_delete(ns, marker_id, frame, stamp) for ns, marker_id in names]
        if self._trace is None or self._trace.path is not path:
            self._trace, self._trace_start = PathTrace(path, cfg.trace_height), now
        trace = self._trace
        reached = session.progress.reached if session.progress is not None else np.zeros(len(path.poses), bool)

        if len(trace.points) >= 2:            # RViz puts a LINE_STRIP of one point in Error
            line = _marker("scan_path", 0, Marker.LINE_STRIP, frame, stamp, SUGGESTED_COLOUR, (0.0015, 0.0, 0.0))
            line.points = _points(trace.points)
            done = ColorRGBA(SUGGESTED_COLOUR.r, SUGGESTED_COLOUR.g, SUGGESTED_COLOUR.b, 0.3)
            line.colors = [done if r else SUGGESTED_COLOUR for r in reached]
            items = [line]
        else:
            items = [_delete("scan_path", 0, frame, stamp)]
        chevrons = trace.chevrons(cfg.chevron_spacing, 0.005)
        if len(chevrons):
            marks = _marker("scan_path", 1, Marker.LINE_LIST, frame, stamp, SUGGESTED_COLOUR, (0.0012, 0.0, 0.0))
            marks.points = _points(chevrons)
            items.append(marks)
        else:
            items.append(_delete("scan_path", 1, frame, stamp))
        if trace.length > 1e-4:
            arrow = _marker("scan_path", 2, Marker.ARROW, frame, stamp, SUGGESTED_COLOUR, (0.002, 0.006, 0.008))
            arrow.points = _points([trace.point_at(trace.length - min(trace.length, 0.012)), trace.points[-1]])
            items.append(arrow)
        else:
            items.append(_delete("scan_path", 2, frame, stamp))

        items.append(_mesh("suggested_probe", 0, path.anchor, SUGGESTED_COLOUR, frame, stamp))
        duration = max(1.0, trace.length / cfg.ghost_speed)
        s = ((now - self._trace_start) % duration) / duration * trace.length
        items.append(_mesh("suggested_probe", 1, path.poses[trace.index_at(s)], GHOST_COLOUR, frame, stamp))
        return items

    # --- status -----------------------------------------------------------------------------------
    def _status(self, voxel_map: VoxelMap, session: GuideSession, stamp, notice: str = "") -> Marker:
        """Phase, coverage and the next action in words, above the region of interest."""
        path = session.current
        head = f"{session.phase.value} | coverage {100.0 * voxel_map.coverage():.1f} %"
        if not math.isnan(session.remaining_coverage):
            head += f" | {100.0 * session.remaining_coverage:.1f} % more achievable"
        lines = [head]
        if path is not None:
            done = session.progress.fraction if session.progress is not None else 0.0
            lines += [f"next: {path.description}",
                      f"path {path.id} ({path.kind.name.lower()}): {100.0 * done:.0f} % done, "
                      f"about {path.expected_duration:.0f} s"]
        elif session.phase == Phase.DONE:
            lines.append("scan complete" + (f": {session.stop_reason}" if session.stop_reason else ""))
        else:
            lines.append("planning the next sweep")
        if notice:
            lines.append(f"SLOW DOWN - {notice}")
        low, top = voxel_map.bounds()
        centre = 0.5 * (low + top)
        marker = _marker("status", 0, Marker.TEXT_VIEW_FACING, self.frames.map, stamp, TEXT_COLOUR,
                         (0.0, 0.0, self.config.text_height))
        marker.pose = _at((centre[0], centre[1], top[2] + 0.14))
        marker.text = displayable("\n".join(lines))
        return marker


# RViz 1 renders marker text with glyphs of Latin-1 only (° and ± are in it, the minus sign is not).
_LATIN1_FOR = str.maketrans({"−": "-", "–": "-", "→": "->"})


# m from the path's anchor: beside the suggested probe's handle (the mesh is 0.17 m tall), on the
# side guide.rviz looks from (−y), so that the probe does not hide it.
DONE_BUTTON_OFFSET = (0.0, -0.06, 0.05)


def done_button(path: ScanPath, frame: str) -> InteractiveMarker:
    """RViz's "path done" control: a button over the suggested path; a click confirms that path
    (named ``path_<id>``, so a click on a button already replaced cannot confirm the next one)."""
    button = InteractiveMarker(name=f"path_{path.id}", description=f"path {path.id} done",
                               scale=0.05)
    button.header.frame_id = frame
    button.pose = _at(path.anchor[:3, 3] + DONE_BUTTON_OFFSET)
    sphere = Marker(type=Marker.SPHERE, scale=Vector3(0.025, 0.025, 0.025), color=ColorRGBA(0.1, 0.8, 0.2, 0.9))
    button.controls.append(InteractiveMarkerControl(interaction_mode=InteractiveMarkerControl.BUTTON,
                                                    always_visible=True, markers=[sphere],
                                                    name="done"))
    return button


def displayable(text: str) -> str:
    """The text with signs RViz cannot draw spelled in Latin-1 (anything else becomes '?')."""
    return text.translate(_LATIN1_FOR).encode("latin-1", "replace").decode("latin-1")
