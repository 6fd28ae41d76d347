"""Tests of the protocol v1 codec (arash_driver.protocol) against docs/spec/protocol.md.

The vectors of docs/spec/protocol_vectors.json, an independent bitwise CRC-32/ISO-HDLC and
struct layout written here from the spec tables, modulo-2^32 seq arithmetic, and hypothesis
fuzzing (random bytes, mutated valid datagrams).
"""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from arash_driver import protocol
from arash_driver.calibration import DriveTrain
from arash_driver.protocol import (
    Command,
    ProtocolError,
    State,
    decode,
    decode_command,
    decode_state,
    encode,
    encode_command,
    encode_state,
    seq_delta,
    seq_newer,
    seq_next,
    seq_packets_between,
)
from support import SPEC

VECTORS = json.loads((SPEC / "protocol_vectors.json").read_text())
U32 = 1 << 32


def crc32_iso_hdlc(data: bytes) -> int:
    """Bitwise CRC-32/ISO-HDLC (reflected poly 0xEDB88320, init and xorout 0xFFFFFFFF)."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
    return crc ^ 0xFFFFFFFF


def packet_of(fields: dict):
    if fields["type"] == "state":
        return State(
            fields["seq"],
            fields["tick_us"],
            tuple(fields["counts"]),
            fields["cmd_seq"],
            fields["status"],
            fields["buttons"],
            fields["rx_errors"],
        )
    return Command(fields["seq"], fields["state_seq"], tuple(fields["dac"]), fields["flags"])


def test_crc_reference_check_value():
    assert crc32_iso_hdlc(b"123456789") == 0xCBF43926


@pytest.mark.parametrize(
    "vector", VECTORS["valid"], ids=lambda v: f"{v['kind']}-{v['fields']['seq']}"
)
def test_valid_vector_round_trips(vector):
    data = bytes.fromhex(vector["hex"])
    packet = decode(data)
    assert packet == packet_of(vector["fields"])
    assert encode(packet) == data
    assert encode(packet_of(vector["fields"])) == data
    # The layout of the spec's tables, written independently of the codec.
    assert struct.unpack_from("<H", data, 0)[0] == 0x5241 and data[:2] == b"AR"
    assert data[2] == 1
    assert struct.unpack_from("<I", data, len(data) - 4)[0] == crc32_iso_hdlc(data[:-4])
    if vector["kind"] == "state":
        assert len(data) == 40 and data[3] == 1
        tick, c0, c1, c2, cmd_seq, status, buttons, rx = struct.unpack_from("<QiiiIHBB", data, 8)
        assert (tick, [c0, c1, c2], cmd_seq, status, buttons, rx) == (
            packet.tick_us,
            list(packet.counts),
            packet.cmd_seq,
            packet.status,
            packet.buttons,
            packet.rx_errors,
        )
        assert decode_state(data) == packet
        with pytest.raises(ProtocolError) as err:
            decode_command(data)
        assert err.value.reason == "type"
    else:
        assert len(data) == 24 and data[3] == 2
        state_seq, d0, d1, d2, flags = struct.unpack_from("<IhhhH", data, 8)
        assert (state_seq, [d0, d1, d2], flags) == (
            packet.state_seq,
            list(packet.dac),
            packet.flags,
        )
        assert decode_command(data) == packet


@pytest.mark.parametrize(
    "vector", VECTORS["invalid"], ids=lambda v: f"{v['why']}-{len(v['hex']) // 2}"
)
def test_invalid_vector_rejected_with_its_reason(vector):
    data = bytes.fromhex(vector["hex"])
    with pytest.raises(ProtocolError) as err:
        decode(data)
    assert err.value.reason == vector["why"]
    assert vector["why"] in str(err.value)


def test_every_reason_has_a_vector():
    assert {v["why"] for v in VECTORS["invalid"]} == set(protocol.REASONS)


def test_validation_order_first_failure_wins():
    good = encode_state(State(5, 5000, (1, 2, 3)))
    # magic and version and crc all wrong: magic is reported.
    bad = bytearray(good)
    bad[0] ^= 0xFF
    bad[2] = 9
    bad[-1] ^= 1
    with pytest.raises(ProtocolError) as err:
        decode(bytes(bad))
    assert err.value.reason == "magic"
    # an unknown type with a wrong length: type.
    bad = bytearray(good[:30])
    bad[3] = 7
    with pytest.raises(ProtocolError) as err:
        decode(bytes(bad))
    assert err.value.reason == "type"
    # right type, wrong length and a bad crc: length.
    with pytest.raises(ProtocolError) as err:
        decode(good + b"\x00")
    assert err.value.reason == "length"
    with pytest.raises(ProtocolError) as err:
        decode(good[:7])
    assert err.value.reason == "short"


def test_dac_minus_32768_round_trips_and_is_applied_as_minus_32767():
    command = Command(seq=9, state_seq=8, dac=(-32768, 0, 32767), flags=protocol.FLAG_ENABLE)
    data = encode_command(command)
    assert struct.unpack_from("<hhh", data, 12) == (-32768, 0, 32767)
    assert decode(data) == command
    drive = DriveTrain.load()
    applied = drive.dac_to_effort(command.dac)
    assert applied[0] == pytest.approx(-32767 * drive.effort_per_code[0])
    assert applied[2] == pytest.approx(32767 * drive.effort_per_code[2])


def test_fields_out_of_range_are_refused_when_encoding():
    with pytest.raises(ValueError):
        encode_command(Command(seq=U32, state_seq=0, dac=(0, 0, 0)))
    with pytest.raises(ValueError):
        encode_command(Command(seq=1, state_seq=0, dac=(40000, 0, 0)))
    with pytest.raises(ValueError):
        encode_state(State(1, -1, (0, 0, 0)))
    with pytest.raises(TypeError):
        encode("not a packet")  # type: ignore[arg-type]


# ------------------------------------------------------------------ seq arithmetic mod 2^32
def test_seq_next_wraps_to_one():
    assert seq_next(1) == 2
    assert seq_next(U32 - 2) == U32 - 1
    assert seq_next(U32 - 1) == 1
    assert seq_next(0) == 1
    with pytest.raises(ValueError):
        seq_next(U32)


def test_seq_newer_rule_and_half_range_boundary():
    for base in (1, 1000, U32 - 1, (1 << 31) + 5):
        assert not seq_newer(base, base)
        assert seq_newer((base + 1) % U32, base)
        assert seq_newer((base + (1 << 31) - 1) % U32, base)  # just inside the half range
        assert not seq_newer((base + (1 << 31)) % U32, base)  # exactly half: not newer
        assert not seq_newer(base, (base + (1 << 31)) % U32)  # ... either way
        assert not seq_newer(base, (base + 1) % U32)
    assert seq_newer(1, U32 - 1)  # across the wrap
    assert seq_delta(1, U32 - 1) == 2  # modular distance counts the skipped 0 ...
    assert seq_packets_between(1, U32 - 1) == 1  # ... the packet count does not
    assert seq_packets_between(U32 - 1, 1) == -1
    assert seq_packets_between(10, 7) == 3
    assert seq_delta(7, 10) == -3


@given(st.integers(1, U32 - 1), st.integers(1, 1000))
def test_seq_packets_between_counts_seq_next_steps(start, steps):
    seq = start
    for _ in range(steps):
        seq = seq_next(seq)
    assert seq_packets_between(seq, start) == steps
    assert seq_newer(seq, start)


# ------------------------------------------------------------------ fuzzing
def _check_decode(data: bytes) -> None:
    try:
        packet = decode(data)
    except ProtocolError as exc:
        assert exc.reason in protocol.REASONS
        return
    assert encode(packet) == data


@settings(max_examples=600, deadline=None)
@given(st.binary(min_size=0, max_size=64))
@pytest.mark.slow
def test_random_bytes_only_raise_protocol_error(data):
    _check_decode(data)


@settings(max_examples=400, deadline=None)
@given(st.binary(min_size=40, max_size=40), st.sampled_from([1, 2]))
def test_random_bodies_with_a_valid_header_and_crc_decode_and_reencode(body, kind):
    size = 40 if kind == 1 else 24
    head = struct.pack("<HBB", 0x5241, 1, kind) + body[4 : size - 4]
    data = head + struct.pack("<I", crc32_iso_hdlc(head))
    packet = decode(data)
    assert encode(packet) == data


VALID = [bytes.fromhex(v["hex"]) for v in VECTORS["valid"]]


@settings(max_examples=800, deadline=None)
@given(
    st.sampled_from(VALID),
    st.sampled_from(["flip", "truncate", "extend", "field", "field_crc"]),
    st.integers(0, 10_000),
    st.binary(min_size=1, max_size=8),
)
@pytest.mark.slow
def test_mutated_valid_datagrams(data, mutation, where, extra):
    mutated = bytearray(data)
    if mutation == "flip":
        bit = where % (8 * len(data))
        mutated[bit // 8] ^= 1 << (bit % 8)
    elif mutation == "truncate":
        mutated = mutated[: where % len(data)]
    elif mutation == "extend":
        mutated += extra
    else:
        pos = 4 + where % (len(data) - 8)  # a field after magic/version/type, before the crc
        mutated[pos] = (mutated[pos] + 1 + extra[0] % 255) % 256
        if mutation == "field_crc":
            struct.pack_into("<I", mutated, len(mutated) - 4, crc32_iso_hdlc(bytes(mutated[:-4])))
    mutated = bytes(mutated)
    _check_decode(mutated)
    if mutation in ("flip", "truncate", "extend", "field") and mutated != data:
        # every single-bit flip, size change or unfixed field change is caught
        with pytest.raises(ProtocolError):
            decode(mutated)
    if mutation == "field_crc":
        assert encode(decode(mutated)) == mutated


def test_decoded_fields_are_plain_ints():
    packet = decode(VALID[1])
    assert all(isinstance(v, int) for v in (packet.seq, packet.tick_us, *packet.counts))
    assert np.array(packet.counts).dtype.kind == "i"


# ------------------------------------------------------------------ the native codec (1 kHz path)
from arash_driver import _native  # noqa: E402

NATIVE = _native.protocol


def _native_decode(data: bytes):
    """The native receiver for the datagram's own type: a host decodes STATEs, a board COMMANDs
    (a datagram too short to have a type goes to the host's)."""
    if len(data) >= 4 and data[3] == protocol.TYPE_COMMAND:
        return NATIVE.decode_command(data)
    return NATIVE.decode_state(data)


def _native_packet(fields: dict):
    if fields["type"] == "state":
        packet = NATIVE.State()
        packet.tick_us, packet.counts, packet.cmd_seq = (
            fields["tick_us"],
            tuple(fields["counts"]),
            fields["cmd_seq"],
        )
        packet.status, packet.buttons, packet.rx_errors = (
            fields["status"],
            fields["buttons"],
            fields["rx_errors"],
        )
    else:
        packet = NATIVE.Command()
        packet.state_seq, packet.dac, packet.flags = (
            fields["state_seq"],
            tuple(fields["dac"]),
            fields["flags"],
        )
    packet.seq = fields["seq"]
    return packet


@pytest.mark.parametrize(
    "vector", VECTORS["valid"], ids=lambda v: f"{v['kind']}-{v['fields']['seq']}"
)
def test_native_codec_round_trips_every_valid_vector(vector):
    data = bytes.fromhex(vector["hex"])
    reason, packet = _native_decode(data)
    assert reason == "ok"
    encoder = NATIVE.encode_state if vector["kind"] == "state" else NATIVE.encode_command
    assert encoder(packet) == data
    assert encoder(_native_packet(vector["fields"])) == data
    assert NATIVE.crc32(data[:-4]) == crc32_iso_hdlc(data[:-4])
    python = decode(data)
    for name, value in vector["fields"].items():
        if name != "type":
            assert (
                getattr(packet, name)
                == (tuple(value) if isinstance(value, list) else value)
                == (
                    tuple(getattr(python, name))
                    if isinstance(value, list)
                    else getattr(python, name)
                )
            )


@pytest.mark.parametrize(
    "vector", VECTORS["invalid"], ids=lambda v: f"{v['why']}-{len(v['hex']) // 2}"
)
def test_native_codec_rejects_every_invalid_vector_with_its_reason(vector):
    reason, packet = _native_decode(bytes.fromhex(vector["hex"]))
    assert (reason, packet) == (vector["why"], None)


@settings(max_examples=2000, deadline=None)
@given(st.binary(min_size=0, max_size=64))
@pytest.mark.slow
def test_native_and_python_codecs_agree_on_any_bytes(data):
    """The Python codec is the oracle of the native one: same verdict, same fields."""
    for native_decode, python_decode in (
        (NATIVE.decode_state, decode_state),
        (NATIVE.decode_command, decode_command),
    ):
        reason, packet = native_decode(data)
        try:
            expected = python_decode(data)
        except ProtocolError as exc:
            assert (reason, packet) == (exc.reason, None)
            continue
        assert reason == "ok" and packet.seq == expected.seq


@settings(max_examples=500, deadline=None)
@given(st.integers(1, U32 - 1), st.integers(1, U32 - 1))
@pytest.mark.slow
def test_native_seq_arithmetic_matches_python(a, b):
    assert NATIVE.seq_next(a) == seq_next(a)
    assert NATIVE.seq_newer(a, b) == seq_newer(a, b)
    assert NATIVE.seq_packets_between(a, b) == seq_packets_between(a, b)


def test_the_project_spec_is_the_shared_spec():
    """docs/spec is the project's copy of shared/spec (the contract): when the lab's spec
    changes, the copy follows."""
    shared = SPEC.parents[2] / "shared" / "spec"
    if not shared.is_dir():
        pytest.skip(f"{shared} is not here (a clone without the shared folder)")
    names = sorted(p.name for p in shared.iterdir() if p.is_file())
    assert names and set(names) <= {p.name for p in SPEC.iterdir()}, names
    for name in names:
        assert (SPEC / name).read_bytes() == (shared / name).read_bytes(), (
            f"docs/spec/{name} differs from {shared / name}"
        )
