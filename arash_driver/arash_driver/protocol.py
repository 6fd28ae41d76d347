"""Codec of the console board's UDP protocol, version 1 (docs/spec/protocol.md). No rclpy.

Two packet types share an 8-byte header (magic ``0x5241``, version 1, type, seq):

* STATE (40 bytes, board to host): ``tick_us`` u64, ``counts`` i32[3], ``cmd_seq`` u32,
  ``status`` u16, ``buttons`` u8, ``rx_errors`` u8, ``crc`` u32.
* COMMAND (24 bytes, host to board): ``state_seq`` u32, ``dac`` i16[3], ``flags`` u16, ``crc`` u32.

All little-endian; ``crc`` is CRC-32/ISO-HDLC (``zlib.crc32``) over every byte before it. A
receiver validates in the order short, magic, version, type, length, crc and rejects with the
first that fails: :func:`decode` raises :class:`ProtocolError` with that ``reason``.

Sequence numbers are modulo 2^32, +1 per packet, wrapping from 2^32-1 to 1 (0 means "none").
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from typing import Union

MAGIC = 0x5241
VERSION = 1
TYPE_STATE = 1
TYPE_COMMAND = 2
HEADER_SIZE = 8
STATE_SIZE = 40
COMMAND_SIZE = 24

SEQ_MODULUS = 1 << 32
_HALF = 1 << 31

# status bits (STATE)
STATUS_ENABLED = 1 << 0
STATUS_WATCHDOG = 1 << 1
STATUS_ESTOP = 1 << 2
STATUS_ENCODER_FAULT = 1 << 3
# buttons bits (STATE)
BUTTON_HANDLE = 1 << 0
BUTTON_PEDAL = 1 << 1
# flags bits (COMMAND)
FLAG_ENABLE = 1 << 0
FLAG_RESET_FAULT = 1 << 1

DAC_MAX = 32767

_HEADER = struct.Struct("<HBBI")
_STATE_BODY = struct.Struct("<HBBIQiiiIHBB")  # everything before the crc
_COMMAND_BODY = struct.Struct("<HBBIIhhhH")
_CRC = struct.Struct("<I")
_SIZES = {TYPE_STATE: STATE_SIZE, TYPE_COMMAND: COMMAND_SIZE}

#: Rejection reasons, in validation order.
REASONS = ("short", "magic", "version", "type", "length", "crc")


class ProtocolError(ValueError):
    """A datagram is not a valid packet; ``reason`` is the first failed check (see REASONS)."""

    def __init__(self, reason: str, detail: str = ""):
        self.reason = reason
        super().__init__(f"invalid packet ({reason}){': ' + detail if detail else ''}")


@dataclass(frozen=True)
class State:
    """A STATE packet: the board's sample of one 1 ms tick."""

    seq: int
    tick_us: int
    counts: tuple[int, int, int]
    cmd_seq: int = 0
    status: int = 0
    buttons: int = 0
    rx_errors: int = 0

    @property
    def enabled(self) -> bool:
        return bool(self.status & STATUS_ENABLED)

    @property
    def watchdog_tripped(self) -> bool:
        return bool(self.status & STATUS_WATCHDOG)

    @property
    def estop(self) -> bool:
        return bool(self.status & STATUS_ESTOP)

    @property
    def encoder_fault(self) -> bool:
        return bool(self.status & STATUS_ENCODER_FAULT)


@dataclass(frozen=True)
class Command:
    """A COMMAND packet: set-points computed from the STATE ``state_seq``."""

    seq: int
    state_seq: int
    dac: tuple[int, int, int]
    flags: int = 0

    @property
    def enable(self) -> bool:
        return bool(self.flags & FLAG_ENABLE)

    @property
    def reset_fault(self) -> bool:
        return bool(self.flags & FLAG_RESET_FAULT)


Packet = Union[State, Command]


def _check_u32(name: str, value: int) -> None:
    if not 0 <= value < SEQ_MODULUS:
        raise ValueError(f"{name}={value} does not fit in u32")


def encode_state(state: State) -> bytes:
    """Bytes of a STATE packet.

    Raises:
        ValueError: a field does not fit its type (``struct.error`` is turned into this).
    """
    try:
        body = _STATE_BODY.pack(
            MAGIC,
            VERSION,
            TYPE_STATE,
            state.seq,
            state.tick_us,
            *state.counts,
            state.cmd_seq,
            state.status,
            state.buttons,
            state.rx_errors,
        )
    except struct.error as exc:
        raise ValueError(f"cannot encode {state}: {exc}") from exc
    return body + _CRC.pack(zlib.crc32(body))


def encode_command(command: Command) -> bytes:
    """Bytes of a COMMAND packet (``dac = -32768`` is encoded as is).

    Raises:
        ValueError: a field does not fit its type.
    """
    try:
        body = _COMMAND_BODY.pack(
            MAGIC,
            VERSION,
            TYPE_COMMAND,
            command.seq,
            command.state_seq,
            *command.dac,
            command.flags,
        )
    except struct.error as exc:
        raise ValueError(f"cannot encode {command}: {exc}") from exc
    return body + _CRC.pack(zlib.crc32(body))


def encode(packet: Packet) -> bytes:
    """Bytes of a STATE or COMMAND."""
    if isinstance(packet, State):
        return encode_state(packet)
    if isinstance(packet, Command):
        return encode_command(packet)
    raise TypeError(f"not a packet: {packet!r}")


def decode(data: bytes, accept: tuple[int, ...] = (TYPE_STATE, TYPE_COMMAND)) -> Packet:
    """Validate and decode one datagram.

    Args:
        data: the datagram's bytes.
        accept: the packet types this receiver knows; another type fails the ``type`` check
            (a host accepts only STATE, a board only COMMAND).

    Raises:
        ProtocolError: with the first failed check's ``reason`` (short, magic, version, type,
            length, crc). Nothing else is raised for any input of type bytes.
    """
    size = len(data)
    if size < HEADER_SIZE:
        raise ProtocolError("short", f"{size} bytes < {HEADER_SIZE}")
    magic, version, kind, _seq = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise ProtocolError("magic", f"0x{magic:04x}")
    if version != VERSION:
        raise ProtocolError("version", str(version))
    if kind not in accept or kind not in _SIZES:
        raise ProtocolError("type", str(kind))
    if size != _SIZES[kind]:
        raise ProtocolError("length", f"{size} bytes for type {kind}, expected {_SIZES[kind]}")
    (crc,) = _CRC.unpack_from(data, size - 4)
    if crc != zlib.crc32(memoryview(data)[: size - 4]):
        raise ProtocolError("crc")
    if kind == TYPE_STATE:
        _m, _v, _t, seq, tick_us, c0, c1, c2, cmd_seq, status, buttons, rx_errors = (
            _STATE_BODY.unpack_from(data)
        )
        return State(seq, tick_us, (c0, c1, c2), cmd_seq, status, buttons, rx_errors)
    _m, _v, _t, seq, state_seq, d0, d1, d2, flags = _COMMAND_BODY.unpack_from(data)
    return Command(seq, state_seq, (d0, d1, d2), flags)


def decode_state(data: bytes) -> State:
    """Decode a datagram that must be a STATE (what a host receives)."""
    return decode(data, (TYPE_STATE,))  # type: ignore[return-value]


def decode_command(data: bytes) -> Command:
    """Decode a datagram that must be a COMMAND (what a board receives)."""
    return decode(data, (TYPE_COMMAND,))  # type: ignore[return-value]


# ---------------------------------------------------------------------- sequence arithmetic
def seq_next(seq: int) -> int:
    """The seq after ``seq``: +1, wrapping from 2^32-1 to 1 (0 is never sent)."""
    _check_u32("seq", seq)
    nxt = (seq + 1) % SEQ_MODULUS
    return nxt if nxt != 0 else 1


def seq_delta(a: int, b: int) -> int:
    """Signed distance ``a - b`` modulo 2^32, in ``[-2^31, 2^31)``.

    Note: the wrap skips 0, so across a wrap the distance in *packets* is one less than this;
    :func:`seq_packets_between` accounts for it.
    """
    diff = (a - b) % SEQ_MODULUS
    return diff - SEQ_MODULUS if diff >= _HALF else diff


def seq_newer(a: int, b: int) -> bool:
    """True if ``a`` is newer than ``b``: ``0 < (a - b) mod 2^32 < 2^31`` (protocol.md)."""
    diff = (a - b) % SEQ_MODULUS
    return 0 < diff < _HALF


def seq_packets_between(newer: int, older: int) -> int:
    """Number of packets sent after ``older`` up to and including ``newer`` (both nonzero).

    Equals :func:`seq_delta` except when the sequence wrapped (2^32-1 -> 1) in between, where
    the skipped 0 is not a packet. Negative if ``newer`` is in fact older.
    """
    delta = seq_delta(newer, older)
    if delta > 0 and newer < older:  # wrapped forward across 0
        return delta - 1
    if delta < 0 and newer > older:  # wrapped backward across 0
        return delta + 1
    return delta
