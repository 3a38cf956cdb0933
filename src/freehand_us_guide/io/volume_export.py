"""Volumes and point clouds written so that 3D Slicer shows them where they were measured.

Convention (the one PLUS uses): reference-frame coordinates are written as the file's LPS
patient coordinates, in millimetres. MetaImage and model files (PLY) are LPS by definition in
ITK / Slicer, so their coordinates are the reference coordinates × 1000; NIfTI is RAS, so its
affine is the same map with x and y negated. NRRD (Slicer's own format) is written with
``space: left-posterior-superior``, so its ``space directions`` and ``space origin`` are the
reference coordinates × 1000 as well. A MetaImage, a NIfTI, a NRRD and a PLY of one
reconstruction therefore overlay in Slicer. PCD files are for PCL / ROS and stay in metres.

The guidance map (a :class:`VoxelMap`) goes to Slicer as a labelmap: a NRRD of the labels in
:data:`LABELMAP_LABELS` plus a colour table in Slicer's text format (:func:`export_guidance_labelmap`).
"""
from __future__ import annotations

import pathlib

import numpy as np

from .. import voxel_state
from ..reconstruction import Volume, VolumeGrid
from ..voxel_map import VoxelMap
from .metaimage import MetaImage, read_metaimage, write_metaimage
from .nrrd import Nrrd, read_nrrd, write_nrrd

MM_PER_M = 1000.0
LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])
VOLUME_SUFFIXES = (".nii", ".nii.gz", ".mha", ".mhd", ".nrrd")
POINT_CLOUD_SUFFIXES = (".pcd", ".ply")

# Point colours by voxel state, as in the thesis's figures (inclusion red, obstacle yellow).
LABEL_COLOURS = {int(voxel_state.UNKNOWN): (128, 128, 128), int(voxel_state.BACKGROUND): (0, 0, 0),
                 int(voxel_state.INCLUSION): (255, 0, 0), int(voxel_state.OBSTACLE): (255, 255, 0)}

# Guidance labelmap values: the voxel states, then the unreliable views of known voxels
# (VoxelMap.blurred and .weak; blurred wins where both are set, as in registration).
LABEL_BLURRED = 4
LABEL_WEAK = 5
LABELMAP_LABELS = (  # value, name, R, G, B, A (0-255), Slicer's colour table columns
    (int(voxel_state.UNKNOWN), "unknown", 0, 0, 0, 0),
    (int(voxel_state.BACKGROUND), "background", 128, 128, 128, 255),
    (int(voxel_state.INCLUSION), "inclusion", 255, 0, 0, 255),
    (int(voxel_state.OBSTACLE), "obstacle", 255, 255, 0, 255),
    (LABEL_BLURRED, "blurred", 153, 77, 255, 255),
    (LABEL_WEAK, "weak", 0, 170, 255, 255),
)


def _suffix(path: pathlib.Path, allowed: tuple) -> str:
    name = path.name.lower()
    for suffix in allowed:
        if name.endswith(suffix):
            return suffix
    raise ValueError(f"{path}: file type must be one of {', '.join(allowed)}")


def lps_affine_mm(grid: VolumeGrid) -> np.ndarray:
    """Voxel index → LPS millimetres (the MetaImage geometry)."""
    scale = np.diag([MM_PER_M, MM_PER_M, MM_PER_M, 1.0])
    return scale @ grid.affine()


def save_volume(path, volume: Volume, compress: bool = True) -> None:
    """Write ``volume`` as NIfTI (.nii, .nii.gz; via nibabel), MetaImage (.mha, .mhd) or NRRD
    (.nrrd, LPS, gzip unless ``compress`` is False), with the data type the volume has."""
    path = pathlib.Path(path)
    suffix = _suffix(path, VOLUME_SUFFIXES)
    grid = volume.grid
    if volume.data.shape != tuple(grid.shape):
        raise ValueError(f"volume data {volume.data.shape} does not match its grid {grid.shape}")
    if suffix in (".nii", ".nii.gz"):
        import nibabel

        affine = LPS_TO_RAS @ lps_affine_mm(grid)
        image = nibabel.Nifti1Image(np.asarray(volume.data), affine)
        image.header.set_xyzt_units(xyz="mm")
        image.set_qform(affine, code="scanner")
        image.set_sform(affine, code="scanner")
        nibabel.save(image, str(path))
        return
    if suffix == ".nrrd":
        affine = lps_affine_mm(grid)
        write_nrrd(path, Nrrd(data=np.asarray(volume.data), directions=affine[:3, :3],
                              origin=tuple(affine[:3, 3]), space="LPS"), compress=compress)
        return
    meta = MetaImage(data=np.ascontiguousarray(np.asarray(volume.data).transpose(2, 1, 0)),
                     spacing=tuple(s * MM_PER_M for s in grid.spacing),
                     offset=tuple(o * MM_PER_M for o in grid.origin),
                     direction=np.asarray(grid.direction, dtype=float),
                     fields={"AnatomicalOrientation": "RAI"})  # MetaIO's name for LPS
    write_metaimage(path, meta, compress=compress)


def load_volume(path) -> Volume:
    """Read a volume written by :func:`save_volume` (or by PLUS, ITK, Slicer) in metres."""
    path = pathlib.Path(path)
    suffix = _suffix(path, VOLUME_SUFFIXES)
    if suffix in (".nii", ".nii.gz"):
        import nibabel

        image = nibabel.load(str(path))
        units = image.header.get_xyzt_units()[0]
        to_mm = {"meter": MM_PER_M, "micron": 1e-3}.get(units, 1.0)
        affine = np.linalg.inv(LPS_TO_RAS) @ image.affine
        affine[:3] *= to_mm
        data = np.asarray(image.dataobj)
    elif suffix == ".nrrd":
        image = read_nrrd(path)
        affine = np.eye(4)
        affine[:3, :3], affine[:3, 3] = image.directions, image.origin
        if image.space == "RAS":
            affine = np.linalg.inv(LPS_TO_RAS) @ affine
        data = image.data
    else:
        meta = read_metaimage(path)
        if meta.data.ndim != 3:
            raise ValueError(f"{path}: a single-channel 3-D image is needed, got shape {meta.data.shape}")
        data = meta.data.transpose(2, 1, 0)
        affine = np.eye(4)
        affine[:3, :3] = meta.direction * np.asarray(meta.spacing)
        affine[:3, 3] = meta.offset
    linear = affine[:3, :3] / MM_PER_M
    spacing = np.linalg.norm(linear, axis=0)
    direction = linear / spacing
    grid = VolumeGrid(origin=tuple(affine[:3, 3] / MM_PER_M), spacing=tuple(spacing),
                      shape=tuple(data.shape), direction=tuple(map(tuple, direction)))
    return Volume(data=np.ascontiguousarray(data), grid=grid)


def guidance_labels(voxel_map: VoxelMap) -> np.ndarray:
    """uint8 label per voxel of ``voxel_map`` ([ix, iy, iz]), values from :data:`LABELMAP_LABELS`:
    the state, or blurred / weak for a known voxel whose view was unreliable."""
    labels = np.asarray(voxel_map.state, dtype=np.uint8).copy()
    known = labels != voxel_state.UNKNOWN
    labels[known & np.asarray(voxel_map.weak, dtype=bool)] = LABEL_WEAK
    labels[known & np.asarray(voxel_map.blurred, dtype=bool)] = LABEL_BLURRED
    return labels


def guidance_grid(voxel_map: VoxelMap) -> VolumeGrid:
    """The voxel map's grid as a VolumeGrid: origin at the centre of voxel [0, 0, 0] (the map's
    own origin is that voxel's corner), axes along the map frame."""
    size = voxel_map.voxel_size
    return VolumeGrid(origin=tuple(float(o) for o in np.asarray(voxel_map.origin) + 0.5 * size),
                      spacing=(size,) * 3, shape=tuple(voxel_map.shape))


def write_colour_table(path, labels=LABELMAP_LABELS) -> None:
    """Slicer's colour table text format (.ctbl / .txt): ``index name R G B A`` lines."""
    path = pathlib.Path(path)
    lines = [f"# Color table file {path.name}", f"# {len(labels)} values"]
    lines += [f"{value} {name.replace(' ', '_')} {r} {g} {b} {a}" for value, name, r, g, b, a in labels]
    path.write_text("\n".join(lines) + "\n")


def read_colour_table(path) -> dict[int, tuple]:
    """{value: (name, R, G, B, A)} from a colour table written by :func:`write_colour_table`."""
    table = {}
    for line in pathlib.Path(path).read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            value, name, *rgba = line.split()
            if len(rgba) != 4:
                raise ValueError(f"{path}: colour table line {line!r} needs index name R G B A")
            table[int(value)] = (name, *map(int, rgba))
    return table


def export_guidance_labelmap(voxel_map: VoxelMap, path_prefix) -> tuple[pathlib.Path, pathlib.Path]:
    """Write the guidance map as a Slicer labelmap: ``<prefix>-label.nrrd`` (uint8, LPS mm, the
    map frame's coordinates × 1000, gzip) and its colour table ``<prefix>-label_ColorTable.ctbl``
    (Slicer's own names; "-label" makes Slicer tick "LabelMap" when loading). Returns both paths.

    Load both in Slicer (drag and drop), then pick the colour table as the labelmap's lookup table
    in Volumes → Display (or in Data, right-click → "Convert labelmap to segmentation").
    """
    prefix = pathlib.Path(path_prefix)
    nrrd_path = prefix.with_name(prefix.name + "-label.nrrd")
    table_path = prefix.with_name(prefix.name + "-label_ColorTable.ctbl")
    save_volume(nrrd_path, Volume(data=guidance_labels(voxel_map), grid=guidance_grid(voxel_map)))
    write_colour_table(table_path)
    return nrrd_path, table_path


def save_point_cloud(path, points: np.ndarray, labels: np.ndarray | None = None) -> None:
    """Write points (N × 3, metres, reference frame) with optional voxel_state labels.

    .pcd: ASCII PCD v0.7 in metres, fields x y z (and label, as PCL's PointXYZL).
    .ply: ASCII PLY in LPS millimetres for Slicer, coloured by label, with a ``label`` property.
    """
    path = pathlib.Path(path)
    suffix = _suffix(path, POINT_CLOUD_SUFFIXES)
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    if labels is not None:
        labels = np.asarray(labels).astype(np.int64).ravel()
        if labels.shape != (len(points),):
            raise ValueError(f"{len(labels)} labels for {len(points)} points")
    count = len(points)
    if suffix == ".pcd":
        width = 3 if labels is None else 4
        header = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
                  f"FIELDS x y z{'' if labels is None else ' label'}\nSIZE {' '.join(['4'] * width)}\n"
                  f"TYPE F F F{'' if labels is None else ' U'}\nCOUNT {' '.join(['1'] * width)}\n"
                  f"WIDTH {count}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {count}\nDATA ascii")
        columns, formats = [points], ["%.7g"] * 3
        if labels is not None:
            columns.append(labels[:, None])
            formats.append("%d")
    else:
        header = ["ply", "format ascii 1.0", "comment SPACE=LPS", "comment units mm",
                  f"element vertex {count}", "property float x", "property float y", "property float z"]
        columns, formats = [points * MM_PER_M], ["%.6f"] * 3
        if labels is not None:
            header += ["property uchar red", "property uchar green", "property uchar blue",
                       "property uchar label"]
            palette = np.full((256, 3), 255, dtype=np.int64)
            for label, colour in LABEL_COLOURS.items():
                palette[label] = colour
            colours = palette[np.clip(labels, 0, 255)]
            columns += [colours, labels[:, None]]
            formats += ["%d"] * 4
        header = "\n".join(header + ["end_header"])
    table = np.concatenate([np.asarray(c, dtype=float) for c in columns], axis=1)
    np.savetxt(path, table, fmt=formats, header=header, comments="")


def load_point_cloud(path) -> tuple[np.ndarray, np.ndarray | None]:
    """Points (metres) and labels (or None) from a file written by :func:`save_point_cloud`."""
    path = pathlib.Path(path)
    suffix = _suffix(path, POINT_CLOUD_SUFFIXES)
    lines = path.read_text().splitlines()
    if suffix == ".pcd":
        fields, start = [], None
        for index, line in enumerate(lines):
            if line.startswith("FIELDS"):
                fields = line.split()[1:]
            if line.startswith("DATA"):
                if line.split()[1] != "ascii":
                    raise ValueError(f"{path}: only ASCII PCD is supported")
                start = index + 1
                break
        if start is None:
            raise ValueError(f"{path}: PCD header has no DATA line")
        table = np.loadtxt(lines[start:], ndmin=2).reshape(-1, len(fields))
        points = table[:, [fields.index(a) for a in "xyz"]]
        labels = table[:, fields.index("label")].astype(np.int64) if "label" in fields else None
        return points, labels
    if lines[:2] != ["ply", "format ascii 1.0"]:
        raise ValueError(f"{path}: only ASCII PLY is supported")
    end = lines.index("end_header")
    properties = [line.split()[-1] for line in lines[:end] if line.startswith("property")]
    table = np.loadtxt(lines[end + 1:], ndmin=2).reshape(-1, len(properties))
    points = table[:, [properties.index(a) for a in "xyz"]] / MM_PER_M
    labels = table[:, properties.index("label")].astype(np.int64) if "label" in properties else None
    return points, labels
