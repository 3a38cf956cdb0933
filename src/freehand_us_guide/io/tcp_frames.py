"""The B-mode frame stream of tcp_stream (the thesis's Verasonics link), ROS-free.

Each frame is a 32-byte header followed by the pixels, the 2-D frame flattened row by row
(row 0 nearest the transducer; MATLAB: ``reshape(img.', [], 1)``), sent in as many pieces
as the sender likes. All fields little-endian:

====== ======= ====================================================================
offset type    field
====== ======= ====================================================================
0      4 bytes magic ``FUSF``
4      uint16  version (1)
6      uint16  pixel type: 1 uint8, 2 uint16, 3 float32, 4 float64 (grey levels 0–255;
               uint16 is scaled by 1/257, floats are clipped to 0–255 and rounded)
8      uint32  rows
12     uint32  columns
16     uint32  frame number (counts up by one; gaps are frames the scanner skipped)
20     float32 pixel spacing along columns (u), m; 0: config/probe.yaml's
24     float32 pixel spacing along rows (v), m; 0: config/probe.yaml's
28     uint32  payload bytes = rows · columns · bytes per pixel
====== ======= ====================================================================
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

MAGIC = b"FUSF"
VERSION = 1
HEADER = struct.Struct("<4sHHIIIffI")
HEADER_SIZE = HEADER.size            # 32
PIXEL_TYPES = {1: np.dtype("<u1"), 2: np.dtype("<u2"), 3: np.dtype("<f4"), 4: np.dtype("<f8")}


class FrameError(ValueError):
    """A header that cannot start a frame; ``reason`` is its counter."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True)
class FrameHeader:
    rows: int
    columns: int
    frame_number: int
    pixel_type: int = 1
    spacing_u: float = 0.0
    spacing_v: float = 0.0

    @property
    def payload_size(self) -> int:
        return self.rows * self.columns * PIXEL_TYPES[self.pixel_type].itemsize


def encode_header(header: FrameHeader) -> bytes:
    return HEADER.pack(MAGIC, VERSION, header.pixel_type, header.rows, header.columns, header.frame_number,
                       header.spacing_u, header.spacing_v, header.payload_size)


def encode_frame(image: np.ndarray, frame_number: int, spacing=(0.0, 0.0)) -> bytes:
    """Header and pixels of one frame (dtype uint8, uint16, float32 or float64)."""
    image = np.asarray(image)
    codes = {dtype: code for code, dtype in PIXEL_TYPES.items()}
    dtype = image.dtype.newbyteorder("<")
    if image.ndim != 2 or dtype not in codes:
        raise ValueError(f"a frame is a 2-D array of {', '.join(str(d) for d in codes)}, got {image.dtype} "
                         f"of shape {image.shape}")
    header = FrameHeader(image.shape[0], image.shape[1], frame_number, codes[dtype], *spacing)
    return encode_header(header) + np.ascontiguousarray(image, dtype=dtype).tobytes()


def decode_header(data: bytes, max_rows: int = 8192, max_columns: int = 8192,
                  max_payload: int = 2 ** 28) -> FrameHeader:
    """FrameHeader of 32 bytes; FrameError (bad_header, bad_size, oversize) when it is not one."""
    if len(data) != HEADER_SIZE:
        raise FrameError("truncated", f"header of {len(data)} bytes, {HEADER_SIZE} expected")
    magic, version, pixel_type, rows, columns, number, s_u, s_v, payload = HEADER.unpack(data)
    if magic != MAGIC:
        raise FrameError("bad_header", f"magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise FrameError("bad_header", f"version {version}, this receiver reads {VERSION}")
    if pixel_type not in PIXEL_TYPES:
        raise FrameError("bad_header", f"pixel type {pixel_type} (1 uint8, 2 uint16, 3 float32, 4 float64)")
    if not (np.isfinite(s_u) and np.isfinite(s_v)) or s_u < 0 or s_v < 0 or s_u > 0.01 or s_v > 0.01:
        raise FrameError("bad_header", f"pixel spacing {s_u} × {s_v} m (0 … 0.01 m)")
    if rows == 0 or columns == 0:
        raise FrameError("bad_size", f"{rows}×{columns} pixels")
    if rows > max_rows or columns > max_columns:
        raise FrameError("oversize", f"{rows}×{columns} pixels, at most {max_rows}×{max_columns}")
    header = FrameHeader(rows, columns, number, pixel_type, float(s_u), float(s_v))
    if payload != header.payload_size:
        raise FrameError("bad_size", f"payload {payload} bytes, {rows}×{columns} pixels of type {pixel_type} "
                         f"need {header.payload_size}")
    if payload > max_payload:
        raise FrameError("oversize", f"payload {payload} bytes > {max_payload}")
    return header


def decode_pixels(header: FrameHeader, payload: bytes) -> np.ndarray:
    """uint8 (rows, columns) grey levels of a frame's payload."""
    values = np.frombuffer(payload, dtype=PIXEL_TYPES[header.pixel_type]).reshape(header.rows, header.columns)
    if header.pixel_type == 1:
        return values
    if header.pixel_type == 2:
        return np.rint(values / 257.0).astype(np.uint8)
    return np.clip(np.rint(np.nan_to_num(values, nan=0.0)), 0, 255).astype(np.uint8)
