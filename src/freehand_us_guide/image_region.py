"""Which pixels of a B-mode frame carry image data.

Scanners pad their images: black columns beside a linear array's footprint, black corners
around a curvilinear sector, a header above the first row. A pixel there is no evidence of
anything and must stay UNKNOWN. The region is found from the frames themselves (pixels that
are non-zero in at least one frame), or given as a rectangle (a PLUS clip rectangle, a frame
grabber's crop). On-screen text of a frame-grabber capture sits on a non-zero screen
background, so such captures need the rectangle (docs/image_analysis.md).
"""
from __future__ import annotations

import cv2
import numpy as np


def rectangle_mask(shape: tuple[int, int], origin: tuple[int, int], size: tuple[int, int]) -> np.ndarray:
    """Pixels inside the rectangle ``origin`` = (x, y), ``size`` = (width, height), clipped to ``shape``."""
    rows, columns = shape
    x, y = max(0, int(origin[0])), max(0, int(origin[1]))
    mask = np.zeros((rows, columns), dtype=bool)
    mask[y:min(rows, int(origin[1]) + int(size[1])), x:min(columns, int(origin[0]) + int(size[0]))] = True
    return mask


def detect_region(frames: np.ndarray, kind: str = "linear") -> np.ndarray:
    """Pixels with image data: (rows, columns) bool from one frame or a sequence (n, rows, columns).

    The support is what is non-zero in any frame, and its largest component the image. A linear
    array's image is a rectangle: the bounding rectangle of that component (closed over a few
    pixels first, so black shadows do not split it). A curvilinear sector keeps its shape, with
    its holes (dark tissue, shadows) filled.
    """
    frames = np.asarray(frames)
    if frames.ndim == 2:
        frames = frames[None]
    if frames.ndim != 3 or frames.shape[0] == 0:
        raise ValueError(f"frames must be (n, rows, columns) with n ≥ 1, got shape {frames.shape}")
    if kind not in ("linear", "curvilinear"):
        raise ValueError(f"kind {kind!r} must be linear or curvilinear")
    support = (frames.max(axis=0) > 0).astype(np.uint8)
    rows, columns = support.shape
    if not support.any():
        return np.zeros((rows, columns), dtype=bool)
    if kind == "linear":
        size = max(3, (min(rows, columns) // 100) | 1)
        support = cv2.morphologyEx(support, cv2.MORPH_CLOSE, np.ones((size, size), np.uint8))
    count, labels, stats, _ = cv2.connectedComponentsWithStats(support, connectivity=8)
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if kind == "linear":
        x, y, w, h = (int(stats[largest, k])
                      for k in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT))
        return rectangle_mask((rows, columns), (x, y), (w, h))
    # Fill holes: outside is what the border reaches through pixels not in the component. The
    # sector's edge pixels mix data with padding (scan conversion): one pixel is taken off.
    outside = np.pad(labels != largest, 1, constant_values=True).astype(np.uint8)
    cv2.floodFill(outside, np.zeros((rows + 4, columns + 4), np.uint8), (0, 0), 2)
    sector = (outside[1:-1, 1:-1] != 2).astype(np.uint8)
    return cv2.erode(sector, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
