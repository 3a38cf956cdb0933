"""PLUS toolkit import: tracked sequence metafiles (.igs.mha / .mha / .mhd) and the
VolumeReconstruction part of a PLUS device-set configuration XML.

PLUS writes lengths in millimetres; everything returned here is in metres (and radians), except
pixel quantities, which stay in pixels. Images are returned in PLUS's memory orientation MF
(column 0 on the marked side, row 0 nearest the transducer), as PLUS itself reads B-mode frames.
"""
from __future__ import annotations

import os
import pathlib
import re
import xml.etree.ElementTree as ET
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ..reconstruction import HoleFillingElement, ReconstructionConfig
from .metaimage import MetaImage, read_metaimage

MM = 1e-3
PLUS_DATA_ENV = "FREEHAND_US_GUIDE_PLUS_DATA"
IMAGE_FRAME = "Image"  # PLUS's name of the pixel frame
_FRAME_FIELD = re.compile(r"^Seq_Frame(\d+)_(.+)$")
_TRANSFORM_NAME = re.compile(r"To(?=[A-Z])")


def plus_data_dir() -> pathlib.Path:
    """The PLUS recordings the tests, benchmarks and realism checks read: $FREEHAND_US_GUIDE_PLUS_DATA,
    else ``../shared/data/plus`` next to the source checkout."""
    return pathlib.Path(os.environ.get(PLUS_DATA_ENV) or
                        pathlib.Path(__file__).resolve().parents[3].parent / "shared" / "data" / "plus")


@dataclass
class TrackedSequence:
    """Frames of a PLUS sequence with their per-frame transforms (name → n × 4 × 4, metres)."""

    images: np.ndarray
    transforms: dict = field(default_factory=dict)
    transform_valid: dict = field(default_factory=dict)  # name → n bools (status OK)
    timestamps: np.ndarray | None = None                  # s
    image_valid: np.ndarray | None = None                 # ImageStatus OK


@dataclass(frozen=True)
class PlusConfig:
    """Static transforms of CoordinateDefinitions ((from, to) → 4 × 4, metres) and the
    VolumeReconstruction settings."""

    coordinate_definitions: dict
    reconstruction: ReconstructionConfig
    image_frame: str = "Image"
    reference_frame: str = "Reference"


def _matrix(text: str) -> np.ndarray:
    values = [float(x) for x in text.split()]
    if len(values) != 16:
        raise ValueError(f"a PLUS transform needs 16 numbers, got {len(values)}: {text[:60]!r}")
    return np.array(values).reshape(4, 4)


def _to_metres(matrix_mm: np.ndarray, pixel_input: bool) -> np.ndarray:
    """PLUS transform (mm) in metres. A transform from the image frame takes pixels, so only
    its output is scaled; any other transform is rigid and only its translation changes."""
    scale = np.diag([MM, MM, MM, 1.0])
    return scale @ matrix_mm if pixel_input else scale @ matrix_mm @ np.linalg.inv(scale)


def reorient_to_mf(images: np.ndarray, orientation: str) -> np.ndarray:
    """Flip frames from the file's UltrasoundImageOrientation to MF; the flips are their own inverse,
    so the same call turns MF frames back into that orientation."""
    code = (orientation or "MF").upper()
    if len(code) < 2 or code[0] not in "MU" or code[1] not in "FN":
        raise ValueError(f"UltrasoundImageOrientation {orientation!r} is not one of MF, UF, MN, UN "
                         "(optionally followed by A/D)")
    if code[0] == "U":
        images = images[:, :, ::-1]
    if code[1] == "N":
        images = images[:, ::-1, :]
    return np.ascontiguousarray(images)


def read_plus_sequence(path) -> TrackedSequence:
    """Frames (n × rows × columns), per-frame transforms, their statuses and timestamps."""
    return plus_sequence(read_metaimage(path), path)


def plus_sequence(meta: MetaImage, path="sequence") -> TrackedSequence:
    """The tracked sequence of a MetaImage already read (``path`` names it in errors)."""
    data = meta.data
    if data.ndim == 4 and data.shape[1] == 1:
        data = data[:, 0]
    if data.ndim == 2:
        data = data[None]
    if data.ndim != 3:
        raise ValueError(f"{path}: expected a sequence of 2-D frames, pixel data has shape {data.shape}")
    count = len(data)
    per_frame: dict[str, dict[int, str]] = {}
    for key, value in meta.fields.items():
        match = _FRAME_FIELD.match(key)
        if match:
            per_frame.setdefault(match.group(2), {})[int(match.group(1))] = value
    transforms, transform_valid = {}, {}
    for name, values in per_frame.items():
        if not name.endswith("Transform"):
            continue
        short = name[: -len("Transform")]
        matrices = np.tile(np.eye(4), (count, 1, 1))
        present = np.zeros(count, dtype=bool)
        for index, text in values.items():
            if index < count:
                matrices[index] = _to_metres(_matrix(text), short.startswith(IMAGE_FRAME + "To"))
                present[index] = True
        statuses = per_frame.get(name + "Status", {})
        ok = np.array([statuses.get(i, "OK").strip().upper() == "OK" for i in range(count)])
        transforms[short] = matrices
        transform_valid[short] = present & ok
    times = per_frame.get("Timestamp", {})
    timestamps = np.array([float(times.get(i, "nan")) for i in range(count)])
    image_statuses = per_frame.get("ImageStatus", {})
    image_valid = np.array([image_statuses.get(i, "OK").strip().upper() == "OK" for i in range(count)])
    images = reorient_to_mf(data, meta.fields.get("UltrasoundImageOrientation", "MF"))
    return TrackedSequence(images=images, transforms=transforms, transform_valid=transform_valid,
                           timestamps=timestamps, image_valid=image_valid)


def _numbers(element, name: str, count: int, kind=float, *aliases):
    for key in (name,) + aliases:
        text = element.get(key)
        if text is not None:
            values = [kind(float(x)) for x in text.split()]
            if len(values) != count:
                raise ValueError(f"VolumeReconstruction {key} needs {count} numbers, got {text!r}")
            return values
    return None


def _hole_filling(element) -> tuple[HoleFillingElement, ...]:
    if element is None:
        raise ValueError("VolumeReconstruction FillHoles=ON needs a HoleFilling element")
    kernels = []
    for item in element:
        if item.tag.lower() != "holefillingelement":
            continue
        kind = (item.get("Type") or "").strip().lower()
        if kind not in ("stick", "nearest_neighbor", "gaussian", "gaussian_accumulation",
                        "distance_weight_inverse"):
            raise ValueError(f"HoleFillingElement Type {item.get('Type')!r} is not one of STICK, "
                             "NEAREST_NEIGHBOR, GAUSSIAN, GAUSSIAN_ACCUMULATION, DISTANCE_WEIGHT_INVERSE")
        values = {"kind": kind}
        if kind == "stick":
            values["stick_length_limit"] = int(item.get("StickLengthLimit"))
            values["sticks_to_use"] = int(item.get("NumberOfSticksToUse", "1"))
        else:
            values["size"] = int(item.get("Size"))
            values["min_known_ratio"] = float(item.get("MinimumKnownVoxelsRatio"))
            if kind.startswith("gaussian"):
                values["stdev"] = float(item.get("Stdev"))
        kernels.append(HoleFillingElement(**values))
    return tuple(kernels)


def _compounding(element) -> str:
    mode = element.get("CompoundingMode")
    if mode is not None:
        names = {"MEAN": "mean", "MAXIMUM": "max", "LATEST": "latest"}
        if mode.upper() not in names:
            raise ValueError(f"CompoundingMode {mode!r} is not supported (MEAN, MAXIMUM, LATEST)")
        return names[mode.upper()]
    # Deprecated attributes, resolved as vtkPlusVolumeReconstructor does.
    if (element.get("Calculation") or "").upper() == "MAXIMUM":
        return "max"
    if (element.get("Compounding") or "").upper() == "OFF":
        return "latest"
    return "mean"


def _refuse_unsupported(element) -> None:
    """Settings that would change PLUS's result but are not implemented here are an error,
    not silently dropped."""
    unsupported = []
    if element.get("PixelRejectionThreshold") is not None:
        unsupported.append("PixelRejectionThreshold")
    if int(float(element.get("SkipInterval", "1"))) > 1:
        unsupported.append("SkipInterval > 1")
    if (element.get("EnableFanAnglesAutoDetect") or "FALSE").upper() == "TRUE":
        unsupported.append("EnableFanAnglesAutoDetect")
    if unsupported:
        raise ValueError(f"VolumeReconstruction settings not supported: {', '.join(unsupported)}")


def read_plus_config(path) -> PlusConfig:
    """CoordinateDefinitions and VolumeReconstruction of a PLUS configuration file."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as error:
        raise ValueError(f"{path}: not a well-formed PLUS configuration XML: {error}") from None
    recon = next(root.iter("VolumeReconstruction"), None)
    if recon is None:
        raise ValueError(f"{path}: no VolumeReconstruction element")
    image_frame = recon.get("ImageCoordinateFrame", IMAGE_FRAME)
    definitions = {}
    for node in root.iter("Transform"):
        source, target, text = node.get("From"), node.get("To"), node.get("Matrix")
        if source and target and text:
            definitions[(source, target)] = _to_metres(_matrix(text), source == image_frame)
    _refuse_unsupported(recon)
    spacing = _numbers(recon, "OutputSpacing", 3)
    if spacing is None:
        raise ValueError(f"{path}: VolumeReconstruction has no OutputSpacing")
    origin = _numbers(recon, "OutputOrigin", 3)
    extent = _numbers(recon, "OutputExtent", 6, int)
    grid = {}
    if extent is not None:
        first = np.array(extent[0::2])
        origin_mm = np.zeros(3) if origin is None else np.array(origin)
        grid = {"origin": tuple((origin_mm + first * np.array(spacing)) * MM),
                "shape": tuple(int(n) for n in np.array(extent[1::2]) - first + 1)}
    interpolation = (recon.get("Interpolation") or "NEAREST_NEIGHBOR").upper()
    if interpolation not in ("NEAREST_NEIGHBOR", "LINEAR"):
        raise ValueError(f"Interpolation {interpolation!r} must be NEAREST_NEIGHBOR or LINEAR")
    fill_holes = (recon.get("FillHoles") or "OFF").upper() == "ON"
    fan_angles = _numbers(recon, "FanAnglesDeg", 2, float, "FanAngles") or [0.0, 0.0]
    stop = recon.get("FanRadiusStopPixel", recon.get("FanDepth"))
    config = ReconstructionConfig(
        spacing=tuple(s * MM for s in spacing),
        interpolation="linear" if interpolation == "LINEAR" else "nearest",
        compounding=_compounding(recon),
        fill_holes=fill_holes,
        hole_filling=_hole_filling(recon.find("HoleFilling")) if fill_holes else (),
        clip_origin=tuple(_numbers(recon, "ClipRectangleOrigin", 2, int) or (0, 0)),
        clip_size=tuple(_numbers(recon, "ClipRectangleSize", 2, int) or (0, 0)),
        fan_angles=tuple(np.radians(fan_angles)),
        fan_origin=tuple(_numbers(recon, "FanOriginPixel", 2, float, "FanOrigin") or (0.0, 0.0)),
        fan_radius_start=float(recon.get("FanRadiusStartPixel", "0")),
        fan_radius_stop=float(stop) if stop is not None else 500.0,
        **grid,
    )
    config.validate()
    return PlusConfig(coordinate_definitions=definitions, reconstruction=config,
                      image_frame=image_frame,
                      reference_frame=recon.get("ReferenceCoordinateFrame", "Reference"))


def frame_transforms(sequence: TrackedSequence, config: PlusConfig,
                     source: str | None = None, target: str | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame source→target transform (default Image→Reference) and whether it is valid.

    The chain is found through the per-frame and static transforms, like PLUS's transform
    repository; for the usual set it is ImageToReference = inverse(ReferenceToTracker) ·
    ProbeToTracker · ImageToProbe. A frame is valid when every per-frame transform on the chain
    has status OK and its image status is OK.
    """
    source = source or config.image_frame
    target = target or config.reference_frame
    count = len(sequence.images)
    edges: dict[str, list] = {}

    def add(a: str, b: str, matrices: np.ndarray, ok: np.ndarray) -> None:
        edges.setdefault(a, []).append((b, matrices, ok))
        edges.setdefault(b, []).append((a, np.linalg.inv(matrices), ok))

    for name, matrices in sequence.transforms.items():
        parts = _TRANSFORM_NAME.split(name)  # "ToolToTracker" → Tool, Tracker
        if len(parts) == 2 and parts[0] and parts[1]:
            add(parts[0], parts[1], matrices, sequence.transform_valid[name])
    for (a, b), matrix in config.coordinate_definitions.items():
        add(a, b, np.tile(matrix, (count, 1, 1)), np.ones(count, dtype=bool))

    chains = {source: (np.tile(np.eye(4), (count, 1, 1)), np.ones(count, dtype=bool))}
    queue = deque([source])
    while queue:
        frame = queue.popleft()
        to_frame, ok = chains[frame]
        for neighbour, matrices, edge_ok in edges.get(frame, []):
            if neighbour not in chains:
                chains[neighbour] = (matrices @ to_frame, ok & edge_ok)
                queue.append(neighbour)
    if target not in chains:
        raise ValueError(f"no chain of transforms from {source} to {target}; known frames: "
                         f"{sorted(edges)}")
    matrices, ok = chains[target]
    image_ok = np.ones(count, dtype=bool) if sequence.image_valid is None else sequence.image_valid
    return matrices, ok & image_ok
