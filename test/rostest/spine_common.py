"""Shared by the rostests on PLUS's spine phantom recording: the data, the offline map made by
the core alone (no ROS), map comparison and PLUS's reference volume region."""
import pathlib

import numpy as np
import yaml
from scipy import ndimage

from freehand_us_guide import voxel_state
from freehand_us_guide.config import from_mapping
from freehand_us_guide.image_analysis import AnalysisConfig, ImageAnalyzer
from freehand_us_guide.io.metaimage import read_metaimage
from freehand_us_guide.io.plus import plus_data_dir
from freehand_us_guide.io.tracked_frames import plus_tracked_frames
from freehand_us_guide.registration import Registrar
from freehand_us_guide.voxel_map import VoxelMap

PACKAGE = pathlib.Path(__file__).resolve().parents[2]
PLUS_DATA = plus_data_dir()
SEQUENCE = PLUS_DATA / "SpinePhantomFreehand.igs.mha"
CONFIG = PLUS_DATA / "PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MEAN.xml"
REFERENCE_VOLUME = PLUS_DATA / "vtkVolumeReconstructorTestNNMEANvolumeRef.mha"


def spine_frames():
    return plus_tracked_frames(SEQUENCE, CONFIG)


def offline_map(frames, roi_config, poses=None) -> VoxelMap:
    """The map the core makes from the frames, with calculation_node's analysis parameters."""
    guide = yaml.safe_load((PACKAGE / "config" / "guide.yaml").read_text())
    analysis = from_mapping(AnalysisConfig, guide["analysis"], "analysis")
    voxel_map = VoxelMap(roi_config)
    analyzer = ImageAnalyzer(frames.geometry, analysis)
    registrar = Registrar(frames.geometry, voxel_map)
    poses = frames.poses if poses is None else poses
    for image, pose, valid in zip(frames.images, poses, frames.valid):
        if valid and analyzer.has_contact(image):
            registrar.register(analyzer.analyze(image), pose)
    return voxel_map


def differing_fraction(a: VoxelMap, b: VoxelMap) -> float:
    if a.shape != b.shape:
        raise AssertionError(f"map shapes differ: {a.shape} and {b.shape}")
    differ = (a.state != b.state) | (a.blurred != b.blurred) | (a.weak != b.weak)
    return float(differ.mean())


def known_outside_plus_region(voxel_map: VoxelMap, to_reference=np.eye(4)) -> tuple[int, int]:
    """(known voxels, known voxels farther than one voxel from any voxel holding a non-zero voxel
    of PLUS's NN/MEAN reference volume). ``to_reference`` maps map coordinates into Reference."""
    reference = read_metaimage(REFERENCE_VOLUME)
    k, j, i = np.nonzero(reference.data > 0)
    points_mm = np.stack([i, j, k], axis=1) * np.asarray(reference.spacing) + np.asarray(reference.offset)
    points = points_mm * 1e-3
    to_map = np.linalg.inv(to_reference)
    points = points @ to_map[:3, :3].T + to_map[:3, 3]
    flat, inside = voxel_map.index_of(points)
    filled = np.zeros(voxel_map.size, dtype=bool)
    filled[flat[inside]] = True
    near = ndimage.binary_dilation(filled.reshape(voxel_map.shape), structure=np.ones((3, 3, 3), bool))
    known = voxel_map.state != voxel_state.UNKNOWN
    return int(known.sum()), int((known & ~near).sum())
