"""A seeded fuzz run of the native decoders through the real binding, against their independent
twins (issue 26, item 5): the STATE and COMMAND codec (native/protocol/protocol.cpp) against the Python
codec (arash_driver/protocol.py, the spec's oracle), and the CDR JointState reader
(native/protocol/cdr_decode.cpp) against rclpy's deserializer (rmw_fastrtps's Fast CDR, the rosidl
message, rclpy's str of it) followed by parse_joint_state.

The inputs are the spec's vectors and random valid messages, mutated: bit flips, bytes set to
0, 0xff or at random, cut, extended, spliced, u32 fields (lengths, counts, seqs) set to their
extremes with the CRC fixed or not, and random bytes. Deterministic (one seed), a few seconds,
counts only. Each input must give the same verdict on both sides and, when accepted, the same
values; nothing may crash the process. The one documented difference: the native JointState
reader takes the CDR_LE and CDR_BE encapsulations only (cdr_decode.hpp) and refuses the
others, which Fast CDR also reads; there it must refuse.

A coverage-guided run of the same decoders: native/fuzz/ (libFuzzer, optional; docs/testing.md).
"""

from __future__ import annotations

import json
import random
import struct
import zlib

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from arash_driver import _native
from arash_driver import protocol as P
from arash_dynamics.ros_common import JointStateError, parse_joint_state
from fixtures.joint_state_cdr import joint_state_cdr
from support import SPEC

SEED = 20261221
NATIVE = _native.protocol
VECTORS = json.loads((SPEC / "protocol_vectors.json").read_text())
FIELDS = ("position", "velocity", "effort")
FLAGS = {
    "position": _native.dds.POSITION,
    "velocity": _native.dds.VELOCITY,
    "effort": _native.dds.EFFORT,
}
U32_EXTREMES = (
    0,
    1,
    2,
    3,
    4,
    63,
    64,
    65,
    255,
    256,
    1 << 16,
    (1 << 31) - 1,
    1 << 31,
    (1 << 32) - 1,
)


def mutate(rng: random.Random, data: bytes, corpus: list[bytes], *, crc: bool) -> bytes:
    """One random mutation of ``data`` (``crc``: a datagram, whose CRC may be fixed after it)."""
    out = bytearray(data)
    kind = rng.randrange(9)
    if kind == 0 and out:  # flip 1-4 bits
        for _ in range(rng.randint(1, 4)):
            bit = rng.randrange(8 * len(out))
            out[bit // 8] ^= 1 << (bit % 8)
    elif kind == 1 and out:  # bytes to an extreme
        for _ in range(rng.randint(1, 3)):
            out[rng.randrange(len(out))] = rng.choice((0x00, 0xFF, 0x80, 0x7F, rng.randrange(256)))
    elif kind == 2:  # cut
        out = out[: rng.randrange(len(out) + 1)]
    elif kind == 3:  # extend
        out += bytes(rng.randrange(256) for _ in range(rng.randint(1, 16)))
    elif kind == 4 and len(out) >= 4:  # a u32 field to an extreme
        at = rng.randrange(0, len(out) - 3)
        at -= at % 4 if rng.random() < 0.8 else 0
        struct.pack_into("<I", out, at, rng.choice(U32_EXTREMES))
    elif kind == 5:  # splice with another input
        other = rng.choice(corpus)
        cut = rng.randrange(len(out) + 1)
        out = out[:cut] + other[rng.randrange(len(other) + 1) :]
    elif kind == 6 and out:  # insert or delete a few bytes
        at = rng.randrange(len(out) + 1)
        if rng.random() < 0.5:
            out[at:at] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 4)))
        else:
            del out[at : at + rng.randint(1, 4)]
    elif kind == 7:
        out = bytearray(rng.randrange(256) for _ in range(rng.randrange(0, 80)))
    if crc and len(out) >= 8 and rng.random() < 0.6:  # reach past the CRC check
        struct.pack_into("<I", out, len(out) - 4, zlib.crc32(bytes(out[:-4])))
    return bytes(out)


# ------------------------------------------------------------------ STATE and COMMAND
def python_verdict(decode, data: bytes):
    try:
        return "ok", decode(data)
    except P.ProtocolError as exc:
        return exc.reason, None


def test_native_codec_agrees_with_the_python_codec_on_fuzzed_datagrams():
    rng = random.Random(SEED)
    corpus = [bytes.fromhex(v["hex"]) for v in VECTORS["valid"] + VECTORS["invalid"]]
    for _ in range(200):  # random valid packets of both kinds, every field anywhere in range
        if rng.random() < 0.5:
            corpus.append(
                P.encode_state(
                    P.State(
                        rng.randrange(1 << 32),
                        rng.choice((0, 1 << 63, (1 << 64) - 1, rng.randrange(1 << 64))),
                        tuple(rng.randrange(-(1 << 31), 1 << 31) for _ in range(3)),
                        rng.randrange(1 << 32),
                        rng.randrange(1 << 16),
                        rng.randrange(256),
                        rng.randrange(256),
                    )
                )
            )
        else:
            corpus.append(
                P.encode_command(
                    P.Command(
                        rng.randrange(1 << 32),
                        rng.randrange(1 << 32),
                        tuple(rng.randrange(-(1 << 15), 1 << 15) for _ in range(3)),
                        rng.randrange(1 << 16),
                    )
                )
            )
    verdicts: dict[str, int] = {}
    for index in range(30_000):
        data = (
            mutate(rng, rng.choice(corpus), corpus, crc=True)
            if index >= len(corpus)
            else corpus[index]
        )
        for native_decode, python_decode, encode in (
            (NATIVE.decode_state, P.decode_state, NATIVE.encode_state),
            (NATIVE.decode_command, P.decode_command, NATIVE.encode_command),
        ):
            reason, packet = native_decode(data)
            expected, oracle = python_verdict(python_decode, data)
            assert reason == expected, (data.hex(), reason, expected)
            verdicts[reason] = verdicts.get(reason, 0) + 1
            if reason != "ok":
                assert packet is None
                continue
            assert encode(packet) == data, data.hex()
            for name in (
                "seq",
                "tick_us",
                "counts",
                "cmd_seq",
                "status",
                "buttons",
                "rx_errors",
                "state_seq",
                "dac",
                "flags",
            ):
                if hasattr(oracle, name):
                    value = getattr(oracle, name)
                    assert getattr(packet, name) == (
                        tuple(value) if isinstance(value, (list, tuple)) else value
                    )
    print(f"datagram verdicts: {dict(sorted(verdicts.items()))}")
    # every check of the validation order was reached, and acceptance too
    assert set(verdicts) == {"ok", *P.REASONS} and min(verdicts.values()) >= 100, verdicts


# ------------------------------------------------------------------ the CDR JointState
def random_message(rng: random.Random) -> bytes:
    """A serialised JointState: rclpy's own (valid strings) or hand-built (any bytes)."""
    names = [b"phi", b"psi", b"d"]
    rng.shuffle(names)
    kind = rng.random()
    if kind < 0.1:
        names[rng.randrange(3)] = rng.choice(
            (b"x", b"phiU", b"phi\x00", b"\xff\xfe", "é".encode() * 30, b"")
        )
    elif kind < 0.15:
        names = names[:2]
    elif kind < 0.2:
        names.append(b"phi")
    fields = {}
    for field in FIELDS:
        length = rng.choice((0, 3, 3, 3, 3, 2, 4))
        values = [rng.gauss(0.0, 1.0) for _ in range(length)]
        if length and rng.random() < 0.05:
            values[rng.randrange(length)] = rng.choice((float("nan"), float("inf"), -float("inf")))
        fields[field] = values
    frame = rng.choice(
        (b"", b"base", bytes(rng.randrange(1, 256) for _ in range(rng.randrange(40))))
    )
    if rng.random() < 0.5 and all(name in (b"phi", b"psi", b"d", b"x") for name in names):
        msg = JointState(name=[n.decode() for n in names], **fields)
        msg.header.stamp.sec = rng.randrange(-(1 << 31), 1 << 31)
        msg.header.stamp.nanosec = rng.randrange(1 << 32)
        msg.header.frame_id = frame.decode("latin-1")
        return serialize_message(msg)
    nul = [rng.random() < 0.9 for _ in names]
    return joint_state_cdr(
        sec=rng.randrange(-(1 << 31), 1 << 31),
        nanosec=rng.randrange(1 << 32),
        frame_id=frame,
        names=names,
        name_nul=nul,
        frame_nul=rng.random() < 0.9,
        **fields,
    )


def rclpy_verdict(data: bytes, required: tuple[str, ...]):
    """(True, fields, stamp) or (False, reason, None), as the rclpy path of the nodes has it."""
    try:
        msg = deserialize_message(data, JointState)
    except Exception as exc:  # noqa: BLE001 - rclpy raises RMWError (and others) for bad bytes
        return False, f"undecodable ({type(exc).__name__})", None
    try:
        return True, parse_joint_state(msg, require=required), msg.header.stamp
    except JointStateError as exc:
        return False, str(exc), None


def test_native_joint_state_reader_agrees_with_rclpy_on_fuzzed_messages():
    rng = random.Random(SEED + 1)
    corpus = [random_message(rng) for _ in range(400)]
    counts = {"accepted": 0, "refused": 0, "encapsulation": 0}
    for index in range(25_000):
        data = (
            corpus[index]
            if index < len(corpus)
            else mutate(rng, rng.choice(corpus), corpus, crc=False)
        )
        required = tuple(f for f in FIELDS if rng.random() < 0.4)
        ok, error, fields = _native.dds.decode_joint_state(data, sum(FLAGS[f] for f in required))
        assert isinstance(error, str)
        expected_ok, expected, stamp = rclpy_verdict(data, required)
        if len(data) >= 2 and data[:2] not in (b"\x00\x00", b"\x00\x01"):
            counts["encapsulation"] += 1
            assert not ok, f"native took encapsulation {data[:2].hex()}: {data.hex()}"
            continue
        assert ok == expected_ok, (data.hex(), error, expected)
        if not ok:
            counts["refused"] += 1
            continue
        counts["accepted"] += 1
        assert fields["stamp_ns"] == stamp.sec * 10**9 + stamp.nanosec
        for name in FIELDS:
            assert (name in fields) == (name in expected), (name, data.hex())
            if name in expected:
                np.testing.assert_array_equal(fields[name], expected[name])
    print(f"JointState verdicts: {counts}")
    assert (
        counts["accepted"] > 1500 and counts["refused"] > 2000 and counts["encapsulation"] > 50
    ), counts


@pytest.mark.parametrize(
    "names",
    [
        (b"x" + "é".encode() * 60, b"psi", b"d"),  # cut mid-character at 96 bytes before the fix
        (b"\xf0\x9f\x98\x80" * 40, b"psi", b"d"),  # 4-byte characters
        (b"\xe9" * 200, b"\xc3", b"d"),  # ill-formed UTF-8: shown as U+FFFD
    ],
)
@pytest.mark.parametrize("size", [8, 33, 96, 97, 98, 99, 160, 240])
def test_a_refusal_is_whole_characters_at_any_size(names, size):
    """The decoder's own text, in a buffer of ``size`` bytes (the servo_jf path's is 96): cut on
    a character, never in one. The binding's guard would show a cut character as U+FFFD, so
    for names of well-formed UTF-8 none may appear. (Before the fix this text broke the
    binding with UnicodeDecodeError on 882 of 50 000 fuzz inputs.)"""
    data = joint_state_cdr(names=names, effort=(0.0, 0.0, 0.0))
    ok, error, _ = _native.dds.decode_joint_state(data, 0, error_size=size)
    assert not ok and 0 < len(error.encode()) < size, error
    well_formed = all(_is_utf8(name) for name in names)
    assert ("\ufffd" in error) == (not well_formed and size > 60), error


def test_no_name_breaks_the_binding():
    """Names of two-byte characters behind 0 to 3 ASCII bytes, 1 to 119 characters long: the
    old reader cut its list of names at 159 bytes with snprintf, in the middle of a character
    for 83 of these 476 messages, and the binding raised UnicodeDecodeError."""
    for prefix in range(4):
        for count in range(1, 120):
            name = b"x" * prefix + "é".encode() * count
            data = joint_state_cdr(names=(name, b"psi", b"d"), effort=(0.0, 0.0, 0.0))
            ok, error, _ = _native.dds.decode_joint_state(data, 0)
            assert not ok and error.startswith("names must be") and "\ufffd" not in error, error


def _is_utf8(data: bytes) -> bool:
    try:
        data.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return True


def test_a_string_is_read_as_rclpy_reads_it():
    """Item 9: the terminating NUL is checked, not assumed: 'phiU' of length 4 is 'phiU' (the
    old reader dropped the last byte, whatever it was, and took it for 'phi'); a NUL ends a
    string where rclpy ends it; a length of 0 is the empty string."""

    def verdict(names, nul=None):
        data = joint_state_cdr(names=names, name_nul=nul, effort=(0.0, 0.0, 0.0))
        native = _native.dds.decode_joint_state(data, 0)[0]
        assert native == rclpy_verdict(data, ())[0], names
        return native

    assert not verdict((b"phiU", b"psi", b"d"), (False, True, True))
    assert verdict((b"phi", b"psi", b"d"), (False, True, True))  # no NUL at all: its 3 bytes
    assert verdict((b"phi\x00junk", b"psi", b"d"))  # a C string ends at its first NUL
    assert not verdict((b"", b"psi", b"d"), (False, True, True))
    # CDR_BE, as a big-endian writer sends it: the same message
    big_endian = joint_state_cdr(sec=7, nanosec=9, effort=(1.0, 2.0, 3.0), big_endian=True)
    ok, _error, fields = _native.dds.decode_joint_state(big_endian, _native.dds.EFFORT)
    expected_ok, expected, _stamp = rclpy_verdict(big_endian, ("effort",))
    assert ok and expected_ok and fields["stamp_ns"] == 7 * 10**9 + 9
    np.testing.assert_array_equal(fields["effort"], expected["effort"])
    np.testing.assert_array_equal(fields["effort"], [1.0, 2.0, 3.0])
