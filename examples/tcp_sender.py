#!/usr/bin/python3
"""Scanner-side sender for freehand_us_guide's tcp_stream node (the thesis's Verasonics link).

Each B-mode frame goes out as a 32-byte header (little-endian: b"FUSF", version 1, pixel type,
rows, columns, frame number, spacing u and v in m, payload bytes; see
src/freehand_us_guide/io/tcp_frames.py) and the frame flattened row by row, in pieces. It
needs only Python 3 and numpy, so it can run on the scanner's computer.

    python3 tcp_sender.py --host 192.168.1.10 --port 18950 --frames 100   # a test pattern

Use send_frame() from your acquisition loop; it returns when the frame's first and last bytes
were handed to the network, which is what tcp_stream's stamps are compared with.
"""
import argparse
import socket
import struct
import time

import numpy as np

HEADER = struct.Struct("<4sHHIIIffI")
PIXEL_TYPES = {np.dtype("uint8"): 1, np.dtype("uint16"): 2, np.dtype("float32"): 3, np.dtype("float64"): 4}


def send_frame(sock, image, frame_number, spacing=(0.0, 0.0), piece=65536, pause=0.0):
    """Send one frame in pieces of ``piece`` bytes, ``pause`` s apart; (first, last) send times (time.time())."""
    image = np.ascontiguousarray(image)
    pixel_type = PIXEL_TYPES[image.dtype]
    payload = image.astype(image.dtype.newbyteorder("<"), copy=False).tobytes()
    header = HEADER.pack(b"FUSF", 1, pixel_type, image.shape[0], image.shape[1], frame_number,
                         spacing[0], spacing[1], len(payload))
    data = header + payload
    first = time.time()
    for start in range(0, len(data), piece):
        if start and pause:
            time.sleep(pause)
        sock.sendall(data[start:start + piece])
    return first, time.time()


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=18950)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--rate", type=float, default=20.0, help="frames per second")
    parser.add_argument("--rows", type=int, default=459)
    parser.add_argument("--columns", type=int, default=394)
    parser.add_argument("--spacing", type=float, default=1.5e-4, help="pixel size, m")
    args = parser.parse_args()
    rows = np.arange(args.rows)[:, None]
    with socket.create_connection((args.host, args.port)) as sock:
        for number in range(args.frames):
            image = ((rows * 3 + number) % 200 + np.zeros((1, args.columns))).astype(np.uint8)
            send_frame(sock, image, number, (args.spacing, args.spacing))
            time.sleep(1.0 / args.rate)


if __name__ == "__main__":
    main()
