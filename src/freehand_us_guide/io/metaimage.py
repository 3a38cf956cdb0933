"""MetaImage (.mha / .mhd) reading and writing, including PLUS sequence metafiles.

A sequence metafile is an ordinary 3-D MetaImage (columns × rows × frames) whose header also
holds per-frame fields such as ``Seq_Frame0000_ProbeToTrackerTransform``; every header field is
kept as text in :attr:`MetaImage.fields` so that callers can read them.

Spacing and offset are kept in the file's own unit: ITK, PLUS and 3D Slicer read MetaImage
lengths as millimetres. Conversion to metres belongs to the callers (``volume_export``, ``plus``).
"""
from __future__ import annotations

import pathlib
import zlib
from dataclasses import dataclass, field

import numpy as np

ELEMENT_TYPES = {
    "MET_CHAR": np.int8, "MET_UCHAR": np.uint8,
    "MET_SHORT": np.int16, "MET_USHORT": np.uint16,
    "MET_INT": np.int32, "MET_UINT": np.uint32,
    "MET_LONG_LONG": np.int64, "MET_ULONG_LONG": np.uint64,
    "MET_FLOAT": np.float32, "MET_DOUBLE": np.float64,
}
_TYPE_NAMES = {np.dtype(t): name for name, t in ELEMENT_TYPES.items()}

# Fields this module writes itself; everything else in MetaImage.fields is passed through.
_GEOMETRY_FIELDS = ("ObjectType", "NDims", "BinaryData", "BinaryDataByteOrderMSB", "CompressedData",
                    "CompressedDataSize", "TransformMatrix", "Offset", "CenterOfRotation",
                    "ElementSpacing", "DimSize", "ElementNumberOfChannels", "ElementType",
                    "ElementDataFile", "HeaderSize", "ElementByteOrderMSB")


@dataclass
class MetaImage:
    """Pixel data plus header of one MetaImage file.

    ``data`` is in file memory order: shape ``DimSize[::-1]`` (slowest axis first, so a sequence
    is ``[frame, row, column]`` and a volume ``[z, y, x]``), with a trailing channel axis when
    ``ElementNumberOfChannels`` > 1. ``direction`` has the axis directions as columns.
    """

    data: np.ndarray
    spacing: tuple = ()
    offset: tuple = ()
    direction: np.ndarray | None = None
    fields: dict = field(default_factory=dict)


def _parse_header(raw: bytes) -> tuple[dict, int]:
    """Header fields in file order and the byte offset where LOCAL pixel data starts."""
    fields: dict[str, str] = {}
    position = 0
    while position < len(raw):
        end = raw.find(b"\n", position)
        if end < 0:
            end = len(raw)
        line = raw[position:end].decode("latin-1").strip()
        position = end + 1
        if not line:
            continue
        key, sep, value = line.partition("=")
        if not sep:
            raise ValueError(f"MetaImage header line without '=': {line[:80]!r}")
        key, value = key.strip(), value.strip()
        fields[key] = value
        if key == "ElementDataFile":
            return fields, position
    raise ValueError("MetaImage header has no ElementDataFile field")


def _numbers(text: str, kind=float) -> list:
    return [kind(x) for x in text.split()]


def is_true(text: str) -> bool:
    return text.strip().lower() in ("true", "1", "yes")


def read_metaimage(path) -> MetaImage:
    """Read a .mha (data inline) or .mhd (data in ElementDataFile) file, zlib-compressed or raw."""
    path = pathlib.Path(path)
    raw = path.read_bytes()
    fields, data_start = _parse_header(raw)
    ndims = int(fields.get("NDims", "0"))
    dims = _numbers(fields["DimSize"], int)
    if ndims and len(dims) != ndims:
        raise ValueError(f"{path}: DimSize has {len(dims)} values, NDims is {ndims}")
    ndims = len(dims)
    type_name = fields.get("ElementType", "")
    if type_name not in ELEMENT_TYPES:
        raise ValueError(f"{path}: ElementType {type_name!r} is not one of {sorted(ELEMENT_TYPES)}")
    msb = is_true(fields.get("BinaryDataByteOrderMSB", fields.get("ElementByteOrderMSB", "False")))
    dtype = np.dtype(ELEMENT_TYPES[type_name]).newbyteorder(">" if msb else "<")
    channels = int(fields.get("ElementNumberOfChannels", "1"))

    data_file = fields["ElementDataFile"]
    if data_file.upper() == "LOCAL":
        payload = raw[data_start:]
    elif data_file.upper().startswith("LIST") or "%" in data_file:
        raise ValueError(f"{path}: multi-file ElementDataFile {data_file!r} is not supported")
    else:
        payload = (path.parent / data_file).read_bytes()
        header_size = int(fields.get("HeaderSize", "0"))
        payload = payload[header_size:] if header_size > 0 else payload
    count = int(np.prod(dims)) * channels
    if is_true(fields.get("CompressedData", "False")):
        size = int(fields.get("CompressedDataSize", str(len(payload))))
        try:
            payload = zlib.decompress(payload[:size])
        except zlib.error as error:
            raise ValueError(f"{path}: compressed pixel data is damaged or cut short ({error})") from None
    if len(payload) < count * dtype.itemsize:
        raise ValueError(f"{path}: {len(payload)} bytes of pixel data, {count * dtype.itemsize} expected")
    shape = tuple(reversed(dims)) + ((channels,) if channels > 1 else ())
    data = np.frombuffer(payload, dtype=dtype, count=count).reshape(shape)
    data = data.astype(dtype.newbyteorder("="), copy=False)

    spacing = tuple(_numbers(fields.get("ElementSpacing", " ".join(["1"] * ndims))))
    offset_text = fields.get("Offset", fields.get("Origin", fields.get("Position", "")))
    offset = tuple(_numbers(offset_text)) if offset_text else (0.0,) * ndims
    matrix_text = fields.get("TransformMatrix", fields.get("Rotation", fields.get("Orientation", "")))
    direction = (np.array(_numbers(matrix_text)).reshape(ndims, ndims).T if matrix_text
                 else np.eye(ndims))
    return MetaImage(data=data, spacing=spacing, offset=offset, direction=direction, fields=fields)


def _format(values) -> str:
    """Shortest text that reads back to the same double; integers without a decimal point."""
    return " ".join(str(int(v)) if float(v).is_integer() else repr(float(v)) for v in values)


def write_metaimage(path, image: MetaImage, compress: bool = True) -> None:
    """Write ``image`` as .mha (data inline) or .mhd + .raw/.zraw, keeping its extra fields.

    Fields that are not geometry (e.g. PLUS per-frame fields, AnatomicalOrientation) are written
    in their original order before ElementDataFile, which ITK requires to be last.
    """
    path = pathlib.Path(path)
    data = np.ascontiguousarray(image.data)
    channels = int(image.fields.get("ElementNumberOfChannels", "1"))
    if channels > 1 and (data.ndim < 2 or data.shape[-1] != channels):
        raise ValueError(f"data shape {data.shape} does not end in {channels} channels")
    dims = list(reversed(data.shape[:-1] if channels > 1 else data.shape))
    ndims = len(dims)
    if data.dtype.newbyteorder("=") not in _TYPE_NAMES:
        raise ValueError(f"dtype {data.dtype} has no MetaImage ElementType")
    data = data.astype(data.dtype.newbyteorder("<"), copy=False)
    spacing = image.spacing or (1.0,) * ndims
    offset = image.offset or (0.0,) * ndims
    direction = np.eye(ndims) if image.direction is None else np.asarray(image.direction, dtype=float)
    if len(spacing) != ndims or len(offset) != ndims or direction.shape != (ndims, ndims):
        raise ValueError(f"spacing, offset and direction must have {ndims} dimensions")

    payload = data.tobytes()
    if compress:
        payload = zlib.compress(payload, 6)
    header = {
        "ObjectType": "Image",
        "NDims": str(ndims),
        "BinaryData": "True",
        "BinaryDataByteOrderMSB": "False",
        "CompressedData": "True" if compress else "False",
    }
    if compress:
        header["CompressedDataSize"] = str(len(payload))
    header["TransformMatrix"] = _format(direction.T.ravel())
    header["Offset"] = _format(offset)
    header["CenterOfRotation"] = _format([0] * ndims)
    for key, value in image.fields.items():
        if key not in _GEOMETRY_FIELDS:
            header[key] = value
    header["ElementSpacing"] = _format(spacing)
    header["DimSize"] = " ".join(str(d) for d in dims)
    if channels > 1:
        header["ElementNumberOfChannels"] = str(channels)
    header["ElementType"] = _TYPE_NAMES[data.dtype.newbyteorder("=")]
    inline = path.suffix.lower() != ".mhd"
    data_name = path.with_suffix(".zraw" if compress else ".raw").name
    header["ElementDataFile"] = "LOCAL" if inline else data_name
    text = "".join(f"{key} = {value}\n" for key, value in header.items()).encode("latin-1")
    if inline:
        path.write_bytes(text + payload)
    else:
        path.write_bytes(text)
        (path.parent / data_name).write_bytes(payload)
