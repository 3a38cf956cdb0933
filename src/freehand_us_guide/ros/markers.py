"""RViz markers of the guidance display: voxels by class, the suggested path and probe, status."""
from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Point, Vector3
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from .. import voxel_state
from ..scan_path import ScanPath
from ..session import GuideSession
from ..voxel_map import VoxelMap
from .conversions import matrix_to_pose

PROBE_MESH = "package://freehand_us_guide/meshes/probe.stl"
# Voxel colours by class (unknown voxels are not drawn).
VOXEL_COLOURS = {
    int(voxel_state.BACKGROUND): ColorRGBA(0.25, 0.25, 0.25, 0.15),
    int(voxel_state.INCLUSION): ColorRGBA(0.9, 0.1, 0.1, 0.9),
    int(voxel_state.OBSTACLE): ColorRGBA(1.0, 0.85, 0.0, 1.0),
}
BLURRED_COLOUR = ColorRGBA(0.2, 0.6, 1.0, 0.9)
SUGGESTED_COLOUR = ColorRGBA(0.9, 0.05, 0.05, 1.0)
GHOST_COLOUR = ColorRGBA(0.9, 0.4, 0.4, 0.35)
TRACKED_COLOUR = ColorRGBA(0.2, 0.8, 0.3, 1.0)
IDENTITY = matrix_to_pose(np.eye(4))


def _marker(ns: str, marker_id: int, kind: int, frame: str, stamp) -> Marker:
    marker = Marker(header=Header(frame_id=frame, stamp=stamp), ns=ns, id=marker_id, type=kind,
                    action=Marker.ADD)
    marker.pose = IDENTITY
    marker.scale = Vector3(1.0, 1.0, 1.0)
    return marker


def voxel_markers(voxel_map: VoxelMap, frame: str, stamp) -> list[Marker]:
    """One CUBE_LIST per class; blurred voxels in their own colour whatever their class."""
    markers = []
    state = voxel_map.state
    for marker_id, (value, colour) in enumerate(VOXEL_COLOURS.items()):
        selected = (state == value) & ~voxel_map.blurred
        markers.append(_cube_list("voxels", marker_id, voxel_map, np.flatnonzero(selected), colour, frame, stamp))
    markers.append(_cube_list("voxels", len(VOXEL_COLOURS), voxel_map, np.flatnonzero(voxel_map.blurred),
                              BLURRED_COLOUR, frame, stamp))
    return markers


def _cube_list(ns, marker_id, voxel_map, flat, colour, frame, stamp) -> Marker:
    marker = _marker(ns, marker_id, Marker.CUBE_LIST, frame, stamp)
    size = voxel_map.voxel_size
    marker.scale = Vector3(size, size, size)
    marker.color = colour
    marker.points = [Point(*c) for c in voxel_map.centers_of(flat).tolist()]
    return marker


def path_markers(path: ScanPath, frame: str, stamp, ghost_index: int) -> list[Marker]:
    """The path line, the suggested probe (red) at the anchor and a ghost probe along the sweep."""
    line = _marker("scan_path", 0, Marker.LINE_STRIP, frame, stamp)
    line.scale = Vector3(0.0015, 0.0, 0.0)
    line.color = SUGGESTED_COLOUR
    tips = [p[:3, 3] + 0.01 * p[:3, 2] for p in path.poses]   # drawn 1 cm above the skin
    line.points = [Point(*map(float, t)) for t in tips]
    arrow = _marker("scan_path", 1, Marker.ARROW, frame, stamp)
    arrow.scale = Vector3(0.002, 0.004, 0.006)
    arrow.color = SUGGESTED_COLOUR
    arrow.points = [Point(*map(float, tips[max(0, len(tips) - 2)])), Point(*map(float, tips[-1]))]
    anchor = _mesh("suggested_probe", 0, path.anchor, SUGGESTED_COLOUR, frame, stamp)
    ghost = _mesh("suggested_probe", 1, path.poses[ghost_index % len(path.poses)], GHOST_COLOUR, frame, stamp)
    return [line, arrow, anchor, ghost]


def _mesh(ns, marker_id, pose, colour, frame, stamp) -> Marker:
    marker = _marker(ns, marker_id, Marker.MESH_RESOURCE, frame, stamp)
    marker.pose = matrix_to_pose(pose)
    marker.mesh_resource = PROBE_MESH
    marker.color = colour
    return marker


def tracked_probe_marker(probe_frame: str, stamp) -> Marker:
    """The probe mesh at the tracked pose: frame-locked to the probe frame."""
    marker = _mesh("tracked_probe", 0, np.eye(4), TRACKED_COLOUR, probe_frame, stamp)
    marker.frame_locked = True
    return marker


def status_marker(text: str, position, frame: str, stamp) -> Marker:
    marker = _marker("status", 0, Marker.TEXT_VIEW_FACING, frame, stamp)
    marker.pose.position = Point(*map(float, position))
    marker.scale.z = 0.008
    marker.color = ColorRGBA(1.0, 1.0, 1.0, 1.0)
    marker.text = text
    return marker


class GuideDisplay:
    """Everything the operator sees in RViz, as one MarkerArray per update."""

    def __init__(self, frames):
        self.frames = frames
        self.ghost_index = 0

    def markers(self, voxel_map: VoxelMap, session: GuideSession, stamp) -> MarkerArray:
        frame = self.frames.map
        items = voxel_markers(voxel_map, frame, stamp)
        items.append(tracked_probe_marker(self.frames.probe, stamp))
        current = session.current
        if current is not None:
            self.ghost_index += 1
            items += path_markers(current, frame, stamp, self.ghost_index)
        text = (f"{session.phase.value}  coverage {100 * voxel_map.coverage():.1f} %\n"
                f"{current.description if current is not None else 'done'}")
        top = voxel_map.origin + np.asarray(voxel_map.shape) * voxel_map.voxel_size
        items.append(status_marker(text, (0.0, top[1] + 0.02, top[2] + 0.04), frame, stamp))
        return MarkerArray(markers=items)
