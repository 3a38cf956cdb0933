"""Reading OpenIGTLink messages off a stream, defensively (ROS-free).

The protocol itself (header layout, CRC-64, the IMAGE/TRANSFORM/STRING bodies) is pyigtl's
(``pyigtl.messages``); this module only frames messages on a socket the way a bridge needs and
pyigtl's own client loop does not: the body size is capped before anything is allocated, the
CRC is checked, a stall mid-message times out, and every failure has a reason so that it can be
counted. pyigtl's client also keeps only the newest message per device, which would lose
frames; here every message is returned in order.
"""
from __future__ import annotations

import socket
import struct
import time

HEADER_SIZE = 58
_HEADER = struct.Struct("> H 12s 20s II Q Q")


class StreamError(Exception):
    """A message that cannot be used; ``reason`` is its counter. ``fatal`` when the stream lost
    its framing (the connection must be dropped)."""

    def __init__(self, reason: str, detail: str, fatal: bool = False):
        super().__init__(f"{reason}: {detail}")
        self.reason, self.fatal = reason, fatal


class Closed(Exception):
    """The peer closed the connection between messages."""


def _read_exactly(sock: socket.socket, size: int, deadline: float | None, started: bool) -> bytes:
    chunks, received = [], 0
    while received < size:
        try:
            chunk = sock.recv(min(size - received, 1 << 20))
        except socket.timeout:
            if deadline is not None and time.monotonic() > deadline and (started or received):
                raise StreamError("truncated", f"stalled after {received} of {size} bytes", fatal=True) from None
            if not started and not received:
                raise
            continue
        if not chunk:
            if not started and not received:
                raise Closed()
            raise StreamError("truncated", f"connection closed after {received} of {size} bytes", fatal=True)
        chunks.append(chunk)
        received += len(chunk)
    return b"".join(chunks)


def read_message(sock: socket.socket, pyigtl_messages, max_body: int, stall_timeout: float):
    """The next message as (pyigtl message, header fields); ``socket.timeout`` when none started.

    Raises StreamError (counted) or Closed. Framing survives bad CRC, unknown types and
    unparsable bodies; a truncated message or a body larger than ``max_body`` ends the stream.
    """
    header = _read_exactly(sock, HEADER_SIZE, None, started=False)
    deadline = time.monotonic() + stall_timeout
    _, raw_type, _, _, _, body_size, crc = _HEADER.unpack(header)
    if body_size > max_body:
        raise StreamError("oversize", f"body of {body_size} bytes > the cap of {max_body}", fatal=True)
    body = _read_exactly(sock, body_size, deadline, started=True)
    try:
        fields = pyigtl_messages.MessageBase.parse_header(header)
    except (UnicodeDecodeError, struct.error, ValueError) as error:
        raise StreamError("malformed", f"header does not parse: {error}") from None
    if pyigtl_messages.CRC64(body) != crc:
        raise StreamError("bad_crc", f"{fields['message_type']} '{fields['device_name']}': CRC mismatch")
    message = pyigtl_messages.MessageBase.create_message(fields["message_type"])
    if message is None:
        raise StreamError("unknown_type", f"message type {raw_type.rstrip(bytes(1))!r}")
    try:
        message.unpack(fields, body)
    except Exception as error:   # pyigtl raises struct.error, ValueError, IndexError, NotImplementedError...
        raise StreamError("malformed", f"{fields['message_type']} '{fields['device_name']}': "
                          f"{type(error).__name__}: {error}") from None
    return message, fields
