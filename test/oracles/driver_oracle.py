"""The driver's per-STATE logic in plain Python: the independent oracle of the native core.

Until the real-time core moved into C++ (arash_driver/native/driver/driver.cpp, issue 10) this was the
driver. :class:`DriverCore` stays with its decisions of then; :class:`NewRuleOracle` (at the end)
is DriverCore with the native core's answering rule and the rules that came after it (issue 10's,
issue 26's two hosts on one board; documented in test/native/test_driver_commands.py): that is
the oracle of today's rules, which test/native/test_driver_differential.py compares with the
native logic, and DriverCore alone is only its base. :class:`VelocityFilter` is the oracle of the
native velocity filter. Nothing in the packages imports this module.

Units: SI everywhere (rad, m, s, N m, N); times in integer nanoseconds (``*_ns``) or
microseconds of the board clock (``tick_us``).
"""

from __future__ import annotations

import math
from collections import Counter, OrderedDict, deque
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from arash_dynamics.config import JOINT_NAMES
from arash_dynamics.ros_common import ThrottledLog

from arash_driver.calibration import DriveTrain
from arash_driver.settings import DriverCoreError, DriverSettings
from arash_driver.protocol import (
    FLAG_ENABLE,
    FLAG_RESET_FAULT,
    SEQ_MODULUS,
    STATUS_ENABLED,
    STATUS_ENCODER_FAULT,
    STATUS_ESTOP,
    STATUS_WATCHDOG,
    Command,
    ProtocolError,
    State,
    decode_state,
    encode_command,
    seq_newer,
    seq_next,
    seq_packets_between,
)

# Operating states (CRTK), from their one home.
from arash_dynamics.operating_state import STATE_DISABLED, STATE_ENABLED, STATE_FAULT

__all__ = [
    "ClockMapper",
    "DriverCore",
    "DriverCoreError",
    "DriverSettings",
    "LinkStats",
    "MeasuredSample",
    "OutgoingCommand",
    "SequenceTracker",
    "ThrottledLog",
    "VelocityFilter",
]


# ---------------------------------------------------------------------------- velocity filter
class VelocityFilter:
    """Velocity of floor-quantised encoder positions: a 2nd-order tracking observer.

    The observer (an alpha-beta filter, the discrete form of a type-2 tracking loop) keeps an
    estimate ``(x, v)`` per axis and, for each new measured position ``y`` taken ``dt`` after the
    previous one::

        x_pred = x + v dt
        e      = y - x_pred
        x      = x_pred + alpha e
        v      = v + (beta / dt) e

    The gains place both poles of the loop at ``z = exp(s dt)`` for the continuous poles of
    ``s^2 + 2 zeta w s + w^2`` (``w = 2 pi * frequency``): ``alpha = 1 - p1 p2``,
    ``beta = (1 - p1)(1 - p2)``. They are recomputed for the actual ``dt`` (a lost sample gives
    a longer step, and a long gap tends to ``alpha = beta = 1``: the mean velocity over the gap).

    Properties (``T`` the period, ``w`` as above):

    * the velocity estimate is a 2nd-order low-pass of the true velocity,
      ``V_hat/V ~ w^2 / (s^2 + 2 zeta w s + w^2)``: -3 dB at ``f_n`` for ``zeta = 1/sqrt(2)``;
    * no steady-state error on a constant velocity; a constant acceleration ``a`` is followed
      with the velocity error ``a * lag``, ``lag = T (alpha/beta - 1/2)`` (about ``2 zeta / w``),
      i.e. the estimate is the true velocity delayed by ``lag`` (see :meth:`lag`);
    * quantisation noise: for white position noise of rms ``sigma`` the velocity noise is
      ``sigma * noise_gain(T)`` (see :meth:`noise_gain`); floor quantisation of a moving axis
      gives ``sigma = count / sqrt(12)``.

    The defaults in ``config/driver.yaml`` (``f_n = 50 Hz``, ``zeta = 0.707`` at 1 kHz) give a
    lag of 4.0 ms and a velocity noise of about 0.019 rad/s (1.1 deg/s) on phi, psi and 46 um/s
    on d, against the 0.63 rad/s and 1.5 mm/s steps of a plain one-tick difference.
    """

    def __init__(self, *, frequency, damping: float = 1.0, nominal_period: float = 0.001):
        """
        Args:
            frequency: natural frequency ``f_n`` [Hz] per axis (a scalar applies to all), > 0
                and below the Nyquist frequency of ``nominal_period``.
            damping: ``zeta`` > 0 (1 = critically damped, no overshoot).
            nominal_period: the expected sample period [s] (gains are cached for it).

        Raises:
            DriverCoreError: a non-finite or out-of-range argument.
        """
        freq = np.atleast_1d(np.asarray(frequency, dtype=float)).copy()
        if freq.ndim != 1 or not np.all(np.isfinite(freq)) or np.any(freq <= 0):
            raise DriverCoreError(
                f"velocity filter frequency must be finite and > 0, got {frequency!r}"
            )
        if not (math.isfinite(damping) and damping > 0):
            raise DriverCoreError(
                f"velocity filter damping must be finite and > 0, got {damping!r}"
            )
        if not (math.isfinite(nominal_period) and nominal_period > 0):
            raise DriverCoreError(
                f"velocity filter nominal_period must be > 0, got {nominal_period!r}"
            )
        if np.any(freq * nominal_period >= 0.5):
            raise DriverCoreError(
                f"velocity filter frequency {freq.tolist()} Hz is not below the Nyquist frequency "
                f"{0.5 / nominal_period} Hz of the period {nominal_period} s"
            )
        self.frequency = freq
        self.damping = float(damping)
        self.nominal_period = float(nominal_period)
        alpha, beta = self.gains(self.nominal_period)
        self._nominal_gains = (alpha, beta / self.nominal_period)
        self._x: np.ndarray | None = None
        self._v: np.ndarray | None = None

    def gains(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``(alpha, beta)`` per axis for a step of ``dt`` seconds (> 0)."""
        w = 2.0 * math.pi * self.frequency
        zeta = self.damping
        if zeta >= 1.0:
            root = math.sqrt(zeta * zeta - 1.0)
            p1 = np.exp((-zeta + root) * w * dt)
            p2 = np.exp((-zeta - root) * w * dt)
            prod, total = p1 * p2, p1 + p2
        else:
            radius = np.exp(-zeta * w * dt)
            angle = math.sqrt(1.0 - zeta * zeta) * w * dt
            prod, total = radius * radius, 2.0 * radius * np.cos(angle)
        alpha = 1.0 - prod
        beta = 1.0 + prod - total
        return alpha, beta

    def noise_gain(self, dt: float | None = None) -> np.ndarray:
        """Steady-state rms velocity [unit/s] per unit rms of white position noise, per axis.

        The alpha-beta filter's classic result ``sigma_v^2 / sigma^2 = 2 beta^2 /
        (alpha (4 - 2 alpha - beta)) / dt^2``.
        """
        dt = self.nominal_period if dt is None else float(dt)
        alpha, beta = self.gains(dt)
        return np.sqrt(2.0 * beta * beta / (alpha * (4.0 - 2.0 * alpha - beta))) / dt

    def lag(self, dt: float | None = None) -> np.ndarray:
        """Delay [s] of the velocity estimate behind the true velocity, per axis.

        Exact for the discrete filter under constant acceleration (steady state):
        ``dt (alpha / beta - 1/2)``.
        """
        dt = self.nominal_period if dt is None else float(dt)
        alpha, beta = self.gains(dt)
        return dt * (alpha / beta - 0.5)

    @property
    def initialised(self) -> bool:
        return self._x is not None

    @property
    def position(self) -> np.ndarray | None:
        """The filtered position (a copy), None before the first sample."""
        return None if self._x is None else self._x.copy()

    @property
    def velocity(self) -> np.ndarray | None:
        """The velocity estimate (a copy), None before the first sample."""
        return None if self._v is None else self._v.copy()

    def reset(self, position=None, velocity=None) -> None:
        """Forget the state; with ``position`` start from it (and ``velocity``, default 0)."""
        if position is None:
            self._x = self._v = None
            return
        x = np.asarray(position, dtype=float).copy()
        self._x = x
        self._v = (
            np.zeros_like(x) if velocity is None else np.asarray(velocity, dtype=float).copy()
        )

    def update(self, position, dt: float) -> np.ndarray:
        """Feed one measured position taken ``dt`` s after the previous one; returns the velocity.

        The first sample initialises the filter at rest. Returns a new array.

        Raises:
            DriverCoreError: ``dt`` not finite and > 0 (after the first sample), or a position of
                another length than the first one, or a non-finite position.
        """
        y = np.asarray(position, dtype=float)
        if not np.isfinite(y).all():
            raise DriverCoreError(f"velocity filter: non-finite position {y.tolist()}")
        if self._x is None or self._v is None:
            self.reset(y)
            assert self._v is not None
            return self._v.copy()
        if y.shape != self._x.shape:
            raise DriverCoreError(
                f"velocity filter: position of shape {y.shape}, expected {self._x.shape}"
            )
        if dt == self.nominal_period:
            alpha, beta_per_dt = self._nominal_gains
        elif math.isfinite(dt) and dt > 0:
            alpha, beta = self.gains(dt)
            beta_per_dt = beta / dt
        else:
            raise DriverCoreError(f"velocity filter: dt must be finite and > 0, got {dt!r}")
        predicted = self._x + self._v * dt
        error = y - predicted
        self._x = predicted + alpha * error
        self._v = self._v + beta_per_dt * error
        return self._v.copy()


# ---------------------------------------------------------------------------- sequence tracking
class SeqVerdict(NamedTuple):
    """How a STATE's seq relates to those before it."""

    kind: str  # "new" (a measurement), "duplicate", "reordered" (late: dropped), "jump", "resync"
    lost: int  # seqs skipped by this one (new), or -1 when a late one fills a gap


class SequenceTracker:
    """Classifies STATE seqs (modulo 2^32, wrap 2^32-1 -> 1) as new, duplicate or late.

    * new: newer than every seq so far; the seqs skipped are counted as lost;
    * duplicate: a seq already seen (within ``window``);
    * reordered: older than the newest, not seen before (it arrives late: dropped, and it is
      taken back out of the lost count);
    * jump: more than ``window`` ahead of the newest (a CRC-valid glitch, or a stream that
      jumped): dropped, nothing counted lost (issue 26: seq +2^31-1 counted 2^31-2 lost);
    * after ``resync_after`` consecutive seqs outside the window, older than it (a rebooted
      board starting again at 1) or ahead of it, the tracker restarts from the newest of them
      ("resync").

    Only "new" and "resync" STATEs may become measurements.
    """

    def __init__(self, *, window: int = 1024, resync_after: int = 8):
        if window < 1 or resync_after < 1:
            raise DriverCoreError("SequenceTracker: window and resync_after must be >= 1")
        self.window = int(window)
        self.resync_after = int(resync_after)
        self.newest: int | None = None
        self._first: int | None = None
        self._seen: set[int] = set()
        self._order: deque[int] = deque()
        self._out_of_window = 0

    def reset(self) -> None:
        """Forget every seq (a new stream)."""
        self.newest = self._first = None
        self._seen.clear()
        self._order.clear()
        self._out_of_window = 0

    def _remember(self, seq: int) -> None:
        self._seen.add(seq)
        self._order.append(seq)
        while len(self._order) > self.window:
            self._seen.discard(self._order.popleft())

    def classify(self, seq: int) -> SeqVerdict:
        """Classify (and remember) one seq.

        Raises:
            DriverCoreError: ``seq`` is 0 (never sent) or not a u32.
        """
        if not 0 < seq < SEQ_MODULUS:
            raise DriverCoreError(f"STATE seq {seq} is not in 1..2^32-1")
        if self.newest is None:
            self.newest = self._first = seq
            self._remember(seq)
            return SeqVerdict("new", 0)
        ahead = seq_packets_between(seq, self.newest)
        if 0 < ahead <= self.window:
            self._out_of_window = 0
            self.newest = seq
            self._remember(seq)
            return SeqVerdict("new", ahead - 1)
        if ahead > self.window:
            self._out_of_window += 1
            if self._out_of_window >= self.resync_after:
                self.reset()
                self.newest = self._first = seq
                self._remember(seq)
                return SeqVerdict("resync", 0)
            return SeqVerdict("jump", 0)
        if seq in self._seen:
            self._out_of_window = 0
            return SeqVerdict("duplicate", 0)
        if -ahead <= self.window:
            self._out_of_window = 0
            self._remember(seq)
            # A late seq newer than the stream's first one was skipped earlier: counted as lost.
            filled = self._first is not None and seq_newer(seq, self._first)
            return SeqVerdict("reordered", -1 if filled else 0)
        self._out_of_window += 1
        if self._out_of_window >= self.resync_after:
            self.reset()
            self.newest = self._first = seq
            self._remember(seq)
            return SeqVerdict("resync", 0)
        return SeqVerdict("reordered", 0)


# ---------------------------------------------------------------------------- clock mapping
class ClockMapper:
    """Board ``tick_us`` -> ROS time [ns].

    ``stamp = tick_us * 1000 + offset`` with ``offset = min`` over a sliding window of
    ``window`` seconds of board time of ``(receive time - tick time)``: the least-delayed sample
    of the window sets it, so transport and scheduling jitter (which only ever adds delay) does
    not enter, and a drift between the clocks is followed as the window slides. Stamps are made
    strictly increasing (a new minimum cannot move a stamp back to or before the previous one).

    With ``fixed=True`` (lock-step: the board's time is emulated and runs slower than the wall
    clock) the offset is taken from the first sample and kept, so stamp differences equal tick
    differences exactly.

    A tick that goes backwards (a rebooted board, the wrap 2^64-1 -> 0) restarts the mapping,
    and so does a stamp that would not fit the native int64 nanoseconds (fixed mode after a
    jump of centuries); the +1 ns of strictness stops at 2^63 - 1 (issue 26).
    """

    def __init__(self, *, window: float = 1.0, fixed: bool = False):
        if not (math.isfinite(window) and window > 0):
            raise DriverCoreError(f"ClockMapper: window must be > 0 s, got {window!r}")
        self.window_us = int(round(window * 1e6))
        self.fixed = bool(fixed)
        self._candidates: deque[tuple[int, int]] = (
            deque()
        )  # (tick_us, offset_ns), offsets increasing
        self._last_tick: int | None = None
        self._last_stamp: int | None = None
        self.restarts = 0

    def reset(self) -> None:
        self._candidates.clear()
        self._last_tick = None
        self._last_stamp = None

    @property
    def offset_ns(self) -> int | None:
        """The offset in use (None before the first sample)."""
        return self._candidates[0][1] if self._candidates else None

    def map(self, tick_us: int, receive_ns: int) -> int:
        """Stamp [ns of ROS time] of a sample latched at ``tick_us``, received at ``receive_ns``."""
        if self._last_tick is not None and tick_us < self._last_tick:
            self.reset()
            self.restarts += 1
        offset = receive_ns - tick_us * 1000
        if not self.fixed or not self._candidates:
            while self._candidates and self._candidates[-1][1] >= offset:
                self._candidates.pop()
            self._candidates.append((tick_us, offset))
            while self._candidates[0][0] < tick_us - self.window_us:
                self._candidates.popleft()
        stamp = tick_us * 1000 + self._candidates[0][1]
        if not -(1 << 63) <= stamp < (1 << 63):  # not a time: start again from this sample
            self.reset()
            self.restarts += 1
            self._candidates.append((tick_us, offset))
            stamp = receive_ns
        if self._last_stamp is not None and stamp <= self._last_stamp:
            stamp = min(self._last_stamp + 1, (1 << 63) - 1)
        self._last_tick = tick_us
        self._last_stamp = stamp
        return stamp


# ---------------------------------------------------------------------------- statistics
@dataclass
class LinkStats:
    """Cumulative counters of the driver (read them for tests and run summaries)."""

    datagrams: int = 0  # every datagram received
    states: int = 0  # valid new STATEs (each one a measurement)
    lost: int = 0  # STATE seqs never received
    duplicated: int = 0
    reordered: int = 0  # STATEs that came late (dropped)
    resyncs: int = 0
    seq_jumps: int = 0  # STATEs more than the window ahead of the newest (dropped)
    invalid: Counter = field(default_factory=Counter)  # reason -> count (protocol.REASONS)
    foreign: int = 0  # datagrams from another address or port than the board's
    board_rx_errors: int = 0  # sum of the STATEs' rx_errors
    watchdog_trips: int = 0  # rising edges of status bit 1
    estop_presses: int = 0  # rising edges of status bit 2
    encoder_faults: int = 0  # rising edges of status bit 3
    commands_sent: Counter = field(default_factory=Counter)  # kind -> count
    commands_dropped: Counter = field(default_factory=Counter)  # reason -> count
    send_errors: int = 0
    effort_clamped: list = field(default_factory=lambda: [0, 0, 0])  # per axis
    joint_guard: list = field(default_factory=lambda: [0, 0, 0])  # per axis
    speed_guard_trips: int = 0
    command_timeouts: int = 0  # episodes: a commanding controller went silent while enabled
    timeout_ticks: int = 0  # STATEs answered with zero current because of that
    lockstep_timeouts: int = 0
    backlog_skipped: int = 0  # STATEs published but not controlled: a newer one was already queued
    faults: Counter = field(default_factory=Counter)  # reason key -> count
    freshness: Counter = field(default_factory=Counter)  # STATE.seq - state_seq -> count

    def copy(self) -> "LinkStats":
        """An independent copy of the counters."""
        return LinkStats(
            **{
                key: (
                    Counter(value)
                    if isinstance(value, Counter)
                    else list(value)
                    if isinstance(value, list)
                    else value
                )
                for key, value in self.__dict__.items()
            }
        )

    def as_dict(self) -> dict[str, Any]:
        return {
            key: (
                dict(value)
                if isinstance(value, Counter)
                else list(value)
                if isinstance(value, list)
                else value
            )
            for key, value in self.__dict__.items()
        }


# ---------------------------------------------------------------------------- the driver core
@dataclass(frozen=True)
class MeasuredSample:
    """One valid new STATE as a measurement (what ``measured_js`` and a controller get).

    ``position`` [rad, rad, m] from counts, ``velocity`` [rad/s, rad/s, m/s] from the velocity
    filter, ``effort`` [N m, N m, N] in force during the tick (after limits and DAC
    quantisation; zero when the amplifiers are off), ``stamp_ns`` the board tick in ROS time.
    ``tick_time_ns`` [ns] counts board ticks (seq) since the stream's first sample, one period
    each, from that sample's stamp: on a board it moves with ``stamp_ns``; across an emulator
    stall (world paused, ``tick_us`` jumping) it advances one period, so an in-process
    controller's trajectory pauses with the world instead of stepping ahead.
    """

    seq: int
    stamp_ns: int
    tick_us: int
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    operating_state: str
    status: int
    buttons: int
    tick_time_ns: int


@dataclass(frozen=True)
class OutgoingCommand:
    """A COMMAND built by the core, ready to send (``data`` are its bytes)."""

    command: Command
    data: bytes
    kind: str  # control, zero, zero_rejected, zero_lockstep, keepalive, hello, stop
    effort: np.ndarray  # joint effort the board applies for it (zero when ENABLE is clear)


@dataclass(frozen=True)
class _SentRecord:
    state_seq: int
    effort: np.ndarray


class DriverCore:
    """The driver's logic between UDP datagrams and ROS messages; no sockets, no rclpy, no clock.

    Callers pass times in: ``receive_ns`` (ROS time of a datagram's arrival, for stamps) and
    ``mono_ns`` (a monotonic clock, for timeouts and statistics). Not thread-safe: the node holds
    one lock around every call.

    Inputs and what they return:

    * :meth:`on_datagram` (every datagram) -> a :class:`MeasuredSample` for a valid new STATE
      from the board, else None (foreign, invalid, duplicate, late: counted in :attr:`stats`);
    * :meth:`auto_command` (after each sample) -> the COMMAND the driver sends on its own for that
      STATE (zero current while enabled and no controller commands, keepalive, lock-step answer);
    * :meth:`command_from_effort` (a controller's efforts for a STATE named by seq or stamp) ->
      the COMMAND after the safety path, or None when it is dropped (counted);
    * :meth:`housekeeping` (a timer) -> hello while there is no stream; link-loss detection;
    * :meth:`request_enable`, :meth:`request_disable`, :meth:`request_reset_fault` ->
      ``(success, message)``;
    * :meth:`stop_command` -> the final amplifiers-off COMMAND;
    * :meth:`diagnostics` -> ``(level, message, [(key, value), ...])``.

    Operating states (CRTK): DISABLED, ENABLED, FAULT. See README section ``driver`` for the
    fault table.
    """

    _HISTORY = 4096  # sent commands and answered seqs remembered

    def __init__(self, settings: DriverSettings, *, board_address: tuple[str, int] | None = None):
        """
        Args:
            settings: validated parameters.
            board_address: ``(ip, port)`` datagrams must come from (the resolved board_host);
                default ``(settings.board_host, settings.board_port)``.
        """
        self.settings = settings
        self.drive_train = DriveTrain(settings.calibration)
        self.board_address = board_address or (settings.board_host, settings.board_port)
        self.stats = LinkStats()
        self.logs = ThrottledLog(settings.log_throttle)
        self.tracker = SequenceTracker()
        self.clock = ClockMapper(window=settings.clock_window, fixed=settings.lockstep)
        self.velocity_filter = VelocityFilter(
            frequency=settings.velocity_filter_frequency,
            damping=settings.velocity_filter_damping,
            nominal_period=settings.period,
        )
        self.operating_state = STATE_DISABLED
        self.fault_reason = ""
        self.active = False
        self.latest: MeasuredSample | None = None
        self._zero = np.zeros(3)
        self._zero.setflags(write=False)
        self._stamps: OrderedDict[int, int] = OrderedDict()  # stamp_ns -> seq
        self._sent: OrderedDict[int, _SentRecord] = OrderedDict()
        self._answered: set[int] = set()
        self._answered_order: deque[int] = deque()
        self._newest_answered: int | None = None
        self._cmd_seq = 0
        self._status = 0
        self._acknowledged = 0
        self._tick_time_ns: int | None = None  # MeasuredSample.tick_time_ns of the previous one
        self._last_state_mono: int | None = None
        self._last_send_mono: int | None = None
        self._last_answer_mono: int | None = None
        self._link_lost = False
        self._flags_dirty = False
        self._reset_pulse = False
        self._enable_confirmed = False
        self._enable_ticks = 0
        self._last_command_mono: int | None = None
        self._ticks_since_command = 0
        self._controller_was_active = False
        self._force_zero = False
        self._state_changed = True  # publish the initial state

    # ------------------------------------------------------------------ lifecycle
    def set_active(self, active: bool) -> None:
        """Streaming allowed (lifecycle active) or not. Activation starts a new stream."""
        if active and not self.active:
            self.tracker.reset()
            self.clock.reset()
            self.velocity_filter.reset()
            self._stamps.clear()
            self._tick_time_ns = None
            self._last_state_mono = None
            self._last_answer_mono = None
            self._link_lost = False
            self.latest = None
        if not active and self.operating_state == STATE_ENABLED:
            self._set_state(STATE_DISABLED)
        self.active = active

    def take_state_change(self) -> str | None:
        """The operating state if it changed since the last call (the first call always)."""
        if not self._state_changed:
            return None
        self._state_changed = False
        return self.operating_state

    def drain_logs(self) -> list[tuple[str, str]]:
        """Messages to log, ``(level, text)`` with level debug/info/warn/error (throttled)."""
        return self.logs.drain()

    def _log(self, level: str, key: str, text: str, mono_ns: int) -> None:
        self.logs.log(level, key, text, mono_ns)

    def _set_state(self, state: str) -> None:
        if state != self.operating_state:
            self.operating_state = state
            self._state_changed = True
            self._flags_dirty = True
            if state != STATE_ENABLED:
                self._enable_confirmed = False

    def _fault(self, key: str, text: str, mono_ns: int) -> None:
        if self.operating_state == STATE_FAULT:
            return
        self.stats.faults[key] += 1
        self.fault_reason = text
        self._set_state(STATE_FAULT)
        self._log("error", f"fault:{key}", f"FAULT: {text}; amplifiers off, zero current", mono_ns)

    # ------------------------------------------------------------------ STATEs
    def on_datagram(
        self, data: bytes, source: tuple, receive_ns: int, mono_ns: int
    ) -> MeasuredSample | None:
        """Handle one received datagram; a :class:`MeasuredSample` for a valid new STATE.

        Never raises for any ``data``: foreign, invalid, duplicated and late datagrams are
        counted (and logged, throttled) and give None.
        """
        stats = self.stats
        stats.datagrams += 1
        if (source[0], source[1]) != self.board_address:
            stats.foreign += 1
            self._log(
                "warn",
                "foreign",
                f"dropped a datagram from {source[0]}:{source[1]}: the board is "
                f"{self.board_address[0]}:{self.board_address[1]}",
                mono_ns,
            )
            return None
        if not self.active:
            stats.commands_dropped["datagram_while_inactive"] += 1
            return None
        try:
            state = decode_state(data)
        except ProtocolError as exc:
            stats.invalid[exc.reason] += 1
            self._log("warn", f"invalid:{exc.reason}", f"dropped an invalid STATE: {exc}", mono_ns)
            return None
        stats.board_rx_errors += state.rx_errors
        if state.seq == 0:
            stats.invalid["seq0"] += 1
            self._log("warn", "invalid:seq0", "dropped a STATE with seq 0 (never sent)", mono_ns)
            return None
        verdict = self.tracker.classify(state.seq)
        if verdict.kind == "duplicate":
            stats.duplicated += 1
            self._log("warn", "duplicate", f"dropped a duplicated STATE seq {state.seq}", mono_ns)
            return None
        if verdict.kind == "reordered":
            stats.reordered += 1
            stats.lost += verdict.lost  # -1: it had been counted as lost
            self._log(
                "warn",
                "reordered",
                f"dropped a late STATE seq {state.seq} (newest {self.tracker.newest})",
                mono_ns,
            )
            return None
        if verdict.kind == "jump":
            stats.seq_jumps += 1
            self._log(
                "warn",
                "seq_jump",
                f"dropped STATE seq {state.seq}: more than {self.tracker.window} ahead of the "
                f"newest ({self.tracker.newest}), not counted lost ({self.tracker.resync_after} "
                "in a row restart the stream)",
                mono_ns,
            )
            return None
        if verdict.kind == "resync":
            stats.resyncs += 1
            self.clock.reset()
            self.velocity_filter.reset()
            self._stamps.clear()
            self._log(
                "warn",
                "resync",
                f"STATE seq restarted at {state.seq}: a rebooted board? stream restarted",
                mono_ns,
            )
        elif verdict.lost:
            stats.lost += verdict.lost
            self._log(
                "warn", "lost", f"{verdict.lost} STATE(s) lost before seq {state.seq}", mono_ns
            )
        # Board ticks since the previous accepted STATE: the tracker's count of the ones skipped.
        return self._accept(state, receive_ns, mono_ns, ticks=1 + verdict.lost)

    def _accept(
        self, state: State, receive_ns: int, mono_ns: int, *, ticks: int
    ) -> MeasuredSample:
        settings = self.settings
        self.stats.states += 1
        if self._link_lost:
            self._link_lost = False
            self._log("info", "link", f"link restored: STATE seq {state.seq}", mono_ns)
        self._last_state_mono = mono_ns
        anchored = self.clock.offset_ns is None
        stamp_ns = self.clock.map(state.tick_us, receive_ns)
        if anchored:
            self._log(
                "info",
                "clock",
                f"clock: STATE seq {state.seq} tick_us {state.tick_us} -> stamp {stamp_ns} ns "
                f"(offset {self.clock.offset_ns} ns, {'fixed (lock-step)' if self.clock.fixed else 'min over a window'})",
                mono_ns,
            )
        # The filter steps by board ticks (one STATE per tick: seq), not by tick_us: on a board
        # they agree, but an emulator stall pauses the world while tick_us jumps, and a step over
        # that jump would read as the axes having stopped.
        dt = ticks * settings.period
        # Never backwards, also across a resync (the controller's trajectory time).
        tick_time_ns = (
            stamp_ns if self._tick_time_ns is None else self._tick_time_ns + round(dt * 1e9)
        )
        self._tick_time_ns = tick_time_ns
        position = self.drive_train.counts_to_joint(state.counts)
        velocity = self.velocity_filter.update(position, dt)
        effort = self._effort_in_force(state, mono_ns)
        self._stamps[stamp_ns] = state.seq
        while len(self._stamps) > settings.stamp_history:
            self._stamps.popitem(last=False)
        self._ticks_since_command += 1
        self._on_status(state, velocity, mono_ns)
        for array in (position, velocity, effort):
            array.setflags(write=False)
        sample = MeasuredSample(
            seq=state.seq,
            stamp_ns=stamp_ns,
            tick_us=state.tick_us,
            position=position,
            velocity=velocity,
            effort=effort,
            operating_state=self.operating_state,
            status=state.status,
            buttons=state.buttons,
            tick_time_ns=tick_time_ns,
        )
        self.latest = sample
        return sample

    def _effort_in_force(self, state: State, mono_ns: int) -> np.ndarray:
        record = self._sent.get(state.cmd_seq) if state.cmd_seq else None
        if record is not None and record.state_seq:
            freshness = seq_packets_between(state.seq, record.state_seq)
            self.stats.freshness[freshness] += 1
        if not state.status & STATUS_ENABLED or state.cmd_seq == 0:
            return np.zeros(3)
        if record is None:
            self._log(
                "warn",
                "unknown_cmd",
                f"STATE seq {state.seq} names COMMAND {state.cmd_seq}, not one of "
                "this driver's: effort in force unknown, reported as 0",
                mono_ns,
            )
            return np.zeros(3)
        return record.effort.copy()

    def _on_status(self, state: State, velocity: np.ndarray, mono_ns: int) -> None:
        status = state.status
        rising = status & ~self._status
        self._status = status
        self._acknowledged &= status  # a latch that cleared is no longer acknowledged
        if rising & STATUS_WATCHDOG:
            self.stats.watchdog_trips += 1
        if rising & STATUS_ESTOP:
            self.stats.estop_presses += 1
        if rising & STATUS_ENCODER_FAULT:
            self.stats.encoder_faults += 1
        if status & STATUS_ESTOP:
            self._fault("estop", "e-stop pressed (board status bit 2)", mono_ns)
        elif status & STATUS_ENCODER_FAULT:
            self._fault("encoder_fault", "encoder fault (board status bit 3)", mono_ns)
        elif status & STATUS_WATCHDOG & ~self._acknowledged:
            self._fault(
                "watchdog",
                "board watchdog tripped (status bit 1): no COMMAND for 20 ticks",
                mono_ns,
            )
        if self.operating_state != STATE_ENABLED:
            return
        if status & STATUS_ENABLED:
            self._enable_confirmed = True
        elif self._enable_confirmed:
            self._fault(
                "amplifiers_off",
                f"the board turned the amplifiers off (status 0x{status:04x})",
                mono_ns,
            )
            return
        else:
            self._enable_ticks += 1
            if self._enable_ticks > self.settings.enable_timeout_ticks:
                self._fault(
                    "enable_timeout",
                    f"the board did not enable the amplifiers within "
                    f"{self.settings.enable_timeout_ticks} ticks (status 0x{status:04x})",
                    mono_ns,
                )
                return
        over = np.abs(velocity) > self.settings.velocity_limit
        if np.any(over):
            self.stats.speed_guard_trips += 1
            axes = ", ".join(
                f"|qd_{JOINT_NAMES[i]}| = {abs(velocity[i]):.4g} > {self.settings.velocity_limit[i]:.4g}"
                for i in np.flatnonzero(over)
            )
            self._fault("speed", f"speed guard: {axes}", mono_ns)

    # ------------------------------------------------------------------ commands
    def answered(self, seq: int) -> bool:
        """True once a COMMAND computed from STATE ``seq`` was built."""
        return seq in self._answered

    def _can_answer(self, seq: int) -> bool:
        if seq in self._answered:
            return False
        return self._newest_answered is None or not seq_newer(self._newest_answered, seq)

    def _mark_answered(self, seq: int) -> None:
        self._answered.add(seq)
        self._answered_order.append(seq)
        while len(self._answered_order) > self._HISTORY:
            self._answered.discard(self._answered_order.popleft())
        if self._newest_answered is None or seq_newer(seq, self._newest_answered):
            self._newest_answered = seq

    def _build(
        self, state_seq: int, effort: np.ndarray, kind: str, mono_ns: int, *, hello: bool = False
    ) -> OutgoingCommand:
        if self.operating_state == STATE_ENABLED and not hello:
            # RESET_FAULT + ENABLE until the board shows its amplifiers on: clears a latched
            # watchdog trip or released e-stop that reset_fault acknowledged.
            flags = FLAG_ENABLE | (0 if self._enable_confirmed else FLAG_RESET_FAULT)
            dac = self._dac_within_limits(effort)
            applied = self.drive_train.dac_to_effort(dac)
        else:
            # A hello carries RESET_FAULT so that a restarted driver on a fixed local port is not
            # locked out by the board's last accepted seq (protocol.md, board behaviour 2).
            flags = FLAG_RESET_FAULT if (hello or self._reset_pulse) else 0
            self._reset_pulse = False
            dac = (0, 0, 0)
            applied = np.zeros(3)
        applied.setflags(write=False)
        self._cmd_seq = seq_next(self._cmd_seq)
        command = Command(seq=self._cmd_seq, state_seq=state_seq, dac=dac, flags=flags)
        self._sent[command.seq] = _SentRecord(state_seq, applied)
        while len(self._sent) > self._HISTORY:
            self._sent.popitem(last=False)
        if state_seq:
            self._mark_answered(state_seq)
            self._last_answer_mono = mono_ns
        self._last_send_mono = mono_ns
        self._flags_dirty = False
        self.stats.commands_sent[kind] += 1
        return OutgoingCommand(command, encode_command(command), kind, applied)

    def _dac_within_limits(self, effort: np.ndarray) -> tuple[int, int, int]:
        """DAC codes of ``effort``, one code nearer zero where rounding would pass a limit."""
        codes = np.array(self.drive_train.effort_to_dac(effort))
        over = np.abs(codes * self.drive_train.effort_per_code) > self.settings.effort_limit
        codes = np.where(over, codes - np.sign(codes), codes)
        return (int(codes[0]), int(codes[1]), int(codes[2]))

    def controller_active(self, mono_ns: int) -> bool:
        """A controller commanded within the command timeout (lock-step: counted in ticks)."""
        if self._last_command_mono is None:
            return False
        if self.settings.lockstep:
            return self._ticks_since_command <= self.settings.command_timeout_ticks
        return mono_ns - self._last_command_mono <= self.settings.command_timeout * 1e9

    def awaiting_controller(self, seq: int, mono_ns: int) -> bool:
        """Lock-step: STATE ``seq`` is unanswered and a controller is expected to answer it."""
        return self.settings.lockstep and self._can_answer(seq) and self.controller_active(mono_ns)

    def auto_command(
        self, sample: MeasuredSample, mono_ns: int, *, controller_may_answer: bool = True
    ) -> OutgoingCommand | None:
        """The COMMAND the driver sends on its own for a new sample, or None.

        * a rejected command is pending: zero current now;
        * a controller is commanding (and may answer): nothing (lock-step: the node waits for
          it up to ``lockstep_wait`` and then calls :meth:`lockstep_fallback`);
        * enabled: zero current, every STATE (feeds the board's watchdog; counts a command
          timeout when a controller stopped commanding);
        * otherwise a keepalive (ENABLE clear) every STATE in lock-step, else when
          ``keepalive_period`` passed or the flags changed.
        """
        seq = sample.seq
        if not self._can_answer(seq):
            return None
        if self._force_zero:
            self._force_zero = False
            return self._build(seq, self._zero, "zero_rejected", mono_ns)
        if controller_may_answer and self.controller_active(mono_ns):
            return None
        if self.operating_state == STATE_ENABLED:
            if self._controller_was_active:
                self._controller_was_active = False
                self.stats.command_timeouts += 1
                self._log(
                    "warn",
                    "command_timeout",
                    "command timeout: no servo_jf within "
                    f"{self.settings.command_timeout * 1e3:.1f} ms while enabled: zero current",
                    mono_ns,
                )
            if self._last_command_mono is not None:
                self.stats.timeout_ticks += 1
            return self._build(seq, self._zero, "zero", mono_ns)
        self._controller_was_active = False
        keepalive_due = (
            self._last_send_mono is None
            or mono_ns - self._last_send_mono >= self.settings.keepalive_period * 1e9
        )
        if self.settings.lockstep or self._flags_dirty or keepalive_due:
            return self._build(seq, self._zero, "keepalive", mono_ns)
        return None

    def lockstep_fallback(self, seq: int, mono_ns: int) -> OutgoingCommand | None:
        """Lock-step: no controller answer for ``seq`` within ``lockstep_wait``: zero current."""
        if not self._can_answer(seq):
            return None
        self.stats.lockstep_timeouts += 1
        self._log(
            "warn",
            "lockstep_timeout",
            f"lock-step: no controller answer for STATE {seq} within "
            f"{self.settings.lockstep_wait:.3f} s: zero current",
            mono_ns,
        )
        return self._build(seq, self._zero, "zero_lockstep", mono_ns)

    def seq_of_stamp(self, stamp_ns: int) -> int | None:
        """The seq of the measured_js stamped ``stamp_ns`` (recent ones only)."""
        return self._stamps.get(stamp_ns)

    @staticmethod
    def _effort_vector(effort: Any) -> tuple[np.ndarray | None, str]:
        try:
            array = np.asarray(effort, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            return None, f"effort is not numeric: {exc}"
        if array.shape != (3,):
            return None, f"effort has {array.size} entries, expected 3 [phi, psi, d]"
        if not np.all(np.isfinite(array)):
            return None, f"effort has a non-finite entry: {array.tolist()}"
        return array.copy(), ""

    def _safe_effort(self, effort: np.ndarray, mono_ns: int) -> np.ndarray:
        """Effort limits (clamp) and joint-limit guard; zero unless ENABLED."""
        if self.operating_state != STATE_ENABLED:
            return np.zeros(3)
        settings = self.settings
        limit = settings.effort_limit
        over = np.abs(effort) > limit
        if np.any(over):
            for i in np.flatnonzero(over):
                self.stats.effort_clamped[i] += 1
            self._log(
                "warn",
                "clamp",
                f"effort {effort.tolist()} clamped to the limits {limit.tolist()}",
                mono_ns,
            )
            effort = np.clip(effort, -limit, limit)
        if self.latest is not None:
            q = self.latest.position
            pushing_out = ((q >= settings.joint_upper - settings.guard_margin) & (effort > 0)) | (
                (q <= settings.joint_lower + settings.guard_margin) & (effort < 0)
            )
            if np.any(pushing_out):
                for i in np.flatnonzero(pushing_out):
                    self.stats.joint_guard[i] += 1
                names = ", ".join(JOINT_NAMES[i] for i in np.flatnonzero(pushing_out))
                self._log(
                    "warn",
                    "joint_guard",
                    f"joint-limit guard: effort on {names} pushing out of the travel "
                    f"at q = {q.tolist()} set to 0",
                    mono_ns,
                )
                effort = np.where(pushing_out, 0.0, effort)
        return effort

    def command_from_effort(
        self,
        effort: Any,
        mono_ns: int,
        *,
        stamp_ns: int | None = None,
        seq: int | None = None,
        error: str = "",
        source: str = "servo_jf",
    ) -> OutgoingCommand | None:
        """A controller's joint efforts [N m, N m, N] for one STATE (``seq``, or the ``stamp_ns``
        of its measured_js) through the safety path; the COMMAND to send, or None if dropped.

        ``error`` (or an effort that is not 3 finite numbers) rejects it: counted, logged, and
        zero current is sent at once (for that STATE if it can still be answered, else the
        newest one, else the next).

        Dropped and counted: an unknown stamp, older than ``max_command_age`` samples, a STATE
        already answered (at most one COMMAND per STATE), or older than one already answered.
        A controller counts as commanding (see :meth:`controller_active`) from its accepted
        commands; in lock-step from every well-formed one.
        """
        if seq is None and stamp_ns is not None:
            seq = self._stamps.get(stamp_ns)
        array = None
        if not error:
            array, error = self._effort_vector(effort)
        if error:
            self.stats.commands_dropped["invalid"] += 1
            self._log(
                "warn",
                f"invalid_command:{source}",
                f"rejected {source}: {error}; zero current",
                mono_ns,
            )
            target = seq if seq is not None and self._can_answer(seq) else None
            if target is None and self.latest is not None and self._can_answer(self.latest.seq):
                target = self.latest.seq
            if target is None:
                self._force_zero = True
                return None
            return self._build(target, self._zero, "zero_rejected", mono_ns)
        assert array is not None
        if self.settings.lockstep:
            # Lock-step: any well-formed command means a controller is commanding, even one that
            # is dropped below (late, duplicate): the driver then waits for its answers, which
            # paces the board to the controller and lets a lagging one catch up.
            self._note_controller(mono_ns)
        if seq is None:
            self.stats.commands_dropped["unknown_stamp"] += 1
            self._log(
                "warn",
                "unknown_stamp",
                f"dropped {source}: stamp {stamp_ns} is not one of the last "
                f"{self.settings.stamp_history} measured_js stamps",
                mono_ns,
            )
            return None
        if self.latest is not None:
            age = seq_packets_between(self.latest.seq, seq)
            if age > self.settings.max_command_age:
                self.stats.commands_dropped["too_old"] += 1
                self._log(
                    "warn",
                    "too_old",
                    f"dropped {source} for STATE {seq}: {age} samples old > "
                    f"max_command_age {self.settings.max_command_age}",
                    mono_ns,
                )
                return None
        if seq in self._answered:
            self.stats.commands_dropped["duplicate"] += 1
            self._log(
                "warn",
                "duplicate_command",
                f"dropped {source}: STATE {seq} already answered (at most one COMMAND per STATE)",
                mono_ns,
            )
            return None
        if not self._can_answer(seq):
            self.stats.commands_dropped["superseded"] += 1
            self._log(
                "warn",
                "superseded",
                f"dropped {source} for STATE {seq}: a newer STATE "
                f"({self._newest_answered}) was already answered",
                mono_ns,
            )
            return None
        self._note_controller(mono_ns)
        self._force_zero = False
        return self._build(seq, self._safe_effort(array, mono_ns), "control", mono_ns)

    def _note_controller(self, mono_ns: int) -> None:
        self._last_command_mono = mono_ns
        self._ticks_since_command = 0
        self._controller_was_active = True

    def command_from_consumer(
        self, sample: MeasuredSample, result: Any, mono_ns: int
    ) -> OutgoingCommand | None:
        """The in-process controller's answer for ``sample``: an effort array (safety path), None
        (not commanding: what :meth:`auto_command` sends) or the exception it raised (zero)."""
        if isinstance(result, BaseException):
            return self.command_from_effort(
                None,
                mono_ns,
                seq=sample.seq,
                source="in-process controller",
                error=f"on_sample raised {type(result).__name__}: {result}",
            )
        if result is None:
            return self.auto_command(sample, mono_ns, controller_may_answer=False)
        return self.command_from_effort(
            result, mono_ns, seq=sample.seq, source="in-process controller"
        )

    def count_ignored_servo(self) -> None:
        """A servo_jf arrived while an in-process controller is attached: ignored, counted."""
        self.stats.commands_dropped["ignored_attached"] += 1

    # ------------------------------------------------------------------ timer, requests
    def _link_reference(self) -> int | None:
        # Lock-step: the board waits for the driver's answer, so the silence counts from the
        # later of the last STATE and the last answer to one.
        if self._last_state_mono is None:
            return None
        if self.settings.lockstep and self._last_answer_mono is not None:
            return max(self._last_state_mono, self._last_answer_mono)
        return self._last_state_mono

    def link_up(self, mono_ns: int) -> bool:
        """A STATE arrived within ``link_timeout`` (lock-step: of the last answer to one)."""
        reference = self._link_reference()
        return reference is not None and mono_ns - reference <= self.settings.link_timeout * 1e9

    def housekeeping(self, mono_ns: int) -> OutgoingCommand | None:
        """Run from a timer (>= 10 Hz): link-loss FAULT; a hello (ENABLE clear, state_seq 0)
        every ``keepalive_period`` while no STATEs arrive."""
        if not self.active:
            return None
        reference = self._link_reference()
        if reference is not None and not self.link_up(mono_ns) and not self._link_lost:
            self._link_lost = True
            silent_ms = (mono_ns - reference) / 1e6
            self._fault(
                "link",
                f"link lost: no STATE for {silent_ms:.0f} ms (link_timeout "
                f"{self.settings.link_timeout * 1e3:.0f} ms)",
                mono_ns,
            )
        if self.link_up(mono_ns):
            return None
        if (
            self._last_send_mono is None
            or mono_ns - self._last_send_mono >= self.settings.keepalive_period * 1e9
        ):
            return self._build(0, self._zero, "hello", mono_ns, hello=True)
        return None

    def request_enable(self, mono_ns: int) -> tuple[bool, str]:
        """Enable the amplifiers (service ``enable``). Refused, saying why, when not possible."""
        if not self.active:
            return False, "driver is not active (lifecycle)"
        if self.operating_state == STATE_FAULT:
            return False, f"in FAULT ({self.fault_reason}): call reset_fault first"
        if not self.link_up(mono_ns):
            return False, (
                f"no STATE from the board {self.settings.board_host}:{self.settings.board_port} within "
                "link_timeout: not connected (the board is off or unreachable, or another host holds it: "
                "protocol.md rule 7, one host at a time)"
            )
        if self._status & STATUS_ESTOP:
            return False, "e-stop pressed"
        if self._status & STATUS_ENCODER_FAULT:
            return False, "encoder fault reported by the board"
        if self.operating_state == STATE_ENABLED:
            return True, "already enabled"
        self._enable_ticks = 0
        self._enable_confirmed = False
        self._set_state(STATE_ENABLED)
        self._log(
            "info",
            "enable",
            "enabled on request: amplifiers on (RESET_FAULT+ENABLE until the board confirms)",
            mono_ns,
        )
        return True, "enabled: amplifiers on"

    def request_disable(self, mono_ns: int) -> tuple[bool, str]:
        """Disable the amplifiers (service ``disable``); always succeeds."""
        if self.operating_state == STATE_ENABLED:
            self._set_state(STATE_DISABLED)
            self._log("info", "disable", "disabled on request: amplifiers off", mono_ns)
            return True, "disabled: amplifiers off"
        return True, f"amplifiers already off ({self.operating_state})"

    def request_reset_fault(self, mono_ns: int) -> tuple[bool, str]:
        """Leave FAULT for DISABLED (service ``reset_fault``) once its cause is gone.

        Sends RESET_FAULT (ENABLE clear) with the next COMMAND; a latched board watchdog trip or
        released e-stop is then acknowledged, and cleared on the board by the next ``enable``
        (which sends RESET_FAULT+ENABLE until the board reports its amplifiers on).
        """
        if self.operating_state != STATE_FAULT:
            return False, f"no fault to reset (operating_state {self.operating_state})"
        if not self.link_up(mono_ns):
            return (
                False,
                f"cannot reset ({self.fault_reason}): no STATE from the board within link_timeout",
            )
        if self._status & STATUS_ESTOP:
            return False, f"cannot reset ({self.fault_reason}): e-stop still pressed"
        if self._status & STATUS_ENCODER_FAULT:
            return False, f"cannot reset ({self.fault_reason}): encoder fault still reported"
        was = self.fault_reason
        self._acknowledged = self._status & STATUS_WATCHDOG
        self.fault_reason = ""
        self._reset_pulse = True
        self._set_state(STATE_DISABLED)
        self._log("info", "reset", f"fault reset ({was}): DISABLED", mono_ns)
        return True, f"fault reset (was: {was}); DISABLED, call enable to turn the amplifiers on"

    def stop_command(self, mono_ns: int) -> OutgoingCommand | None:
        """Amplifiers off now (deactivate, shutdown): DISABLED (FAULT stays) and the COMMAND to
        send, zero current with ENABLE clear (for the newest STATE if unanswered, else
        ``state_seq = 0``: computed from no STATE). None if nothing was ever sent."""
        self.request_disable(mono_ns)
        if self._last_send_mono is None:
            return None
        seq = (
            self.latest.seq if self.latest is not None and self._can_answer(self.latest.seq) else 0
        )
        return self._build(seq, self._zero, "stop", mono_ns)


# ------------------------------------------------------------------ the answering rule of issue 10
class NewRuleOracle(DriverCore):
    """The Python DriverCore with issue 10's answering rule, written from native/driver/driver.hpp's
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

    def __init__(
        self,
        settings: DriverSettings,
        rated: tuple[int, int, int],
        *,
        board_address: tuple[str, int] = ("127.0.0.1", 7701),
        foreign_address: tuple[str, int] = ("127.0.0.1", 7702),
    ):
        super().__init__(settings, board_address=board_address)
        self.foreign_address = foreign_address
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
        # stats.freshness in the native stats()' 64 bins, kept as it is counted (stats_dict runs
        # after every call of the differential test: binning the raw counter each time was most
        # of the oracle's cost once reboots had spread its keys)
        self._freshness_bins: Counter = Counter()

    def _effort_in_force(self, state, mono_ns):
        record = self._sent.get(state.cmd_seq) if state.cmd_seq else None
        if record is not None and record.state_seq:
            freshness = seq_packets_between(state.seq, record.state_seq)
            self._freshness_bins[min(max(freshness, 0), 63)] += 1
        return super()._effort_in_force(state, mono_ns)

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
        sample = super().on_datagram(
            data, self.board_address if from_board else self.foreign_address, receive_ns, mono_ns
        )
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
        enabled = self.operating_state == STATE_ENABLED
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
            and self.operating_state != STATE_FAULT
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
        if ok and was != STATE_ENABLED:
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
            and self.operating_state == STATE_ENABLED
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
        if self.operating_state == STATE_ENABLED:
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
                self._set_state(STATE_DISABLED)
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
            # the core loop's system calls, not the logic's (test_native_core_syscall_errors.py)
            "poll_errors": 0,
            "recv_errors": 0,
            "eventfd_errors": 0,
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
            "freshness": dict(self._freshness_bins),
        }
