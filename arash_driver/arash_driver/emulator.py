"""The emulated console as a process: a UDP board (board.py) in front of the physics (plant.py).

    python -m arash_driver.emulator [--port 7701] [--lockstep] [...]      (ros_ws/emulator.sh)

Real-time mode: one tick per 1 ms on an absolute monotonic timeline. Between ticks the process
sleeps in ``select`` on the socket (no busy-wait) and hands every datagram to the board; at the
deadline it latches the counts, applies the newest COMMAND, sends the STATE, then integrates the
plant over the tick with the effort now in force. A tick that is a whole period or more late is a
stall: the world pauses (no physics for the missed time), the timeline resynchronises to now (no
burst of missed ticks), ``tick_us`` jumps by the real time, and a ``stall`` event is logged.

Lock-step mode (``--lockstep``): after each STATE the emulator waits for the COMMAND that answers
it (``state_seq`` = that STATE's seq) and only then runs the next tick; ``tick_us`` advances by
exactly 1000 per tick. It gives up after ``--lockstep-timeout`` s of wall time and runs the tick
anyway, so a dead host still trips the watchdog (20 ticks, i.e. 20 timeouts).

Stdout carries exactly one line, ``EMULATOR READY port=<port> mode=<realtime|lockstep>``, once the
socket is bound; progress, stalls and events go to stderr. SIGINT/SIGTERM end the run cleanly
(logs flushed and closed, exit code 0). No rclpy here: the driver node is the ROS side.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import gc
import csv
import json
import math
import os
import random
import select
import signal
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence, TextIO

import numpy as np

from arash_dynamics.config import ConfigError, ConsoleConfig, MechanismConfig, number
from arash_dynamics.model import ConsoleModel

from .board import AXES, Address, Board
from .plant import ConsolePlant, PlantError, PlantOptions
from .protocol import BUTTON_HANDLE, BUTTON_PEDAL, STATE_SIZE, STATUS_ENABLED

TRUTH_LOG_COLUMNS = (
    "seq,tick_us,t,q_phi,q_psi,q_d,qd_phi,qd_psi,qd_d,counts_phi,counts_psi,counts_d,"
    "effort_phi,effort_psi,effort_d,dac_phi,dac_psi,dac_d,cmd_seq,cmd_state_seq,status,buttons,rx_errors"
).split(",")

_BUTTON_BITS = {"handle": BUTTON_HANDLE, "pedal": BUTTON_PEDAL}
#: Board events that are frequent by nature: logged in the event log, not echoed on stderr.
_QUIET_EVENTS = frozenset({"rx_error", "stale_command", "state_lost", "state_duplicated", "state_reordered",
                           "state_corrupted", "send_error"})
_MIN_SUBSTEPS = 10


class EmulatorError(ValueError):
    """Bad emulator settings or command-line values; the message names the option."""


# ---------------------------------------------------------------------- settings
@dataclass(frozen=True)
class EmulatorSettings:
    """The ``emulator:`` block of ``console.yaml`` that the process needs (plant keys: plant.py)."""

    host: str
    port: int
    period: float
    substeps: int
    truth_params: str
    watchdog_ticks: int
    lockstep_timeout: float
    log_flush_period: float
    progress_period: float
    event_echo_period: float
    priority: int
    resync_late: float

    @classmethod
    def from_config(cls, console: ConsoleConfig) -> "EmulatorSettings":
        """Raises: ConfigError naming the key (substeps must be >= 10: console.md)."""
        raw = console.emulator
        where = f"{console.source}: emulator"

        def integer(key: str, low: int) -> int:
            value = raw.get(key)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ConfigError(f"{where}: '{key}' must be an integer >= {low}, got {value!r}")
            return value

        port = raw.get("port")
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise ConfigError(f"{where}: 'port' must be an integer in 0..65535, got {port!r}")
        return cls(
            host=str(raw.get("host", "127.0.0.1")),
            port=port,
            period=number(raw, "period", where, positive=True),
            substeps=integer("substeps", _MIN_SUBSTEPS),
            truth_params=str(raw.get("truth_params", "identified")),
            watchdog_ticks=integer("watchdog_ticks", 1),
            lockstep_timeout=number(raw, "lockstep_timeout", where, positive=True),
            log_flush_period=number(raw, "log_flush_period", where, positive=True),
            progress_period=number(raw, "progress_period", where, positive=True),
            event_echo_period=number(raw, "event_echo_period", where, positive=True),
            priority=integer("priority", 0) if "priority" in raw else 0,
            resync_late=number(raw, "resync_late", where, positive=True) if "resync_late" in raw else 1.0,
        )


# ---------------------------------------------------------------------- scenario (emulated time)
@dataclass(frozen=True)
class Interval:
    """Ticks ``[start, end)`` of emulated time (``end`` None: to the end of the run)."""

    start: int
    end: int | None = None

    def contains(self, tick: int) -> bool:
        return self.start <= tick and (self.end is None or tick < self.end)


@dataclass(frozen=True)
class Scenario:
    """What happens to the console at given emulated times (converted to tick numbers)."""

    estops: tuple[Interval, ...] = ()
    encoder_faults: tuple[tuple[int, Interval], ...] = ()
    buttons: tuple[tuple[int, Interval], ...] = ()
    hand_force: np.ndarray | None = None
    hand_force_window: Interval = Interval(0)

    def estop_pressed(self, tick: int) -> bool:
        return any(window.contains(tick) for window in self.estops)

    def encoder_fault_axis(self, tick: int) -> int | None:
        axis = None
        for index, window in self.encoder_faults:
            if window.contains(tick):
                axis = index
        return axis

    def button_bits(self, tick: int) -> int:
        bits = 0
        for bit, window in self.buttons:
            if window.contains(tick):
                bits |= bit
        return bits

    def force_at(self, tick: int) -> np.ndarray | None:
        if self.hand_force is None or not self.hand_force_window.contains(tick):
            return None
        return self.hand_force


def _seconds(text: str, option: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise EmulatorError(f"{option}: {text!r} is not a time in seconds") from None
    if not math.isfinite(value) or value < 0.0:
        raise EmulatorError(f"{option}: time {text!r} must be finite and >= 0 s")
    return value


def _window(text: str, option: str, period: float, *, need_start: bool = True) -> Interval:
    """``START[:END]`` [s] -> ticks (the first tick at or after each time)."""
    parts = text.split(":")
    if len(parts) not in (1, 2) or (need_start and not parts[0]):
        raise EmulatorError(f"{option}: {text!r} must be START_S[:END_S]")
    start = _seconds(parts[0], option)
    end = _seconds(parts[1], option) if len(parts) == 2 and parts[1] else None
    if end is not None and end <= start:
        raise EmulatorError(f"{option}: end {end} s must be after start {start} s in {text!r}")
    to_tick = lambda s: int(math.ceil(s / period - 1e-9))  # noqa: E731
    return Interval(to_tick(start), None if end is None else to_tick(end))


def build_scenario(args: argparse.Namespace, period: float) -> Scenario:
    """Scenario of the command line (--estop, --encoder-fault, --button-schedule, --hand-force).

    Raises:
        EmulatorError: a malformed value, naming the option.
    """
    estops = tuple(_window(text, "--estop", period) for text in args.estop)
    faults = []
    for text in args.encoder_fault:
        axis, _, window = text.partition(":")
        if axis not in AXES and axis not in ("0", "1", "2"):
            raise EmulatorError(f"--encoder-fault: axis {axis!r} in {text!r} must be one of {list(AXES)} or 0..2")
        if not window:
            raise EmulatorError(f"--encoder-fault: {text!r} must be AXIS:START_S[:END_S]")
        faults.append((AXES.index(axis) if axis in AXES else int(axis), _window(window, "--encoder-fault", period)))
    buttons = []
    if args.button_schedule:
        for item in args.button_schedule.split(","):
            name, _, window = item.strip().partition(":")
            if name not in _BUTTON_BITS or not window:
                raise EmulatorError(
                    f"--button-schedule: {item!r} must be NAME:START_S:END_S with NAME in {sorted(_BUTTON_BITS)}"
                )
            buttons.append((_BUTTON_BITS[name], _window(window, "--button-schedule", period)))
    force = None
    if args.hand_force is not None:
        force = np.array(args.hand_force, dtype=float)
        if not np.isfinite(force).all():
            raise EmulatorError(f"--hand-force: {args.hand_force} must be finite (N)")
    elif args.hand_force_window is not None:
        raise EmulatorError("--hand-force-window needs --hand-force FX FY FZ")
    window = _window(args.hand_force_window, "--hand-force-window", period) if args.hand_force_window else Interval(0)
    return Scenario(tuple(estops), tuple(faults), tuple(buttons), force, window)


# ---------------------------------------------------------------------- the wire (faults on STATEs)
@dataclass
class WireFaults:
    """Seeded faults on the STATEs sent: loss, duplication, reordering, corruption.

    :meth:`outgoing` takes one STATE and returns the datagrams to put on the wire now, in order,
    with what was done to it (for the event log). Reordering holds a STATE back and sends it
    right after the next one that is sent. Corruption flips one random bit in bytes 8..39 (so the
    header stays valid and the receiver rejects it by ``crc``).
    """

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    corrupt: float = 0.0
    rng: random.Random = field(default_factory=lambda: random.Random(0))
    _held: bytes | None = None

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder", "corrupt"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
                raise EmulatorError(f"--{name}: probability must be in [0, 1], got {value!r}")

    @property
    def active(self) -> bool:
        return any((self.loss, self.duplicate, self.reorder, self.corrupt))

    def outgoing(self, data: bytes) -> tuple[list[bytes], list[str]]:
        """Datagrams to send now for the STATE ``data`` and the faults applied to it."""
        if not self.active:
            return [data], []
        faults: list[str] = []
        if self.rng.random() < self.loss:
            return [], ["lost"]
        if self.rng.random() < self.corrupt:
            corrupted = bytearray(data)
            corrupted[self.rng.randrange(8, STATE_SIZE)] ^= 1 << self.rng.randrange(8)
            data = bytes(corrupted)
            faults.append("corrupted")
        out = [data]
        if self.rng.random() < self.duplicate:
            out.append(data)
            faults.append("duplicated")
        if self._held is not None:
            out.append(self._held)
            self._held = None
        elif self.rng.random() < self.reorder:
            self._held = out.pop(0)
            faults.append("reordered")
        return out, faults


# ---------------------------------------------------------------------- logs
class _LogFile:
    """A text log file (or none) that is flushed and closed exactly once; a context manager."""

    def __init__(self, path: str | os.PathLike[str] | None, **open_args: Any):
        self._file: TextIO | None = open(path, "w", encoding="utf-8", **open_args) if path else None

    def flush(self) -> None:
        if self._file is not None and not self._file.closed:
            self._file.flush()

    def close(self) -> None:
        if self._file is not None and not self._file.closed:
            self._file.flush()
            self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class TruthLog(_LogFile):
    """Ground-truth CSV, one row per STATE the board sent (the emulator flushes it periodically)."""

    def __init__(self, path: str | os.PathLike[str]):
        super().__init__(path, newline="")
        self._writer = csv.writer(self._file)
        self._writer.writerow(TRUTH_LOG_COLUMNS)
        self.flush()

    def write(self, row: Sequence[Any]) -> None:
        self._writer.writerow(row)


class EventLog(_LogFile):
    """Events as JSON lines (file, optional) and as throttled lines on stderr (unless quiet)."""

    def __init__(self, path: str | os.PathLike[str] | None, *, quiet: bool, echo_period: float):
        super().__init__(path)
        self._quiet = quiet
        self._echo_period = echo_period
        self._last_echo: dict[str, float] = {}
        self._suppressed: collections.Counter[str] = collections.Counter()
        self.counts: collections.Counter[str] = collections.Counter()

    def write(self, name: str, fields: dict[str, Any]) -> None:
        self.counts[name] += 1
        record = {"event": name, **fields}
        if self._file is not None:
            self._file.write(json.dumps(record, separators=(",", ":")) + "\n")
            if name not in _QUIET_EVENTS:
                self._file.flush()
        if self._quiet or name in _QUIET_EVENTS:
            return
        now = time.monotonic()
        if now - self._last_echo.get(name, -math.inf) < self._echo_period:
            self._suppressed[name] += 1
            return
        self._last_echo[name] = now
        more = self._suppressed.pop(name, 0)
        details = " ".join(f"{key}={value}" for key, value in fields.items())
        note(f"event {name} {details}" + (f" (+{more} more since the last)" if more else ""))


def note(text: str) -> None:
    """One line on stderr (progress, stalls, events)."""
    print(f"emulator: {text}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------------- the process
class Emulator:
    """Board + plant + UDP socket + logs for one run (use as a context manager)."""

    def __init__(
        self,
        *,
        settings: EmulatorSettings,
        plant: ConsolePlant,
        scenario: Scenario,
        wire: WireFaults,
        lockstep: bool,
        lockstep_timeout: float,
        delay: float,
        duration: float | None,
        truth_log: TruthLog | None,
        events: EventLog,
        quiet: bool,
        hold_until_enabled: bool = False,
    ):
        self.settings = settings
        # A test option: the mechanism is held at rest (an operator's hand) until the amplifiers
        # are first enabled, e.g. so that a frictionless console does not fall before control starts.
        self.held = hold_until_enabled
        self.plant = plant
        self.scenario = scenario
        self.wire = wire
        self.lockstep = lockstep
        self.lockstep_timeout = lockstep_timeout
        self.delay = delay
        self.period = settings.period
        self.max_ticks = None if duration is None else int(math.ceil(duration / settings.period - 1e-9))
        self.truth_log = truth_log
        self.events = events
        self.quiet = quiet
        self.board = Board(watchdog_ticks=settings.watchdog_ticks, on_event=self._board_event)
        self.tick_index = 0              # ticks run (emulated time = tick_index * period)
        self.stalls = 0
        self.lockstep_timeouts = 0
        self.send_errors = 0
        self.datagrams_sent = 0
        self._stop = False
        self._outbox: collections.deque[tuple[float, bytes, Address]] = collections.deque()
        self._sock: socket.socket | None = None
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._previous_handlers: dict[int, Any] = {}
        self._answered = False
        self._boot = time.monotonic()          # board clock zero; set again when run() starts
        self._last_progress = self._boot
        self._last_tick_us = 0
        self._last_flush = self._boot
        # Timing figures for the exit event (bounded: the last 100 s of ticks).
        self._compute_s: collections.deque[float] = collections.deque(maxlen=100_000)
        self._late_s: collections.deque[float] = collections.deque(maxlen=100_000)

    # -------------------------------------------------------------- set-up and tear-down
    def open(self, host: str, port: int) -> int:
        """Bind the UDP socket; install the SIGINT/SIGTERM handlers. Returns the bound port.

        Raises:
            OSError: the address cannot be bound (e.g. the port is in use).
        """
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((host, port))
        except OSError:
            sock.close()
            raise
        sock.setblocking(False)
        self._sock = sock
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        signal.set_wakeup_fd(self._wake_w.fileno(), warn_on_full_buffer=False)
        self._previous_handlers = {sig: signal.signal(sig, self._on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
        return sock.getsockname()[1]

    def close(self) -> None:
        if self._wake_w is not None:
            signal.set_wakeup_fd(-1)
        for sig, handler in self._previous_handlers.items():
            signal.signal(sig, handler)
        self._previous_handlers = {}
        for item in (self._sock, self._wake_r, self._wake_w):
            if item is not None:
                item.close()
        self._sock = self._wake_r = self._wake_w = None

    def __enter__(self) -> "Emulator":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _on_signal(self, signum: int, _frame: object) -> None:
        self._stop = True

    # -------------------------------------------------------------- main loops
    def run(self) -> None:
        """Run until a signal or the end of ``--duration``; then log the ``exit`` totals."""
        self._boot = self._last_progress = time.monotonic()
        failure = ""
        try:
            if self.lockstep:
                self._run_lockstep()
            else:
                self._run_realtime()
        except Exception as exc:  # logged in the exit event, then re-raised
            failure = f"{type(exc).__name__}: {exc}"
            raise
        finally:
            self._flush_outbox(math.inf)
            counters = self.board.counters
            self._event(
                "exit",
                states_sent=counters.states_sent,
                commands_accepted=counters.commands_accepted,
                commands_applied=counters.commands_applied,
                stale_dropped=counters.stale_dropped,
                rx_errors=counters.rx_errors,
                rx_error_reasons=dict(counters.rx_error_reasons),
                watchdog_trips=counters.watchdog_trips,
                stalls=self.stalls,
                lockstep_timeouts=self.lockstep_timeouts,
                ticks=self.tick_index,
                send_errors=self.send_errors,
                datagrams_sent=self.datagrams_sent,
                reason="signal" if self._stop else ("error: " + failure if failure else "duration"),
                tick_compute_us=_percentiles(self._compute_s),
                wake_late_us=_percentiles(self._late_s),
            )
            if self.truth_log is not None:
                self.truth_log.close()
            self.events.flush()

    def _run_realtime(self) -> None:
        period = self.period
        deadline = self._boot
        while not self._stop and not self._done():
            self._wait_until(deadline)
            if self._stop:
                break
            now = time.monotonic()
            late = now - deadline
            self._late_s.append(late)
            if late >= self.settings.resync_late * period:
                # The process did not run on time: the world paused with it (no physics for the
                # missed time, tick_us shows the jump). A tick late by only part of a period is a
                # (short) stall too: catching up with the next tick at once would be a burst that
                # leaves the host far less than a tick to answer this STATE.
                self.stalls += 1
                self._event("stall", missed_ms=round(late * 1e3, 3), missed_ticks=int(late / period))
                deadline = now
            self._tick(int(round((deadline - self._boot) * 1e6)))
            deadline += period

    def _run_lockstep(self) -> None:
        # No world before the first COMMAND: lock-step time is the host's.
        self._wait_until(math.inf, until=lambda: self.board.pending_command is not None)
        while not self._stop and not self._done():
            self._answered = False
            sent = self._tick(1000 * self.tick_index)
            if not sent:
                continue
            give_up = time.monotonic() + self.lockstep_timeout
            self._wait_until(give_up, until=lambda: self._answered)
            if self._stop:
                break
            if not self._answered:
                self.lockstep_timeouts += 1
                self._event("lockstep_timeout", timeout_s=self.lockstep_timeout)

    def _done(self) -> bool:
        return self.max_ticks is not None and self.tick_index >= self.max_ticks

    # -------------------------------------------------------------- one tick
    def _tick(self, tick_us: int) -> bool:
        """Latch, apply, send, integrate. Returns True if a STATE was sent."""
        started = time.monotonic()
        self._last_tick_us = tick_us
        tick, plant, board, scenario = self.tick_index, self.plant, self.board, self.scenario
        pressed = scenario.estop_pressed(tick)
        if pressed and not board.estop_pressed:
            board.press_estop()
        elif not pressed and board.estop_pressed:
            board.release_estop()
        board.set_encoder_fault(scenario.encoder_fault_axis(tick))
        buttons = scenario.button_bits(tick)
        q, qd = plant.q, plant.qd
        data, destination = board.tick(plant.counts(), buttons, tick_us)
        dac = board.applied_dac
        effort = plant.applied_effort(dac)
        if data is not None and destination is not None:
            state = board.last_state
            if self.truth_log is not None:
                command = board.command_in_force
                self.truth_log.write(
                    [state.seq, state.tick_us, f"{tick * self.period:.6f}", *(repr(float(x)) for x in q),
                     *(repr(float(x)) for x in qd), *state.counts, *(repr(float(x)) for x in effort), *dac,
                     state.cmd_seq, command.state_seq if command is not None else 0, state.status,
                     state.buttons, state.rx_errors]
                )
            self._send(data, destination, state.seq)
        if self.held and board.status & STATUS_ENABLED:
            self.held = False
            self._event("released", reason="amplifiers enabled (--hold-until-enabled)")
        force = scenario.force_at(tick)
        if not self.held:
            plant.step(effort, self.period, external=None if force is None else plant.tip_force_torque(force))
        self.tick_index += 1
        now = time.monotonic()
        self._compute_s.append(now - started)
        if now - self._last_flush >= self.settings.log_flush_period:
            self._last_flush = now
            if self.truth_log is not None:
                self.truth_log.flush()
            self.events.flush()
        if not self.quiet and now - self._last_progress >= self.settings.progress_period:
            self._last_progress = now
            self._progress()
        return data is not None

    def _progress(self) -> None:
        counters = self.board.counters
        q = self.plant.q
        note(
            f"t={self.tick_index * self.period:.3f} s states={counters.states_sent} "
            f"commands={counters.commands_accepted} stalls={self.stalls} rx_errors={counters.rx_errors} "
            f"status=0x{self.board.status:x} q=[{q[0]:.4f} rad, {q[1]:.4f} rad, {q[2] * 1e3:.3f} mm]"
        )

    # -------------------------------------------------------------- network
    def _send(self, data: bytes, destination: Address, seq: int) -> None:
        datagrams, faults = self.wire.outgoing(data)
        for fault in faults:
            self._event(f"state_{fault}", state_seq=seq)
        release = time.monotonic() + self.delay
        for datagram in datagrams:
            self._outbox.append((release, datagram, destination))
        if self.delay <= 0.0:
            self._flush_outbox(release)

    def _flush_outbox(self, now: float) -> None:
        while self._outbox and self._outbox[0][0] <= now and self._sock is not None:
            _release, datagram, destination = self._outbox.popleft()
            try:
                self._sock.sendto(datagram, destination)
                self.datagrams_sent += 1
            except OSError as exc:  # e.g. ICMP port unreachable from a host that went away
                self.send_errors += 1
                self._event("send_error", error=str(exc), destination=f"{destination[0]}:{destination[1]}")

    def _wait_until(self, deadline: float, *, until: Callable[[], bool] | None = None) -> None:
        """Sleep in select until ``deadline`` (monotonic s), handing datagrams to the board and
        sending delayed STATEs when due; returns early on a signal or once ``until()`` is true."""
        sock, wake = self._sock, self._wake_r
        assert sock is not None and wake is not None
        while not self._stop:
            now = time.monotonic()
            self._flush_outbox(now)
            if now >= deadline or (until is not None and until()):
                return
            wake_at = deadline if not self._outbox else min(deadline, self._outbox[0][0])
            timeout = None if math.isinf(wake_at) else max(0.0, wake_at - now)
            readable, _, _ = select.select([sock, wake], [], [], timeout)
            if wake in readable:
                try:
                    wake.recv(64)
                except BlockingIOError:
                    pass
            if sock in readable:
                self._drain(sock)

    def _drain(self, sock: socket.socket) -> None:
        while True:
            try:
                data, source = sock.recvfrom(2048)
            except BlockingIOError:
                return
            except ConnectionRefusedError:
                continue  # an ICMP error for an earlier send: nothing to read
            self.board.receive(data, source)
            pending = self.board.pending_command
            if pending is not None and pending.state_seq == self.board.seq and self.board.seq != 0:
                self._answered = True

    # -------------------------------------------------------------- events
    def _board_event(self, name: str, fields: dict[str, Any]) -> None:
        self.events.write(name, {**fields, "t": round(self.tick_index * self.period, 6)})

    def _event(self, name: str, **fields: Any) -> None:
        self.events.write(
            name,
            {"seq": self.board.seq, "tick_us": self._last_tick_us, "t": round(self.tick_index * self.period, 6),
             **fields},
        )


def _percentiles(samples: Sequence[float]) -> dict[str, float]:
    """Median, 99th percentile and maximum of durations [s], in microseconds."""
    if not samples:
        return {}
    values = np.asarray(samples) * 1e6
    return {
        "p50": round(float(np.percentile(values, 50)), 1),
        "p99": round(float(np.percentile(values, 99)), 1),
        "max": round(float(values.max()), 1),
        "n": int(values.size),
    }


# ---------------------------------------------------------------------- command line
def _ranged(kind: type, low: float, high: float, what: str) -> Callable[[str], Any]:
    """An argparse type: ``kind(text)`` within ``[low, high]``, else a message naming ``what``."""

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
        if not (math.isfinite(value) and low <= value <= high):
            raise argparse.ArgumentTypeError(f"{text!r}: {what} must be in [{low}, {high}]")
        return value

    return parse


_probability = _ranged(float, 0.0, 1.0, "a probability")
_positive_int = _ranged(int, 1, math.inf, "an integer >= 1")
_nonnegative_float = _ranged(float, 0.0, math.inf, "a number >= 0")
_port = _ranged(int, 0, 65535, "a UDP port (0: any free one)")


def build_parser(settings: EmulatorSettings) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m arash_driver.emulator",
        description="The emulated ARASH:ASiST console: protocol v1 board over UDP in front of the physics.",
    )
    net = parser.add_argument_group("network and timing")
    net.add_argument("--host", default=settings.host, help="UDP listen address (default %(default)s)")
    net.add_argument("--port", type=_port, default=settings.port, help="UDP listen port; 0: any free one (default %(default)s)")
    net.add_argument("--lockstep", action="store_true", help="wait for the answer to each STATE before the next tick")
    net.add_argument("--lockstep-timeout", type=_nonnegative_float, default=settings.lockstep_timeout,
                     help="wall-time seconds a lock-step tick waits for its answer (default %(default)s)")
    net.add_argument("--duration", type=_nonnegative_float, default=None, help="emulated seconds to run (default: forever)")
    phys = parser.add_argument_group("physics")
    phys.add_argument("--initial-pose", type=float, nargs=3, metavar=("PHI", "PSI", "D"), default=None,
                      help="start at rest here [rad, rad, m] (default: emulator.initial_pose of console.yaml)")
    phys.add_argument("--params", default=settings.truth_params,
                      help="rigid-body truth: identified, cad or a parameter file (default %(default)s)")
    phys.add_argument("--no-viscous", action="store_true")
    phys.add_argument("--no-coulomb", action="store_true")
    phys.add_argument("--no-elasticity", action="store_true")
    phys.add_argument("--no-friction", action="store_true", help="= --no-viscous --no-coulomb")
    phys.add_argument("--no-losses", action="store_true", help="= --no-viscous --no-coulomb --no-elasticity")
    phys.add_argument("--no-end-stops", action="store_true")
    phys.add_argument("--encoder-scale", type=_positive_int, default=1,
                      help="K: counts = floor(K x motor counts); configure the driver with K x counts_per_motor_rev")
    phys.add_argument("--no-dac-quantisation", action="store_true",
                      help="accepted for symmetry: over UDP the DAC code is the resolution, so it changes nothing")
    wire = parser.add_argument_group("faults on the STATEs sent")
    wire.add_argument("--seed", type=int, default=0, help="seed of every random choice (default %(default)s)")
    wire.add_argument("--loss", type=_probability, default=0.0)
    wire.add_argument("--duplicate", type=_probability, default=0.0)
    wire.add_argument("--reorder", type=_probability, default=0.0)
    wire.add_argument("--corrupt", type=_probability, default=0.0)
    wire.add_argument("--delay-ms", type=_nonnegative_float, default=0.0, help="wall-time delay of every STATE")
    scen = parser.add_argument_group("scenario (emulated time, seconds)")
    scen.add_argument("--estop", action="append", default=[], metavar="PRESS_S[:RELEASE_S]")
    scen.add_argument("--encoder-fault", action="append", default=[], metavar="AXIS:START_S[:END_S]",
                      help="stuck channel: the axis's count freezes, status bit 3 (AXIS phi, psi, d or 0..2)")
    scen.add_argument("--hand-force", type=float, nargs=3, metavar=("FX", "FY", "FZ"), default=None,
                      help="force at the tip [N], base frame (X up)")
    scen.add_argument("--hand-force-window", default=None, metavar="START_S:END_S")
    scen.add_argument("--hold-until-enabled", action="store_true",
                      help="hold the mechanism at rest (no physics) until the amplifiers are first enabled")
    scen.add_argument("--button-schedule", default="", metavar="SPEC", help='e.g. "handle:1.0:2.0,pedal:3.0:3.5"')
    logs = parser.add_argument_group("logs")
    logs.add_argument("--truth-log", default=None, metavar="FILE.csv")
    logs.add_argument("--event-log", default=None, metavar="FILE.jsonl")
    logs.add_argument("--quiet", action="store_true", help="no progress or event lines on stderr")
    parser.add_argument("--priority", type=int, default=settings.priority, metavar="N",
                        help="SCHED_FIFO priority of the emulator (it stands in for a dedicated board); "
                             "0 = normal scheduling (default: config, %(default)s)")
    return parser


def plant_options(args: argparse.Namespace, settings: EmulatorSettings) -> PlantOptions:
    """PlantOptions of the command line."""
    return PlantOptions(
        viscous=not (args.no_viscous or args.no_friction or args.no_losses),
        coulomb=not (args.no_coulomb or args.no_friction or args.no_losses),
        elasticity=not (args.no_elasticity or args.no_losses),
        end_stops=not args.no_end_stops,
        dac_quantisation=not args.no_dac_quantisation,
        substeps=settings.substeps,
        truth_params=args.params,
        encoder_scale=args.encoder_scale,
    )


def set_realtime_priority(priority: int, *, quiet: bool = False) -> None:
    """SCHED_FIFO for this process (the emulated board is dedicated hardware on a real console:
    a time-sharing slot would stall its ticks); a refusal (no privilege) only warns."""
    if priority <= 0:
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        note(f"SCHED_FIFO priority {priority} refused ({exc}); normal scheduling")
        return
    if not quiet:
        note(f"SCHED_FIFO priority {priority}")


def main(args: Sequence[str] | None = None) -> int:
    """Entry point (``python -m arash_driver.emulator``, ``ros_ws/emulator.sh``). Exit codes:
    0 after a signal or ``--duration``; 2 for bad options or configuration; 1 if the port
    cannot be bound or the physics failed (a non-finite state)."""
    try:
        console = ConsoleConfig.load()
        mechanism = MechanismConfig.load()
        settings = EmulatorSettings.from_config(console)
    except ConfigError as exc:
        print(f"emulator: configuration error: {exc}", file=sys.stderr)
        return 2
    parser = build_parser(settings)
    options = parser.parse_args(args)
    try:
        scenario = build_scenario(options, settings.period)
        wire = WireFaults(options.loss, options.duplicate, options.reorder, options.corrupt,
                          rng=random.Random(options.seed))
        plant_opts = plant_options(options, settings)
        model = ConsoleModel.load(plant_opts.truth_params, mechanism=mechanism)
        plant = ConsolePlant(plant_opts, initial_pose=options.initial_pose, model=model,
                             mechanism=mechanism, console=console)
    except (EmulatorError, PlantError, ConfigError) as exc:
        parser.error(str(exc))
    mode = "lockstep" if options.lockstep else "realtime"
    truth_log = None
    try:
        events = EventLog(options.event_log, quiet=options.quiet, echo_period=settings.event_echo_period)
        if options.truth_log:
            truth_log = TruthLog(options.truth_log)
    except OSError as exc:
        parser.error(f"cannot open a log file: {exc}")
    with events, (truth_log or contextlib.nullcontext()):
        emulator = Emulator(
            settings=settings, plant=plant, scenario=scenario, wire=wire, lockstep=options.lockstep,
            lockstep_timeout=options.lockstep_timeout, delay=options.delay_ms * 1e-3,
            duration=options.duration, truth_log=truth_log, events=events, quiet=options.quiet,
            hold_until_enabled=options.hold_until_enabled,
        )
        with emulator:
            try:
                port = emulator.open(options.host, options.port)
            except OSError as exc:
                print(f"emulator: cannot bind UDP {options.host}:{options.port}: {exc}", file=sys.stderr)
                return 1
            print(f"EMULATOR READY port={port} mode={mode}", flush=True)
            if not options.quiet:
                note(
                    f"listening on {options.host}:{port}, mode {mode}, truth {plant_opts.truth_params}, "
                    f"pose {plant.q.tolist()}, encoder scale {plant_opts.encoder_scale}"
                )
                if options.no_dac_quantisation:
                    note("--no-dac-quantisation: DAC codes are integers over UDP; each code's effort is applied exactly")
                if options.encoder_scale != 1:
                    note(f"encoder scale {options.encoder_scale}: configure the driver with "
                         f"{options.encoder_scale} x counts_per_motor_rev")
            set_realtime_priority(options.priority, quiet=options.quiet)
            gc.collect()
            gc.freeze()   # start-up objects out of the collector's way: shorter pauses in the loop
            try:
                emulator.run()
            except PlantError as exc:
                print(f"emulator: the physics failed, stopping: {exc}", file=sys.stderr)
                return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
