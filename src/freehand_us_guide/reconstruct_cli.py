"""`reconstruct`: offline volume (and point cloud) from a PLUS sequence or a recorded session bag.

    reconstruct --plus-seq S.igs.mha --plus-config C.xml --out V.nii.gz
    reconstruct --bag session.bag --probe-config config/probe.yaml --out V.nrrd --points P.ply
    reconstruct --bag session.bag --probe-config config/probe.yaml --out V.nrrd --map map_after_path_007.npz

Settings come from the PLUS config (or the defaults for a bag) unless given on the command line.
The output format follows the extension (.nii, .nii.gz, .mha, .mhd, .nrrd; points .ply or .pcd).
With --map, a guidance-map snapshot is also written as a 3D Slicer labelmap (NRRD + colour table).
Every input is checked before any work; a bad one ends with one line on stderr and exit code 1.
"""
from __future__ import annotations

import argparse
import dataclasses
import itertools
import math
import pathlib
import sys
import tempfile
import time
import zipfile

import numpy as np
import yaml

from .config import from_mapping, load_yaml
from .geometry import ImageGeometry
from .image_analysis import ImageAnalyzer
from .io.map_io import load_map
from .io.plus import frame_transforms, read_plus_config, read_plus_sequence
from .io.volume_export import (POINT_CLOUD_SUFFIXES, VOLUME_SUFFIXES, export_guidance_labelmap,
                               save_point_cloud, save_volume)
from .reconstruction import (COMPOUNDINGS, INTERPOLATIONS, ReconstructionConfig, VolumeCompounder,
                             grid_from_frames, labelled_point_cloud, pixel_to_probe_matrix)

BAG_CHUNK_FRAMES = 256  # frames decoded from a bag at a time (bounds memory on long sessions)
PROGRESS_STEPS = 10     # progress lines while compounding: every 10 % of the frames


class InputError(ValueError):
    """A bad input found before any work; its message is the one line reconstruct prints."""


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
    parser.add_argument("--map", metavar="M",
                        help="guidance-map snapshot (.npz, calculation_node's map_after_path_*.npz) to write "
                             "as a 3D Slicer labelmap too")
    parser.add_argument("--labelmap", metavar="PREFIX",
                        help="with --map: write PREFIX-label.nrrd and PREFIX-label_ColorTable.ctbl "
                             "(default: --out without its extension)")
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


class _Progress:
    """Prints ``reconstruct: 40 % (84/210 frames)`` each time another 10 % of the frames is in."""

    def __init__(self, total: int):
        self.total, self.done, self.shown = total, 0, 0

    def slices(self, most: int | None = None) -> list[slice]:
        """Consecutive frame ranges covering all frames, each ending on a 10 % step or after
        ``most`` frames, so that every step is reported when it is reached."""
        ends = {math.ceil(self.total * k / PROGRESS_STEPS) for k in range(1, PROGRESS_STEPS + 1)}
        if most:
            ends |= set(range(most, self.total, most))
        starts = [0] + sorted(ends)[:-1]
        return [slice(a, b) for a, b in zip(starts, sorted(ends)) if b > a]

    def add(self, frames: int) -> None:
        self.done += frames
        step = min(PROGRESS_STEPS, self.done * PROGRESS_STEPS // max(self.total, 1))
        if step > self.shown:
            self.shown = step
            print(f"reconstruct: {100 * step // PROGRESS_STEPS} % ({self.done}/{self.total} frames)", flush=True)


def _check_file(path: str | None, what: str) -> None:
    if path is not None and not pathlib.Path(path).is_file():
        raise InputError(f"{path}: no such {what}" if not pathlib.Path(path).exists()
                         else f"{path}: not a file ({what} expected)")


def _check_writable(path: str | None) -> None:
    """The folder of ``path`` exists and a file can be created in it (a real write, so that a
    read-only file system is found too, whoever runs this)."""
    if path is None:
        return
    folder = pathlib.Path(path).parent
    if not folder.is_dir():
        raise InputError(f"{path}: output folder {folder} does not exist")
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".reconstruct-", suffix=".tmp"):
            pass
    except OSError as error:
        raise InputError(f"{path}: output folder {folder} cannot be written: {error.strerror or error}") from None


def _labelmap_prefix(args) -> str | None:
    if args.map is None:
        return None
    if args.labelmap:
        return args.labelmap
    name = args.out
    for suffix in VOLUME_SUFFIXES:
        if name.lower().endswith(suffix):
            return name[: -len(suffix)]
    return name


def _check_arguments(args) -> None:
    """What needs nothing but the command line (a SystemExit with one line, as argparse's)."""
    for path, allowed in ((args.out, VOLUME_SUFFIXES), (args.points, POINT_CLOUD_SUFFIXES)):
        if path and not path.lower().endswith(allowed):
            raise SystemExit(f"reconstruct: {path} must end in one of {', '.join(allowed)}")
    if args.plus_seq and not args.plus_config:
        raise SystemExit("reconstruct: --plus-seq needs --plus-config")
    if args.bag and not args.probe_config:
        raise SystemExit("reconstruct: --bag needs --probe-config (the package's config/probe.yaml)")
    if args.labelmap and not args.map:
        raise SystemExit("reconstruct: --labelmap needs --map (a guidance-map snapshot .npz)")


def _check_files(args) -> None:
    _check_file(args.plus_seq, "PLUS sequence file")
    _check_file(args.plus_config, "PLUS configuration file")
    _check_file(args.bag, "bag file")
    _check_file(args.probe_config, "probe configuration file")
    _check_file(args.map, "guidance-map snapshot")
    prefix = _labelmap_prefix(args)
    for path in (args.out, args.points, prefix and prefix + "-label.nrrd"):
        _check_writable(path)


def _load_map(args):
    if args.map is None:
        return None
    try:
        return load_map(args.map)
    except (ValueError, zipfile.BadZipFile, KeyError, EOFError) as error:
        text = str(error)
        if not text.startswith(str(args.map)):
            text = f"{args.map}: not a guidance-map snapshot (.npz from calculation_node): {text}"
        raise InputError(text) from None


def _prepare_plus(args) -> dict:
    """Read and check the PLUS inputs: frames, transforms, settings."""
    sequence = read_plus_sequence(args.plus_seq)
    plus = read_plus_config(args.plus_config)
    config = _apply_overrides(plus.reconstruction, args)
    matrices, valid = frame_transforms(sequence, plus)
    if not np.any(valid):
        raise InputError(f"{args.plus_seq}: no frame has a valid transform to the reference frame")
    return {"sequence": sequence, "config": config, "matrices": matrices, "valid": valid}


def _run_plus(args, prepared: dict) -> tuple:
    frames, matrices, valid = prepared["sequence"].images, prepared["matrices"], prepared["valid"]
    config = prepared["config"]
    rows, columns = frames.shape[1:]
    grid = grid_from_frames(matrices[valid], rows, columns, config)
    compounder = VolumeCompounder(grid, config, rows, columns, dtype=frames.dtype)
    collector = None
    if args.points:
        geometry = _plus_geometry(matrices[valid][0], rows, columns)
        collector = _PointCollector(geometry, args.point_thinning or min(config.spacing))
    progress = _Progress(len(frames))
    for part in progress.slices():
        compounder.add(frames[part], matrices[part], valid[part])
        if collector is not None:
            collector.add(frames[part], matrices[part], valid[part])
        progress.add(len(frames[part]))
    return compounder.result(), collector, len(frames)


def _load_probe(path: str) -> tuple[ImageGeometry, str, str]:
    try:
        probe = load_yaml(path)
    except yaml.YAMLError as error:
        raise InputError(f"{path}: not valid YAML: {' '.join(str(error).split())}") from None
    if not isinstance(probe, dict):
        raise InputError(f"{path}: a probe YAML mapping (frames, image) is needed, got {type(probe).__name__}")
    if "probe" in probe and "image" not in probe and isinstance(probe["probe"], dict):
        probe = probe["probe"]   # the ROS parameter file with its namespace
    try:
        geometry = from_mapping(ImageGeometry, probe.get("image"), "image")
    except (TypeError, ValueError) as error:
        raise InputError(f"{path}: {error}") from None
    frames_names = probe.get("frames") or {}
    return geometry, frames_names.get("map", "map"), frames_names.get("probe", "probe")


def _run_bag(args) -> tuple:
    from .ros import bag_io   # ROS only for --bag

    geometry, reference_frame, probe_frame = _load_probe(args.probe_config)
    config = _apply_overrides(ReconstructionConfig(), args)
    pixel_to_probe = pixel_to_probe_matrix(geometry)
    with bag_io.session_bag(args.bag) as bag:
        bag_io.check_session_bag(bag, args.bag, args.image_topic)
        poses = bag_io.read_bag_poses(bag, args.image_topic, reference_frame, probe_frame)
        valid = np.all(np.isfinite(poses), axis=(1, 2))
        if not np.any(valid):
            raise InputError(f"{args.bag}: no image on {args.image_topic} has a {reference_frame} → "
                             f"{probe_frame} pose on /tf at its stamp")
        next(bag_io.iter_bag_images(bag, args.bag, args.image_topic, geometry.rows, geometry.columns))
        # Every input is checked (the first image's encoding and size too): the work starts.
        matrices = np.where(valid[:, None, None], poses, np.eye(4)) @ pixel_to_probe
        grid = grid_from_frames(matrices[valid], geometry.rows, geometry.columns, config)
        compounder = VolumeCompounder(grid, config, geometry.rows, geometry.columns,
                                      mask=geometry.fan_mask())
        collector = (_PointCollector(geometry, args.point_thinning or min(config.spacing))
                     if args.points else None)
        progress = _Progress(len(poses))
        images = bag_io.iter_bag_images(bag, args.bag, args.image_topic, geometry.rows, geometry.columns)
        for part in progress.slices(BAG_CHUNK_FRAMES):
            chunk = np.stack(list(itertools.islice(images, part.stop - part.start)))
            compounder.add(chunk, matrices[part], valid[part])
            if collector is not None:
                collector.add(chunk, matrices[part], valid[part])
            progress.add(len(chunk))
    return compounder.result(), collector, len(poses)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    _check_arguments(args)
    began = time.perf_counter()
    try:
        # Every input is read and checked before the work: the files, the output folders, the
        # configs, the sequence or the bag's index and poses, the map snapshot.
        _check_files(args)
        voxel_map = _load_map(args)
        if args.plus_seq:
            prepared = _prepare_plus(args)
            result, collector, frames = _run_plus(args, prepared)
        else:
            result, collector, frames = _run_bag(args)
        save_volume(args.out, result.volume)
    except (ValueError, OSError) as error:   # InputError, BagImageError, format errors
        print(f"reconstruct: {' '.join(str(error).split())}", file=sys.stderr)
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
    if voxel_map is not None:
        labels, table = export_guidance_labelmap(voxel_map, _labelmap_prefix(args))
        print(f"reconstruct: guidance map {args.map} → labelmap {labels}, colour table {table}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
