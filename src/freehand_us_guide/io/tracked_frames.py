"""Tracked B-mode frames from a real source, in the product's frames (ROS-free).

A PLUS ``ImageToX`` matrix (and an OpenIGTLink IMAGE message's IJK→RAS matrix) is a general
affine map from pixel indices (i = column, j = row) to millimetres in frame X. The product
places pixel (u, v) at probe [(u − (W−1)/2)·s_u, 0, −v·s_v] (README "Frames"). So an affine A
is split into the spacings s_u = |A e_i|, s_v = |A e_j| and a rigid pose of the product's
``probe`` frame in X: x along the columns, z against the rows, origin at the top centre of
the image. Skew (columns and rows not at right angles) cannot be represented; it is measured
and returned so that a caller can refuse a bad calibration.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..geometry import ImageGeometry
from ..voxel_map import RoiConfig
from ..reconstruction import ReconstructionConfig
from .plus import PlusConfig, frame_transforms, read_plus_config, read_plus_sequence

MAX_SKEW = np.radians(5.0)   # columns and rows must be at right angles within this


def affine_image_pose(image_to_frame: np.ndarray, columns: int) -> tuple[np.ndarray, float, float, float]:
    """Split a pixel → metres affine (4 × 4) into (probe pose in that frame, s_u, s_v, skew rad).

    The pose's z axis is −(row direction), its x axis the column direction made orthogonal to z.
    """
    matrix = np.asarray(image_to_frame, dtype=float)
    if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
        raise ValueError("image-to-frame matrix must be a finite 4 × 4")
    a_u, a_v, origin = matrix[:3, 0], matrix[:3, 1], matrix[:3, 3]
    s_u, s_v = float(np.linalg.norm(a_u)), float(np.linalg.norm(a_v))
    if s_u <= 0.0 or s_v <= 0.0:
        raise ValueError("image-to-frame matrix has a zero pixel spacing")
    z = -a_v / s_v
    x = a_u / s_u
    skew = float(abs(np.pi / 2 - np.arccos(np.clip(np.dot(x, -z), -1.0, 1.0))))
    x = x - np.dot(x, z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2] = x, y, z
    pose[:3, 3] = origin + 0.5 * (columns - 1) * a_u
    return pose, s_u, s_v, skew


def image_corners(pose: np.ndarray, geometry: ImageGeometry) -> np.ndarray:
    """The four corner pixels of the image at a probe pose, (4, 3) in the pose's parent frame."""
    corners = geometry.pixel_to_probe([0, geometry.columns - 1, 0, geometry.columns - 1],
                                      [0, 0, geometry.rows - 1, geometry.rows - 1])
    return corners @ pose[:3, :3].T + pose[:3, 3]


def sweep_roi(poses, geometry: ImageGeometry, voxel_size: float, margin: float = 0.0,
              priority_boxes: tuple = ()) -> RoiConfig:
    """The axis-aligned box around every image plane of a sweep, grown by ``margin`` (m)."""
    poses = np.asarray(poses, dtype=float).reshape(-1, 4, 4)
    if len(poses) == 0:
        raise ValueError("a sweep region needs at least one tracked frame")
    points = np.concatenate([image_corners(p, geometry) for p in poses])
    lo, hi = points.min(axis=0) - margin, points.max(axis=0) + margin
    size = np.maximum(np.ceil((hi - lo) / voxel_size), 1) * voxel_size
    config = RoiConfig(center=tuple(float(c) for c in 0.5 * (lo + hi)), size=tuple(float(s) for s in size),
                       voxel_size=voxel_size, priority_boxes=priority_boxes)
    config.validate()
    return config


@dataclass
class TrackedFrames:
    """Frames (n × rows × columns uint8, PLUS orientation MF), probe poses in the reference frame
    (n × 4 × 4, metres), timestamps (s) and which frames are usable."""

    images: np.ndarray
    poses: np.ndarray
    stamps: np.ndarray
    valid: np.ndarray
    geometry: ImageGeometry
    skew: float = 0.0
    reference_frame: str = "Reference"


def plus_tracked_frames(sequence_path, config_path=None, reference: str | None = None,
                        spacing: tuple = (1.5e-4, 1.5e-4)) -> TrackedFrames:
    """A PLUS recording with its calibration, as the product registers it: the ImageToReference
    chain (io.plus.frame_transforms) split into the probe pose and the pixel spacing.

    Without a configuration the image is taken to be calibrated as the product's probe frame:
    ImageToProbe = diag(spacing_u, spacing_v, 1) (m per pixel), i.e. PLUS's Probe frame has its
    x along the columns and y along the rows, and the tracked frame chain ends in Reference.
    """
    sequence = read_plus_sequence(sequence_path)
    if config_path:
        config = read_plus_config(config_path)
    else:
        calibration = np.diag([spacing[0], spacing[1], 1.0, 1.0])
        config = PlusConfig(coordinate_definitions={("Image", "Probe"): calibration},
                            reconstruction=ReconstructionConfig())
    matrices, valid = frame_transforms(sequence, config, target=reference)
    images = sequence.images
    if images.dtype != np.uint8:
        raise ValueError(f"{sequence_path}: pixel type {images.dtype}, the product takes 8-bit B-mode")
    count, rows, columns = images.shape
    poses = np.tile(np.eye(4), (count, 1, 1))
    spacings = []
    skew = 0.0
    for index in range(count):
        pose, s_u, s_v, frame_skew = affine_image_pose(matrices[index], columns)
        poses[index] = pose
        skew = max(skew, frame_skew)
        if valid[index]:
            spacings.append((s_u, s_v))
    if not spacings:
        raise ValueError(f"{sequence_path}: no frame has a valid transform chain")
    s_u, s_v = np.median(np.array(spacings), axis=0)
    stamps = sequence.timestamps
    if stamps is None or not np.all(np.isfinite(stamps)) or np.any(np.diff(stamps) <= 0):
        stamps = np.arange(count, dtype=float) / 10.0    # no usable timestamps: 10 Hz
    origin, size = config.reconstruction.clip_origin, config.reconstruction.clip_size
    clipped = size[0] > 0 and size[1] > 0 and tuple(origin) + tuple(size) != (0, 0, columns, rows)
    geometry = ImageGeometry(rows=rows, columns=columns, spacing_u=float(s_u), spacing_v=float(s_v),
                             data_region=tuple(int(v) for v in (*origin, *size)) if clipped else ())
    return TrackedFrames(images=images, poses=poses, stamps=np.asarray(stamps, dtype=float), valid=valid,
                         geometry=geometry, skew=skew,
                         reference_frame=reference or config.reference_frame)


def geometry_params(geometry: ImageGeometry) -> dict:
    """The ``probe/image`` parameters of a geometry (config/probe.yaml layout)."""
    return {key: value for key, value in dataclasses.asdict(geometry).items()}
