"""Voxel map snapshots (.npz) so that a guided session can be resumed or reconstructed later.

The file holds the map's grids (state, blurred, weak, priority) and its RoiConfig as JSON;
nothing is pickled, so a snapshot can be read without trusting its author. Format 1 had no weak
grid (its blurred grid held both reasons); it loads with an empty one.
"""
from __future__ import annotations

import dataclasses
import json
import pathlib

import numpy as np

from ..config import from_mapping
from ..voxel_map import RoiConfig, VoxelMap

FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
GRIDS = ("state", "blurred", "weak", "priority")


def save_map(path, voxel_map: VoxelMap) -> None:
    """Write ``voxel_map`` to ``path`` (compressed .npz; the suffix is added if missing)."""
    config = json.dumps(dataclasses.asdict(voxel_map.config))
    np.savez_compressed(pathlib.Path(path), format_version=np.int64(FORMAT_VERSION),
                        roi_config=np.array(config),
                        **{name: getattr(voxel_map, name) for name in GRIDS})


def load_map(path) -> VoxelMap:
    """Rebuild the VoxelMap saved by :func:`save_map`."""
    with np.load(pathlib.Path(path), allow_pickle=False) as archive:
        version = int(archive["format_version"])
        if version not in READABLE_VERSIONS:
            raise ValueError(f"{path}: voxel map format {version}, this version reads {READABLE_VERSIONS}")
        try:        # checked as the roi parameters are: lists back to tuples, unknown keys refused
            config = from_mapping(RoiConfig, json.loads(str(archive["roi_config"])), "roi")
        except ValueError as error:
            raise ValueError(f"{path}: {error}") from None
        voxel_map = VoxelMap(config)
        for name in GRIDS:
            if version == 1 and name == "weak":
                continue
            grid = archive[name]
            expected = getattr(voxel_map, name)
            if grid.shape != expected.shape:
                raise ValueError(f"{path}: {name} grid is {grid.shape}, the RoiConfig gives {expected.shape}")
            setattr(voxel_map, name, grid.astype(expected.dtype, copy=False))
    return voxel_map
