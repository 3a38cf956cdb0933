"""`reconstruct`: offline volume (and point cloud) from a PLUS sequence or a recorded session bag.

    reconstruct --plus-seq S.igs.mha --plus-config C.xml --out V.nii.gz
    reconstruct --bag session.bag --probe-config config/probe.yaml --out V.mha --points P.ply

Settings come from the PLUS config (or the defaults for a bag) unless given on the command line.
The output format follows the extension (.nii, .nii.gz, .mha, .mhd; points .ply or .pcd).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import numpy as np

from .config import from_mapping, load_yaml
from .geometry import ImageGeometry, make_pose, matrix_from_quaternion
from .image_analysis import ImageAnalyzer
from .io.plus import frame_transforms, read_plus_config, read_plus_sequence
from .io.volume_export import POINT_CLOUD_SUFFIXES, VOLUME_SUFFIXES, save_point_cloud, save_volume
from .reconstruction import (COMPOUNDINGS, INTERPOLATIONS, ReconstructionConfig, VolumeCompounder,
                             grid_from_frames, labelled_point_cloud, pixel_to_probe_matrix, reconstruct)

BAG_CHUNK_FRAMES = 256  # frames decoded from a bag at a time (bounds memory on long sessions)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="reconstruct", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--plus-seq", metavar="S", help="PLUS sequence metafile (.igs.mha, .mha, .mhd)")
    source.add_argument("--bag", metavar="B", help="rosbag of a session (/us/image, /tf, /tf_static)")
    parser.add_argument("--plus-config", metavar="C", help="PLUS configuration XML (with --plus-seq)")
    parser.add_argument("--probe-config", metavar="Y", help="probe YAML with image geometry (with --bag)")
    parser.add_argument("--out", metavar="V", required=True, help="volume file: " + ", ".join(VOLUME_SUFFIXES))
    parser.add_argument("--spacing", type=float, metavar="M", help="voxel size in metres (all axes)")
    parser.add_argument("--interpolation", choices=INTERPOLATIONS)
    parser.add_argument("--compounding", choices=COMPOUNDINGS)
    parser.add_argument("--fill-holes", action=argparse.BooleanOptionalAction, default=None,
                        help="fill voxels no pixel reached (PLUS kernels; STICK when the config has none)")
    parser.add_argument("--points", metavar="P",
                        help="also write inclusion and obstacle pixels as a point cloud (.ply, .pcd)")
    parser.add_argument("--point-thinning", type=float, metavar="M",
                        help="keep one point per label and cube of this size in metres (default: spacing)")
    parser.add_argument("--image-topic", default="/us/image", help="bag image topic (mono8)")
    return parser


def _apply_overrides(config: ReconstructionConfig, args) -> ReconstructionConfig:
    changes = {}
    if args.spacing is not None:
        changes["spacing"] = (args.spacing,) * 3
    if args.interpolation is not None:
        changes["interpolation"] = args.interpolation
    if args.compounding is not None:
        changes["compounding"] = args.compounding
    if args.fill_holes is not None:
        changes["fill_holes"] = args.fill_holes
        if args.fill_holes and not config.hole_filling:
            changes["hole_filling"] = ReconstructionConfig().hole_filling
    config = dataclasses.replace(config, **changes)
    config.validate()
    return config


def _plus_geometry(pixel_to_reference: np.ndarray, rows: int, columns: int) -> ImageGeometry:
    """ImageGeometry with the pixel size of a PLUS frame (for the pixel classifier): the column
    lengths of its pixel → reference matrix, since everything after ImageToProbe is rigid."""
    spacing_u, spacing_v = np.linalg.norm(pixel_to_reference[:3, :2], axis=0)
    return ImageGeometry(rows=rows, columns=columns, spacing_u=float(spacing_u), spacing_v=float(spacing_v))


class _PointCollector:
    """Classifies frames and keeps their thinned inclusion and obstacle points."""

    def __init__(self, geometry: ImageGeometry, thinning: float):
        self.analyzer = ImageAnalyzer(geometry)
        self.thinning = thinning
        self.points, self.labels = [], []

    def add(self, frames: np.ndarray, pixel_to_reference: np.ndarray, valid: np.ndarray) -> None:
        labels = np.stack([self.analyzer.analyze(np.ascontiguousarray(f, dtype=np.uint8)).states
                           for f in frames])
        points, point_labels = labelled_point_cloud(labels, pixel_to_reference, valid=valid,
                                                    thinning=self.thinning)
        self.points.append(points)
        self.labels.append(point_labels)

    def save(self, path: str) -> int:
        points = np.concatenate(self.points) if self.points else np.zeros((0, 3))
        labels = np.concatenate(self.labels) if self.labels else np.zeros(0, dtype=np.uint8)
        save_point_cloud(path, points, labels)
        return len(points)


def _run_plus(args) -> tuple:
    if not args.plus_config:
        raise SystemExit("reconstruct: --plus-seq needs --plus-config")
    sequence = read_plus_sequence(args.plus_seq)
    plus = read_plus_config(args.plus_config)
    config = _apply_overrides(plus.reconstruction, args)
    matrices, valid = frame_transforms(sequence, plus)
    frames = sequence.images
    result = reconstruct(frames, matrices, config, valid=valid)
    collector = None
    if args.points:
        geometry = _plus_geometry(matrices[valid][0], *frames.shape[1:])
        collector = _PointCollector(geometry, args.point_thinning or min(config.spacing))
        collector.add(frames, matrices, valid)
    return result, collector, len(frames)


def _transform_matrix(transform) -> np.ndarray:
    t, q = transform.translation, transform.rotation
    return make_pose(matrix_from_quaternion([q.x, q.y, q.z, q.w]), [t.x, t.y, t.z])


def _as_transform_stamped(recorded):
    """Copy a bag's TransformStamped (rosbag gives its own generated class) into the real message
    type, which tf2 expects."""
    from geometry_msgs.msg import Quaternion, TransformStamped, Vector3

    message = TransformStamped()
    message.header.stamp = recorded.header.stamp
    message.header.frame_id = recorded.header.frame_id
    message.child_frame_id = recorded.child_frame_id
    t, q = recorded.transform.translation, recorded.transform.rotation
    message.transform.translation = Vector3(t.x, t.y, t.z)
    message.transform.rotation = Quaternion(q.x, q.y, q.z, q.w)
    return message


def read_bag_poses(bag, image_topic: str, reference_frame: str, probe_frame: str) -> np.ndarray:
    """The reference → probe pose at the stamp of each image on ``image_topic`` (n × 4 × 4,
    metres; NaN where tf cannot answer), from the bag's /tf and /tf_static."""
    import rospy
    import tf2_ros

    start, end = bag.get_start_time(), bag.get_end_time()
    buffer = tf2_ros.BufferCore(rospy.Duration(max(end - start, 0.0) + 10.0))
    for topic, message, _ in bag.read_messages(topics=["/tf", "/tf_static"]):
        for recorded in message.transforms:
            transform = _as_transform_stamped(recorded)
            if topic == "/tf_static":
                buffer.set_transform_static(transform, "bag")
            else:
                buffer.set_transform(transform, "bag")
    poses = []
    for _, message, _ in bag.read_messages(topics=[image_topic]):
        try:
            found = buffer.lookup_transform_core(reference_frame, probe_frame, message.header.stamp)
            poses.append(_transform_matrix(found.transform))
        except (tf2_ros.LookupException, tf2_ros.ExtrapolationException, tf2_ros.ConnectivityException):
            poses.append(np.full((4, 4), np.nan))
    return np.array(poses).reshape(-1, 4, 4)


def _image_array(message, geometry: ImageGeometry) -> np.ndarray:
    if message.encoding != "mono8":
        raise ValueError(f"image encoding {message.encoding!r}, reconstruct needs mono8")
    if (message.height, message.width) != (geometry.rows, geometry.columns):
        raise ValueError(f"image is {message.height} × {message.width}, the probe config says "
                         f"{geometry.rows} × {geometry.columns}")
    rows = np.frombuffer(message.data, dtype=np.uint8).reshape(message.height, message.step)
    return rows[:, : message.width]


def _run_bag(args) -> tuple:
    try:
        import rosbag
    except ImportError as error:
        raise SystemExit(f"reconstruct: --bag needs the ROS 'rosbag' Python package "
                         f"(Debian: python3-rosbag): {error}")
    if not args.probe_config:
        raise SystemExit("reconstruct: --bag needs --probe-config (the package's config/probe.yaml)")
    probe = load_yaml(args.probe_config)
    geometry = from_mapping(ImageGeometry, probe.get("image"), "image")
    frames_names = probe.get("frames", {})
    reference_frame, probe_frame = frames_names.get("map", "map"), frames_names.get("probe", "probe")
    config = _apply_overrides(ReconstructionConfig(), args)
    pixel_to_probe = pixel_to_probe_matrix(geometry)
    with rosbag.Bag(args.bag) as bag:
        poses = read_bag_poses(bag, args.image_topic, reference_frame, probe_frame)
        if len(poses) == 0:
            raise SystemExit(f"reconstruct: no message on {args.image_topic} in {args.bag}")
        valid = np.all(np.isfinite(poses), axis=(1, 2))
        matrices = np.where(valid[:, None, None], poses, np.eye(4)) @ pixel_to_probe
        grid = grid_from_frames(matrices[valid], geometry.rows, geometry.columns, config)
        compounder = VolumeCompounder(grid, config, geometry.rows, geometry.columns,
                                      mask=geometry.fan_mask())
        collector = (_PointCollector(geometry, args.point_thinning or min(config.spacing))
                     if args.points else None)
        chunk, first = [], 0

        def flush() -> None:
            part = slice(first, first + len(chunk))
            compounder.add(np.stack(chunk), matrices[part], valid[part])
            if collector is not None:
                collector.add(np.stack(chunk), matrices[part], valid[part])

        for _, message, _ in bag.read_messages(topics=[args.image_topic]):
            chunk.append(_image_array(message, geometry))
            if len(chunk) == BAG_CHUNK_FRAMES:
                flush()
                first, chunk = first + len(chunk), []
        if chunk:
            flush()
    return compounder.result(), collector, len(poses)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    for path, allowed in ((args.out, VOLUME_SUFFIXES), (args.points, POINT_CLOUD_SUFFIXES)):
        if path and not path.lower().endswith(allowed):
            raise SystemExit(f"reconstruct: {path} must end in one of {', '.join(allowed)}")
    began = time.perf_counter()
    try:
        result, collector, frames = _run_plus(args) if args.plus_seq else _run_bag(args)
        save_volume(args.out, result.volume)
    except (ValueError, OSError) as error:
        print(f"reconstruct: {error}", file=sys.stderr)
        return 1
    grid = result.volume.grid
    print(f"reconstruct: {result.frames_used}/{frames} frames → {args.out}: "
          f"{' × '.join(map(str, grid.shape))} voxels of {' × '.join(f'{s * 1e3:g}' for s in grid.spacing)} mm, "
          f"origin {np.round(np.asarray(grid.origin) * 1e3, 3).tolist()} mm, "
          f"{np.count_nonzero(result.accumulation)} voxels hit, {result.voxels_filled} filled "
          f"({time.perf_counter() - began:.2f} s)")
    if collector is not None:
        count = collector.save(args.points)
        print(f"reconstruct: {count} inclusion and obstacle points → {args.points}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
