"""NRRD (.nrrd, 3D Slicer's own volume format) reading and writing: one attached header, raw or
gzip data.

Only what volumes need: a 3-D scalar image with ``space``, ``space directions`` and ``space
origin`` (the world position of the *centre* of the first voxel), little- or big-endian, raw or
gzip encoding. Detached data files, ``ascii``/``hex``/``bzip2`` encodings and non-spatial axes are
refused with a ValueError. Lengths are kept in the file's unit (Slicer reads millimetres);
conversion to metres belongs to the callers (``volume_export``).

Format: http://teem.sourceforge.net/nrrd/format.html
"""
from __future__ import annotations

import gzip
import pathlib
import zlib
from dataclasses import dataclass, field

import numpy as np

# NRRD type names (the canonical one first) → numpy dtype.
_TYPES = {
    "signed char": np.int8, "int8": np.int8, "int8_t": np.int8,
    "uchar": np.uint8, "unsigned char": np.uint8, "uint8": np.uint8, "uint8_t": np.uint8,
    "short": np.int16, "short int": np.int16, "signed short": np.int16, "int16": np.int16, "int16_t": np.int16,
    "ushort": np.uint16, "unsigned short": np.uint16, "uint16": np.uint16, "uint16_t": np.uint16,
    "int": np.int32, "signed int": np.int32, "int32": np.int32, "int32_t": np.int32,
    "uint": np.uint32, "unsigned int": np.uint32, "uint32": np.uint32, "uint32_t": np.uint32,
    "longlong": np.int64, "long long": np.int64, "int64": np.int64, "int64_t": np.int64,
    "ulonglong": np.uint64, "unsigned long long": np.uint64, "uint64": np.uint64, "uint64_t": np.uint64,
    "float": np.float32, "double": np.float64,
}
_TYPE_NAMES = {np.dtype(np.int8): "int8", np.dtype(np.uint8): "uint8", np.dtype(np.int16): "int16",
               np.dtype(np.uint16): "uint16", np.dtype(np.int32): "int32", np.dtype(np.uint32): "uint32",
               np.dtype(np.int64): "int64", np.dtype(np.uint64): "uint64",
               np.dtype(np.float32): "float", np.dtype(np.float64): "double"}
# Fields this module reads and writes itself; other entries of Nrrd.fields are written as
# key/value pairs (``key:=value``), which Slicer keeps as the volume's attributes.
_STANDARD_FIELDS = ("type", "dimension", "space", "sizes", "space directions", "kinds", "endian",
                    "encoding", "space origin", "content", "space units", "measurement frame",
                    "data file", "datafile", "byte skip", "line skip")
SPACES = {"left-posterior-superior": "LPS", "right-anterior-superior": "RAS",
          "lps": "LPS", "ras": "RAS"}


@dataclass
class Nrrd:
    """A 3-D scalar NRRD image.

    ``data`` is indexed [i, j, k] along the file's axes (the first, fastest axis first);
    ``directions`` has the axis vectors (spacing included, file unit) as columns; ``origin`` is
    the centre of voxel [0, 0, 0]; ``space`` is "LPS" or "RAS".
    """

    data: np.ndarray
    directions: np.ndarray
    origin: tuple
    space: str = "LPS"
    fields: dict = field(default_factory=dict)

    @property
    def spacing(self) -> tuple:
        return tuple(float(s) for s in np.linalg.norm(self.directions, axis=0))


def _vector(text: str) -> list[float]:
    text = text.strip()
    if not (text.startswith("(") and text.endswith(")")):
        raise ValueError(f"NRRD vector {text!r} is not of the form (x,y,z)")
    return [float(v) for v in text[1:-1].split(",")]


def _vectors(text: str) -> list[str]:
    return [f"({part}" for part in text.replace(" ", "").split("(") if part]


def _number(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else repr(float(value))


def _format_vector(values) -> str:
    return "(" + ",".join(_number(v) for v in values) + ")"


def read_nrrd(path) -> Nrrd:
    """Read a 3-D scalar .nrrd with attached raw or gzip data."""
    path = pathlib.Path(path)
    raw = path.read_bytes()
    if not raw.startswith(b"NRRD000"):
        raise ValueError(f"{path}: not a NRRD file (no NRRD000x magic)")
    end = raw.find(b"\n\n")
    if end < 0:
        raise ValueError(f"{path}: NRRD header has no blank line before the data")
    fields: dict[str, str] = {}
    for line in raw[:end].decode("latin-1").splitlines()[1:]:
        if not line or line.startswith("#"):
            continue
        if ":=" in line:   # key/value pair, kept as text
            key, _, value = line.partition(":=")
        else:
            key, sep, value = line.partition(": ")
            if not sep:
                raise ValueError(f"{path}: NRRD header line without ': ': {line[:80]!r}")
        fields[key.strip()] = value.strip()
    if "data file" in fields or "datafile" in fields:
        raise ValueError(f"{path}: detached NRRD data files are not supported")
    dimension = int(fields.get("dimension", "0"))
    sizes = [int(v) for v in fields.get("sizes", "").split()]
    if dimension != 3 or len(sizes) != 3:
        raise ValueError(f"{path}: a 3-D scalar NRRD is needed (dimension {dimension}, sizes {sizes})")
    type_name = fields.get("type", "")
    if type_name not in _TYPES:
        raise ValueError(f"{path}: NRRD type {type_name!r} is not supported")
    dtype = np.dtype(_TYPES[type_name])
    if dtype.itemsize > 1:
        dtype = dtype.newbyteorder(">" if fields.get("endian", "little") == "big" else "<")
    space = SPACES.get(fields.get("space", "").lower())
    if space is None:
        raise ValueError(f"{path}: NRRD space {fields.get('space')!r}, expected one of {sorted(SPACES)}")
    directions = np.array([_vector(v) for v in _vectors(fields.get("space directions", ""))]).T
    if directions.shape != (3, 3):
        raise ValueError(f"{path}: NRRD 'space directions' needs three 3-vectors")
    origin = tuple(_vector(fields["space origin"])) if "space origin" in fields else (0.0, 0.0, 0.0)
    payload = raw[end + 2:]
    encoding = fields.get("encoding", "raw")
    if encoding in ("gzip", "gz"):
        try:
            payload = gzip.decompress(payload)
        except (OSError, EOFError, zlib.error) as error:
            raise ValueError(f"{path}: NRRD gzip data is damaged: {error}") from None
    elif encoding != "raw":
        raise ValueError(f"{path}: NRRD encoding {encoding!r} is not supported (raw, gzip)")
    count = int(np.prod(sizes))
    if len(payload) < count * dtype.itemsize:
        raise ValueError(f"{path}: {len(payload)} bytes of NRRD data, {count * dtype.itemsize} expected")
    data = np.frombuffer(payload, dtype=dtype, count=count).reshape(sizes, order="F")
    data = np.ascontiguousarray(data.astype(dtype.newbyteorder("="), copy=False))
    return Nrrd(data=data, directions=directions, origin=origin, space=space, fields=fields)


def write_nrrd(path, image: Nrrd, compress: bool = True) -> None:
    """Write ``image`` as one .nrrd file (gzip encoding unless ``compress`` is False)."""
    path = pathlib.Path(path)
    data = np.asarray(image.data)
    if data.ndim != 3:
        raise ValueError(f"a 3-D scalar image is needed, got shape {data.shape}")
    dtype = data.dtype.newbyteorder("=")
    if dtype not in _TYPE_NAMES:
        raise ValueError(f"dtype {data.dtype} has no NRRD type")
    directions = np.asarray(image.directions, dtype=float)
    if directions.shape != (3, 3) or len(image.origin) != 3:
        raise ValueError("directions must be 3 × 3 and origin a 3-vector")
    space = {"LPS": "left-posterior-superior", "RAS": "right-anterior-superior"}[image.space]
    payload = data.astype(dtype.newbyteorder("<"), copy=False).tobytes(order="F")  # first axis fastest
    if compress:
        payload = gzip.compress(payload, compresslevel=6, mtime=0)
    lines = ["NRRD0004", "# Complete NRRD file format specification at:",
             "# http://teem.sourceforge.net/nrrd/format.html",
             f"type: {_TYPE_NAMES[dtype]}", "dimension: 3", f"space: {space}",
             "sizes: " + " ".join(str(n) for n in data.shape),
             "space directions: " + " ".join(_format_vector(directions[:, a]) for a in range(3)),
             "kinds: domain domain domain", "endian: little",
             f"encoding: {'gzip' if compress else 'raw'}",
             f"space origin: {_format_vector(image.origin)}"]
    lines += [f"{key}:={value}" for key, value in image.fields.items()
              if key not in _STANDARD_FIELDS and ":" not in key and "\n" not in value]
    path.write_bytes(("\n".join(lines) + "\n\n").encode("latin-1") + payload)
