"""A little-endian CDR (XCDR1, as ROS 2 serialises) writer for messages we publish every frame.

Building an rclpy message object field by field and converting it to C costs more than the
message is worth for the outputs that go out with every frame (a ``MarkerArray`` of 22 markers:
0.76 ms to build and 0.24 ms to serialise on this project's 2-core machine): the nodes write
those bytes directly and publish them raw (``Publisher.publish(bytes)``). Alignment is relative
to the body, after the 4-byte encapsulation header; 8-byte types align to 8. Tests deserialise
what this writes with rclpy and compare it to the message rclpy builds (the padding bytes, which
Fast CDR leaves unset, are zeros here).
"""

from __future__ import annotations

import struct

#: encapsulation header: CDR, little endian
CDR_LE = b'\x00\x01\x00\x00'


class CdrWriter:
    """Appends CDR primitives to a buffer; :meth:`getvalue` gives the message's bytes."""

    def __init__(self):
        self.buf = bytearray(CDR_LE)

    def align(self, n: int) -> None:
        self.buf += bytes(-(len(self.buf) - 4) % n)

    def u32(self, value: int) -> None:
        self.align(4)
        self.buf += struct.pack('<I', value)

    def i32s(self, *values: int) -> None:
        self.align(4)
        self.buf += struct.pack(f'<{len(values)}i', *values)

    def stamp(self, stamp_ns: int) -> None:
        """``builtin_interfaces/Time`` (int32 sec, uint32 nanosec) of ``stamp_ns`` >= 0."""
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        self.align(4)
        self.buf += struct.pack('<iI', sec, nanosec)

    def f64s(self, *values: float) -> None:
        self.align(8)
        self.buf += struct.pack(f'<{len(values)}d', *values)

    def f32s(self, *values: float) -> None:
        self.align(4)
        self.buf += struct.pack(f'<{len(values)}f', *values)

    def boolean(self, value: bool) -> None:
        self.buf += b'\x01' if value else b'\x00'

    def string(self, text: str) -> None:
        """uint32 length (with the NUL), the UTF-8 bytes, NUL."""
        raw = str(text).encode()
        self.u32(len(raw) + 1)
        self.buf += raw
        self.buf += b'\0'

    def raw(self, data: bytes) -> None:
        """Bytes already laid out (their alignment is the caller's)."""
        self.buf += data

    def getvalue(self) -> bytes:
        return bytes(self.buf)
