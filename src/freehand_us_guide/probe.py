"""The probe setup: frame names, the tracker mount and the image geometry (config/probe.yaml)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from .config import from_mapping
from .geometry import ImageGeometry, RigidTransform
from .validation import check_range


@dataclass(frozen=True)
class Frames:
    map: str = "map"
    camera: str = "camera_link"
    probe: str = "probe"
    image: str = "us_image"


@dataclass(frozen=True)
class Mount(RigidTransform):
    """camera_link → probe (thesis eq. 4.1: Rz(−90°); §5.1.3: offset in metres)."""

    translation: tuple[float, float, float] = (-0.0398, -0.0175, -0.1065)
    rpy: tuple[float, float, float] = (0.0, 0.0, -np.pi / 2)

    def validate(self) -> None:
        self.check("probe/camera_to_probe", 1.0)


def validate_image(image: ImageGeometry) -> None:
    """Ranges of an image geometry, named as the ``probe/image`` parameters it is read from (or
    that a source announces it in)."""
    check_range("probe/image/rows", image.rows, 8, 8192)
    check_range("probe/image/columns", image.columns, 8, 8192)
    check_range("probe/image/spacing_u", image.spacing_u, 1e-6, 1e-2)
    check_range("probe/image/spacing_v", image.spacing_v, 1e-6, 1e-2)
    if image.kind not in ("linear", "curvilinear"):
        raise ValueError(f"parameter 'probe/image/kind' = {image.kind!r} must be 'linear' or 'curvilinear'")
    if image.kind == "curvilinear":
        check_range("probe/image/radius", image.radius, 1e-3, 0.5)
        check_range("probe/image/fan_angle", image.fan_angle, 1e-2, np.pi)
    if image.data_region:
        if len(image.data_region) != 4:
            raise ValueError(f"parameter 'probe/image/data_region' = {list(image.data_region)!r} must be "
                             "[x, y, width, height] in pixels, or [] for the whole image")
        x, y, width, height = image.data_region
        check_range("probe/image/data_region/x", x, 0, image.columns - 1)
        check_range("probe/image/data_region/y", y, 0, image.rows - 1)
        check_range("probe/image/data_region/width", width, 1, image.columns - x)
        check_range("probe/image/data_region/height", height, 1, image.rows - y)


@dataclass(frozen=True)
class ProbeSetup:
    frames: Frames = field(default_factory=Frames)
    camera_to_probe: Mount = field(default_factory=Mount)
    image: ImageGeometry = field(default_factory=ImageGeometry)

    def validate(self) -> None:
        validate_image(self.image)

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any] | None) -> "ProbeSetup":
        """The setup from the ``probe`` parameters (config/probe.yaml), checked."""
        return from_mapping(cls, mapping, "probe")
