"""Unit tests of arash_driver.driver_core (no sockets, no rclpy): settings, sequence tracking,
clock mapping, velocity filter, safety path, stamp -> seq, freshness, operating states."""

from __future__ import annotations

import math

import numpy as np
import pytest

import driver_oracle as driver_core
from arash_driver.calibration import DriveTrain
from arash_driver.settings import DriverSettings, default_parameters, load_parameters_file, driver_parameters_path
from driver_oracle import (
    STATE_DISABLED,
    STATE_ENABLED,
    STATE_FAULT,
    ClockMapper,
    DriverCore,
    DriverCoreError,
    DriverSettings,
    RollingWindow,
    SequenceTracker,
    ThrottledLog,
    VelocityFilter,
)
from arash_driver.protocol import (
    FLAG_ENABLE,
    FLAG_RESET_FAULT,
    STATUS_ENABLED,
    STATUS_ENCODER_FAULT,
    STATUS_ESTOP,
    STATUS_WATCHDOG,
    State,
    decode_command,
    encode_state,
)
from arash_dynamics.config import ConsoleConfig, MechanismConfig

U32 = 1 << 32
BOARD = ("127.0.0.1", 7701)
MS = 1_000_000


# ------------------------------------------------------------------ settings
def test_defaults_come_from_console_and_mechanism_yaml():
    console, mechanism = ConsoleConfig.load(), MechanismConfig.load()
    settings = DriverSettings.from_parameters()
    np.testing.assert_array_equal(settings.effort_limit, console.effort_limit)
    np.testing.assert_array_equal(settings.velocity_limit, console.velocity_limit)
    np.testing.assert_array_equal(settings.joint_lower, mechanism.workspace_lower)
    np.testing.assert_array_equal(settings.joint_upper, mechanism.workspace_upper)
    np.testing.assert_array_equal(settings.calibration.counts_per_motor_rev, console.calibration.counts_per_motor_rev)
    assert settings.command_timeout_ticks == 10
    # driver.yaml is a ROS 2 params file and does not repeat console.yaml's numbers
    params = load_parameters_file(driver_parameters_path())
    assert "effort_limit" not in params and "counts_per_motor_rev" not in params
    assert params["board_port"] == 7701 and params["autostart"] is True
    assert set(params) < set(default_parameters())


def test_encoder_scale_multiplies_counts_per_rev():
    settings = DriverSettings.from_parameters({"encoder_scale": 4})
    np.testing.assert_array_equal(settings.calibration.counts_per_motor_rev, [8000, 8000, 8192])
    assert DriveTrain(settings.calibration).joint_per_count[0] == pytest.approx(2 * math.pi / 5 / 8000)


def test_limits_may_be_lowered_never_raised():
    lowered = DriverSettings.from_parameters({"effort_limit": [0.2, 0.2, 2.0], "joint_upper": [0.5, 0.5, 0.01]})
    assert lowered.effort_limit.tolist() == [0.2, 0.2, 2.0]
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
        ({"velocity_filter_frequency": [50.0, 600.0, 50.0]}, "Nyquist"),
        ({"guard_margin": [1.0, 0.0, 0.0]}, "guard_margin"),
    ],
)
def test_bad_parameters_are_named(params, word):
    with pytest.raises(DriverCoreError, match=word):
        DriverCore(DriverSettings.from_parameters(params))


def test_operating_state_names_match_ros_common():
    from arash_dynamics import ros_common

    assert (STATE_DISABLED, STATE_ENABLED, STATE_FAULT) == (
        ros_common.STATE_DISABLED, ros_common.STATE_ENABLED, ros_common.STATE_FAULT)


# ------------------------------------------------------------------ sequence tracking
def test_sequence_new_lost_duplicate_reordered():
    tracker = SequenceTracker(window=64)
    kinds = [tracker.classify(s) for s in (10, 11, 14, 14, 12, 11, 15)]
    assert [k.kind for k in kinds] == ["new", "new", "new", "duplicate", "reordered", "duplicate", "new"]
    assert kinds[2].lost == 2          # 12 and 13 skipped
    assert kinds[4].lost == -1         # 12 came late: no longer lost
    assert tracker.newest == 15


def test_sequence_wrap_is_not_a_loss():
    tracker = SequenceTracker()
    assert tracker.classify(U32 - 2).kind == "new"
    assert tracker.classify(U32 - 1) == ("new", 0)
    assert tracker.classify(1) == ("new", 0)      # 0 is never sent
    assert tracker.classify(3) == ("new", 1)      # 2 lost
    tracker2 = SequenceTracker()
    tracker2.classify(U32 - 2)
    assert tracker2.classify(2) == ("new", 2)     # 2^32-1 and 1 lost across the wrap
    assert tracker2.classify(U32 - 1).kind == "reordered"
    with pytest.raises(DriverCoreError):
        tracker2.classify(0)


def test_sequence_resync_after_board_reboot():
    tracker = SequenceTracker(window=16, resync_after=3)
    for s in range(1000, 1100):
        tracker.classify(s)
    verdicts = [tracker.classify(s).kind for s in (1, 2, 3, 4)]
    assert verdicts == ["reordered", "reordered", "resync", "new"]
    assert tracker.newest == 4


def test_late_seq_older_than_the_stream_start_is_not_taken_off_lost():
    tracker = SequenceTracker()
    tracker.classify(100)
    assert tracker.classify(99) == ("reordered", 0)


# ------------------------------------------------------------------ clock mapping
def test_clock_mapping_ignores_jitter_and_follows_drift():
    rng = np.random.default_rng(3)
    mapper = ClockMapper(window=1.0)
    base = 1_700_000_000 * 10**9
    drift = 100e-6              # board clock 100 ppm slow
    errors, stamps = [], []
    for k in range(1, 10_000):
        tick_us = 1000 * k
        true_ns = base + int(tick_us * 1000 * (1 + drift))      # when the encoders were latched
        jitter = int(rng.exponential(200e3)) + (int(rng.uniform(1, 3) * MS) if k % 97 == 0 else 0)
        stamp = mapper.map(tick_us, true_ns + 30_000 + jitter)   # 30 us fixed transport delay
        stamps.append(stamp)
        if k > 1000:
            errors.append(stamp - true_ns)
    errors = np.array(errors)
    assert np.all(np.diff(stamps) > 0)
    # error = the fixed delay + the window's smallest jitter - the drift over (up to) one window;
    # a fixed offset would be 1 ms off after these 10 s of 100 ppm drift
    assert errors.min() >= 30_000 - drift * 1e9 - 1_000
    assert errors.max() < 30_000 + 20_000, errors.max()
    assert errors.std() < 40_000          # the jitter itself is ~200 us rms, with 1-3 ms outliers


def test_clock_mapping_fixed_and_restart():
    mapper = ClockMapper(window=1.0, fixed=True)
    first = mapper.map(1000, 5 * MS + 1000 * 1000)
    # wall time runs 3x slower than the board's: stamps still step by exactly one tick
    for k in range(2, 50):
        assert mapper.map(1000 * k, 5 * MS + 3 * k * MS) == first + (k - 1) * MS
    restarted = ClockMapper(window=1.0)
    restarted.map(10_000, 50 * MS)
    restarted.map(1_000, 60 * MS)          # tick went back: a rebooted board
    assert restarted.restarts == 1 and restarted.offset_ns == 60 * MS - 1_000_000


def test_clock_stamps_strictly_increase_when_a_new_minimum_arrives():
    mapper = ClockMapper(window=1.0)
    a = mapper.map(1000, 1000 * 1000 + 5 * MS)   # first sample 5 ms late
    b = mapper.map(2000, 2000 * 1000 + 0)        # on time: the offset drops by 5 ms
    assert b > a


# ------------------------------------------------------------------ velocity filter
def _filter_matrices(filt: VelocityFilter, dt: float):
    """Independent state-space form of the observer: s_k = A s_{k-1} + K y_k, s = [x, v]."""
    alpha, beta = (float(g[0]) for g in filt.gains(dt))
    predict = np.array([[1.0, dt], [0.0, 1.0]])
    gain = np.array([alpha, beta / dt])
    update = np.eye(2) - np.outer(gain, [1.0, 0.0])
    return update @ predict, gain


@pytest.mark.parametrize("freq, zeta", [(50.0, 1 / math.sqrt(2)), (30.0, 1.0), (80.0, 1.3)])
def test_velocity_filter_poles_are_the_discretised_continuous_ones(freq, zeta):
    filt = VelocityFilter(frequency=freq, damping=zeta)
    a, _ = _filter_matrices(filt, 0.001)
    w = 2 * math.pi * freq
    s_poles = np.roots([1, 2 * zeta * w, w * w])
    expected = np.sort_complex(np.exp(s_poles * 0.001))
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(a).astype(complex)), expected, atol=1e-9)


def test_velocity_filter_frequency_response_matches_transfer_function():
    filt = VelocityFilter(frequency=50.0, damping=1 / math.sqrt(2))
    dt = 0.001
    a, gain = _filter_matrices(filt, dt)
    for f in (2.0, 20.0, 50.0):
        z = np.exp(1j * 2 * math.pi * f * dt)
        h = (np.linalg.solve(np.eye(2) - a / z, gain))[1]        # V/Y at frequency f
        expected_amplitude = abs(h) / (2 * math.pi * f)           # per unit of true velocity
        filt.reset()
        t = np.arange(0, 2.0, dt)
        y = np.sin(2 * math.pi * f * t)
        v = np.array([filt.update([yy], dt)[0] for yy in y])
        tail = slice(len(t) // 2, None)
        amplitude = np.sqrt(2) * np.std(v[tail]) / (2 * math.pi * f)
        assert amplitude == pytest.approx(expected_amplitude, rel=0.01)
    # a 2nd-order low-pass of the velocity: -3 dB at f_n for zeta = 1/sqrt(2)
    z = np.exp(1j * 2 * math.pi * 50.0 * dt)
    h = np.linalg.solve(np.eye(2) - a / z, gain)[1] / (1j * 2 * math.pi * 50.0)
    assert abs(h) == pytest.approx(1 / math.sqrt(2), rel=0.05)


def test_velocity_filter_ramp_with_quantisation_and_lag():
    dt = 0.001
    filt = VelocityFilter(frequency=50.0, damping=1 / math.sqrt(2))
    count = 2 * math.pi / 10000      # phi: 0.628 mrad per count
    speed = 0.7345                   # rad/s, not a rational number of counts per tick
    t = np.arange(0, 4.0, dt)
    counts = np.floor(speed * t / count)
    v = np.array([filt.update([c * count], dt)[0] for c in counts])
    tail = v[1000:]
    assert abs(tail.mean() - speed) < 2e-3                  # no bias on a constant velocity
    predicted_noise = count / math.sqrt(12) * filt.noise_gain()[0]
    assert 0.3 * predicted_noise < tail.std() < 1.5 * predicted_noise
    naive = np.diff(counts * count) / dt
    assert tail.std() < naive[1000:].std() / 10            # far quieter than a one-tick difference
    # constant acceleration: the estimate is the true velocity delayed by lag()
    filt.reset()
    accel = 3.0
    v = np.array([filt.update([c * count], dt)[0] for c in np.floor(0.5 * accel * t**2 / count)])
    lag = filt.lag()[0]
    assert 0.003 < lag < 0.0045
    error = accel * t[1000:] - v[1000:]
    assert error.mean() == pytest.approx(accel * lag, rel=0.05)


def test_velocity_filter_gap_and_bad_input():
    filt = VelocityFilter(frequency=[50.0, 50.0, 50.0])
    filt.update([0.0, 0.0, 0.0], 0.001)
    for k in range(1, 300):
        filt.update([0.001 * k, 0.0, -0.0005 * k], 0.001)
    v = filt.update([0.001 * 310, 0.0, -0.0005 * 310], 0.011)    # 10 samples lost
    np.testing.assert_allclose(v, [1.0, 0.0, -0.5], atol=0.02)
    alpha, beta = filt.gains(10.0)                               # a long gap: the mean velocity
    np.testing.assert_allclose([alpha[0], beta[0]], [1.0, 1.0], atol=1e-9)
    with pytest.raises(DriverCoreError):
        filt.update([0.0, 0.0], 0.001)
    with pytest.raises(DriverCoreError):
        filt.update([0.0, float("nan"), 0.0], 0.001)
    with pytest.raises(DriverCoreError):
        filt.update([0.0, 0.0, 0.0], 0.0)
    with pytest.raises(DriverCoreError):
        VelocityFilter(frequency=0.0)


# ------------------------------------------------------------------ the core, fed datagrams
class Feed:
    """Drives a DriverCore with fabricated datagrams and a fake (explicit) clock."""

    def __init__(self, **params):
        params.setdefault("board_host", BOARD[0])
        params.setdefault("board_port", BOARD[1])
        self.core = DriverCore(DriverSettings.from_parameters(params))
        self.core.set_active(True)
        self.drive = self.core.drive_train
        self.seq = 0
        self.mono = 10**12
        self.wall = 1_700_000_000 * 10**9
        self.counts = (0, 0, 0)
        self.status = 0
        self.last_cmd_seq = 0
        self.tick_offset_us = 0   # an emulator stall: tick_us jumps by the real time, seq does not

    def state(self, *, seq=None, counts=None, status=None, cmd_seq=None, buttons=0, advance=True, rx_errors=0, source=BOARD):
        if advance:
            self.mono += MS
            self.wall += MS
        self.seq = self.seq + 1 if seq is None else seq
        if counts is not None:
            self.counts = counts
        if status is not None:
            self.status = status
        packet = State(self.seq, 1000 * self.seq + self.tick_offset_us, self.counts, self.last_cmd_seq if cmd_seq is None else cmd_seq,
                       self.status, buttons, rx_errors)
        return self.core.on_datagram(encode_state(packet), source, self.wall + 50_000, self.mono)

    def auto(self, sample):
        out = self.core.auto_command(sample, self.mono)
        if out is not None:
            self.last_cmd_seq = out.command.seq
        return out

    def command(self, effort, sample=None, **kwargs):
        sample = sample or self.core.latest
        out = self.core.command_from_effort(effort, self.mono, stamp_ns=sample.stamp_ns, **kwargs)
        if out is not None:
            self.last_cmd_seq = out.command.seq
        return out

    def enable(self):
        if not self.core.link_up(self.mono):
            self.state()
        ok, message = self.core.request_enable(self.mono)
        assert ok, message
        # the board answers the first ENABLE COMMAND with its amplifiers on
        sample = self.state()
        out = self.auto(sample)
        assert out.command.flags == FLAG_ENABLE | FLAG_RESET_FAULT
        self.status |= STATUS_ENABLED
        sample = self.state()
        return sample


def test_measurement_from_counts_and_foreign_invalid_duplicate_late():
    feed = Feed()
    sample = feed.state(counts=(1389, -2500, 40961))
    np.testing.assert_allclose(sample.position, np.array([1389, -2500, 40961]) * feed.drive.joint_per_count)
    assert sample.position[0] == pytest.approx(1389 * 2 * math.pi / (2000 * 5))
    assert sample.position[2] == pytest.approx(40961 * 0.00314159 / 2048)
    assert feed.state(source=("127.0.0.1", 7702)) is None
    assert feed.core.on_datagram(b"\x41\x52\x01", BOARD, 0, feed.mono) is None
    good = encode_state(State(feed.seq + 1, 1000 * (feed.seq + 1), (0, 0, 0)))
    assert feed.core.on_datagram(good[:-1] + bytes([good[-1] ^ 1]), BOARD, 0, feed.mono) is None
    assert feed.state(seq=2) is not None
    assert feed.state(seq=2) is None                        # duplicate
    assert feed.state(seq=5) is not None                    # 3, 4 lost
    assert feed.state(seq=4) is None                        # late
    assert feed.state(seq=6, rx_errors=3) is not None
    stats = feed.core.stats
    assert (stats.foreign, stats.duplicated, stats.reordered, stats.lost, stats.states) == (1, 1, 1, 1, 4)
    assert stats.invalid == {"short": 1, "crc": 1}
    assert stats.board_rx_errors == 3


def test_emulator_stall_pauses_tick_time_and_velocity_but_not_the_stamp():
    """console.md: a stalled emulator pauses its world while tick_us jumps by the real time; the
    velocity filter and tick_time_ns count ticks (seq), so neither sees the axes stop."""
    feed = Feed()
    step = np.array([3, -2, 5])                                   # counts per tick: a moving console
    for k in range(200):
        sample = feed.state(counts=tuple(int(x) for x in step * k))
    before = sample
    expected = step * feed.drive.joint_per_count / 1e-3
    np.testing.assert_allclose(before.velocity, expected, rtol=1e-6)
    stall_ms = 85
    feed.tick_offset_us += stall_ms * 1000
    feed.mono += stall_ms * MS
    feed.wall += stall_ms * MS
    after = feed.state(counts=tuple(int(x) for x in step * 200))  # one tick of motion after the pause
    assert (after.stamp_ns - before.stamp_ns) == pytest.approx((stall_ms + 1) * MS, abs=0.1 * MS)
    assert after.tick_time_ns - before.tick_time_ns == MS
    np.testing.assert_allclose(after.velocity, expected, rtol=1e-6)
    feed.mono += 2 * MS
    feed.wall += 2 * MS
    lost = feed.state(seq=feed.seq + 3, counts=tuple(int(x) for x in step * 203))   # 2 STATEs lost
    assert lost.tick_time_ns - after.tick_time_ns == 3 * MS
    assert lost.stamp_ns - after.stamp_ns == 3 * MS
    np.testing.assert_allclose(lost.velocity, expected, rtol=1e-6)


def test_effort_to_dac_follows_console_md():
    feed = Feed()
    feed.enable()
    effort = np.array([0.2, -0.35, 1.7])
    out = feed.command(effort)
    assert out.kind == "control" and out.command.flags == FLAG_ENABLE
    # console.md: motor torque = tau / n (phi, psi), f_d * 0.00314159 / (2 pi) (d); current = / k_t
    torque = np.array([0.2 / 5, -0.35 / 5, 1.7 * 0.00314159 / (2 * math.pi)])
    current = torque / np.array([0.0255, 0.0255, 0.0190])
    expected = np.round(32767 * current / np.array([4.0, 4.0, 2.0])).astype(int)
    assert list(out.command.dac) == expected.tolist()
    assert decode_command(out.data) == out.command
    # the effort in force reported with the next STATE is that set-point, DAC-quantised
    sample = feed.state()
    np.testing.assert_allclose(sample.effort, feed.drive.dac_to_effort(expected))
    np.testing.assert_allclose(sample.effort, effort, atol=2e-4)


def test_effort_clamp_and_joint_limit_guard():
    feed = Feed(guard_margin=[0.02, 0.02, 0.001])
    feed.enable()
    out = feed.command([1.0, -0.7, 6.0])
    np.testing.assert_allclose(out.effort, [0.5, -0.5, 5.0], atol=3e-3)
    assert np.all(np.abs(out.effort) <= [0.5, 0.5, 5.0])     # DAC rounding never exceeds a limit
    assert feed.core.stats.effort_clamped == [1, 1, 1]
    # near the upper limit of phi and the lower limit of d: pushing out is zeroed, pulling in is not
    feed = Feed(guard_margin=[0.02, 0.02, 0.001])
    jpc = feed.drive.joint_per_count
    near = (int((math.radians(45) - 0.01) / jpc[0]), 0, int((-0.027 + 0.0005) / jpc[2]))
    feed.state(counts=near)
    sample = feed.enable()
    half_code = feed.drive.effort_per_code / 2 + 1e-12
    out = feed.command([0.3, 0.3, -2.0], sample)
    assert np.all(np.abs(out.effort - [0.0, 0.3, 0.0]) <= half_code)
    out = feed.command([-0.3, 0.3, 2.0], feed.state())
    assert np.all(np.abs(out.effort - [-0.3, 0.3, 2.0]) <= half_code)
    assert feed.core.stats.joint_guard == [1, 0, 1]
    assert any("joint-limit guard" in text for _l, text in feed.core.drain_logs())


def test_speed_guard_faults_while_enabled():
    feed = Feed()
    feed.enable()
    step = 8   # counts per tick on phi: 5.0 rad/s > 3.49
    for k in range(1, 40):
        sample = feed.state(counts=(step * k, 0, 0))
        feed.auto(sample)
        if feed.core.operating_state == STATE_FAULT:
            break
    assert feed.core.operating_state == STATE_FAULT
    assert "speed guard" in feed.core.fault_reason and "qd_phi" in feed.core.fault_reason
    assert feed.core.stats.speed_guard_trips == 1
    out = feed.auto(feed.state())
    assert out is None or (out.command.flags & FLAG_ENABLE) == 0


def test_stamp_to_seq_and_command_drops():
    feed = Feed(max_command_age=2)
    feed.enable()
    samples = [feed.state() for _ in range(5)]
    assert feed.core.seq_of_stamp(samples[2].stamp_ns) == samples[2].seq
    assert feed.command([0.1, 0, 0], samples[0]) is None               # 4 samples old
    assert feed.core.stats.commands_dropped["too_old"] == 1
    assert feed.core.command_from_effort([0.1, 0, 0], feed.mono, stamp_ns=123) is None
    assert feed.core.stats.commands_dropped["unknown_stamp"] == 1
    assert feed.command([0.1, 0, 0], samples[3]).command.state_seq == samples[3].seq
    assert feed.command([0.1, 0, 0], samples[3]) is None               # a second one for that STATE
    assert feed.core.stats.commands_dropped["duplicate"] == 1
    assert feed.command([0.1, 0, 0], samples[4]) is not None
    assert feed.command([0.1, 0, 0], samples[3]) is None
    assert feed.command([0.1, 0, 0], samples[2]) is None               # older than an answered one
    assert feed.core.stats.commands_dropped["superseded"] == 1


def test_rejected_command_gives_zero_current_at_once():
    feed = Feed()
    feed.enable()
    feed.command([0.3, 0.0, 0.0])
    sample = feed.state()
    out = feed.command(None, sample, error="effort has a non-finite entry")
    assert out.kind == "zero_rejected" and out.command.dac == (0, 0, 0) and out.command.state_seq == sample.seq
    assert feed.command([float("inf"), 0, 0], feed.state()).kind == "zero_rejected"
    assert feed.command([0.1, 0.2], feed.state()).kind == "zero_rejected"
    assert feed.core.stats.commands_dropped["invalid"] == 3
    # when the STATE was already answered, the zero goes with the next STATE
    sample = feed.state()
    feed.command([0.1, 0, 0], sample)
    assert feed.command(None, sample, error="bad names") is None
    out = feed.auto(feed.state())
    assert out.kind == "zero_rejected"


def test_freshness_from_cmd_seq():
    feed = Feed()
    feed.enable()
    before = feed.core.stats.freshness.copy()
    for _ in range(10):
        sample = feed.state()
        feed.command([0.05, 0, 0], sample)          # answered within the tick: in force next tick
    for _ in range(3):
        feed.state()                                 # no new command: the same one stays in force
    fresh = feed.core.stats.freshness - before
    # the first STATE of the loop still has enable()'s zero COMMAND in force (2 old); the last
    # command stays in force for the three STATEs after the loop (1, 2, 3 old)
    assert fresh == {1: 10, 2: 2, 3: 1}


def test_auto_commands_keepalive_zero_and_command_timeout():
    feed = Feed(keepalive_period=0.1, command_timeout=0.01)
    kinds = [getattr(feed.auto(feed.state()), "kind", None) for _ in range(250)]
    assert kinds.count("keepalive") == 3           # 10 Hz while disabled and idle
    sample = feed.enable()
    assert feed.auto(sample).kind == "zero"         # enabled, nobody commands: every STATE
    feed.command([0.1, 0, 0], feed.state())
    answers = []
    for _ in range(20):
        answers.append(getattr(feed.auto(feed.state()), "kind", None))
    # the controller may answer for 10 ms; then zero current every STATE, one timeout episode
    assert answers[:9] == [None] * 9 and answers[10:] == ["zero"] * 10
    assert feed.core.stats.command_timeouts == 1
    assert any("command timeout" in text for _l, text in feed.core.drain_logs())


def test_lockstep_counts_ticks_and_answers_every_state():
    feed = Feed(lockstep=True, command_timeout=0.005)
    for _ in range(5):
        assert feed.auto(feed.state()).kind == "keepalive"
    feed.enable()
    feed.command([0.1, 0, 0], feed.state())
    waited = []
    for _ in range(8):
        sample = feed.state(advance=False)   # wall time does not matter in lock-step
        waited.append(feed.core.awaiting_controller(sample.seq, feed.mono))
        if waited[-1]:
            assert feed.auto(sample) is None
            out = feed.core.lockstep_fallback(sample.seq, feed.mono)
            assert out.kind == "zero_lockstep"
        else:
            assert feed.auto(sample).kind == "zero"
    assert waited == [True] * 5 + [False] * 3
    assert feed.core.stats.lockstep_timeouts == 5


def test_hello_before_the_first_state_and_link_loss():
    feed = Feed(link_timeout=0.1)
    hellos = []
    for _ in range(25):
        feed.mono += 20 * MS
        out = feed.core.housekeeping(feed.mono)
        if out is not None:
            hellos.append(out)
    assert len(hellos) == 5                           # 10 Hz for 0.5 s
    assert all(h.command.state_seq == 0 and h.command.flags == FLAG_RESET_FAULT for h in hellos)
    feed.state()
    assert feed.core.housekeeping(feed.mono) is None
    feed.mono += 150 * MS
    assert feed.core.housekeeping(feed.mono).kind == "hello"
    assert feed.core.operating_state == STATE_FAULT and "link lost" in feed.core.fault_reason
    ok, message = feed.core.request_reset_fault(feed.mono)
    assert not ok and "link" in message
    feed.state()
    assert feed.core.request_reset_fault(feed.mono)[0]


def test_state_machine_enable_disable_watchdog_reset():
    feed = Feed(enable_timeout=0.005)
    assert feed.core.take_state_change() == STATE_DISABLED
    ok, message = feed.core.request_enable(feed.mono)
    assert not ok and "board" in message                   # no STATE yet
    feed.state()
    sample = feed.enable()
    assert feed.core.operating_state == STATE_ENABLED == sample.operating_state
    assert feed.auto(sample).command.flags == FLAG_ENABLE  # confirmed: no RESET_FAULT any more
    assert feed.core.request_enable(feed.mono) == (True, "already enabled")
    # the board's watchdog trips
    feed.state(status=STATUS_WATCHDOG)
    assert feed.core.operating_state == STATE_FAULT and "watchdog" in feed.core.fault_reason
    assert feed.core.stats.watchdog_trips == 1
    out = feed.auto(feed.state())
    assert out.command.flags == 0 and out.command.dac == (0, 0, 0)
    ok, message = feed.core.request_enable(feed.mono)
    assert not ok and "reset_fault" in message
    ok, message = feed.core.request_reset_fault(feed.mono)
    assert ok and feed.core.operating_state == STATE_DISABLED
    out = feed.auto(feed.state())               # RESET_FAULT goes out once, ENABLE clear
    assert out.command.flags == FLAG_RESET_FAULT
    for _ in range(5):
        feed.state()                           # the latched bit stays: acknowledged, no new FAULT
    assert feed.core.operating_state == STATE_DISABLED
    assert feed.core.request_enable(feed.mono)[0]
    out = feed.auto(feed.state())
    assert out.command.flags == FLAG_RESET_FAULT | FLAG_ENABLE   # clears the board's trip
    feed.state(status=STATUS_ENABLED)
    assert feed.core.request_disable(feed.mono)[0] and feed.core.operating_state == STATE_DISABLED
    assert feed.core.request_reset_fault(feed.mono)[0] is False
    # enabling without the board confirming: FAULT after enable_timeout ticks
    feed.status = 0
    feed.core.request_enable(feed.mono)
    for _ in range(7):
        feed.auto(feed.state())
    assert feed.core.operating_state == STATE_FAULT and "did not enable" in feed.core.fault_reason


def test_estop_and_encoder_fault_and_amplifiers_off():
    feed = Feed()
    feed.enable()
    feed.state(status=STATUS_ESTOP)
    assert feed.core.operating_state == STATE_FAULT and "e-stop" in feed.core.fault_reason
    ok, message = feed.core.request_reset_fault(feed.mono)
    assert not ok and "still pressed" in message
    feed.state(status=0)
    assert feed.core.request_reset_fault(feed.mono)[0]
    feed.state(status=STATUS_ENCODER_FAULT)
    assert feed.core.operating_state == STATE_FAULT and "encoder" in feed.core.fault_reason
    assert not feed.core.request_reset_fault(feed.mono)[0]
    feed.state(status=0)
    assert feed.core.request_reset_fault(feed.mono)[0]
    feed.enable()
    feed.state(status=0)       # amplifiers off without a reason bit
    assert feed.core.operating_state == STATE_FAULT and "turned the amplifiers off" in feed.core.fault_reason
    assert feed.core.stats.faults == {"estop": 1, "encoder_fault": 1, "amplifiers_off": 1}


def test_in_process_consumer_results():
    feed = Feed()
    feed.enable()
    sample = feed.state()
    assert feed.core.command_from_consumer(sample, np.array([0.1, 0.0, 0.0]), feed.mono).kind == "control"
    sample = feed.state()
    assert feed.core.command_from_consumer(sample, RuntimeError("boom"), feed.mono).kind == "zero_rejected"
    sample = feed.state()
    assert feed.core.command_from_consumer(sample, None, feed.mono).kind == "zero"
    sample = feed.state()
    assert feed.core.command_from_consumer(sample, np.array([1.0, np.nan, 0.0]), feed.mono).kind == "zero_rejected"
    feed.core.count_ignored_servo()
    assert feed.core.stats.commands_dropped == {"invalid": 2, "ignored_attached": 1}


def test_stop_command_and_diagnostics():
    feed = Feed()
    assert feed.core.stop_command(feed.mono) is None          # nothing sent yet: nothing to stop
    feed.enable()
    feed.command([0.2, 0, 0])
    feed.core.record_latency("receive_to_publish", feed.mono, 42_000)
    out = feed.core.stop_command(feed.mono)
    assert out.kind == "stop" and out.command.flags == 0 and out.command.dac == (0, 0, 0)
    assert feed.core.operating_state == STATE_DISABLED
    level, message, values = feed.core.diagnostics(feed.mono)
    keys = dict(values)
    assert level == 0 and message == STATE_DISABLED
    assert keys["receive_to_publish_p50_us"] == "42.0"
    for key in ("lost", "duplicated", "reordered", "invalid", "foreign", "board_rx_errors", "watchdog_tripped",
                "estop_pressed", "rate_hz", "freshness_histogram", "servo_to_send_p99_us"):
        assert key in keys


def test_throttled_log_and_rolling_window():
    log = ThrottledLog(1.0)
    for k in range(5):
        log.log("warn", "a", "message a", k * 100 * MS)
    log.log("warn", "b", "message b", 0)
    log.log("warn", "a", "message a", 1200 * MS)
    texts = [t for _l, t in log.drain()]
    assert texts == ["message a", "message b", "message a (4 more since the last report)"]
    window = RollingWindow(span=1.0)
    for k in range(100):
        window.add(k * 20 * MS, k)
    assert window.values(2000 * MS).size == 50
    p50, p99 = window.percentiles(2000 * MS)
    assert 70 <= p50 <= 75 and p99 > 97
