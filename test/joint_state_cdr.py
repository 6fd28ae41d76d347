"""A sensor_msgs/JointState in CDR bytes built by hand (little-endian XCDR1, the encapsulation
rmw_fastrtps uses), for inputs rclpy's serializer cannot make: strings of any bytes (invalid
UTF-8, no terminating NUL, a NUL inside, a length of 0), wrong counts, cut messages. Written
from the CDR rules (OMG DDS-XTypes 1.3, 7.4.3: a string is its u32 length including the NUL,
then its bytes; primitives aligned to their size from the end of the 4-byte encapsulation), not
from either decoder under test; test_native_fuzz.py checks it against rclpy's serializer.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

CDR_LE = b"\x00\x01\x00\x00"  # the encapsulation, options 0
CDR_BE = b"\x00\x00\x00\x00"


class CdrWriter:
    """Appends CDR primitives with their alignment (counted after the encapsulation)."""

    def __init__(self, *, big_endian: bool = False) -> None:
        self.body = bytearray()
        self.order = ">" if big_endian else "<"

    def align(self, boundary: int) -> None:
        self.body += b"\x00" * ((-len(self.body)) % boundary)

    def u32(self, value: int) -> None:
        self.align(4)
        self.body += struct.pack(self.order + "I", value & 0xFFFFFFFF)

    def i32(self, value: int) -> None:
        self.align(4)
        self.body += struct.pack(self.order + "i", value)

    def f64(self, value: float) -> None:
        self.align(8)
        self.body += struct.pack(self.order + "d", value)

    def string(self, text: bytes, *, nul: bool = True, length: int | None = None) -> None:
        """``text`` as a CDR string: its length with the NUL (or ``length`` as given), its bytes,
        and the NUL unless ``nul`` is False."""
        data = bytes(text) + (b"\x00" if nul else b"")
        self.u32(len(data) if length is None else length)
        self.body += data

    def doubles(self, values: Sequence[float]) -> None:
        self.u32(len(values))
        for value in values:
            self.f64(value)

    def message(self) -> bytes:
        return (CDR_BE if self.order == ">" else CDR_LE) + bytes(self.body)


def joint_state_cdr(
    *,
    sec: int = 0,
    nanosec: int = 0,
    frame_id: bytes = b"",
    names: Sequence[bytes] = (b"phi", b"psi", b"d"),
    position: Sequence[float] = (),
    velocity: Sequence[float] = (),
    effort: Sequence[float] = (),
    frame_nul: bool = True,
    name_nul: Sequence[bool] | None = None,
    big_endian: bool = False,
) -> bytes:
    """A JointState's CDR from raw field values (bytes for the strings)."""
    w = CdrWriter(big_endian=big_endian)
    w.i32(sec)
    w.u32(nanosec)
    w.string(frame_id, nul=frame_nul)
    w.u32(len(names))
    for i, name in enumerate(names):
        w.string(name, nul=True if name_nul is None else name_nul[i])
    w.doubles(position)
    w.doubles(velocity)
    w.doubles(effort)
    return w.message()
