"""`analyze`: the calculation node's image analysis run offline on a recording.

    analyze --plus-seq S.igs.mha [--plus-config C.xml] --out DIR
    analyze --bag B.bag --image-topic /us/image --spacing 0.15 --out DIR
    analyze --images 'frames/*.png' --spacing 0.1,0.12 --kind curvilinear --out DIR

Writes DIR/labels.mha (uint8 voxel-state codes 0 unknown, 1 background, 2 inclusion,
3 obstacle; the input's DimSize and pixel order, PLUS per-frame fields kept), DIR/overlay_NNNN.png
(frame and labels side by side) and DIR/summary.json (per-frame fractions by state, geometry,
region, config, frames/s). Frames are analysed in PLUS's MF orientation (row 0 at the
transducer); --region and the PLUS clip rectangle are in that orientation too. Bad input is one
line on stderr and exit status 2.
"""
from __future__ import annotations

import argparse
import dataclasses
import glob
import json
import os
import pathlib
import sys
import tempfile
import time

import cv2
import numpy as np

from . import voxel_state
from .config import from_mapping, load_yaml
from .geometry import ImageGeometry
from .image_analysis import AnalysisConfig, ImageAnalyzer
from .image_region import detect_region, rectangle_mask
from .io.metaimage import MetaImage, read_metaimage, write_metaimage
from .io.plus import plus_sequence, read_plus_config, reorient_to_mf

MM = 1e-3
EXIT_BAD_INPUT = 2
STATE_NAMES = tuple(voxel_state.NAMES[code] for code in sorted(voxel_state.NAMES))
FLAG_NAMES = ("shadow", "blurred", "weak")
# Overlay colours, BGR (OpenCV).
STATE_COLOURS = {int(voxel_state.UNKNOWN): (0, 0, 0), int(voxel_state.BACKGROUND): (128, 128, 128),
                 int(voxel_state.INCLUSION): (0, 0, 230), int(voxel_state.OBSTACLE): (0, 230, 255)}
SHADOW_COLOUR = (110, 20, 0)      # dark blue tint
BLURRED_COLOUR = (255, 0, 255)    # magenta
WEAK_COLOUR = (255, 255, 0)       # cyan
REGION_COLOUR = (0, 200, 0)       # outline of the analysed region on the frame


class BadInput(Exception):
    """Input analyze refuses; printed as one line 'analyze: <message>'."""


@dataclasses.dataclass
class Source:
    """Frames in analysis (MF) orientation and how to write labels back in the input's order."""

    frames: np.ndarray                     # (n, rows, columns) uint8
    kind: str                              # plus | bag | images
    description: str
    orientation: str = "MF"                # PLUS UltrasoundImageOrientation of the file
    dims: tuple = ()                       # the input's DimSize (metaimage order)
    fields: dict = dataclasses.field(default_factory=dict)   # PLUS header fields to keep
    meta_spacing: tuple = ()               # the input MetaImage's ElementSpacing, Offset, direction
    meta_offset: tuple = ()
    meta_direction: np.ndarray | None = None
    names: list = dataclasses.field(default_factory=list)    # PNG file names


def default_config_path() -> pathlib.Path:
    """config/guide.yaml of the source tree (also the devel space), else of the installed package."""
    path = pathlib.Path(__file__).resolve().parents[2] / "config" / "guide.yaml"
    if path.is_file():
        return path
    try:
        import rospkg
        return pathlib.Path(rospkg.RosPack().get_path("freehand_us_guide")) / "config" / "guide.yaml"
    except Exception:  # noqa: BLE001 - no ROS: report the source-tree path as missing
        return path


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line 'analyze: ...' and exit status 2, like every other bad input."""

    def error(self, message: str):
        self.exit(EXIT_BAD_INPUT, f"analyze: {message} (see analyze --help)\n")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="analyze", description=__doc__.splitlines()[0],
                     epilog="\n".join(__doc__.splitlines()[1:]),
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--plus-seq", metavar="S", help="PLUS sequence metafile (.igs.mha, .mha, .mhd), uint8")
    source.add_argument("--bag", metavar="B", help="rosbag with sensor_msgs/Image frames (with --image-topic)")
    source.add_argument("--images", metavar="GLOB", help="8-bit image files, e.g. 'DIR/*.png' (sorted)")
    parser.add_argument("--plus-config", metavar="C", help="PLUS configuration XML: pixel size, clip rectangle")
    parser.add_argument("--image-topic", metavar="T", help="image topic of --bag")
    parser.add_argument("--spacing", metavar="MM", help="pixel size in mm: one number, or 'U,V' (column, row)")
    parser.add_argument("--region", default="auto", metavar="R",
                        help="auto (detected over all frames, within the clip rectangle), none, or X,Y,W,H")
    parser.add_argument("--kind", choices=("linear", "curvilinear"), default="linear")
    parser.add_argument("--radius", type=float, metavar="MM",
                        help="curvilinear: apex distance above row 0 (default: estimated from the sector)")
    parser.add_argument("--fan-angle", type=float, metavar="DEG",
                        help="curvilinear: full opening angle (default: estimated from the sector)")
    parser.add_argument("--orientation", choices=("MF", "MN", "UF", "UN"),
                        help="PLUS sequence: the frames' orientation, overriding the file's "
                             "UltrasoundImageOrientation (M/U: marked side at column 0 or not; F/N: row 0 "
                             "nearest the transducer or farthest)")
    parser.add_argument("--every", type=int, default=1, metavar="N", help="analyse every Nth frame")
    parser.add_argument("--overlays", type=int, default=10, metavar="K", help="at most K overlay PNGs")
    parser.add_argument("--config", default=None, metavar="Y",
                        help="YAML with an 'analysis:' section (default: the package's config/guide.yaml)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory")
    return parser


# --- input checks -------------------------------------------------------------------------------

def _spacing_option(text: str | None) -> tuple | None:
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise BadInput(f"--spacing {text!r}: expected one number or 'U,V' in mm") from None
    if len(values) == 1:
        values *= 2
    if len(values) != 2 or not all(np.isfinite(v) and 0 < v < 100 for v in values):
        raise BadInput(f"--spacing {text!r}: expected one or two positive sizes in mm")
    return values[0] * MM, values[1] * MM


def _region_option(text: str) -> str | tuple:
    if text in ("auto", "none"):
        return text
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4 or values[2] <= 0 or values[3] <= 0 or min(values[:2]) < 0:
        raise BadInput(f"--region {text!r}: expected auto, none or X,Y,W,H (pixels, W and H > 0)")
    return values


def _check_output_dir(path: str) -> pathlib.Path:
    """Refuse an output directory that cannot be created or written, without creating it."""
    out = pathlib.Path(path)
    existing = out
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise BadInput(f"output directory {path} is not writable: {existing} is not a directory")
    if existing == out:
        try:
            with tempfile.NamedTemporaryFile(dir=out, prefix=".analyze-probe-"):
                pass
        except OSError as error:
            raise BadInput(f"output directory {path} is not writable: {error.strerror or error}") from None
    elif not os.access(existing, os.W_OK | os.X_OK):
        raise BadInput(f"output directory {path} is not writable: cannot create it in {existing}")
    return out


def _make_output_dir(out: pathlib.Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise BadInput(f"output directory {out} is not writable: {error.strerror or error}") from None


def _existing(path: str, what: str) -> str:
    if not os.path.isfile(path):
        raise BadInput(f"{what} {path}: no such file")
    return path


def _plus_spacing_and_clip(path: str) -> tuple:

    try:
        config = read_plus_config(path)
    except Exception as error:  # noqa: BLE001 - XML, value and missing-element errors alike
        raise BadInput(f"{path}: cannot read the PLUS config: {error}") from None
    definitions = config.coordinate_definitions
    matrix = definitions.get((config.image_frame, "Probe"))
    if matrix is None and ("Probe", config.image_frame) in definitions:
        matrix = np.linalg.inv(definitions[("Probe", config.image_frame)])
    spacing = None
    if matrix is not None:
        norms = np.linalg.norm(np.asarray(matrix)[:3, :2], axis=0)
        if np.all(norms > 0):
            spacing = (float(norms[0]), float(norms[1]))
    recon = config.reconstruction
    clip = None
    if recon.clip_size[0] > 0 and recon.clip_size[1] > 0:
        clip = (int(recon.clip_origin[0]), int(recon.clip_origin[1]),
                int(recon.clip_size[0]), int(recon.clip_size[1]))
    return spacing, clip


def _read_plus(args) -> Source:

    path = _existing(args.plus_seq, "sequence")
    try:
        meta = read_metaimage(path)
    except (ValueError, OSError, KeyError) as error:
        raise BadInput(f"{path}: not a readable MetaImage: {error}") from None
    channels = int(meta.fields.get("ElementNumberOfChannels", "1"))
    if meta.data.dtype != np.uint8 or channels != 1:
        raise BadInput(f"{path}: unsupported pixel type {meta.fields.get('ElementType')}"
                       f"{f' with {channels} channels' if channels != 1 else ''}; analyze needs "
                       "8-bit grey frames (MET_UCHAR, 1 channel)")
    if meta.data.size == 0:
        raise BadInput(f"{path}: empty sequence (DimSize {meta.fields.get('DimSize')})")
    try:
        sequence = plus_sequence(meta, path)
    except ValueError as error:
        raise BadInput(str(error)) from None
    dims = tuple(int(d) for d in meta.fields["DimSize"].split())
    orientation = meta.fields.get("UltrasoundImageOrientation", "MF")
    frames = sequence.images
    if args.orientation:
        # The file's tag can be wrong (a frame grabber's screen): undo its flips, apply the given ones.
        frames = reorient_to_mf(reorient_to_mf(frames, orientation), args.orientation)
        orientation = args.orientation
    return Source(frames=frames, kind="plus", description=path, orientation=orientation, dims=dims,
                  fields=meta.fields, meta_spacing=meta.spacing, meta_offset=meta.offset,
                  meta_direction=meta.direction)


def _read_bag(args) -> Source:
    path = _existing(args.bag, "bag")
    if not args.image_topic:
        raise BadInput("--bag needs --image-topic")
    try:
        from .ros import bag_images
    except ImportError as error:
        raise BadInput(f"--bag needs ROS (rosbag, sensor_msgs): {error}") from None
    try:
        if bag_images.count_images(path, args.image_topic) == 0:
            raise BadInput(f"{path}: empty sequence: no message on {args.image_topic}")
        bag_images.check_first_image(path, args.image_topic)
        frames, _ = bag_images.read_bag_images(path, args.image_topic)
    except bag_images.BagImageError as error:
        raise BadInput(str(error)) from None
    return Source(frames=frames, kind="bag", description=f"{path} {args.image_topic}",
                  dims=(frames.shape[2], frames.shape[1], len(frames)))


def _read_images(args) -> Source:
    names = sorted(glob.glob(args.images))
    if not names:
        raise BadInput(f"empty sequence: no file matches {args.images}")
    frames = []
    for name in names:
        image = cv2.imread(name, cv2.IMREAD_UNCHANGED)
        if image is None:
            raise BadInput(f"{name}: not a readable image")
        if image.dtype != np.uint8:
            raise BadInput(f"{name}: unsupported pixel type {image.dtype}; analyze needs 8-bit images")
        if image.ndim == 3:
            code = cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY
            image = image[..., 0] if image.shape[2] == 1 else cv2.cvtColor(image, code)
        if frames and image.shape != frames[0].shape:
            raise BadInput(f"{name}: {image.shape[0]}×{image.shape[1]}, the first image is "
                           f"{frames[0].shape[0]}×{frames[0].shape[1]}")
        frames.append(image)
    frames = np.stack(frames)
    return Source(frames=frames, kind="images", description=args.images,
                  dims=(frames.shape[2], frames.shape[1], len(frames)), names=names)


def _analysis_config(path: str | None):

    path = path or str(default_config_path())
    if not os.path.isfile(path):
        raise BadInput(f"config {path}: no such file")
    try:
        return from_mapping(AnalysisConfig, load_yaml(path).get("analysis"), "analysis"), path
    except Exception as error:  # noqa: BLE001 - YAML and parameter errors alike
        raise BadInput(f"config {path}: {error}") from None


# --- region and geometry ------------------------------------------------------------------------

def _region(option, source: Source, clip: tuple | None, kind: str) -> tuple[np.ndarray | None, str]:
    """The analysed region (None: every pixel) and how it was chosen."""
    rows, columns = source.frames.shape[1:]
    if option == "none":
        mask, how = None, "none"
    elif option == "auto":
        mask, how = detect_region(source.frames, kind), "auto"
    else:
        x, y, w, h = option
        if x + w > columns or y + h > rows:
            raise BadInput(f"--region {x},{y},{w},{h} exceeds the {columns}×{rows} frame")
        mask, how = rectangle_mask((rows, columns), (x, y), (w, h)), "X,Y,W,H"
    if clip is not None and option != "none":
        clip = rectangle_mask((rows, columns), clip[:2], clip[2:])
        mask = clip if mask is None else mask & clip
        how += " ∩ PLUS clip rectangle"
    return mask, how


def _bounding_box(mask: np.ndarray | None, shape: tuple) -> list:
    if mask is None:
        return [0, 0, shape[1], shape[0]]
    if not mask.any():
        return [0, 0, 0, 0]
    rows, columns = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    return [int(columns[0]), int(rows[0]), int(columns[-1] - columns[0] + 1), int(rows[-1] - rows[0] + 1)]


def _sector_mask(frames: np.ndarray) -> np.ndarray:
    """Pixels with signal in any frame, without isolated text and specks (for the fan estimate)."""
    mask = (frames.max(axis=0) > 0).astype(np.uint8)
    return cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((5, 5), np.uint8)).astype(bool)


def estimate_fan(mask: np.ndarray, spacing_v: float) -> tuple[float, float]:
    """(radius m, fan angle rad) of a curvilinear sector from its left and right edges: a straight
    line fitted to the first (last) region pixel of each row, from the sector's top down to where
    that edge is widest (the frame's side or the start of the far arc); the apex is where the two
    lines meet. Returns the apex height above row 0 as the radius, the geometry's convention."""
    rows, columns = mask.shape
    used = np.flatnonzero(mask.any(axis=1))
    if used.size < 10:
        raise BadInput("--kind curvilinear: cannot estimate the sector from the frames; give --radius and --fan-angle")
    left = np.argmax(mask[used], axis=1).astype(float)
    right = (columns - 1 - np.argmax(mask[used, ::-1], axis=1)).astype(float)

    def fit(edge: np.ndarray, widest: int) -> tuple[float, float]:
        part = slice(0, widest)
        rows_part, edge_part = used[part], edge[part]
        trim = len(rows_part) // 10
        rows_part, edge_part = rows_part[trim:len(rows_part) - trim], edge_part[trim:len(edge_part) - trim]
        if rows_part.size < 5:
            raise BadInput("--kind curvilinear: the sector's edges are too short to estimate; "
                           "give --radius and --fan-angle")
        slope, intercept = np.polyfit(rows_part, edge_part, 1)
        return float(slope), float(intercept)

    slope_l, intercept_l = fit(left, int(np.argmin(left)))
    slope_r, intercept_r = fit(right, int(np.argmax(right)))
    if slope_r - slope_l <= 1e-3:   # the edges must part with depth
        raise BadInput("--kind curvilinear: the sector's edges do not converge; give --radius and --fan-angle")
    apex_row = (intercept_r - intercept_l) / (slope_l - slope_r)
    angle = float(np.arctan(-slope_l) + np.arctan(slope_r))
    return float(max(-apex_row, 1.0) * spacing_v), angle


def _geometry(args, source: Source, spacing: tuple, mask: np.ndarray | None) -> ImageGeometry:
    rows, columns = source.frames.shape[1:]
    if args.kind == "linear":
        return ImageGeometry(rows=rows, columns=columns, spacing_u=spacing[0], spacing_v=spacing[1])
    radius = None if args.radius is None else args.radius * MM
    angle = None if args.fan_angle is None else np.radians(args.fan_angle)
    if radius is None or angle is None:
        estimate = estimate_fan(_sector_mask(source.frames) if mask is None or mask.all() else mask, spacing[1])
        radius = estimate[0] if radius is None else radius
        angle = estimate[1] if angle is None else angle
    if not (radius > 0 and 0 < angle < np.pi):
        raise BadInput(f"--kind curvilinear: radius {radius * 1e3:g} mm and fan angle "
                       f"{np.degrees(angle):g}° are not a sector")
    return ImageGeometry(rows=rows, columns=columns, spacing_u=spacing[0], spacing_v=spacing[1],
                         kind="curvilinear", radius=float(radius), fan_angle=float(angle))


def _analyzer(geometry: ImageGeometry, config, mask: np.ndarray | None) -> ImageAnalyzer:
    try:
        return ImageAnalyzer(geometry, config, region=mask)
    except ValueError as error:
        raise BadInput(f"cannot analyse these frames: {error}") from None


# --- outputs ------------------------------------------------------------------------------------

def _fractions(states: np.ndarray, flags: dict, mask: np.ndarray | None) -> dict:
    if mask is not None:
        states = states[mask]
        flags = {name: value[mask] for name, value in flags.items()}
    total = max(states.size, 1)
    counts = np.bincount(states.ravel(), minlength=len(STATE_NAMES))
    result = {name: float(counts[code]) / total for code, name in enumerate(STATE_NAMES)}
    result.update({name: float(np.count_nonzero(value)) / total for name, value in flags.items()})
    return result


def _colour_labels(labels) -> np.ndarray:
    states = labels.states
    out = np.zeros(states.shape + (3,), dtype=np.uint8)
    for code, colour in STATE_COLOURS.items():
        out[states == code] = colour
    out[labels.shadow & (states == voxel_state.UNKNOWN)] = SHADOW_COLOUR
    out[labels.weak] = WEAK_COLOUR
    out[labels.blurred] = BLURRED_COLOUR
    return out


def _legend(width: int) -> np.ndarray:
    entries = [("unknown", STATE_COLOURS[0]), ("background", STATE_COLOURS[1]),
               ("inclusion", STATE_COLOURS[2]), ("obstacle", STATE_COLOURS[3]),
               ("shadow", SHADOW_COLOUR), ("blurred", BLURRED_COLOUR), ("weak", WEAK_COLOUR),
               ("region", REGION_COLOUR)]
    scale = 0.45
    strip = np.full((24, width, 3), 255, dtype=np.uint8)
    x = 6
    for name, colour in entries:
        (text_w, _), _ = cv2.getTextSize(name, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        if x + 18 + text_w > width:
            break
        cv2.rectangle(strip, (x, 6), (x + 12, 18), colour, -1)
        cv2.rectangle(strip, (x, 6), (x + 12, 18), (0, 0, 0), 1)
        cv2.putText(strip, name, (x + 16, 17), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1, cv2.LINE_AA)
        x += 16 + text_w + 12
    return strip


def _overlay(frame: np.ndarray, labels, mask: np.ndarray | None, title: str) -> np.ndarray:
    left = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    if mask is not None and not mask.all():
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(left, contours, -1, REGION_COLOUR, 1)
    gap = np.full((frame.shape[0], 4, 3), 255, dtype=np.uint8)
    image = np.hstack([left, gap, _colour_labels(labels)])
    header = np.full((20, image.shape[1], 3), 255, dtype=np.uint8)
    cv2.putText(header, title, (6, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([header, image, _legend(image.shape[1])])


def _write_labels(path: pathlib.Path, labels: np.ndarray, source: Source) -> None:
    data = labels
    fields: dict = {}
    if source.kind == "plus":
        # The flips to MF are their own inverse: the same call restores the file's pixel order.
        data = reorient_to_mf(labels, source.orientation)
        fields = dict(source.fields)   # PLUS per-frame transforms, timestamps, orientation
    else:
        fields = {"UltrasoundImageOrientation": "MF"}
    fields.pop("ElementNumberOfChannels", None)
    if len(source.dims) == 2:
        data = data[0]
    ndims = data.ndim
    same = len(source.meta_spacing) == ndims and len(source.meta_offset) == ndims
    write_metaimage(path, MetaImage(data=data, spacing=source.meta_spacing if same else (1.0,) * ndims,
                                    offset=source.meta_offset if same else (0.0,) * ndims,
                                    direction=source.meta_direction if same else np.eye(ndims),
                                    fields=fields))


def _overlay_indices(analysed: list[int], count: int) -> list[int]:
    if count <= 0 or not analysed:
        return []
    if count >= len(analysed):
        return list(analysed)
    picks = np.linspace(0, len(analysed) - 1, count).round().astype(int)
    return [analysed[i] for i in sorted(set(picks.tolist()))]


# --- main ---------------------------------------------------------------------------------------

def _prepare(args) -> tuple:
    """Every check of the input, before any analysis; creates the output directory last."""
    if args.every < 1:
        raise BadInput(f"--every {args.every}: must be at least 1")
    if args.overlays < 0:
        raise BadInput(f"--overlays {args.overlays}: must be at least 0")
    if args.plus_config and not args.plus_seq:
        raise BadInput("--plus-config goes with --plus-seq")
    if args.image_topic and not args.bag:
        raise BadInput("--image-topic goes with --bag")
    spacing = _spacing_option(args.spacing)
    region_option = _region_option(args.region)
    config, config_path = _analysis_config(args.config)
    clip = None
    if args.plus_seq:
        _existing(args.plus_seq, "sequence")
        if args.plus_config:
            plus_spacing, clip = _plus_spacing_and_clip(_existing(args.plus_config, "PLUS config"))
            spacing = spacing or plus_spacing
    elif args.bag:
        _existing(args.bag, "bag")
    if spacing is None:
        where = " (the PLUS config has no Image→Probe transform)" if args.plus_config else ""
        raise BadInput(f"no pixel size{where}: give --spacing MM or --plus-config with the calibration")
    out = _check_output_dir(args.out)
    if args.plus_seq:
        source = _read_plus(args)
    elif args.bag:
        source = _read_bag(args)
    else:
        source = _read_images(args)
    if source.frames.ndim != 3 or len(source.frames) == 0 or source.frames[0].size == 0:
        raise BadInput(f"{source.description}: empty sequence")
    _make_output_dir(out)
    return source, spacing, clip, region_option, config, config_path, out


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        source, spacing, clip, region_option, config, config_path, out = _prepare(args)
        mask, region_how = _region(region_option, source, clip, args.kind)
        geometry = _geometry(args, source, spacing, mask)
        analyzer = _analyzer(geometry, config, mask)
    except BadInput as error:
        print(f"analyze: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    frames = source.frames
    count = len(frames)
    analysed = list(range(0, count, args.every))
    overlays = set(_overlay_indices(analysed, args.overlays))
    states = np.zeros(frames.shape, dtype=np.uint8)
    per_frame, overlay_files = [], []
    elapsed = 0.0
    for index in analysed:
        image = np.ascontiguousarray(frames[index], dtype=np.uint8)
        started = time.perf_counter()
        labels = analyzer.analyze(image)
        elapsed += time.perf_counter() - started
        states[index] = labels.states
        flags = {name: getattr(labels, name) for name in FLAG_NAMES}
        per_frame.append({"frame": index, "all": _fractions(labels.states, flags, None),
                          "region": _fractions(labels.states, flags, mask)})
        if index in overlays:
            name = out / f"overlay_{index:04d}.png"
            title = (f"{source.description}  frame {index}"
                     + (f" ({pathlib.Path(source.names[index]).name})" if source.names else ""))
            cv2.imwrite(str(name), _overlay(image, labels, mask, title))
            overlay_files.append(name.name)
    _write_labels(out / "labels.mha", states, source)

    def mean(key: str) -> dict:
        return {name: float(np.mean([f[key][name] for f in per_frame]))
                for name in STATE_NAMES + FLAG_NAMES}

    region_pixels = int(np.count_nonzero(mask)) if mask is not None else int(frames[0].size)
    summary = {
        "input": {"kind": source.kind, "source": source.description, "frames": count,
                  "dim_size": list(source.dims), "orientation": source.orientation,
                  "rows": int(frames.shape[1]), "columns": int(frames.shape[2])},
        "frames_analysed": len(analysed), "every": args.every,
        "geometry": dataclasses.asdict(geometry),
        "spacing_mm": [geometry.spacing_u / MM, geometry.spacing_v / MM],
        "spacing_from": "--spacing" if args.spacing else "PLUS config Image→Probe",
        "region": {"mode": region_how, "bbox_xywh": _bounding_box(mask, frames.shape[1:]),
                   "pixels": region_pixels, "fraction": region_pixels / float(frames[0].size)},
        "config_file": str(config_path), "config": dataclasses.asdict(config),
        "analysis_seconds": elapsed,
        "frames_per_second": len(analysed) / elapsed if elapsed > 0 else None,
        "mean": {"all": mean("all"), "region": mean("region")},
        "labels": "labels.mha", "codes": {name: code for code, name in enumerate(STATE_NAMES)},
        "overlays": overlay_files,
        "per_frame": per_frame,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    fractions = summary["mean"]["region"]
    print(f"analyze: {len(analysed)}/{count} frames of {frames.shape[1]}×{frames.shape[2]} → {out}: "
          + ", ".join(f"{name} {100 * fractions[name]:.1f} %" for name in STATE_NAMES + FLAG_NAMES)
          + f" of the region ({summary['frames_per_second'] or 0:.0f} frames/s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
