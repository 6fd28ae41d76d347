"""Unit tests of the driver's per-STATE logic, the NATIVE one (arash_driver/native/driver.cpp,
filters.cpp) through its binding ``arash_driver._native.DriverLogic`` (no sockets, no rclpy, no
clock: every time is passed in).

Three parts:

1. The scenarios of the former test_driver_core.py (settings, sequence tracking, clock mapping,
   velocity filter, measurement, safety path, commands, operating states), now run against the
   native logic. The oracles are independent: console.md's formula written out, the velocity
   filter's poles and transfer function from its state-space form, fabricated datagrams.
2. A seeded randomized differential test: the native logic against the Python oracle
   (test/driver_oracle.py's DriverCore, adapted below to the answering rule of issue 10) on the
   same random streams.
3. The rules that came with issue 10 (native/driver.hpp's header): every STATE answered when it
   arrives; the newest external effort re-sent while at most max_command_age samples old and
   within command_timeout; no lock-out of a late or pausing controller; the rated DAC cap;
   silence_disable; lock-step waiting for the external controller.

Answering rule, old and new. The old Python driver sent a COMMAND for a servo_jf the moment it
arrived, for the STATE it named, and sent nothing on its own while a controller was active. The
native logic answers every STATE when it arrives (at most one COMMAND per STATE received): with
the in-core controller's effort, else the newest valid external effort kept (its state_seq names
the STATE it was computed from, so an effort may be sent again for later STATEs), else zero
current while enabled, else a keepalive. An external effort therefore goes out with the NEXT
STATE's answer. Where the old test asserted the old rule, the assertion below is rewritten to
the new one and a comment says so.
"""

from __future__ import annotations

import dataclasses
import math
import random
import zlib
from collections import Counter

import numpy as np
import pytest

from arash_driver import _native
from arash_driver.calibration import DriveTrain
from arash_driver.protocol import (
    FLAG_ENABLE,
    FLAG_RESET_FAULT,
    STATUS_ENABLED,
    STATUS_ENCODER_FAULT,
    STATUS_ESTOP,
    STATUS_WATCHDOG,
    Command,
    State,
    decode_command,
    encode_state,
    seq_newer,
    seq_next,
    seq_packets_between,
)
from arash_driver.settings import (
    DriverCoreError,
    DriverSettings,
    core_config,
    default_parameters,
    driver_parameters_path,
    load_parameters_file,
    rated_dac_limit,
)
from arash_driver.velocity import VelocityFilter
from arash_dynamics.config import ConsoleConfig, MechanismConfig

import driver_oracle  # test/driver_oracle.py (test/ is on sys.path: conftest.py)

U32 = 1 << 32
MS = 1_000_000
BOARD = ("127.0.0.1", 7701)
FOREIGN = ("127.0.0.1", 7702)
ZERO = (0, 0, 0)

# console.md, written out (the independent oracle of the conversions): counts per motor rev,
# joint travel per motor rev, torque constant, full-scale current, per axis.
CPR = np.array([2000.0, 2000.0, 2048.0])
JOINT_PER_REV = np.array([2 * math.pi / 5, 2 * math.pi / 5, 0.00314159])
KT = np.array([0.0255, 0.0255, 0.0190])
FULL_SCALE = np.array([4.0, 4.0, 2.0])
RATED_EFFORT = np.array([0.5, 0.5, 5.0])


def console_md_dac(effort, torque_constant=KT) -> np.ndarray:
    """console.md: motor torque = tau / n (phi, psi), f_d * 0.00314159 / (2 pi) (d);
    current = motor torque / k_t; dac = round(32767 * current / full scale)."""
    effort = np.asarray(effort, dtype=float)
    torque = np.array([effort[0] / 5, effort[1] / 5, effort[2] * 0.00314159 / (2 * math.pi)])
    current = torque / np.asarray(torque_constant)
    return np.round(32767 * current / FULL_SCALE).astype(int)


def console_md_effort_per_code(torque_constant=KT) -> np.ndarray:
    """Joint effort of one DAC code, from console.md's formula inverted."""
    current = FULL_SCALE / 32767
    torque = current * np.asarray(torque_constant)
    return np.array([torque[0] * 5, torque[1] * 5, torque[2] * 2 * math.pi / 0.00314159])


CALIBRATION = (
    "counts_per_motor_rev",
    "joint_per_motor_rev",
    "torque_constant",
    "full_scale_current",
)


def driver_config(params: dict | None = None):
    """(settings, DriverConfig) as the driver node builds them: settings.core_config().

    A calibration in ``params`` (which the settings refuse: the calibration is console.yaml's)
    is put into the settings and the core's configuration directly: the rated cap's defence in
    depth is tested against a wrong calibration that reached the core anyway."""
    params = dict(params or {})
    wrong = {key: np.asarray(params.pop(key), dtype=float) for key in CALIBRATION if key in params}
    settings = DriverSettings.from_parameters(params)
    if wrong:
        settings = dataclasses.replace(
            settings, calibration=dataclasses.replace(settings.calibration, **wrong)
        )
    return settings, core_config(settings).driver


def kinds_of(outs) -> list:
    return [None if out is None else out["kind"] for out in outs]


# ------------------------------------------------------------------ settings
def test_defaults_come_from_console_and_mechanism_yaml():
    console, mechanism = ConsoleConfig.load(), MechanismConfig.load()
    settings, config = driver_config()
    np.testing.assert_array_equal(settings.effort_limit, console.effort_limit)
    np.testing.assert_array_equal(settings.velocity_limit, console.velocity_limit)
    np.testing.assert_array_equal(settings.joint_lower, mechanism.workspace_lower)
    np.testing.assert_array_equal(settings.joint_upper, mechanism.workspace_upper)
    np.testing.assert_array_equal(
        settings.calibration.counts_per_motor_rev, console.calibration.counts_per_motor_rev
    )
    assert settings.command_timeout_ticks == 10
    # driver.yaml is a ROS 2 params file and does not repeat console.yaml's numbers
    params = load_parameters_file(driver_parameters_path())
    assert "effort_limit" not in params and "counts_per_motor_rev" not in params
    assert params["board_port"] == 7701 and params["autostart"] is True
    assert set(params) < set(default_parameters())
    # ... and the native logic's configuration carries them (core_config)
    assert config.effort_limit == console.effort_limit.tolist()
    assert config.velocity_limit == console.velocity_limit.tolist()
    assert config.joint_lower == mechanism.workspace_lower.tolist()
    assert config.joint_upper == mechanism.workspace_upper.tolist()
    assert config.counts_per_motor_rev == CPR.tolist()
    assert (
        config.torque_constant == KT.tolist() and config.full_scale_current == FULL_SCALE.tolist()
    )
    assert (config.command_timeout, config.max_command_age, config.period) == (0.010, 3, 0.001)
    assert config.silence_disable == settings.silence_disable == 1.0
    # the rated cap: the largest code whose effort (console.md) is within the rated effort
    expected_cap = np.floor(RATED_EFFORT / console_md_effort_per_code() + 1e-9).astype(int)
    assert config.rated_dac_limit == tuple(expected_cap.tolist()) == rated_dac_limit(console)
    assert np.all(expected_cap * console_md_effort_per_code() <= RATED_EFFORT)
    assert np.all((expected_cap + 1) * console_md_effort_per_code() > RATED_EFFORT)


def test_encoder_scale_multiplies_counts_per_rev():
    settings, config = driver_config({"encoder_scale": 4})
    np.testing.assert_array_equal(settings.calibration.counts_per_motor_rev, [8000, 8000, 8192])
    assert config.counts_per_motor_rev == [8000.0, 8000.0, 8192.0]
    feed = Feed(encoder_scale=4)
    sample = feed.state(counts=(1000, 0, 0))
    assert sample["position"][0] == pytest.approx(1000 * 2 * math.pi / 5 / 8000, rel=1e-15)


def test_limits_may_be_lowered_never_raised():
    lowered = DriverSettings.from_parameters(
        {"effort_limit": [0.2, 0.2, 2.0], "joint_upper": [0.5, 0.5, 0.01]}
    )
    assert lowered.effort_limit.tolist() == [0.2, 0.2, 2.0]
    assert core_config(lowered).driver.effort_limit == [0.2, 0.2, 2.0]
    with pytest.raises(DriverCoreError, match="effort_limit"):
        DriverSettings.from_parameters({"effort_limit": [0.6, 0.5, 5.0]})
    with pytest.raises(DriverCoreError, match="velocity_limit"):
        DriverSettings.from_parameters({"velocity_limit": [10.0, 1.0, 0.1]})
    with pytest.raises(DriverCoreError, match="workspace"):
        DriverSettings.from_parameters({"joint_upper": [1.0, 1.0, 0.016]})


@pytest.mark.parametrize(
    "params, word",
    [
        ({"no_such_parameter": 1}, "unknown"),
        ({"effort_limit": [0.1, 0.1]}, "effort_limit"),
        ({"effort_limit": [0.1, float("nan"), 1.0]}, "effort_limit"),
        ({"board_port": 0}, "board_port"),
        ({"lockstep": "yes"}, "lockstep"),
        ({"encoder_scale": 0}, "encoder_scale"),
        ({"stamp_history": 2}, "stamp_history"),
        ({"measured_js_history": 0}, "measured_js_history"),
        ({"command_timeout": -1.0}, "command_timeout"),
        ({"silence_disable": 0.0}, "silence_disable"),
        (
            {"velocity_filter_frequency": [50.0, 600.0, 50.0]},
            "Nyquist",
        ),  # an unstable observer at 1 kHz
        ({"guard_margin": [1.0, 0.0, 0.0]}, "guard_margin"),
        # the calibration is console.yaml's (issue 11): an override is refused, naming the file
        ({"torque_constant": [0.0255, 0.0255, 0.00125]}, "torque_constant.*console.yaml"),
        ({"counts_per_motor_rev": [2000, 2000, 4096]}, "counts_per_motor_rev"),
        ({"dac_full_scale_code": 16000}, "dac_full_scale_code"),
        # issue 26 item 7: values that blind a guard are refused, naming the key
        ({"period": 0.004}, "parameter period"),  # the speed guard saw a quarter of the speed
        ({"velocity_filter_frequency": [0.01, 0.01, 0.01]}, "velocity_filter_frequency"),
        ({"velocity_filter_damping": 50.0}, "velocity_filter_damping"),
        ({"command_timeout": 1e9}, "parameter command_timeout"),
        ({"max_command_age": 1000}, "parameter max_command_age"),
        ({"silence_disable": 1e9}, "parameter silence_disable"),
        ({"link_timeout": 1e9}, "parameter link_timeout"),
        ({"lockstep_link_timeout": 1e9}, "parameter lockstep_link_timeout"),
        ({"enable_timeout": 1e9}, "parameter enable_timeout"),
        ({"keepalive_period": 1e9}, "parameter keepalive_period"),
        ({"lockstep_wait": 1e9}, "parameter lockstep_wait"),
        ({"clock_window": 1e9}, "parameter clock_window"),
        ({"diagnostics_period": 1e9}, "parameter diagnostics_period"),
        ({"log_throttle": 1e9}, "parameter log_throttle"),
        ({"stamp_history": 1 << 20}, "parameter stamp_history"),  # 2.08 ms per lookup
        ({"measured_js_history": 1 << 20}, "parameter measured_js_history"),
        ({"encoder_scale": 1 << 16}, "parameter encoder_scale"),
        ({"local_host": "0.0.0.0"}, "parameter local_host.*unspecified"),
        ({"board_host": "0.0.0.0"}, "parameter board_host.*unspecified"),
        ({"board_host": "255.255.255.255"}, "parameter board_host.*broadcast"),
        ({"board_host": "239.1.2.3"}, "parameter board_host.*multicast"),
        ({"local_host": "224.0.0.1"}, "parameter local_host.*multicast"),
        # the emulator's pairing is on loopback only: on a real board (TEST-NET-1 here) it is refused
        ({"encoder_scale": 4, "board_host": "192.0.2.1"}, "parameter encoder_scale.*loopback"),
    ],
)
def test_bad_parameters_are_named(params, word):
    with pytest.raises(DriverCoreError, match=word):
        _native.DriverLogic(core_config(DriverSettings.from_parameters(params)).driver)


@pytest.mark.slow
def test_the_guards_bounds_hold_at_their_edges():
    """Every bound of settings.UPPER_BOUNDS and the velocity observer's lag: the bound itself
    passes, just past it is refused (so the table is what is enforced), and the defaults pass."""
    from arash_driver.settings import UPPER_BOUNDS, WATCHDOG_TIME, velocity_filter_lag

    assert WATCHDOG_TIME == 0.020  # protocol.md rule 4: 20 ticks of 1 ms
    defaults = DriverSettings.from_parameters()
    for key, (bound, _why) in UPPER_BOUNDS.items():
        assert getattr(defaults, key) <= bound, key
        integer = isinstance(getattr(defaults, key), int)
        DriverSettings.from_parameters({key: int(bound) if integer else float(bound)})
        past = int(bound) + 1 if integer else float(bound) * (1 + 1e-6)
        with pytest.raises(DriverCoreError, match=f"parameter {key} "):
            DriverSettings.from_parameters({key: past})
    # the lag 2 zeta / omega_n of the tracking observer: 4.5 ms at 50 Hz, 0.707
    assert velocity_filter_lag([50.0], 0.7071067811865476)[0] == pytest.approx(
        2 * 0.7071067811865476 / (2 * math.pi * 50.0)
    )
    edge = 2 * 0.7071067811865476 / (2 * math.pi * WATCHDOG_TIME)  # Hz: lag = watchdog time
    DriverSettings.from_parameters({"velocity_filter_frequency": [edge * 1.001] * 3})
    with pytest.raises(DriverCoreError, match="velocity_filter_frequency"):
        DriverSettings.from_parameters({"velocity_filter_frequency": [50.0, edge * 0.999, 50.0]})


def test_the_emulators_encoder_scale_pairing_is_kept_on_loopback():
    settings = DriverSettings.from_parameters({"encoder_scale": 4, "board_host": "localhost"})
    assert core_config(settings).driver.counts_per_motor_rev == [8000.0, 8000.0, 8192.0]


def _local_broadcast_addresses() -> list[str]:
    """The directed broadcast addresses of this host's interfaces (``ip -4 -o addr``)."""
    import shutil
    import subprocess

    if shutil.which("ip") is None:
        return []
    out = subprocess.run(["ip", "-4", "-o", "addr"], capture_output=True, text=True).stdout
    return [line.split(" brd ")[1].split()[0] for line in out.splitlines() if " brd " in line]


def test_a_directed_broadcast_board_host_is_refused():
    """The kernel knows a subnet's broadcast address (connect() without SO_BROADCAST: EACCES)."""
    addresses = _local_broadcast_addresses()
    if not addresses:
        pytest.skip("no interface with a broadcast address on this machine")
    with pytest.raises(DriverCoreError, match="board_host.*broadcast address of a local network"):
        core_config(DriverSettings.from_parameters({"board_host": addresses[0]}))


def test_operating_state_names_match_ros_common():
    from arash_dynamics import ros_common

    feed = Feed()
    assert feed.logic.operating_state == ros_common.STATE_DISABLED
    feed.enable()
    assert feed.logic.operating_state == ros_common.STATE_ENABLED
    feed.state(status=STATUS_ESTOP)
    assert feed.logic.operating_state == ros_common.STATE_FAULT


FOREIGN_SOURCE = "10.0.0.9:5000"  # a foreign datagram's source, as the loop names it


# ------------------------------------------------------------------ the logic, fed datagrams
class Feed:
    """Drives a native DriverLogic with fabricated datagrams and an explicit clock, as the
    real-time loop (core.cpp) does: each STATE is answered when it arrives (:meth:`step`), and
    the next STATE names the last COMMAND sent in its cmd_seq (the board applied it)."""

    def __init__(self, **params):
        self.settings, self.config = driver_config(params)
        self.logic = _native.DriverLogic(self.config)
        self.drive = DriveTrain(self.settings.calibration)
        self.seq = 0
        self.mono = 10**12
        self.wall = 1_700_000_000 * 10**9
        self.counts = ZERO
        self.status = 0
        self.last_cmd_seq = 0
        self.tick_offset_us = 0  # an emulator stall: tick_us jumps by the real time, seq does not
        self.latest = None
        self.logic.set_active(True, self.mono)

    def datagram(self, data: bytes, *, from_board: bool = True, receive_ns: int | None = None):
        sample = self.logic.on_datagram(
            data,
            from_board,
            self.wall + 50_000 if receive_ns is None else receive_ns,
            self.mono,
            "" if from_board else FOREIGN_SOURCE,
        )
        if sample is not None:
            self.latest = sample
        return sample

    def packet(
        self,
        *,
        seq=None,
        counts=None,
        status=None,
        cmd_seq=None,
        buttons=0,
        rx_errors=0,
        tick_us=None,
    ) -> bytes:
        self.seq = self.seq + 1 if seq is None else seq
        if counts is not None:
            self.counts = counts
        if status is not None:
            self.status = status
        tick = 1000 * self.seq + self.tick_offset_us if tick_us is None else tick_us
        return encode_state(
            State(
                self.seq,
                tick,
                self.counts,
                self.last_cmd_seq if cmd_seq is None else cmd_seq,
                self.status,
                buttons,
                rx_errors,
            )
        )

    def state(self, *, advance=True, from_board=True, receive_ns=None, **fields):
        if advance:
            self.mono += MS
            self.wall += MS
        return self.datagram(self.packet(**fields), from_board=from_board, receive_ns=receive_ns)

    def answer(self, sample=None, in_core=None, lockstep_timeout=False):
        sample = sample or self.latest
        out = self.logic.answer(
            sample["seq"], None if in_core is None else tuple(in_core), lockstep_timeout, self.mono
        )
        if out is not None:
            self.last_cmd_seq = out["seq"]
        return out

    def step(self, in_core=None, **fields):
        """One STATE and the COMMAND answering it (None when nothing is sent)."""
        sample = self.state(**fields)
        assert sample is not None
        return sample, self.answer(sample, in_core)

    def offer(self, effort, sample=None, error=""):
        """An external controller's servo_jf for ``sample`` (default: the newest)."""
        sample = sample or self.latest
        self.logic.offer_effort(
            sample["stamp_ns"], tuple(float(e) for e in effort), error, self.mono
        )

    def enable(self):
        if not self.logic.link_up(self.mono):
            self.step()
        ok, message = self.logic.request_enable(self.mono)
        assert ok, message
        # the board answers the first ENABLE COMMAND with its amplifiers on
        _sample, out = self.step()
        assert out["flags"] == FLAG_ENABLE | FLAG_RESET_FAULT
        self.status |= STATUS_ENABLED
        sample, _out = self.step()
        return sample

    def stats(self):
        return self.logic.stats()

    def texts(self):
        return [text for _level, _key, text in self.logic.drain_logs()]


# ------------------------------------------------------------------ sequence tracking
def classify(feed: Feed, seqs) -> list[str]:
    """How the logic took each seq: new (a measurement) or the counter it went to."""
    kinds = []
    for seq in seqs:
        before = feed.stats()
        sample = feed.state(seq=seq)
        after = feed.stats()
        if sample is not None:
            kinds.append("resync" if after["resyncs"] > before["resyncs"] else "new")
        elif after["duplicated"] > before["duplicated"]:
            kinds.append("duplicate")
        elif after["reordered"] > before["reordered"]:
            kinds.append("reordered")
        else:
            kinds.append("other")
    return kinds


def test_sequence_new_lost_duplicate_reordered():
    feed = Feed()
    assert classify(feed, [10, 11, 14]) == ["new"] * 3
    assert feed.stats()["lost"] == 2  # 12 and 13 skipped
    assert classify(feed, [14, 12, 11, 15]) == ["duplicate", "reordered", "duplicate", "new"]
    stats = feed.stats()
    assert stats["lost"] == 1  # 12 came late: no longer lost
    assert (stats["duplicated"], stats["reordered"], stats["states"]) == (2, 1, 4)
    assert feed.latest["seq"] == 15


def test_sequence_wrap_is_not_a_loss():
    feed = Feed()
    assert classify(feed, [U32 - 2, U32 - 1, 1]) == ["new"] * 3  # 0 is never sent
    assert feed.stats()["lost"] == 0
    assert classify(feed, [3]) == ["new"] and feed.stats()["lost"] == 1  # 2 lost
    feed2 = Feed()
    classify(feed2, [U32 - 2])
    assert (
        classify(feed2, [2]) == ["new"] and feed2.stats()["lost"] == 2
    )  # 2^32-1 and 1 lost across the wrap
    assert classify(feed2, [U32 - 1]) == ["reordered"] and feed2.stats()["lost"] == 1
    # seq 0 (never sent) is counted invalid, never a measurement (the oracle raised)
    assert feed2.state(seq=0) is None
    assert feed2.stats()["invalid"] == {"seq0": 1}


def test_sequence_resync_after_board_reboot():
    """Native window 1024, resync after 8 consecutive seqs older than it (the old test
    configured 16 and 3; the native tracker's are fixed)."""
    feed = Feed()
    for seq in range(5000, 5100):
        feed.state(seq=seq, counts=(seq, 0, 0))
    before = feed.latest
    # a rebooted board: seq and tick_us start again
    kinds = classify(feed, range(1, 11))
    assert kinds == ["reordered"] * 7 + ["resync", "new", "new"]
    stats = feed.stats()
    assert stats["resyncs"] == 1 and stats["reordered"] == 7 and stats["lost"] == 0
    assert feed.latest["seq"] == 10
    # the velocity filter restarted at rest on the resync sample (counts jumped by -5091)
    assert feed.latest["velocity"][0] == pytest.approx(0.0, abs=1e-12)
    # the clock mapping restarted: stamps follow the new ticks (1 ms each), and tick_time_ns
    # never goes back
    assert feed.latest["tick_time_ns"] > before["tick_time_ns"]


def test_sequence_window_boundary():
    """A late seq up to 1024 (the native window) behind the newest is reordered and taken off
    lost; one further behind is out of the window (it stays lost; 8 in a row would resync).
    Ahead likewise: up to 1024 ahead is new (1023 lost at most), further is a jump, dropped and
    counted in seq_jumps, not in lost (test_state_extremes.py; docs/driver.md). (The old test
    reached 2000 in one step of 1998 lost: that is a jump now, so it gets there in two.)"""
    feed = Feed()
    assert classify(feed, [1, 1000, 2000]) == ["new"] * 3 and feed.stats()["lost"] == 1997
    assert classify(feed, [2000 - 1024]) == ["reordered"] and feed.stats()["lost"] == 1996
    assert classify(feed, [2000 - 1025]) == ["reordered"] and feed.stats()["lost"] == 1996
    assert classify(feed, [2000 - 1024]) == ["duplicate"]
    assert classify(feed, [2000 + 1025]) == ["other"] and feed.stats()["seq_jumps"] == 1
    assert classify(feed, [2000 + 1024]) == ["new"] and feed.stats()["lost"] == 1996 + 1023


def test_duplicate_after_many_late_seqs_is_a_duplicate():
    """Regression (native/filters.cpp): "seen" meant "among the last 1024 seqs remembered", and
    late arrivals are remembered too; after 500 late ones, seqs still inside the window had been
    pushed out, so a duplicate of one counted as a late one taken off lost: lost went below
    zero and the unsigned counter wrapped to 2^64 - 1. (The oracle's tracker has the same flaw:
    it gives -1.)"""
    feed = Feed()
    order = (
        list(range(1, 101))
        + list(range(601, 1101))
        + list(range(101, 601))
        + list(range(1101, 1601))
    )
    assert classify(feed, order).count("new") == 1100
    assert feed.stats()["lost"] == 0 and feed.stats()["reordered"] == 500
    assert classify(feed, [800, 1200, 700]) == ["duplicate"] * 3
    assert feed.stats()["lost"] == 0 and feed.stats()["duplicated"] == 3


def test_sequence_window_is_exact_across_the_wrap():
    """Every seq of the window, across 2^32-1 -> 1, has its own memory: all received ones are
    duplicates, the skipped ones late, the one just out of the window out of it."""
    feed = Feed()
    start = U32 - 600
    seqs = [start]
    while len(seqs) < 1101:
        seqs.append(seq_next(seqs[-1]))  # start .. 2^32-1, 1 .. 501
    assert seqs[599] == U32 - 1 and seqs[600] == 1
    received = [s for i, s in enumerate(seqs) if i % 7 != 3]  # some lost
    assert classify(feed, received).count("new") == len(received)
    lost = len(seqs) - len(received)
    assert feed.stats()["lost"] == lost
    newest = seqs[-1]
    window = seqs[-1025:]  # newest and the 1024 before it
    kinds = classify(feed, window)
    expected = [
        "duplicate" if i % 7 != 3 else "reordered" for i in range(len(seqs) - 1025, len(seqs))
    ]
    assert kinds == expected
    assert feed.stats()["lost"] == lost - expected.count("reordered")
    assert feed.latest["seq"] == newest
    assert classify(feed, [seqs[-1026]]) == ["reordered"]  # out of the window
    assert feed.stats()["lost"] == lost - expected.count("reordered")  # not taken off lost


def test_late_seq_older_than_the_stream_start_is_not_taken_off_lost():
    feed = Feed()
    assert classify(feed, [100, 99]) == ["new", "reordered"]
    assert feed.stats()["lost"] == 0  # an unsigned counter: it must not go below zero


# ------------------------------------------------------------------ clock mapping
def test_clock_mapping_ignores_jitter_and_follows_drift():
    rng = np.random.default_rng(3)
    feed = Feed()
    base = 1_700_000_000 * 10**9
    drift = 100e-6  # board clock 100 ppm slow
    errors, stamps = [], []
    for k in range(1, 10_000):
        tick_us = 1000 * k
        true_ns = base + int(tick_us * 1000 * (1 + drift))  # when the encoders were latched
        jitter = int(rng.exponential(200e3)) + (int(rng.uniform(1, 3) * MS) if k % 97 == 0 else 0)
        sample = feed.state(
            seq=k, receive_ns=true_ns + 30_000 + jitter
        )  # 30 us fixed transport delay
        stamps.append(sample["stamp_ns"])
        if k > 1000:
            errors.append(sample["stamp_ns"] - true_ns)
    errors = np.array(errors)
    assert np.all(np.diff(stamps) > 0)
    # error = the fixed delay + the window's smallest jitter - the drift over (up to) one window;
    # a fixed offset would be 1 ms off after these 10 s of 100 ppm drift
    assert errors.min() >= 30_000 - drift * 1e9 - 1_000
    assert errors.max() < 30_000 + 20_000, errors.max()
    assert errors.std() < 40_000  # the jitter itself is ~200 us rms, with 1-3 ms outliers


def test_clock_mapping_fixed_in_lockstep_and_restart():
    feed = Feed(lockstep=True)
    first = feed.state(seq=1, receive_ns=5 * MS + 1000 * 1000)["stamp_ns"]
    # wall time runs 3x slower than the board's: stamps still step by exactly one tick
    for k in range(2, 50):
        assert (
            feed.state(seq=k, receive_ns=5 * MS + 3 * k * MS)["stamp_ns"] == first + (k - 1) * MS
        )
    # window mode: a tick that goes back (seq going on: a restarted board clock) restarts the
    # mapping from that sample: its stamp is its receive time, not the old offset's
    restarted = Feed()
    a = restarted.state(seq=1, tick_us=10_000, receive_ns=50 * MS)
    assert a["stamp_ns"] == 50 * MS
    b = restarted.state(seq=2, tick_us=11_000, receive_ns=70 * MS)  # 19 ms late: the offset stays
    assert b["stamp_ns"] == 51 * MS
    c = restarted.state(seq=3, tick_us=1_000, receive_ns=80 * MS)  # tick went back
    assert c["stamp_ns"] == 80 * MS
    d = restarted.state(seq=4, tick_us=2_000, receive_ns=95 * MS)
    assert d["stamp_ns"] == 81 * MS  # the new offset (80 ms - 1 ms)


def test_clock_stamps_strictly_increase_when_a_new_minimum_arrives():
    feed = Feed()
    a = feed.state(seq=1, receive_ns=1000 * 1000 + 5 * MS)  # first sample 5 ms late
    b = feed.state(seq=2, receive_ns=2000 * 1000 + 0)  # on time: the offset drops by 5 ms
    assert b["stamp_ns"] > a["stamp_ns"]
    assert b["stamp_ns"] == a["stamp_ns"] + 1


# ------------------------------------------------------------------ velocity filter
def independent_gains(freq: float, zeta: float, dt: float) -> tuple[float, float]:
    """alpha, beta from the discretised continuous poles (numpy's roots, not the filter's code):
    alpha = 1 - p1 p2, beta = (1 - p1)(1 - p2)."""
    w = 2 * math.pi * freq
    p = np.exp(np.roots([1, 2 * zeta * w, w * w]).astype(complex) * dt)
    return float(np.real(1 - p[0] * p[1])), float(np.real((1 - p[0]) * (1 - p[1])))


def filter_matrices(alpha: float, beta: float, dt: float):
    """Independent state-space form of the observer: s_k = A s_{k-1} + K y_k, s = [x, v]."""
    predict = np.array([[1.0, dt], [0.0, 1.0]])
    gain = np.array([alpha, beta / dt])
    update = np.eye(2) - np.outer(gain, [1.0, 0.0])
    return update @ predict, gain


def native_filter(freq, zeta) -> _native.VelocityFilter:
    return _native.VelocityFilter((freq, freq, freq), zeta, 0.001)


@pytest.mark.parametrize("freq, zeta", [(50.0, 1 / math.sqrt(2)), (30.0, 1.0), (80.0, 1.3)])
def test_velocity_filter_poles_are_the_discretised_continuous_ones(freq, zeta):
    filt = native_filter(freq, zeta)
    for axis in range(3):
        alpha, beta = filt.gains(axis, 0.001)
        a, _ = filter_matrices(alpha, beta, 0.001)
        w = 2 * math.pi * freq
        expected = np.sort_complex(np.exp(np.roots([1, 2 * zeta * w, w * w]) * 0.001))
        np.testing.assert_allclose(
            np.sort_complex(np.linalg.eigvals(a).astype(complex)), expected, atol=1e-9
        )
        np.testing.assert_allclose((alpha, beta), independent_gains(freq, zeta, 0.001), rtol=1e-12)
    # and per axis: the three axes have their own frequency
    filt = _native.VelocityFilter((20.0, 50.0, 80.0), zeta, 0.001)
    for axis, f in enumerate((20.0, 50.0, 80.0)):
        np.testing.assert_allclose(
            filt.gains(axis, 0.001), independent_gains(f, zeta, 0.001), rtol=1e-12
        )


def test_velocity_filter_frequency_response_matches_transfer_function():
    """The native filter's steady-state sine response against H(z) of the independent
    state-space form (gains from the poles, not from the filter)."""
    dt = 0.001
    alpha, beta = independent_gains(50.0, 1 / math.sqrt(2), dt)
    a, gain = filter_matrices(alpha, beta, dt)
    filt = VelocityFilter(frequency=50.0, damping=1 / math.sqrt(2))
    for f in (2.0, 20.0, 50.0):
        z = np.exp(1j * 2 * math.pi * f * dt)
        h = (np.linalg.solve(np.eye(2) - a / z, gain))[1]  # V/Y at frequency f
        expected_amplitude = abs(h) / (2 * math.pi * f)  # per unit of true velocity
        filt.reset()
        t = np.arange(0, 2.0, dt)
        y = np.sin(2 * math.pi * f * t)
        v = np.array([filt.update([yy, 0.0, -yy], dt) for yy in y])
        tail = slice(len(t) // 2, None)
        amplitude = np.sqrt(2) * np.std(v[tail, 0]) / (2 * math.pi * f)
        assert amplitude == pytest.approx(expected_amplitude, rel=0.01)
        np.testing.assert_allclose(v[:, 2], -v[:, 0], atol=1e-12)  # axes independent and linear
        assert np.all(v[:, 1] == 0.0)
    # a 2nd-order low-pass of the velocity: -3 dB at f_n for zeta = 1/sqrt(2)
    z = np.exp(1j * 2 * math.pi * 50.0 * dt)
    h = np.linalg.solve(np.eye(2) - a / z, gain)[1] / (1j * 2 * math.pi * 50.0)
    assert abs(h) == pytest.approx(1 / math.sqrt(2), rel=0.05)


def test_velocity_filter_ramp_with_quantisation_and_lag():
    dt = 0.001
    filt = VelocityFilter(frequency=50.0, damping=1 / math.sqrt(2))
    alpha, beta = independent_gains(50.0, 1 / math.sqrt(2), dt)
    count = 2 * math.pi / 10000  # phi: 0.628 mrad per count
    speed = 0.7345  # rad/s, not a rational number of counts per tick
    t = np.arange(0, 4.0, dt)
    counts = np.floor(speed * t / count)
    v = np.array([filt.update([c * count, 0, 0], dt)[0] for c in counts])
    tail = v[1000:]
    assert abs(tail.mean() - speed) < 2e-3  # no bias on a constant velocity
    # the alpha-beta filter's classic noise result: sigma_v / sigma = sqrt(2 beta^2 /
    # (alpha (4 - 2 alpha - beta))) / dt, floor quantisation sigma = count / sqrt(12)
    noise_gain = math.sqrt(2 * beta * beta / (alpha * (4 - 2 * alpha - beta))) / dt
    predicted_noise = count / math.sqrt(12) * noise_gain
    assert 0.3 * predicted_noise < tail.std() < 1.5 * predicted_noise
    naive = np.diff(counts * count) / dt
    assert tail.std() < naive[1000:].std() / 10  # far quieter than a one-tick difference
    # constant acceleration: the estimate is the true velocity delayed by the lag,
    # dt (alpha / beta - 1/2) for the discrete filter in steady state
    filt.reset()
    accel = 3.0
    v = np.array(
        [filt.update([c * count, 0, 0], dt)[0] for c in np.floor(0.5 * accel * t**2 / count)]
    )
    lag = dt * (alpha / beta - 0.5)
    assert 0.003 < lag < 0.0045
    error = accel * t[1000:] - v[1000:]
    assert error.mean() == pytest.approx(accel * lag, rel=0.05)


def test_velocity_filter_gap_and_bad_input():
    filt = VelocityFilter(frequency=[50.0, 50.0, 50.0])
    filt.update([0.0, 0.0, 0.0], 0.001)
    for k in range(1, 300):
        filt.update([0.001 * k, 0.0, -0.0005 * k], 0.001)
    v = filt.update([0.001 * 310, 0.0, -0.0005 * 310], 0.011)  # 10 samples lost
    np.testing.assert_allclose(v, [1.0, 0.0, -0.5], atol=0.02)
    alpha, beta = native_filter(50.0, 1.0).gains(0, 10.0)  # a long gap: the mean velocity
    np.testing.assert_allclose([alpha, beta], [1.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(
        native_filter(50.0, 1.0).gains(0, 0.011), independent_gains(50.0, 1.0, 0.011), rtol=1e-12
    )
    with pytest.raises(DriverCoreError):
        filt.update([0.0, 0.0], 0.001)
    with pytest.raises(DriverCoreError):
        filt.update([0.0, float("nan"), 0.0], 0.001)
    with pytest.raises(DriverCoreError):
        filt.update([0.0, 0.0, 0.0], 0.0)
    with pytest.raises(DriverCoreError):
        VelocityFilter(frequency=0.0)
    with pytest.raises(DriverCoreError, match="Nyquist"):
        VelocityFilter(frequency=600.0)


def test_driver_velocity_is_the_observer_of_its_positions_stepped_by_seq():
    """The logic's velocity is the alpha-beta observer run on its own positions with
    dt = ticks (seq) x period, here written out with the independent gains."""
    rng = np.random.default_rng(11)
    feed = Feed()
    freq, zeta = feed.settings.velocity_filter_frequency[0], feed.settings.velocity_filter_damping
    counts = np.zeros(3, dtype=int)
    seq = 0
    x = v = None
    for _ in range(400):
        step = 1 + int(rng.random() < 0.1) * int(rng.integers(1, 5))  # some STATEs lost
        seq += step
        counts = counts + rng.integers(-3, 4, size=3)
        sample = feed.state(seq=seq, counts=tuple(int(c) for c in counts))
        y = np.array(sample["position"])
        if x is None:
            x, v = y, np.zeros(3)
        else:
            dt = step * 0.001
            alpha, beta = independent_gains(freq, zeta, dt)
            predicted = x + v * dt
            error = y - predicted
            x, v = predicted + alpha * error, v + beta / dt * error
        np.testing.assert_allclose(sample["velocity"], v, rtol=1e-9, atol=1e-12)


# ------------------------------------------------------------------ measurement
def test_measurement_from_counts_and_foreign_invalid_duplicate_late():
    feed = Feed()
    sample = feed.state(counts=(1389, -2500, 40961))
    np.testing.assert_allclose(
        sample["position"], np.array([1389, -2500, 40961]) * JOINT_PER_REV / CPR, rtol=1e-15
    )
    assert sample["position"][0] == pytest.approx(1389 * 2 * math.pi / (2000 * 5))
    assert sample["position"][2] == pytest.approx(40961 * 0.00314159 / 2048)
    assert feed.state(from_board=False) is None  # foreign
    assert feed.datagram(b"\x41\x52\x01") is None  # short
    good = encode_state(State(feed.seq + 1, 1000 * (feed.seq + 1), ZERO))
    assert feed.datagram(good[:-1] + bytes([good[-1] ^ 1])) is None  # crc
    assert feed.state(seq=2) is not None
    assert feed.state(seq=2) is None  # duplicate
    assert feed.state(seq=5) is not None  # 3, 4 lost
    assert feed.state(seq=4) is None  # late
    assert feed.state(seq=6, rx_errors=3) is not None
    stats = feed.stats()
    assert (
        stats["foreign"],
        stats["duplicated"],
        stats["reordered"],
        stats["lost"],
        stats["states"],
    ) == (1, 1, 1, 1, 4)
    assert stats["invalid"] == {"short": 1, "crc": 1}
    assert stats["board_rx_errors"] == 3
    assert stats["datagrams"] == 9


@pytest.mark.parametrize(
    "reason, mutate",
    [
        ("short", lambda b: b[:7]),
        ("magic", lambda b: b"\x42" + b[1:]),
        ("version", lambda b: b[:2] + b"\x02" + b[3:]),
        ("type", lambda b: b[:3] + b"\x02" + b[4:]),  # a COMMAND type: not one a driver receives
        ("length", lambda b: b + b"\x00"),
        ("crc", lambda b: b[:20] + bytes([b[20] ^ 0x10]) + b[21:]),
    ],
)
def test_invalid_datagrams_are_counted_by_reason_never_measured(reason, mutate):
    feed = Feed()
    feed.state()
    before = feed.latest
    assert feed.datagram(mutate(feed.packet())) is None
    assert feed.stats()["invalid"] == {reason: 1}
    assert feed.latest is before and feed.stats()["states"] == 1


def test_datagrams_while_inactive_are_not_measured():
    feed = Feed()
    feed.state()
    feed.logic.set_active(False, feed.mono)
    assert feed.state() is None
    feed.offer((0.1, 0, 0))
    dropped = feed.stats()["commands_dropped"]
    assert dropped == {"datagram_while_inactive": 1, "servo_while_inactive": 1}


def test_emulator_stall_pauses_tick_time_and_velocity_but_not_the_stamp():
    """console.md: a stalled emulator pauses its world while tick_us jumps by the real time; the
    velocity filter and tick_time_ns count ticks (seq), so neither sees the axes stop."""
    feed = Feed()
    step = np.array([3, -2, 5])  # counts per tick: a moving console
    for k in range(200):
        sample = feed.state(counts=tuple(int(x) for x in step * k))
    before = sample
    expected = step * JOINT_PER_REV / CPR / 1e-3
    np.testing.assert_allclose(before["velocity"], expected, rtol=1e-6)
    stall_ms = 85
    feed.tick_offset_us += stall_ms * 1000
    feed.mono += stall_ms * MS
    feed.wall += stall_ms * MS
    after = feed.state(
        counts=tuple(int(x) for x in step * 200)
    )  # one tick of motion after the pause
    assert (after["stamp_ns"] - before["stamp_ns"]) == pytest.approx(
        (stall_ms + 1) * MS, abs=0.1 * MS
    )
    assert after["tick_time_ns"] - before["tick_time_ns"] == MS
    np.testing.assert_allclose(after["velocity"], expected, rtol=1e-6)
    feed.mono += 2 * MS
    feed.wall += 2 * MS
    lost = feed.state(seq=feed.seq + 3, counts=tuple(int(x) for x in step * 203))  # 2 STATEs lost
    assert lost["tick_time_ns"] - after["tick_time_ns"] == 3 * MS
    assert lost["stamp_ns"] - after["stamp_ns"] == 3 * MS
    np.testing.assert_allclose(lost["velocity"], expected, rtol=1e-6)


# ------------------------------------------------------------------ effort -> COMMAND
def test_effort_to_dac_follows_console_md():
    feed = Feed()
    computed_from = feed.enable()
    effort = np.array([0.2, -0.35, 1.7])
    feed.offer(effort, computed_from)
    # New rule: the servo_jf sends nothing by itself; the next STATE's answer carries it, with
    # state_seq naming the STATE the effort was computed from.
    _sample, out = feed.step()
    assert out["kind"] == "control" and out["flags"] == FLAG_ENABLE
    assert out["state_seq"] == computed_from["seq"]
    expected = console_md_dac(effort)
    assert list(out["dac"]) == expected.tolist()
    assert decode_command(out["data"]) == Command(
        out["seq"], out["state_seq"], tuple(expected.tolist()), FLAG_ENABLE
    )
    np.testing.assert_allclose(out["effort"], expected * console_md_effort_per_code(), rtol=1e-12)
    # the effort in force reported with the next STATE is that set-point, DAC-quantised
    sample = feed.state()
    np.testing.assert_allclose(
        sample["effort"], expected * console_md_effort_per_code(), rtol=1e-12
    )
    np.testing.assert_allclose(sample["effort"], effort, atol=2e-4)
    assert feed.logic.effort_to_dac(2, 1.7) == expected[2]
    # the in-core controller's effort goes out with the answer to its own STATE
    sample = feed.state()
    out = feed.answer(sample, in_core=effort)
    assert (
        out["kind"] == "control"
        and out["state_seq"] == sample["seq"]
        and list(out["dac"]) == expected.tolist()
    )


def test_effort_in_force_is_zero_when_the_board_is_off_or_the_command_unknown():
    feed = Feed()
    feed.enable()
    feed.step(in_core=(0.2, 0, 0))
    assert feed.state()["effort"][0] > 0.19
    assert feed.state(status=0)["effort"] == [0.0, 0.0, 0.0]  # amplifiers off: zero
    feed = Feed()
    feed.enable()
    feed.step(in_core=(0.2, 0, 0))
    sample = feed.state(cmd_seq=feed.last_cmd_seq + 100)  # not one of ours
    assert sample["effort"] == [0.0, 0.0, 0.0] and sample["freshness"] == -1
    assert any("not one of this driver's" in text for text in feed.texts())


def test_effort_clamp_and_joint_limit_guard():
    feed = Feed(guard_margin=[0.02, 0.02, 0.001])
    feed.enable()
    _sample, out = feed.step(in_core=[1.0, -0.7, 6.0])
    np.testing.assert_allclose(out["effort"], [0.5, -0.5, 5.0], atol=3e-3)
    assert np.all(np.abs(out["effort"]) <= [0.5, 0.5, 5.0])  # DAC rounding never exceeds a limit
    assert feed.stats()["effort_clamped"] == [1, 1, 1]
    # an external effort is clamped each time it is sent (re-sent for later STATEs: counted
    # per COMMAND, a change from the old one-COMMAND-per-servo_jf rule)
    feed.offer([0.7, 0.0, 0.0])
    outs = [feed.step()[1] for _ in range(3)]
    assert kinds_of(outs) == ["control"] * 3 and all(o["effort"][0] <= 0.5 for o in outs)
    assert feed.stats()["effort_clamped"] == [4, 1, 1]
    # near the upper limit of phi and the lower limit of d: pushing out is zeroed, pulling in is not
    feed = Feed(guard_margin=[0.02, 0.02, 0.001])
    jpc = JOINT_PER_REV / CPR
    near = (int((math.radians(45) - 0.01) / jpc[0]), 0, int((-0.027 + 0.0005) / jpc[2]))
    feed.state(counts=near)
    feed.enable()
    half_code = console_md_effort_per_code() / 2 + 1e-12
    _sample, out = feed.step(in_core=[0.3, 0.3, -2.0])
    assert np.all(np.abs(np.array(out["effort"]) - [0.0, 0.3, 0.0]) <= half_code)
    _sample, out = feed.step(in_core=[-0.3, 0.3, 2.0])
    assert np.all(np.abs(np.array(out["effort"]) - [-0.3, 0.3, 2.0]) <= half_code)
    assert feed.stats()["joint_guard"] == [1, 0, 1]
    assert any("joint-limit guard" in text for text in feed.texts())
    # the guard uses the newest position, also for a kept external effort (re-checked each
    # time it is sent): once phi is back out of the margin, the same kind of effort passes
    feed.offer([0.3, 0.0, 0.0])
    _sample, out = feed.step()
    assert abs(out["effort"][0]) <= half_code[0]
    for k in range(1, 9):  # 3 counts per tick back inside (below the speed guard)
        feed.offer([0.3, 0.0, 0.0])
        _sample, out = feed.step(counts=(near[0] - 3 * k, near[1], near[2]))
    assert feed.logic.operating_state == "ENABLED"
    assert out["effort"][0] == pytest.approx(0.3, abs=half_code[0])


def test_speed_guard_faults_while_enabled():
    feed = Feed()
    feed.enable()
    step = 8  # counts per tick on phi: 5.0 rad/s > 3.49
    for k in range(1, 40):
        feed.step(counts=(step * k, 0, 0))
        if feed.logic.operating_state == "FAULT":
            break
    assert feed.logic.operating_state == "FAULT"
    assert "speed guard" in feed.logic.fault_reason and "qd_phi" in feed.logic.fault_reason
    assert feed.stats()["speed_guard_trips"] == 1 and feed.stats()["faults"] == {"speed": 1}
    _sample, out = feed.step()
    assert out is None or (out["flags"] & FLAG_ENABLE) == 0


def test_speed_guard_is_off_while_disabled():
    feed = Feed()
    for k in range(1, 40):
        feed.step(counts=(8 * k, 0, 0))
    assert feed.logic.operating_state == "DISABLED" and feed.stats()["speed_guard_trips"] == 0


def test_stamp_to_seq_and_command_drops():
    """servo_jf drops, rewritten to the new rule: 'duplicate' and 'superseded' now compare with
    the external effort KEPT (not with the STATEs answered), and 'too_old' counts from the next
    STATE the effort could still answer."""
    feed = Feed(max_command_age=2)
    feed.enable()
    samples = [feed.step()[0] for _ in range(5)]
    feed.offer([0.1, 0, 0], samples[0])  # 4 samples old
    assert feed.stats()["commands_dropped"] == {"too_old": 1} and feed.logic.external_seq == 0
    feed.logic.offer_effort(123, (0.1, 0, 0), "", feed.mono)
    assert feed.stats()["commands_dropped"]["unknown_stamp"] == 1
    feed.offer([0.1, 0, 0], samples[3])  # stamp -> seq: kept
    assert feed.logic.external_seq == samples[3]["seq"]
    feed.offer([0.2, 0, 0], samples[3])  # a second one for that STATE
    assert feed.stats()["commands_dropped"]["duplicate"] == 1
    feed.offer([0.1, 0, 0], samples[4])  # newer: replaces it
    assert feed.logic.external_seq == samples[4]["seq"]
    feed.offer([0.1, 0, 0], samples[3])  # older than the one kept
    assert feed.stats()["commands_dropped"]["superseded"] == 1
    # samples[2]: 2 behind the newest, which is answered: 3 old at the next STATE > 2
    feed.offer([0.1, 0, 0], samples[2])
    assert feed.stats()["commands_dropped"] == {
        "too_old": 2,
        "unknown_stamp": 1,
        "duplicate": 1,
        "superseded": 1,
    }
    _sample, out = feed.step()
    assert (
        out["state_seq"] == samples[4]["seq"] and out["dac"][0] == console_md_dac([0.1, 0, 0])[0]
    )


def test_an_invalid_servo_jf_never_replaces_or_invalidates_the_kept_effort():
    """Issue 26 item 6: a rejected servo_jf (error, non-finite) is counted and logged and
    changes nothing else: the valid effort kept stays in use while usable (max_command_age,
    command_timeout), a flood of them beside a real controller does not zero its current, and
    without a valid effort the answer is zero current as before. (Until issue 26 each one
    dropped the kept effort and zeroed the next answer: 86 % of the ticks under a flood.)"""
    feed = Feed()
    feed.enable()
    feed.offer([0.3, 0.0, 0.0])
    _sample, out = feed.step()
    assert out["kind"] == "control"
    kept = feed.logic.external_seq
    for k in range(50):  # a flood between two STATEs
        feed.offer(ZERO, error="names must be ['phi', 'psi', 'd'], got ['x', 'psi', 'd']")
        feed.offer([float("nan") if k % 2 else float("inf"), 0.0, 0.0])
    assert feed.logic.external_seq == kept
    sample, out = feed.step()
    assert out["kind"] == "control" and out["state_seq"] == kept
    assert out["dac"][0] == console_md_dac([0.3, 0, 0])[0]
    assert feed.stats()["commands_dropped"] == {"invalid": 100}
    texts = [t for t in feed.texts() if "rejected servo_jf" in t]
    # one line per log_throttle (the flood's count in it), not one per message
    assert 1 <= len(texts) <= 2, texts
    assert "stays in use" in texts[0]
    # the valid controller goes on commanding through the flood, STATE after STATE
    for _ in range(20):
        feed.offer([0.2, 0.0, 0.0])
        feed.offer(ZERO, error="names must be ['phi', 'psi', 'd'], got ['x', 'psi', 'd']")
        _sample, out = feed.step()
        assert out["kind"] == "control" and out["dac"][0] == console_md_dac([0.2, 0, 0])[0]
    # without a valid effort (the controller stopped; only the flood) it times out as usual
    for _ in range(feed.settings.max_command_age + 1):
        feed.offer([float("nan"), 0, 0])
        _sample, out = feed.step()
    assert out["kind"] == "zero" and out["dac"] == ZERO
    # three entries is the binding's type: a wrong length never reaches the logic (the node
    # turns it into an error string)
    with pytest.raises(TypeError):
        feed.logic.offer_effort(feed.latest["stamp_ns"], (0.1, 0.2), "", feed.mono)
    # a valid effort takes over again at once
    feed.offer([0.1, 0, 0])
    assert feed.step()[1]["kind"] == "control"


def test_in_core_controller_results():
    """The in-core controller's effort (answer(in_core_effort)): control, a non-finite one is
    rejected (zero current for this STATE), None = not commanding. ('ignored_attached', a
    servo_jf while an in-process controller was attached, was the Python node's; the core
    simply prefers the in-core effort.)"""
    feed = Feed()
    feed.enable()
    assert feed.step(in_core=[0.1, 0.0, 0.0])[1]["kind"] == "control"
    assert feed.step(in_core=[1.0, float("nan"), 0.0])[1]["kind"] == "zero_rejected"
    assert feed.step()[1]["kind"] == "zero"
    feed.offer([0.2, 0, 0])
    _sample, out = feed.step(in_core=[0.1, 0.0, 0.0])  # in-core first
    assert out["dac"][0] == console_md_dac([0.1, 0, 0])[0]
    assert feed.stats()["commands_dropped"] == {"invalid": 1}


def test_freshness_from_cmd_seq():
    """Freshness = STATE.seq - state_seq of the COMMAND in force (named by cmd_seq). New rule:
    in-core efforts answer their own STATE (in force next tick: 1); an external controller
    answering each STATE within the tick is sent with the next STATE (in force 2 later)."""
    feed = Feed()
    feed.enable()
    before = Counter(feed.stats()["freshness"])
    for _ in range(10):
        feed.step(in_core=[0.05, 0, 0])
    for _ in range(3):
        feed.state()  # no new command: the same one stays in force
    fresh = Counter(feed.stats()["freshness"]) - before
    # the first STATE of the loop has enable()'s zero COMMAND in force (answering the STATE
    # before: 1 old); the last command stays in force for the three STATEs after the loop
    assert fresh == {1: 11, 2: 1, 3: 1}
    feed = Feed()
    feed.enable()
    before = Counter(feed.stats()["freshness"])
    for _ in range(10):
        sample, _out = feed.step()
        feed.offer([0.05, 0, 0], sample)  # the external answer, within the tick
    fresh = Counter(feed.stats()["freshness"]) - before
    assert fresh == {1: 2, 2: 8}  # two zero commands in force, then external
    assert feed.latest["freshness"] == 2


def test_keepalive_zero_and_command_timeout_cadence():
    """New rule: the kept external effort is sent with every STATE while it is <= max_command_age
    samples old and within command_timeout, then zero current (the old driver sent nothing for
    command_timeout, waiting for the controller)."""
    feed = Feed(keepalive_period=0.1, command_timeout=0.01, max_command_age=3)
    kinds = kinds_of(feed.step()[1] for _ in range(250))
    # 10 Hz while disabled and idle: the first STATE, then each 100 ms (100 STATEs) after a send
    assert [i for i, kind in enumerate(kinds) if kind] == [0, 100, 200] and set(kinds) == {
        None,
        "keepalive",
    }
    feed.enable()
    assert feed.step()[1]["kind"] == "zero"  # enabled, nobody commands: every STATE
    feed.offer([0.1, 0, 0])
    answers = kinds_of(feed.step()[1] for _ in range(20))
    # max_command_age 3 ends it before command_timeout: 3 STATEs with the effort, then zero
    assert answers == ["control"] * 3 + ["zero"] * 17
    assert feed.stats()["command_timeouts"] == 1 and feed.stats()["timeout_ticks"] == 17
    assert any("command timeout" in text for text in feed.texts())
    # with a larger max_command_age the time limit ends it: 10 ms = 10 STATEs
    feed = Feed(command_timeout=0.01, max_command_age=20)  # at most the watchdog's 20
    feed.enable()
    feed.offer([0.1, 0, 0])
    answers = kinds_of(feed.step()[1] for _ in range(20))
    assert answers == ["control"] * 10 + ["zero"] * 10
    assert feed.stats()["command_timeouts"] == 1


def test_lockstep_counts_ticks_and_answers_every_state():
    feed = Feed(lockstep=True, command_timeout=0.005)
    for _ in range(5):
        assert feed.step()[1]["kind"] == "keepalive"  # lock-step: every STATE while disabled
    feed.enable()
    sample, _out = feed.step()
    feed.offer([0.1, 0, 0], sample)
    waited = []
    for _ in range(8):
        sample = feed.state(advance=False)  # wall time does not matter in lock-step
        waited.append(feed.logic.awaiting_external(sample["seq"], feed.mono))
        if waited[-1]:
            # the loop waits (lockstep_wait) and then answers with lockstep_timeout
            assert feed.answer(sample, lockstep_timeout=True)["kind"] == "zero_lockstep"
        else:
            assert feed.answer(sample)["kind"] == "zero"
    assert waited == [True] * 5 + [False] * 3
    assert feed.stats()["lockstep_timeouts"] == 5 and feed.stats()["command_timeouts"] == 1


def test_hello_before_the_first_state_and_link_loss():
    feed = Feed(link_timeout=0.1)
    hellos = []
    for _ in range(25):
        feed.mono += 20 * MS
        out = feed.logic.housekeeping(feed.mono)
        if out is not None:
            hellos.append(out)
    assert len(hellos) == 5  # 10 Hz for 0.5 s
    assert all(
        h["state_seq"] == 0 and h["flags"] == FLAG_RESET_FAULT and h["kind"] == "hello"
        for h in hellos
    )
    assert [h["seq"] for h in hellos] == [1, 2, 3, 4, 5]
    feed.state()
    assert feed.logic.housekeeping(feed.mono) is None and feed.logic.link_up(feed.mono)
    feed.mono += 150 * MS
    assert not feed.logic.link_up(feed.mono)
    assert feed.logic.housekeeping(feed.mono)["kind"] == "hello"
    assert feed.logic.operating_state == "FAULT" and "link lost" in feed.logic.fault_reason
    ok, message = feed.logic.request_reset_fault(feed.mono)
    assert not ok and "link" in message
    feed.state()
    assert any("link restored" in text for text in feed.texts())
    assert feed.logic.request_reset_fault(feed.mono)[0]
    assert feed.stats()["faults"] == {"link": 1}


# ------------------------------------------------------------------ two hosts on one board (rule 7)
def _pause(feed: Feed, ms: int, step_ms: int = 20) -> list[dict]:
    """No STATE for ``ms`` ms; the loop's housekeeping every ``step_ms`` (core.cpp: 20 ms)."""
    sent = []
    for _ in range(ms // step_ms):
        feed.mono += step_ms * MS
        feed.wall += step_ms * MS
        out = feed.logic.housekeeping(feed.mono)
        if out is not None:
            sent.append(out)
            feed.last_cmd_seq = out["seq"]
    return sent


def test_an_established_stream_that_pauses_while_disabled_is_reclaimed():
    """Issue 26 item 8, the first driver's side: while no host holds the board (rule 7), another
    host's hello takes the STATE destination (protocol.md, transport). A stream of this
    driver's that has flowed for contention_window and pauses for reclaim_after while it is
    not enabled is taken back with a keepalive (ENABLE clear), one per reclaim_after, before
    link_timeout: no FAULT, the STATEs come back. While enabled (the holder) nothing is sent:
    no other host's COMMAND is taken then."""
    feed = Feed()
    for _ in range(1100):  # > contention_window of STATEs
        feed.step()
    sent = _pause(feed, 80)
    assert [out["kind"] for out in sent] == ["keepalive"] * 4  # at 20, 40, 60, 80 ms
    assert all(out["flags"] == 0 and out["dac"] == ZERO for out in sent)
    # at most one COMMAND per STATE: the first names the newest STATE if it was unanswered
    assert [out["state_seq"] for out in sent[1:]] == [0, 0, 0]
    assert sent[0]["state_seq"] in (0, feed.latest["seq"])
    assert feed.stats()["reclaims"] == 4 and feed.logic.operating_state == "DISABLED"
    assert any("take it back" in text for text in feed.texts())
    feed.step(seq=feed.seq + 80)  # the STATEs are back (80 went to the other host)
    assert feed.logic.operating_state == "DISABLED" and feed.stats()["faults"] == {}
    # the holder reclaims nothing: while enabled no other host's COMMAND takes the board
    feed.enable()
    assert _pause(feed, 60) == []
    # a pause beyond link_timeout while disabled still FAULTs, naming the likely cause
    feed.logic.request_disable(feed.mono)
    feed.step()
    _pause(feed, 200)
    assert feed.logic.operating_state == "FAULT"
    assert "another host may have taken the board" in feed.logic.fault_reason


def test_a_young_stream_another_host_takes_back_backs_off_without_a_fault():
    """Issue 26 item 8, the second driver's side: its hello took the STATEs of a board another
    host was using (the stream does not begin at seq 1), and they stopped again within
    contention_window while it was not enabled: that host has the board. No FAULT (nothing was
    commanded), one log line, a hello every contention_backoff instead of every
    keepalive_period, and enable refused with the reason until a stream has flowed for
    contention_window."""
    feed = Feed()
    feed.seq = 54_321  # the board has been streaming to another host
    for _ in range(30):
        feed.step()
    hellos = _pause(feed, 140)
    assert feed.logic.operating_state == "DISABLED" and feed.stats()["faults"] == {}
    assert feed.logic.contended and feed.stats()["contention_backoffs"] == 1
    assert any("another host is using it" in text for text in feed.texts())
    hellos += _pause(feed, 5000)
    assert [h["kind"] for h in hellos] == ["hello"] * 2  # every 2 s, not 10 Hz (50)
    # the board counted on for the other host: 5000 ahead is outside the seq window, and the
    # stream restarts on the 8th such STATE (a resync)
    feed.seq += 5000
    assert [feed.state() is None for _ in range(8)] == [True] * 7 + [False]
    assert feed.stats()["resyncs"] == 1
    ok, message = feed.logic.request_enable(feed.mono)
    assert not ok and "another host is using the board" in message, message
    for _ in range(1000):  # a stream of contention_window: the board is this driver's again
        feed.step()
    assert not feed.logic.contended
    assert feed.logic.request_enable(feed.mono)[0]


def test_a_fresh_boards_first_stream_lost_is_a_link_fault():
    """The same loss on a board's very first STATEs (seq 1: no host before this one) is no
    contention: FAULT (link lost), hellos at keepalive_period, as ever."""
    feed = Feed()
    for _ in range(30):
        feed.step()
    hellos = _pause(feed, 400)
    assert feed.logic.operating_state == "FAULT" and "link lost" in feed.logic.fault_reason
    assert not feed.logic.contended and feed.stats()["contention_backoffs"] == 0
    assert len(hellos) == 3


def test_lockstep_knows_no_contention():
    """Lock-step is one host on a board that waits for it: no reclaim, no back-off."""
    feed = Feed(lockstep=True, lockstep_link_timeout=0.1)
    feed.seq = 1000
    for _ in range(1100):
        feed.step()
    assert all(out["kind"] == "hello" for out in _pause(feed, 300))
    assert feed.logic.operating_state == "FAULT" and feed.stats()["reclaims"] == 0


def test_lockstep_link_counts_from_the_last_answer():
    """Lock-step: the board waits for the answer, so the link's silence counts from the later of
    the last STATE and the last answer to one."""
    feed = Feed(lockstep=True, link_timeout=0.1)
    sample = feed.state()
    feed.mono += 90 * MS  # the host took 90 ms to answer
    feed.answer(sample)
    feed.mono += 90 * MS
    assert feed.logic.link_up(feed.mono)  # 180 ms after the STATE, 90 after the answer
    assert feed.logic.housekeeping(feed.mono) is None


def test_state_machine_enable_disable_watchdog_reset():
    feed = Feed(enable_timeout=0.005)
    assert feed.logic.take_state_change() == "DISABLED"
    assert feed.logic.take_state_change() is None
    ok, message = feed.logic.request_enable(feed.mono)
    assert not ok and "board" in message  # no STATE yet
    feed.state()
    sample = feed.enable()
    assert feed.logic.operating_state == "ENABLED" == sample["operating_state"]
    assert feed.logic.take_state_change() == "ENABLED"
    assert feed.step()[1]["flags"] == FLAG_ENABLE  # confirmed: no RESET_FAULT any more
    assert feed.logic.request_enable(feed.mono) == (True, "already enabled")
    # the board's watchdog trips
    feed.state(status=STATUS_WATCHDOG)
    assert feed.logic.operating_state == "FAULT" and "watchdog" in feed.logic.fault_reason
    assert feed.stats()["watchdog_trips"] == 1 and feed.logic.board_status == STATUS_WATCHDOG
    out = feed.step()[1]
    assert out["flags"] == 0 and out["dac"] == ZERO
    ok, message = feed.logic.request_enable(feed.mono)
    assert not ok and "reset_fault" in message
    ok, message = feed.logic.request_reset_fault(feed.mono)
    assert ok and feed.logic.operating_state == "DISABLED"
    out = feed.step()[1]  # RESET_FAULT goes out once, ENABLE clear
    assert out["flags"] == FLAG_RESET_FAULT
    for _ in range(5):
        feed.step()  # the latched bit stays: acknowledged, no new FAULT
    assert feed.logic.operating_state == "DISABLED"
    assert feed.logic.request_enable(feed.mono)[0]
    out = feed.step()[1]
    assert out["flags"] == FLAG_RESET_FAULT | FLAG_ENABLE  # clears the board's trip
    feed.state(status=STATUS_ENABLED)
    assert feed.logic.request_disable(feed.mono)[0] and feed.logic.operating_state == "DISABLED"
    assert feed.logic.request_reset_fault(feed.mono)[0] is False
    # a latch that cleared and trips again is a new FAULT
    feed.state(status=0)
    feed.state(status=STATUS_WATCHDOG)
    assert feed.logic.operating_state == "FAULT" and feed.stats()["watchdog_trips"] == 2
    assert feed.logic.request_reset_fault(feed.mono)[0]
    # enabling without the board confirming: FAULT on the STATE after enable_timeout (5) ticks
    feed.status = 0
    feed.logic.request_enable(feed.mono)
    states = []
    for _ in range(7):
        states.append(feed.step()[0]["operating_state"])
    assert states == ["ENABLED"] * 5 + ["FAULT"] * 2
    assert "did not enable the amplifiers within 5 ticks" in feed.logic.fault_reason
    assert feed.stats()["faults"] == {"watchdog": 2, "enable_timeout": 1}


def test_estop_and_encoder_fault_and_amplifiers_off():
    feed = Feed()
    feed.enable()
    feed.state(status=STATUS_ESTOP)
    assert feed.logic.operating_state == "FAULT" and "e-stop" in feed.logic.fault_reason
    ok, message = feed.logic.request_reset_fault(feed.mono)
    assert not ok and "still pressed" in message
    assert not feed.logic.request_enable(feed.mono)[0]
    feed.state(status=0)
    assert feed.logic.request_reset_fault(feed.mono)[0]
    feed.state(status=STATUS_ENCODER_FAULT)
    assert feed.logic.operating_state == "FAULT" and "encoder" in feed.logic.fault_reason
    assert not feed.logic.request_reset_fault(feed.mono)[0]
    feed.state(status=0)
    assert feed.logic.request_reset_fault(feed.mono)[0]
    feed.enable()
    feed.state(status=0)  # amplifiers off without a reason bit
    assert (
        feed.logic.operating_state == "FAULT"
        and "turned the amplifiers off" in feed.logic.fault_reason
    )
    stats = feed.stats()
    assert stats["faults"] == {"estop": 1, "encoder_fault": 1, "amplifiers_off": 1}
    assert (stats["estop_presses"], stats["encoder_faults"]) == (1, 1)
    # e-stop pressed while disabled: FAULT too (the amplifiers are off on the board), enable refused
    feed = Feed()
    feed.state(status=STATUS_ESTOP)
    assert feed.logic.operating_state == "FAULT"
    feed.state(status=0)
    assert feed.logic.request_enable(feed.mono) == (
        False,
        "in FAULT (e-stop pressed (board status bit 2)): call reset_fault first",
    )


def test_stop_command():
    feed = Feed()
    assert feed.logic.stop_command(feed.mono) is None  # nothing sent yet: nothing to stop
    feed.enable()
    feed.offer([0.2, 0, 0])
    sample = feed.state()  # not answered yet
    out = feed.logic.stop_command(feed.mono)
    assert out["kind"] == "stop" and out["flags"] == 0 and out["dac"] == ZERO
    assert out["state_seq"] == sample["seq"]  # the newest STATE, unanswered
    assert feed.logic.operating_state == "DISABLED"
    assert feed.logic.answer(sample["seq"], None, False, feed.mono) is None  # answered by the stop
    out = feed.logic.stop_command(feed.mono)
    assert out["state_seq"] == 0  # nothing left to answer
    # FAULT stays FAULT
    feed = Feed()
    feed.enable()
    feed.state(status=STATUS_ESTOP)
    assert (
        feed.logic.stop_command(feed.mono)["flags"] == 0 and feed.logic.operating_state == "FAULT"
    )
    # the counters the node's diagnostics read are all there
    for key in (
        "lost",
        "duplicated",
        "reordered",
        "invalid",
        "foreign",
        "board_rx_errors",
        "watchdog_trips",
        "estop_presses",
        "freshness",
        "commands_sent",
        "commands_dropped",
        "rated_cap",
        "silence_disables",
        "external_reused",
        "command_timeouts",
        "timeout_ticks",
    ):
        assert key in feed.stats()


def test_logs_are_throttled_per_key():
    """The native per-key log throttle (the old ThrottledLog): one line per key per
    log_throttle seconds, the next one says how many were left out. (The old RollingWindow,
    the node's latency percentiles, has no native counterpart here: the core keeps
    histograms.)"""
    feed = Feed(log_throttle=1.0)
    feed.state(seq=10)
    for k in range(5):
        feed.mono += 100 * MS
        feed.state(seq=10, advance=False)  # duplicates
    feed.state(seq=10, advance=False, from_board=False)  # another key
    feed.mono += 1200 * MS
    feed.state(seq=10, advance=False)
    logs = [
        (key, text)
        for _level, key, text in feed.logic.drain_logs()
        if key in ("duplicate", "foreign")
    ]
    assert logs == [
        ("duplicate", "dropped a duplicated STATE seq 10"),
        ("foreign", f"dropped a datagram from {FOREIGN_SOURCE}: the board is 127.0.0.1:7701"),
        ("duplicate", "dropped a duplicated STATE seq 10 (4 more since the last report)"),
    ]
    assert feed.logic.drain_logs() == []
    assert feed.stats()["duplicated"] == 6  # counting is never throttled


# ------------------------------------------------------------------ issue 10's answering rule
def test_newest_external_effort_is_resent_while_at_most_max_command_age_old():
    feed = Feed(max_command_age=3, command_timeout=0.02)
    feed.enable()
    a = feed.latest
    feed.offer([0.1, 0, 0], a)
    outs = [feed.step()[1] for _ in range(4)]
    # ages 1, 2, 3: the same COMMAND content, state_seq that of the STATE it was computed from
    assert kinds_of(outs) == ["control"] * 3 + ["zero"]
    assert [o["state_seq"] for o in outs[:3]] == [a["seq"]] * 3 and outs[3][
        "state_seq"
    ] == feed.latest["seq"]
    assert (
        len({o["dac"] for o in outs[:3]}) == 1
        and outs[0]["dac"][0] == console_md_dac([0.1, 0, 0])[0]
    )
    assert len({o["seq"] for o in outs}) == 4  # one COMMAND per STATE, each its own seq
    assert feed.stats()["external_reused"] == 2
    # the newest effort wins; an older one offered after it is superseded
    b, _ = feed.step()
    c, _ = feed.step()
    feed.offer([0.2, 0, 0], b)
    feed.offer([0.3, 0, 0], c)
    feed.offer([0.4, 0, 0], b)
    _s, out = feed.step()
    assert out["state_seq"] == c["seq"] and out["dac"][0] == console_md_dac([0.3, 0, 0])[0]
    assert feed.stats()["commands_dropped"] == {"superseded": 1}
    assert feed.logic.external_seq == c["seq"]
    # the effort in force follows: the STATE after it names it, with freshness = its age + 1
    sample = feed.state()
    assert sample["freshness"] == 2 and sample["effort"][0] == pytest.approx(0.3, abs=1e-4)


def test_too_old_external_effort_gives_zero_and_one_timeout_per_episode():
    feed = Feed(max_command_age=2, command_timeout=0.02)  # 20 STATEs: the age ends it first
    feed.enable()
    for episode in range(1, 4):
        feed.offer([0.1, 0, 0])
        outs = kinds_of(feed.step()[1] for _ in range(12))
        assert outs == ["control"] * 2 + ["zero"] * 10
        assert feed.stats()["command_timeouts"] == episode
        assert feed.stats()["timeout_ticks"] == 10 * episode
    assert feed.logic.operating_state == "ENABLED"  # 1 s silence_disable not reached


def test_controller_exactly_max_command_age_behind_is_too_old_not_a_timeout_per_state():
    """Regression (native/driver.cpp): an effort for a STATE max_command_age behind the newest,
    which was already answered, can never be sent (the next STATE makes it one older). It was
    kept anyway and re-armed the command timeout at every offer: command_timeouts counted every
    STATE and silence_disable never came, for a controller whose efforts were never used."""
    feed = Feed(max_command_age=3, silence_disable=0.05)
    feed.enable()
    samples = [feed.step()[0] for _ in range(3)]
    kinds = []
    for _ in range(100):
        sample, out = feed.step()
        kinds.append(out["kind"])
        samples.append(sample)
        feed.offer([0.1, 0, 0], samples[-4])  # 3 behind the answered newest
    stats = feed.stats()
    assert "control" not in kinds
    assert stats["command_timeouts"] <= 1
    assert stats["commands_dropped"]["too_old"] >= 90
    # one behind less is used: 2 behind the answered newest is 3 old at the next STATE
    feed = Feed(max_command_age=3)
    feed.enable()
    samples = [feed.step()[0] for _ in range(3)]
    for _ in range(20):
        sample, out = feed.step()
        samples.append(sample)
        feed.offer([0.1, 0, 0], samples[-3])
    assert out["kind"] == "control" and out["state_seq"] == samples[-4]["seq"]
    assert (
        feed.stats()["command_timeouts"] == 0 and "too_old" not in feed.stats()["commands_dropped"]
    )


def test_late_or_pausing_controller_takes_over_at_once():
    """No lock-out: a controller that starts late, or pauses past the command timeout, is
    used again from its first fresh effort."""
    feed = Feed(max_command_age=3)
    feed.enable()
    assert set(kinds_of(feed.step()[1] for _ in range(100))) == {"zero"}
    assert feed.stats()["command_timeouts"] == 0  # nobody had commanded: no timeout
    for round_ in range(1, 4):
        sample, _out = feed.step()
        feed.offer([0.1 * round_, 0, 0], sample)
        _s, out = feed.step()
        assert out["kind"] == "control" and out["state_seq"] == sample["seq"]
        assert out["dac"][0] == console_md_dac([0.1 * round_, 0, 0])[0]
        # then it pauses for 50 STATEs (past command_timeout): zero current, one timeout
        assert kinds_of(feed.step()[1] for _ in range(50)).count("zero") == 48
        assert feed.stats()["command_timeouts"] == round_
    assert feed.logic.operating_state == "ENABLED"


def test_rated_dac_cap_holds_whatever_the_calibration_parameters_say():
    """rated_dac_limit comes from console.yaml's calibration, not from the parameters: a
    torque_constant override that makes 5 N (phi: 0.5 N m) need more than the rated code is
    capped at it, and counted."""
    low_kt = [0.0255 / 3, 0.0255, 0.0190 / 2]
    feed = Feed(torque_constant=low_kt)
    cap = np.floor(RATED_EFFORT / console_md_effort_per_code() + 1e-9).astype(int)
    assert tuple(feed.config.rated_dac_limit) == tuple(cap.tolist())
    feed.enable()
    wanted = console_md_dac([0.5, -0.3, -5.0], low_kt)
    assert abs(wanted[0]) > cap[0] and abs(wanted[2]) > cap[2] and abs(wanted[1]) <= cap[1]
    _s, out = feed.step(in_core=[0.5, -0.3, -5.0])
    assert list(out["dac"]) == [cap[0], wanted[1], -cap[2]]
    assert feed.stats()["rated_cap"] == [1, 0, 1] and feed.stats()["effort_clamped"] == [0, 0, 0]
    # at the boundary: the rated code itself passes, one more is capped
    epc_param = console_md_effort_per_code(low_kt)
    _s, out = feed.step(in_core=[cap[0] * epc_param[0], 0, cap[2] * epc_param[2]])
    assert list(out["dac"]) == [cap[0], 0, cap[2]] and feed.stats()["rated_cap"] == [1, 0, 1]
    _s, out = feed.step(in_core=[(cap[0] + 1) * epc_param[0], 0, -(cap[2] + 1) * epc_param[2]])
    assert list(out["dac"]) == [cap[0], 0, -cap[2]] and feed.stats()["rated_cap"] == [2, 0, 2]
    # the real console (console.yaml's k_t) gets at most its rated effort
    assert np.all(np.abs(np.array(out["dac"])) * console_md_effort_per_code() <= RATED_EFFORT)
    # what the driver reports in force is that code in the driver's (overridden) calibration
    sample = feed.state()
    np.testing.assert_allclose(
        sample["effort"], np.array(out["dac"]) * console_md_effort_per_code(low_kt), rtol=1e-12
    )
    # an external effort is capped too, each time it is sent
    feed.offer([0.45, 0, 4.9])
    outs = [feed.step()[1] for _ in range(2)]
    assert all(o["dac"][0] == cap[0] and o["dac"][2] == cap[2] for o in outs)
    assert feed.stats()["rated_cap"] == [4, 0, 4]
    # at console.yaml's own calibration the effort limit is the tighter one: the cap never acts
    feed = Feed()
    feed.enable()
    _s, out = feed.step(in_core=[0.5, -0.5, 5.0])
    assert list(out["dac"]) == [cap[0], -cap[1], cap[2]] and feed.stats()["rated_cap"] == [0, 0, 0]
    # a lowered full-scale current (more codes per ampere) is capped the same way
    feed = Feed(full_scale_current=[2.0, 2.0, 1.0])
    feed.enable()
    _s, out = feed.step(in_core=[0.5, 0.5, 5.0])
    assert list(out["dac"]) == cap.tolist() and feed.stats()["rated_cap"] == [1, 1, 1]


def test_silence_disable_after_the_configured_time_and_enable_works_again():
    feed = Feed(silence_disable=0.05, command_timeout=0.01, max_command_age=3)
    feed.enable()
    feed.take = feed.logic.take_state_change()
    feed.offer([0.1, 0, 0])
    kinds = []
    while feed.logic.operating_state == "ENABLED" and len(kinds) < 200:
        kinds.append(feed.step()[1]["kind"])
    # 3 STATEs with the effort, then zero current; DISABLED 50 ms after the command timeout
    assert kinds == ["control"] * 3 + ["zero"] * 50 + ["keepalive"]
    assert (
        feed.logic.operating_state == "DISABLED" and feed.logic.take_state_change() == "DISABLED"
    )
    stats = feed.stats()
    assert (stats["silence_disables"], stats["command_timeouts"]) == (1, 1)
    assert feed.logic.fault_reason == ""
    texts = feed.texts()
    assert any(
        "DISABLED: the controller has been silent for 0.050 s (silence_disable)" in t
        for t in texts
    )
    # the last COMMAND turned the amplifiers off: ENABLE clear, zero codes
    feed.status = 0
    sample, out = feed.step()
    assert out is None or (out["flags"] & FLAG_ENABLE) == 0
    assert feed.logic.operating_state == "DISABLED"  # the board going off is not a FAULT
    # enable works again, and the controller takes over again
    feed.enable()
    assert feed.logic.operating_state == "ENABLED"
    feed.offer([0.1, 0, 0])
    assert feed.step()[1]["kind"] == "control"


def test_lockstep_counts_silence_disable_in_ticks_not_wall_time():
    """Lock-step: however long the wall time between STATEs (a loaded machine), the amplifiers
    go off after silence_disable worth of ticks of silence, not before."""
    feed = Feed(lockstep=True, silence_disable=0.05, command_timeout=0.01, max_command_age=3)
    feed.enable()
    sample = feed.state(advance=False)
    feed.offer([0.1, 0, 0], sample)
    feed.answer(sample)
    for tick in range(200):
        feed.mono += 10**9  # a second of wall time between STATEs
        out = feed.step()[1]
        if feed.logic.operating_state != "ENABLED":
            break
    # the effort is too old after max_command_age (3) ticks, then 50 ticks of silence
    assert feed.logic.operating_state == "DISABLED" and tick == 3 + 50, tick
    assert out["kind"] == "keepalive" and feed.stats()["silence_disables"] == 1


def test_silence_disable_needs_a_controller_that_went_silent():
    # never commanded: zero current for ever, no DISABLED
    feed = Feed(silence_disable=0.05)
    feed.enable()
    assert set(kinds_of(feed.step()[1] for _ in range(200))) == {"zero"}
    assert feed.logic.operating_state == "ENABLED"
    # a controller that comes back before the time: no DISABLED, the silence restarts later
    feed = Feed(silence_disable=0.05, command_timeout=0.01)
    feed.enable()
    for _ in range(5):
        feed.offer([0.1, 0, 0])
        for _ in range(40):  # 3 control + 37 zero: 37 ms < 50 ms
            feed.step()
    assert feed.logic.operating_state == "ENABLED" and feed.stats()["silence_disables"] == 0
    assert feed.stats()["command_timeouts"] == 5
    # silent since before a disable/enable: not "going silent" after the new enable
    feed.logic.request_disable(feed.mono)
    feed.step()
    feed.status = 0  # the board turned them off
    feed.enable()
    for _ in range(100):
        feed.step()
    assert feed.logic.operating_state == "ENABLED" and feed.stats()["silence_disables"] == 0


def test_lockstep_awaits_the_external_controller():
    feed = Feed(lockstep=True, command_timeout=0.005)
    feed.enable()
    sample = feed.state(advance=False)
    assert not feed.logic.awaiting_external(sample["seq"], feed.mono)  # nobody has commanded
    feed.offer([0.1, 0, 0], sample)  # the controller starts
    assert feed.answer(sample)["kind"] == "control"
    for _ in range(3):
        # the controller answers each STATE while the loop waits for it
        sample = feed.state(advance=False)
        assert feed.logic.awaiting_external(sample["seq"], feed.mono)
        feed.offer([0.1, 0, 0], sample)
        assert not feed.logic.awaiting_external(sample["seq"], feed.mono)
        out = feed.answer(sample)
        assert out["kind"] == "control" and out["state_seq"] == sample["seq"]
    sample = feed.state(advance=False)
    assert feed.logic.awaiting_external(sample["seq"], feed.mono)
    out = feed.answer(sample, lockstep_timeout=True)  # it did not answer in time
    assert (
        out["kind"] == "zero_lockstep" and out["dac"] == ZERO and out["state_seq"] == sample["seq"]
    )
    assert feed.stats()["lockstep_timeouts"] == 1
    assert any("lock-step: no controller answer" in t for t in feed.texts())
    # answered STATEs are not awaited
    assert not feed.logic.awaiting_external(sample["seq"], feed.mono)
    # in lock-step any well-formed effort counts as commanding, even one dropped as too old
    for _ in range(10):
        feed.answer(feed.state(advance=False), lockstep_timeout=True)
    old = feed.latest
    for _ in range(5):
        feed.answer(feed.state(advance=False))
    feed.offer([0.1, 0, 0], old)
    assert feed.stats()["commands_dropped"] == {"too_old": 1}
    assert feed.logic.awaiting_external(feed.state(advance=False)["seq"], feed.mono)


def test_real_time_awaits_a_commanding_external_controller_only_with_external_wait():
    """Real time (issue 10, separate arrangement): with external_wait the loop waits for the
    effort computed from this STATE, but only while a controller commands the amplifiers now;
    without it (0) it never waits."""
    for wait in (0.0, 0.0005):
        feed = Feed(external_wait=wait, command_timeout=0.005)
        sample = feed.state(advance=False)
        feed.offer([0.1, 0, 0], sample)
        feed.answer(sample)
        # disabled: nothing to wait for, whatever the controller sends
        assert not feed.logic.awaiting_external(feed.state(advance=False)["seq"], feed.mono)
        feed.enable()
        for _ in range(10):
            sample = feed.state()
        assert not feed.logic.awaiting_external(sample["seq"], feed.mono)  # silent for 10 ms
        feed.offer([0.1, 0, 0], sample)
        assert feed.answer(sample)["kind"] == "control"
        sample = feed.state()  # 1 ms later
        assert feed.logic.awaiting_external(sample["seq"], feed.mono) == (wait > 0)
        feed.offer([0.1, 0, 0], sample)  # its answer is here
        assert not feed.logic.awaiting_external(sample["seq"], feed.mono)
        out = feed.answer(sample)
        assert out["kind"] == "control" and out["state_seq"] == sample["seq"]
        # a controller silent for longer than command_timeout is not waited for
        for _ in range(6):
            sample = feed.state()
        assert not feed.logic.awaiting_external(sample["seq"], feed.mono)


def test_external_wait_must_leave_time_before_the_next_tick():
    with pytest.raises(DriverCoreError, match="external_wait"):
        Feed(external_wait=0.0009)


def test_lockstep_judges_the_link_by_lockstep_link_timeout():
    """Lock-step: the board waits for the host, so a pause of a loaded machine must not read as
    a link loss: the core's link timeout is lockstep_link_timeout there, link_timeout otherwise."""
    params = {"link_timeout": 0.1, "lockstep_link_timeout": 5.0}
    assert core_config(DriverSettings.from_parameters(params)).driver.link_timeout == 0.1
    assert (
        core_config(
            DriverSettings.from_parameters({**params, "lockstep": True})
        ).driver.link_timeout
        == 5.0
    )
    feed = Feed(lockstep=True, **params)
    feed.step()
    assert feed.logic.link_up(feed.mono + 4_000_000_000)
    assert not feed.logic.link_up(feed.mono + 5_100_000_000)


def test_a_servo_jf_stamped_in_the_future_names_no_state():
    """Issue 26 item 5, the stamp-matched servo_jf path: a stamp must equal one of the last
    stamp_history measured_js stamps, so one from the future names no STATE: dropped
    (unknown_stamp), the effort kept and the newest stamps unchanged (nothing in the driver is
    aged by a servo_jf's stamp)."""
    feed = Feed()
    feed.enable()
    feed.offer([0.3, 0.0, 0.0])
    kept = feed.logic.external_seq
    for ahead_s in (0.001, 60.0, 3600.0):
        stamp = feed.latest["stamp_ns"] + round(ahead_s * 1e9)
        feed.logic.offer_effort(stamp, (0.1, 0.0, 0.0), "", feed.mono)
    assert feed.logic.external_seq == kept
    assert feed.stats()["commands_dropped"] == {"unknown_stamp": 3}
    _sample, out = feed.step()
    assert out["kind"] == "control" and out["dac"][0] == console_md_dac([0.3, 0, 0])[0]
    feed.offer([0.2, 0.0, 0.0])  # the next true one is taken as usual
    assert feed.step()[1]["dac"][0] == console_md_dac([0.2, 0, 0])[0]


def test_lockstep_an_invalid_effort_is_no_answer():
    """Issue 26 item 6, in lock-step: an invalid servo_jf names no STATE and may come from
    anyone, so it does not end the wait for the commanding controller's answer (until issue 26
    it did, with zero current: a flood zeroed the current beside the real controller). A
    controller that only sends invalid efforts is no longer awaited after command_timeout
    ticks (it commands nothing), so it costs at most that many waits."""
    feed = Feed(lockstep=True)
    feed.enable()
    sample = feed.state(advance=False)
    feed.offer([0.1, 0, 0], sample)
    feed.answer(sample)
    sample = feed.state(advance=False)
    assert feed.logic.awaiting_external(sample["seq"], feed.mono)
    feed.offer([float("nan"), 0, 0], sample)
    feed.offer(ZERO, sample, error="names must be ['phi', 'psi', 'd'], got ['x', 'psi', 'd']")
    assert feed.logic.awaiting_external(sample["seq"], feed.mono)
    feed.offer([0.2, 0, 0], sample)  # the real answer
    assert not feed.logic.awaiting_external(sample["seq"], feed.mono)
    out = feed.answer(sample)
    assert out["kind"] == "control" and out["state_seq"] == sample["seq"]
    assert out["dac"][0] == console_md_dac([0.2, 0, 0])[0]
    # only invalid efforts from now on: awaited for command_timeout ticks, then not
    waited = 0
    for _ in range(3 * feed.settings.command_timeout_ticks):
        sample = feed.state(advance=False)
        feed.offer([float("nan"), 0, 0], sample)
        awaiting = feed.logic.awaiting_external(sample["seq"], feed.mono)
        waited += awaiting
        feed.answer(sample, lockstep_timeout=awaiting)
    assert waited == feed.settings.command_timeout_ticks


def test_reactivation_answers_a_restarted_board():
    """Regression (native/driver.cpp): activation starts a new stream, but the newest answered
    seq of the old one was kept; a board (or emulator) restarted meanwhile, whose seqs start
    again at 1, was never answered: no keepalive, and enable timed out."""
    feed = Feed()
    feed.enable()
    for _ in range(500):
        feed.step()
    feed.logic.set_active(False, feed.mono)
    feed.logic.set_active(True, feed.mono)
    feed.seq = 0
    feed.status = 0
    sample, out = feed.step()
    assert sample["seq"] == 1 and out is not None and out["state_seq"] == 1
    feed.enable()
    assert feed.logic.operating_state == "ENABLED"
    assert feed.step()[1]["kind"] == "zero"


def test_stamp_of_a_resynced_stream_is_unknown():
    """Regression (native/driver.cpp): a resync cleared the stamps but kept their seqs, so a
    servo_jf with stamp 0 (an unset header stamp) matched a seq of the old stream and was kept
    as the external effort."""
    feed = Feed()
    for seq in range(5000, 5300):
        feed.state(seq=seq)
    for seq in range(1, 12):
        feed.state(seq=seq)
    assert feed.stats()["resyncs"] == 1
    feed.logic.offer_effort(0, (0.1, 0, 0), "", feed.mono)
    assert (
        feed.stats()["commands_dropped"] == {"unknown_stamp": 1} and feed.logic.external_seq == 0
    )


# ------------------------------------------------------------------ differential: native vs oracle
class NewRuleOracle(driver_oracle.DriverCore):
    """The Python DriverCore with issue 10's answering rule, written from native/driver.hpp's
    contract (not from driver.cpp). Everything else (tracking, clock, filter, effort in force,
    status latches, state machine, safety path, DAC codes, hello, link) is the oracle's own.

    What differs from the old oracle, on purpose:
    * offer_effort keeps the newest valid external effort (no COMMAND by itself); answer()
      answers a STATE with in-core effort, else the kept effort while usable, else zero/keepalive;
    * the rated DAC cap, silence_disable and external_reused (new in issue 10);
    * awaiting_external in real time with external_wait (the separate arrangement);
    * lock-step counts silence_disable in ticks (``_silence_since`` is then a tick count);
    * request_enable forgets a silence that began before it;
    * a resync or an activation forgets the answered seqs (the old oracle kept them: after a
      board reboot it never answered again; the native logic had the same bug on activation);
    * a servo_jf whose age at the next STATE it can answer exceeds max_command_age is too old;
    * an invalid servo_jf is counted and changes nothing (issue 26: it never replaces or
      invalidates the effort kept; the old oracle zeroed the next answer);
    * two hosts on one board (issue 26, protocol.md rule 7 and transport; DriverConfig's
      contention_window, reclaim_after, contention_backoff): an established stream that pauses
      while not enabled is reclaimed with a keepalive; a young one lost while not enabled backs
      off (no FAULT, slow hellos, enable refused until a stream lasts contention_window).
    """

    def __init__(self, settings: DriverSettings, rated: tuple[int, int, int]):
        super().__init__(settings, board_address=BOARD)
        self.rated = np.asarray(rated)
        self.rated_cap = [0, 0, 0]
        self.silence_disables = 0
        self.external_reused = 0
        self._external: tuple[int, np.ndarray] | None = None
        self._external_sent_for: int | None = None
        self._silence_since: int | None = None
        self.reclaims = 0
        self.contention_backoffs = 0
        self._stream_start: int | None = None  # mono_ns of the current stream's first STATE
        self._stream_first_seq = 0
        self._contended = False
        self._last_reclaim: int | None = None

    def _forget_answered(self) -> None:
        self._answered.clear()
        self._answered_order.clear()
        self._newest_answered = None

    def set_active(self, active: bool, mono_ns: int) -> None:
        starting = active and not self.active
        super().set_active(active)
        if starting:
            self._external = None
            self._forget_answered()
            self._stream_start = None

    def _ns(self, seconds: float) -> int:
        return round(seconds * 1e9)

    def on_datagram(self, data, from_board, receive_ns, mono_ns):
        resyncs = self.stats.resyncs
        sample = super().on_datagram(data, BOARD if from_board else FOREIGN, receive_ns, mono_ns)
        if self.stats.resyncs != resyncs:
            self._external = None
            self._forget_answered()
        if sample is not None:
            if self._stream_start is None:
                self._stream_start = mono_ns
                self._stream_first_seq = sample.seq
            elif self._contended and mono_ns - self._stream_start >= self._ns(
                self.settings.contention_window
            ):
                self._contended = False
        return sample

    def housekeeping(self, mono_ns):
        if not self.active:
            return None
        s = self.settings
        rule7 = not s.lockstep
        enabled = self.operating_state == driver_oracle.STATE_ENABLED
        reference = self._link_reference()
        if reference is not None and not self.link_up(mono_ns) and not self._link_lost:
            self._link_lost = True
            young = (
                self._stream_start is not None
                and self._last_state_mono - self._stream_start < self._ns(s.contention_window)
                and self._stream_first_seq != 1
            )
            self._stream_start = None
            if rule7 and young and not enabled:
                self._contended = True
                self.contention_backoffs += 1
            elif not (rule7 and self._contended and not enabled):
                hint = "; another host may have taken the board" if rule7 and not enabled else ""
                self._fault(
                    "link",
                    f"link lost: no STATE for {(mono_ns - reference) / 1e6:.0f} ms (link_timeout "
                    f"{s.link_timeout * 1e3:.0f} ms){hint}",
                    mono_ns,
                )
        if self.link_up(mono_ns):
            established = self._stream_start is not None and self._last_state_mono - (
                self._stream_start
            ) >= self._ns(s.contention_window)
            reclaim = self._ns(s.reclaim_after)
            holding = enabled and self._enable_confirmed
            if (
                rule7
                and established
                and not holding
                and mono_ns - self._last_state_mono >= reclaim
                and (self._last_reclaim is None or mono_ns - self._last_reclaim >= reclaim)
            ):
                self._last_reclaim = mono_ns
                self.reclaims += 1
                seq = (
                    self.latest.seq
                    if self.latest is not None and self._can_answer(self.latest.seq)
                    else 0
                )
                kind = "zero" if enabled else "keepalive"
                return self._build(seq, self._zero, kind, mono_ns)
            return None
        period = s.contention_backoff if rule7 and self._contended else s.keepalive_period
        if self._last_send_mono is None or mono_ns - self._last_send_mono >= period * 1e9:
            return self._build(0, self._zero, "hello", mono_ns, hello=True)
        return None

    def _dac_within_limits(self, effort):
        codes = list(super()._dac_within_limits(effort))
        for i, code in enumerate(codes):
            if abs(code) > self.rated[i]:
                self.rated_cap[i] += 1
                codes[i] = int(math.copysign(self.rated[i], code))
        return tuple(codes)

    def request_enable(self, mono_ns):
        if (
            self.active
            and self.operating_state != driver_oracle.STATE_FAULT
            and self.link_up(mono_ns)
            and self._contended
            and not self.settings.lockstep
        ):
            return False, (
                f"another host is using the board {self.settings.board_host}:{self.settings.board_port} "
                "(its STATEs went elsewhere soon after they began): enable once STATEs have flowed "
                f"for {self.settings.contention_window:.1f} s (contention_window)"
            )
        was = self.operating_state
        ok, message = super().request_enable(mono_ns)
        if ok and was != driver_oracle.STATE_ENABLED:
            self._controller_was_active = False
            self._silence_since = None
        return ok, message

    def offer_effort(self, stamp_ns, effort, error, mono_ns):
        if not self.active:
            self.stats.commands_dropped["servo_while_inactive"] += 1
            return
        if error or not all(math.isfinite(e) for e in effort):
            self.stats.commands_dropped["invalid"] += 1  # and nothing else (issue 26)
            return
        if self.settings.lockstep:
            self._note_controller(mono_ns)
        seq = self._stamps.get(stamp_ns)
        if seq is None:
            self.stats.commands_dropped["unknown_stamp"] += 1
            return
        if self.latest is not None:
            age = seq_packets_between(self.latest.seq, seq) + (
                0 if self._can_answer(self.latest.seq) else 1
            )
            if age > self.settings.max_command_age:
                self.stats.commands_dropped["too_old"] += 1
                return
        if self._external is not None and seq == self._external[0]:
            self.stats.commands_dropped["duplicate"] += 1
            return
        if self._external is not None and not seq_newer(seq, self._external[0]):
            self.stats.commands_dropped["superseded"] += 1
            return
        self._external = (seq, np.array(effort, dtype=float))
        self._note_controller(mono_ns)
        self._silence_since = None

    def _external_usable(self, seq, mono_ns):
        if self._external is None or self._last_command_mono is None:
            return False
        age = seq_packets_between(seq, self._external[0])
        if age < 0 or age > self.settings.max_command_age:
            return False
        if self.settings.lockstep:
            return self._ticks_since_command <= self.settings.command_timeout_ticks
        return mono_ns - self._last_command_mono <= self.settings.command_timeout * 1e9

    def awaiting_external(self, seq, mono_ns):
        if self._last_command_mono is None or not self._can_answer(seq):
            return False
        if self._external is not None and self._external[0] == seq:
            return False
        if self.settings.lockstep:
            return self._ticks_since_command <= self.settings.command_timeout_ticks
        # real time (external_wait): only a controller commanding the amplifiers now
        return (
            self.settings.external_wait > 0
            and self.operating_state == driver_oracle.STATE_ENABLED
            and mono_ns - self._last_command_mono <= self.settings.command_timeout * 1e9
        )

    def _send(self, seq, state_seq, effort, kind, mono_ns):
        self._mark_answered(seq)
        return self._build(state_seq, effort, kind, mono_ns)

    def answer(self, sample, in_core, lockstep_timeout, mono_ns):
        seq = sample.seq
        if not self._can_answer(seq):
            return None
        if in_core is not None:
            if not all(math.isfinite(e) for e in in_core):
                self.stats.commands_dropped["invalid"] += 1
                return self._send(seq, seq, self._zero, "zero_rejected", mono_ns)
            return self._send(
                seq,
                seq,
                self._safe_effort(np.array(in_core, dtype=float), mono_ns),
                "control",
                mono_ns,
            )
        if lockstep_timeout:
            self.stats.lockstep_timeouts += 1
            return self._send(seq, seq, self._zero, "zero_lockstep", mono_ns)
        if self._external_usable(seq, mono_ns):
            effort = self._safe_effort(self._external[1], mono_ns)
            if self._external_sent_for == self._external[0]:
                self.external_reused += 1
            self._external_sent_for = self._external[0]
            return self._send(seq, self._external[0], effort, "control", mono_ns)
        if self.operating_state == driver_oracle.STATE_ENABLED:
            if self._controller_was_active:
                self._controller_was_active = False
                self.stats.command_timeouts += 1
                self._silence_since = (
                    self._ticks_since_command if self.settings.lockstep else mono_ns
                )
            if self._last_command_mono is not None:
                self.stats.timeout_ticks += 1
            if self.settings.lockstep:
                silent_long_enough = (
                    self._silence_since is not None
                    and self._ticks_since_command - self._silence_since
                    >= self.settings.silence_disable_ticks
                )
            else:
                silent_long_enough = (
                    self._silence_since is not None
                    and mono_ns - self._silence_since >= self.settings.silence_disable * 1e9
                )
            if silent_long_enough:
                self._silence_since = None
                self.silence_disables += 1
                self._set_state(driver_oracle.STATE_DISABLED)
                return self._send(seq, seq, self._zero, "keepalive", mono_ns)
            return self._send(seq, seq, self._zero, "zero", mono_ns)
        self._controller_was_active = False
        self._silence_since = None
        due = (
            self._last_send_mono is None
            or mono_ns - self._last_send_mono >= self.settings.keepalive_period * 1e9
        )
        if self.settings.lockstep or self._flags_dirty or due:
            return self._send(seq, seq, self._zero, "keepalive", mono_ns)
        return None

    def stats_dict(self) -> dict:
        """The counters in the native stats() layout (freshness in its 64 bins)."""
        s = self.stats
        freshness = Counter()
        for k, n in s.freshness.items():
            freshness[min(max(k, 0), 63)] += n
        return {
            "datagrams": s.datagrams,
            "states": s.states,
            "lost": s.lost,
            "duplicated": s.duplicated,
            "reordered": s.reordered,
            "resyncs": s.resyncs,
            "seq_jumps": s.seq_jumps,
            "foreign": s.foreign,
            "board_rx_errors": s.board_rx_errors,
            "invalid": dict(s.invalid),
            "watchdog_trips": s.watchdog_trips,
            "estop_presses": s.estop_presses,
            "encoder_faults": s.encoder_faults,
            "commands_sent": dict(s.commands_sent),
            "commands_dropped": dict(s.commands_dropped),
            "send_errors": s.send_errors,
            "effort_clamped": list(s.effort_clamped),
            "joint_guard": list(s.joint_guard),
            "rated_cap": list(self.rated_cap),
            "speed_guard_trips": s.speed_guard_trips,
            "command_timeouts": s.command_timeouts,
            "timeout_ticks": s.timeout_ticks,
            "lockstep_timeouts": s.lockstep_timeouts,
            "silence_disables": self.silence_disables,
            "backlog_skipped": 0,  # the core loop's counters, not the logic's
            "external_waits": 0,
            "external_wait_timeouts": 0,
            "crtk_efforts": 0,  # the random streams send no CRTK effort (test_crtk.py does)
            "external_reused": self.external_reused,
            "reclaims": self.reclaims,
            "contention_backoffs": self.contention_backoffs,
            "faults": dict(s.faults),
            "freshness": dict(freshness),
        }


class RandomBoard:
    """A board as protocol.md describes it (watchdog, e-stop latch, amplifier enable, cmd_seq),
    driven by the commands the driver sends, with random events: e-stop presses, encoder faults,
    reserved status bits, buttons, rx_errors, emulator stalls (tick_us jumps), reboots (seq and
    tick_us start again), motion that reaches the joint guards and, rarely, the speed guard."""

    def __init__(self, rng: random.Random, jpc: np.ndarray, lower: np.ndarray, upper: np.ndarray):
        self.rng = rng
        self.seq = U32 - rng.randint(300, 1500)  # wraps 2^32-1 -> 1 early in the run
        self.tick_us = rng.randint(10**6, 10**9)
        self.lower = np.floor(lower / jpc).astype(int)
        self.upper = np.ceil(upper / jpc).astype(int)
        self.counts = np.zeros(3, dtype=int)
        self.target = np.zeros(3, dtype=int)
        self.max_step = np.array([3, 3, 40])  # counts per tick, below the speed limit
        self.cmd_seq = 0
        self.last_accepted = 0
        self.enabled = False
        self.tripped = False
        self.estop = 0  # ticks left pressed
        self.estop_latched = False
        self.encoder_fault = 0
        self.quiet = 0
        self.wrapped = False
        self.reboots = 0
        self.inbox: list[Command] = []

    def receive(self, command: Command) -> None:
        self.inbox.append(command)

    def tick(self, reboot: bool = False) -> bytes:
        rng = self.rng
        fresh = False
        for command in self.inbox:
            if (
                self.last_accepted
                and not seq_newer(command.seq, self.last_accepted)
                and not command.flags & FLAG_RESET_FAULT
            ):
                continue  # stale
            reset_enable = command.flags & FLAG_RESET_FAULT and command.flags & FLAG_ENABLE
            if self.tripped and not reset_enable:
                continue
            self.last_accepted = command.seq
            self.cmd_seq = command.seq
            fresh = True
            if reset_enable:
                self.tripped = False
                if not self.estop:
                    self.estop_latched = False
            self.enabled = (
                bool(command.flags & FLAG_ENABLE) and not self.estop and not self.estop_latched
            )
        self.inbox.clear()
        if fresh:
            self.quiet = 0
        else:
            self.quiet += 1
            if self.enabled and self.quiet >= 20:
                self.enabled = False
                self.tripped = True
        if self.estop == 0 and rng.random() < 0.001:
            self.estop = rng.randint(5, 100)
        if self.estop:
            self.estop -= 1
            self.enabled = False
            self.estop_latched = True
        if self.encoder_fault == 0 and rng.random() < 0.0007:
            self.encoder_fault = rng.randint(5, 60)
        self.encoder_fault = max(0, self.encoder_fault - 1)
        # motion: toward a random target (sometimes past the joint guards), rarely a jump
        if rng.random() < 0.004:
            self.target = np.array(
                [
                    rng.choice(
                        (rng.randint(lo, hi), lo + rng.randint(-20, 30), hi + rng.randint(-30, 20))
                    )
                    for lo, hi in zip(self.lower, self.upper)
                ]
            )
        self.counts = self.counts + np.clip(
            self.target - self.counts, -self.max_step, self.max_step
        )
        if rng.random() < 0.0015:
            self.counts[rng.randrange(3)] += rng.choice((-1, 1)) * 400  # speed guard
        # the board's clock and seq
        if self.wrapped and (reboot or rng.random() < 0.0002):
            # a rebooted board: seq starts again, far behind the newest (out of the tracker's
            # window: a resync after 8 STATEs), and so does tick_us
            self.reboots += 1
            self.seq = (self.seq - rng.randint(3000, 1 << 30)) % U32 or 1
            self.tick_us = rng.randint(1000, 10**5)
            self.last_accepted = self.cmd_seq = 0
            self.enabled = self.tripped = self.estop_latched = False
        else:
            nxt = seq_next(self.seq)
            self.wrapped |= nxt < self.seq
            self.seq = nxt
            self.tick_us += 1000 + (
                rng.randint(5_000, 80_000) if rng.random() < 0.002 else 0
            )  # a stall
        status = (STATUS_ENABLED if self.enabled else 0) | (STATUS_WATCHDOG if self.tripped else 0)
        status |= (STATUS_ESTOP if self.estop else 0) | (
            STATUS_ENCODER_FAULT if self.encoder_fault else 0
        )
        if rng.random() < 0.01:
            status |= rng.randrange(16, 1 << 16) & ~0xF  # reserved bits: ignored
        rx_errors = rng.choice((0, 0, 0, 1, 3, 255)) if rng.random() < 0.02 else 0
        return encode_state(
            State(
                self.seq,
                self.tick_us,
                tuple(int(c) for c in self.counts),
                self.cmd_seq,
                status,
                rng.randrange(4),
                rx_errors,
            )
        )


def corrupt(rng: random.Random, data: bytes) -> bytes:
    """One of the protocol's rejection reasons, or a valid STATE with seq 0."""
    kind = rng.randrange(7)
    if kind == 0:
        return data[: rng.randrange(8)]  # short
    if kind == 1:
        return bytes([data[0] ^ 0x01]) + data[1:]  # magic
    if kind == 2:
        return data[:2] + bytes([rng.choice((0, 2, 9))]) + data[3:]  # version
    if kind == 3:
        return data[:3] + bytes([rng.choice((0, 2, 7))]) + data[4:]  # type
    if kind == 4:
        return (
            data + bytes(rng.randrange(1, 4))
            if rng.random() < 0.5
            else data[: rng.randrange(8, 40)]
        )  # length
    if kind == 5:
        i = rng.randrange(8, 36)
        return data[:i] + bytes([data[i] ^ (1 << rng.randrange(8))]) + data[i + 1 :]  # crc
    body = data[:4] + (0).to_bytes(4, "little") + data[8:36]  # seq 0
    return body + zlib.crc32(body).to_bytes(4, "little")


def assert_same_sample(native: dict | None, oracle, where: str) -> None:
    if oracle is None:
        assert native is None, where
        return
    assert native is not None, where
    assert (native["seq"], native["stamp_ns"], native["tick_us"], native["tick_time_ns"]) == (
        oracle.seq,
        oracle.stamp_ns,
        oracle.tick_us,
        oracle.tick_time_ns,
    ), where
    # counts x joint_per_count (the same IEEE product) and code x effort_per_code: exact
    assert native["position"] == oracle.position.tolist(), where
    assert native["effort"] == oracle.effort.tolist(), where
    # the velocity filter: the same arithmetic, but its gains for a step of k ticks come from
    # glibc's exp/cos in C++ and numpy's (AVX-512 here) in the oracle, which differ in the last
    # bit for some k (alpha for 2 ticks at the default damping, 1 ulp). The observer is stable,
    # so the difference stays at rounding level: over these streams 85 % of the samples are
    # bit-identical, the largest difference is 7e-14 (rad/s or m/s), 4e-12 relative where
    # |v| > 1e-3. The tolerance (1e-9 relative + 1e-12) is far below one count per tick
    # (0.63 rad/s, 1.5 mm/s) and below anything a guard decision could hinge on.
    np.testing.assert_allclose(
        native["velocity"], oracle.velocity, rtol=1e-9, atol=1e-12, err_msg=where
    )
    assert (native["operating_state"], native["status"], native["buttons"]) == (
        oracle.operating_state,
        oracle.status,
        oracle.buttons,
    ), where


def assert_same_command(native: dict | None, oracle, where: str) -> None:
    if oracle is None:
        assert native is None, where
        return
    assert native is not None, f"{where}: oracle sent {oracle.kind}"
    got = (
        native["kind"],
        native["seq"],
        native["state_seq"],
        tuple(native["dac"]),
        native["flags"],
    )
    assert got == (
        oracle.kind,
        oracle.command.seq,
        oracle.command.state_seq,
        tuple(oracle.command.dac),
        oracle.command.flags,
    ), where
    assert native["data"] == oracle.data and native["effort"] == oracle.effort.tolist(), where


def run_differential(seed: int, ticks: int, params: dict) -> tuple[dict, RandomBoard]:
    """Drive the native logic and the oracle with the same random stream; compare after every
    call. Returns the native counters and the board (for coverage checks)."""
    rng = random.Random(seed)
    settings, config = driver_config(params)
    native = _native.DriverLogic(config)
    oracle = NewRuleOracle(settings, tuple(config.rated_dac_limit))
    jpc = DriveTrain(settings.calibration).joint_per_count
    board = RandomBoard(rng, jpc, settings.joint_lower, settings.joint_upper)
    lockstep = settings.lockstep
    mono = 10**12
    wall = 1_700_000_000 * 10**9
    in_flight: list[tuple[int, bytes, bool]] = []  # (tick due, datagram, from the board)
    recent = []  # the last accepted samples (oracle's)
    mode, mode_left, lag = "idle", 0, 0
    active = True
    native.set_active(True, mono)
    oracle.set_active(True, mono)
    rejected_or_broken = 0

    def send_to_board(out_native, out_oracle, where):
        assert_same_command(out_native, out_oracle, where)
        if out_native is not None and rng.random() > 0.005:  # a COMMAND lost on the way
            board.receive(decode_command(out_native["data"]))

    def check(where):
        assert native.operating_state == oracle.operating_state, where
        assert native.fault_reason == oracle.fault_reason, where
        assert native.board_status == oracle._status, where
        assert native.link_up(mono) == oracle.link_up(mono), where
        assert native.take_state_change() == oracle.take_state_change(), where
        assert native.stats() == oracle.stats_dict(), where

    for tick in range(ticks):
        where = f"seed {seed} tick {tick}"
        # ---- time: 1 ms per tick with jitter; now and then the host stalls (link timeout)
        step = MS + rng.randint(-200_000, 200_000)
        if rng.random() < 0.0015:
            step += rng.randint(100, 400) * MS
        mono += step
        wall += step
        # ---- the board's tick and the network
        if 700 <= tick % 1500 < 725:  # no COMMAND reaches the board: watchdog
            board.inbox.clear()
        data = board.tick(reboot=tick == ticks // 2)
        # no STATE reaches the host: link lost (long enough for the hellos that follow); every
        # other cycle a second, short one soon after: a young stream lost (rule 7's contention)
        outage = 1200 <= tick % 2500 < 1200 + 400 + (seed % 100) or (
            (tick // 2500) % 2 == 1 and 1950 <= tick % 2500 < 2100
        )
        if not outage and rng.random() >= 0.03:  # lost
            due = tick + (rng.randint(1, 6) if rng.random() < 0.03 else 0)  # reordered
            in_flight.append((due, corrupt(rng, data) if rng.random() < 0.02 else data, True))
        if rng.random() < 0.02:
            in_flight.append((tick + rng.randint(0, 3), data, True))  # duplicated
        if rng.random() < 0.01:
            in_flight.append((tick, data, False))  # foreign
        batch = [item for item in in_flight if item[0] <= tick]
        in_flight = [item for item in in_flight if item[0] > tick]
        newest_native = newest_oracle = None
        for _due, datagram, from_board in batch:
            receive_ns = (
                wall
                + int(rng.expovariate(1 / 60_000))
                + (rng.randint(1, 3) * MS if rng.random() < 0.01 else 0)
            )
            sample_native = native.on_datagram(datagram, from_board, receive_ns, mono)
            sample_oracle = oracle.on_datagram(datagram, from_board, receive_ns, mono)
            assert_same_sample(sample_native, sample_oracle, where)
            if sample_oracle is not None:
                newest_native, newest_oracle = sample_native, sample_oracle
                recent = (recent + [sample_oracle])[-12:]
        # ---- the controller's mode: idle, in-core, external (some lag), external that breaks
        if mode_left <= 0:
            modes = ("idle", "incore", "external", "external", "lagging", "broken")
            mode = "incore" if tick == 0 else rng.choice(modes)  # every stream has each source
            mode_left, lag = rng.randint(30, 600), rng.randint(0, 5)
        mode_left -= 1
        # ---- answer the newest STATE of the batch (the core loop's rule)
        if newest_oracle is not None:
            seq = newest_oracle.seq
            timed_out = False
            awaiting = native.awaiting_external(seq, mono)
            assert awaiting == oracle.awaiting_external(seq, mono), where
            if awaiting:
                # the loop waits for the controller: it answers this STATE, or times out
                if mode in ("external", "broken") and rng.random() < 0.8:
                    effort = tuple(
                        rng.uniform(-1.3, 1.3) * limit for limit in settings.effort_limit
                    )
                    native.offer_effort(newest_oracle.stamp_ns, effort, "", mono)
                    oracle.offer_effort(newest_oracle.stamp_ns, effort, "", mono)
                    awaiting = native.awaiting_external(seq, mono)
                    assert awaiting == oracle.awaiting_external(seq, mono), where
                timed_out = awaiting and lockstep  # real time: the newest effort as usual
            in_core = None
            if mode == "incore" and rng.random() < 0.95:
                in_core = tuple(rng.uniform(-1.3, 1.3) * limit for limit in settings.effort_limit)
                if rng.random() < 0.06:  # (since issue 26 the only source of zero_rejected)
                    in_core = (float("nan"), 0.0, 0.0)
                    rejected_or_broken += 1
            out_native = native.answer(newest_native["seq"], in_core, timed_out, mono)
            out_oracle = oracle.answer(newest_oracle, in_core, timed_out, mono)
            send_to_board(out_native, out_oracle, where)
        # ---- external controller: efforts for recent samples, after the answer (within the tick)
        if mode in ("external", "lagging", "broken") and recent and rng.random() < 0.9:
            index = max(
                0, len(recent) - 1 - (lag if mode == "lagging" else rng.choice((0, 0, 0, 1)))
            )
            target = recent[index]
            stamp = (
                target.stamp_ns if rng.random() > 0.01 else target.stamp_ns + 1
            )  # unknown stamp
            effort = tuple(rng.uniform(-1.3, 1.3) * limit for limit in settings.effort_limit)
            error = ""
            if mode == "broken" and rng.random() < 0.1:
                rejected_or_broken += 1
                if rng.random() < 0.5:
                    error = "effort has 2 entries, expected 3 [phi, psi, d]"
                else:
                    effort = (0.0, float(rng.choice(("nan", "inf", "-inf"))), 0.0)
            repeats = 2 if rng.random() < 0.03 else 1  # duplicate
            for _ in range(repeats):
                native.offer_effort(stamp, effort, error, mono)
                oracle.offer_effort(stamp, effort, error, mono)
            if rng.random() < 0.02 and len(recent) > 2:  # superseded
                native.offer_effort(recent[-3].stamp_ns, effort, "", mono)
                oracle.offer_effort(recent[-3].stamp_ns, effort, "", mono)
        # ---- requests, housekeeping, lifecycle
        request = None
        phase = tick % 2500
        if (tick // 2500) % 2 == 1 and (1150 <= phase < 1300 or 1900 <= phase < 2100):
            # disabled (and left so) when an established stream pauses (rule 7's reclaim) and
            # when the young one after it is lost (rule 7's contention)
            request = "request_disable" if phase in (1150, 1900) else None
        elif rng.random() < 0.03:
            request = {"FAULT": "request_reset_fault", "DISABLED": "request_enable"}.get(
                oracle.operating_state
            )
        elif rng.random() < 0.004:
            request = rng.choice(("request_enable", "request_reset_fault", "request_disable"))
        if request is not None:
            assert getattr(native, request)(mono) == getattr(oracle, request)(mono), where
        if tick % 10 == 0:
            send_to_board(native.housekeeping(mono), oracle.housekeeping(mono), where)
        if rng.random() < 0.0008:
            send_to_board(native.stop_command(mono), oracle.stop_command(mono), where)
        if rng.random() < 0.0005 or (not active and rng.random() < 0.05):
            active = not active
            native.set_active(active, mono)
            oracle.set_active(active, mono)
        check(where)
    return native.stats(), board


def settings_age(params: dict) -> int:
    return driver_config(params)[0].max_command_age


DIFFERENTIAL_CASES = {
    # name: (params, ticks); the seeds are fixed: a failure is reproducible by its seed and tick
    "realtime": ({"silence_disable": 0.15}, 12_000),
    "realtime_no_wait": ({"silence_disable": 0.15, "external_wait": 0.0}, 12_000),
    "realtime_age1_short_timeout": (
        {
            "max_command_age": 1,
            "command_timeout": 0.004,
            "silence_disable": 0.05,
            "keepalive_period": 0.03,
            "enable_timeout": 0.01,
        },
        8_000,
    ),
    # (the link judged as in real time, so that the random stream loses it: the oracle knows no
    # lockstep_link_timeout)
    "lockstep": (
        {
            "lockstep": True,
            "lockstep_link_timeout": 0.1,
            "command_timeout": 0.006,
            "silence_disable": 0.1,
        },
        10_000,
    ),
    # a calibration override the rated cap must correct (5 N needs twice the rated code)
    "rated_cap": ({"torque_constant": [0.0085, 0.0255, 0.0095], "silence_disable": 0.3}, 10_000),
}


@pytest.mark.parametrize("case", sorted(DIFFERENTIAL_CASES))
@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.slow
def test_native_logic_matches_the_oracle_on_random_streams(case, seed):
    params, ticks = DIFFERENTIAL_CASES[case]
    stats, board = run_differential(
        seed * 1000 + sorted(DIFFERENTIAL_CASES).index(case), ticks, params
    )
    # coverage: the stream exercised what it is meant to (else the comparison proves little)
    assert board.wrapped and board.reboots >= 1
    for key in (
        "lost",
        "duplicated",
        "reordered",
        "resyncs",
        "foreign",
        "board_rx_errors",
        "watchdog_trips",
        "estop_presses",
        "encoder_faults",
        "command_timeouts",
        "timeout_ticks",
    ):
        assert stats[key] > 0, key
    assert set(stats["invalid"]) == {"short", "magic", "version", "type", "length", "crc", "seq0"}
    assert {"control", "zero", "zero_rejected", "keepalive", "hello"} <= set(
        stats["commands_sent"]
    )
    assert {"invalid", "unknown_stamp", "too_old", "duplicate"} <= set(stats["commands_dropped"])
    if not params.get("lockstep"):  # two hosts on one board: both sides of rule 7's inference
        assert stats["reclaims"] > 0
        assert stats["contention_backoffs"] > 0 or case != "realtime"
    assert {"estop", "encoder_fault", "link", "speed", "watchdog"} <= set(stats["faults"])
    assert sum(stats["effort_clamped"]) > 0 and sum(stats["joint_guard"]) > 0
    assert len(stats["freshness"]) >= 3
    if params.get("lockstep"):
        # the loop waits for the answer to each STATE, so a kept effort is never re-sent
        assert stats["lockstep_timeouts"] > 0 and "zero_lockstep" in stats["commands_sent"]
    elif settings_age(params) >= 2:
        # an effort answering the next STATE is 1 old there: with max_command_age 1 it is never
        # re-sent, and one older than the kept effort is already too old
        assert stats["external_reused"] > 0 and "superseded" in stats["commands_dropped"]
    if case == "rated_cap":
        assert stats["rated_cap"][0] > 0 and stats["rated_cap"][2] > 0
