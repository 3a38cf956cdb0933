"""The tcp_stream frame format: round trip, every refusal by reason, and the shipped Python
sender (examples/tcp_sender.py) writing exactly the codec's bytes."""
import pathlib
import socket
import sys

import numpy as np
import pytest

from freehand_us_guide.io.tcp_frames import (HEADER_SIZE, FrameError, FrameHeader, decode_header, decode_pixels,
                                             encode_frame, encode_header)

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "examples"))
import tcp_sender  # noqa: E402


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32, np.float64])
def test_round_trip_to_grey(dtype):
    rng = np.random.default_rng(1)
    image = rng.uniform(0, 255, (7, 11))
    if dtype == np.uint16:
        image = image * 257
    image = image.astype(dtype)
    data = encode_frame(image, 42, (1e-4, 2e-4))
    header = decode_header(data[:HEADER_SIZE])
    assert (header.rows, header.columns, header.frame_number) == (7, 11, 42)
    assert header.spacing_u == pytest.approx(1e-4) and header.spacing_v == pytest.approx(2e-4)
    grey = decode_pixels(header, data[HEADER_SIZE:])
    expected = np.rint(image / 257.0) if dtype == np.uint16 else np.clip(np.rint(image.astype(float)), 0, 255)
    np.testing.assert_array_equal(grey, expected.astype(np.uint8))


def test_float_pixels_are_clipped_and_nan_is_black():
    image = np.array([[-5.0, 300.0], [np.nan, 12.4]] * 4, dtype=np.float32)
    data = encode_frame(image, 0)
    grey = decode_pixels(decode_header(data[:HEADER_SIZE]), data[HEADER_SIZE:])
    assert grey[:2].tolist() == [[0, 255], [0, 12]]


@pytest.mark.parametrize("change, reason", [
    (lambda h: b"XXXX" + h[4:], "bad_header"),
    (lambda h: h[:4] + (2).to_bytes(2, "little") + h[6:], "bad_header"),
    (lambda h: h[:6] + (9).to_bytes(2, "little") + h[8:], "bad_header"),
    (lambda h: h[:28] + (5).to_bytes(4, "little"), "bad_size"),
    (lambda h: h[:8] + (0).to_bytes(4, "little") + h[12:], "bad_size"),
    (lambda h: h[:8] + (9000).to_bytes(4, "little") + h[12:], "oversize"),
    (lambda h: h[:10], "truncated"),
])
def test_bad_headers_have_a_reason(change, reason):
    header = encode_header(FrameHeader(20, 30, 1))
    with pytest.raises(FrameError) as error:
        decode_header(change(header))
    assert error.value.reason == reason


def test_payload_cap():
    with pytest.raises(FrameError) as error:
        decode_header(encode_header(FrameHeader(4000, 4000, 1, 4)), max_payload=10 ** 6)
    assert error.value.reason == "oversize"


def test_example_sender_writes_the_codec_bytes():
    image = (np.arange(6 * 9).reshape(6, 9) % 256).astype(np.uint8)
    left, right = socket.socketpair()
    with left, right:
        first, last = tcp_sender.send_frame(left, image, 7, (1.5e-4, 1.5e-4), piece=10)
        expected = encode_frame(image, 7, (1.5e-4, 1.5e-4))
        received = b""
        while len(received) < len(expected):
            received += right.recv(4096)
    assert received == expected
    assert last >= first
