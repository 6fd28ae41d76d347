"""The native driver logic from STATE to measurement (``_native.DriverLogic``, fed datagrams,
times passed in): sequence tracking, the clock mapping, the velocity filter against an
independent state-space form, counts to joints, invalid and foreign datagrams, emulator stalls.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from arash_driver import _native
from arash_driver.protocol import (
    State,
    encode_state,
    seq_next,
)
from arash_driver.settings import (
    DriverCoreError,
)
from arash_driver.velocity import VelocityFilter

from fixtures.driver_logic import U32, MS, ZERO, CPR, JOINT_PER_REV, Feed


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
    """Regression (native/driver/filters.cpp): "seen" meant "among the last 1024 seqs remembered", and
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
