"""MetaImage reading/writing: raw and zlib, .mha and .mhd, per-frame fields, PLUS sequences."""
import zlib

import numpy as np
import pytest

from freehand_us_guide.io.metaimage import MetaImage, read_metaimage, write_metaimage
from freehand_us_guide.io.plus import plus_data_dir

PLUS_DATA = plus_data_dir()
SEQUENCE = PLUS_DATA / "SpinePhantomFreehand.igs.mha"


@pytest.mark.parametrize("suffix", [".mha", ".mhd"])
@pytest.mark.parametrize("compress", [False, True])
def test_round_trip_keeps_pixels_geometry_and_fields(tmp_path, suffix, compress):
    data = np.arange(2 * 3 * 4, dtype=np.uint16).reshape(2, 3, 4) * 1000
    direction = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    image = MetaImage(data=data, spacing=(0.5, 0.25, 2.0), offset=(-1.5, 2.0, 3.25), direction=direction,
                      fields={"Seq_Frame0000_ProbeToTrackerTransform": "1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1",
                              "Seq_Frame0001_Timestamp": "12.5"})
    path = tmp_path / f"image{suffix}"
    write_metaimage(path, image, compress=compress)
    back = read_metaimage(path)
    assert back.data.dtype == np.uint16
    np.testing.assert_array_equal(back.data, data)
    assert back.spacing == (0.5, 0.25, 2.0)
    assert back.offset == (-1.5, 2.0, 3.25)
    np.testing.assert_array_equal(back.direction, direction)
    assert back.fields["Seq_Frame0001_Timestamp"] == "12.5"
    assert back.fields["CompressedData"] == ("True" if compress else "False")
    assert list(back.fields)[-1] == "ElementDataFile"  # ITK requires it last
    if suffix == ".mhd":
        assert (tmp_path / ("image.zraw" if compress else "image.raw")).exists()


def test_transform_matrix_triples_are_axis_directions(tmp_path):
    """MetaIO writes the direction of each axis as consecutive triples (ITK's convention)."""
    path = tmp_path / "axes.mha"
    path.write_bytes(b"ObjectType = Image\nNDims = 3\nTransformMatrix = 0 1 0 -1 0 0 0 0 1\n"
                     b"DimSize = 1 1 1\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n\x07")
    image = read_metaimage(path)
    np.testing.assert_array_equal(image.direction[:, 0], [0, 1, 0])   # x axis points along +y
    np.testing.assert_array_equal(image.direction[:, 1], [-1, 0, 0])
    assert image.offset == (0.0, 0.0, 0.0) and image.spacing == (1.0, 1.0, 1.0)


def test_big_endian_multichannel_float_and_irregular_whitespace(tmp_path):
    values = np.array([[[1.5, -2.0], [3.25, 4.0], [0.0, 8.0]]], dtype=">f4")  # 1 × 3 × 2 channels
    payload = zlib.compress(values.tobytes())
    header = ("ObjectType = Image\nNDims = 2\nBinaryDataByteOrderMSB = True\nCompressedData = True\n"
              f"CompressedDataSize = {len(payload)}\nDimSize = 3     1\nElementNumberOfChannels = 2\n"
              "ElementType = MET_FLOAT\nElementDataFile = LOCAL\n")
    path = tmp_path / "rgb.mha"
    path.write_bytes(header.encode() + payload)
    image = read_metaimage(path)
    assert image.data.shape == (1, 3, 2)
    assert image.data.dtype == np.float32 and image.data.dtype.byteorder in ("=", "<")
    np.testing.assert_array_equal(image.data, values.astype(np.float32))


def test_bad_headers_are_rejected_with_the_reason(tmp_path):
    path = tmp_path / "bad.mha"
    path.write_bytes(b"ObjectType = Image\nNDims = 2\nDimSize = 2 2\nElementType = MET_UCHAR\n")
    with pytest.raises(ValueError, match="ElementDataFile"):
        read_metaimage(path)
    path.write_bytes(b"NDims = 2\nDimSize = 2 2\nElementType = MET_STRANGE\nElementDataFile = LOCAL\n")
    with pytest.raises(ValueError, match="ElementType"):
        read_metaimage(path)
    path.write_bytes(b"NDims = 2\nDimSize = 2 2\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n\x01\x02")
    with pytest.raises(ValueError, match="bytes of pixel data"):
        read_metaimage(path)
    path.write_bytes(b"NDims = 3\nDimSize = 2 2\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n\x01\x02")
    with pytest.raises(ValueError, match="NDims"):
        read_metaimage(path)


def test_write_rejects_mismatched_geometry(tmp_path):
    with pytest.raises(ValueError, match="dimensions"):
        write_metaimage(tmp_path / "x.mha", MetaImage(data=np.zeros((2, 2), np.uint8), spacing=(1.0, 1.0, 1.0)))
    with pytest.raises(ValueError, match="ElementType"):
        write_metaimage(tmp_path / "x.mha", MetaImage(data=np.zeros((2, 2), np.complex64)))


@pytest.mark.skipif(not SEQUENCE.exists(), reason=f"PLUS regression data not found at {PLUS_DATA}")
def test_reads_the_plus_sequence_metafile():
    image = read_metaimage(SEQUENCE)
    assert image.data.shape == (21, 616, 820) and image.data.dtype == np.uint8
    assert image.fields["CompressedData"] == "True"
    assert image.fields["UltrasoundImageOrientation"] == "MFA"
    frame = [float(x) for x in image.fields["Seq_Frame0000_ProbeToTrackerTransform"].split()]
    assert frame[3] == pytest.approx(172.641) and frame[15] == 1.0
    assert image.fields["Seq_Frame0020_ReferenceToTrackerTransformStatus"] == "OK"
    assert 0 < image.data.mean() < 255
