"""ORACLE: the Python twin of the native board (arash_driver/native/emulator/board.cpp), the console
board's behaviour (docs/spec/protocol.md, "Board behaviour" 1-7) as a library.

The emulator runs the native board; no production code imports this module (the emulator's
options take the axis names from :data:`arash_dynamics.config.JOINT_NAMES`).

No sockets, no clock, no rclpy: a host (the tests) feeds datagrams to :meth:`Board.receive` and calls
:meth:`Board.tick` once per 1 ms tick with the latched encoder counts; the board answers with the
STATE to send and where to send it. Everything the rules decide is here, so that
``test/native/test_board.py`` can test each rule without a network. The emulator runs the native port of
this class (``native/emulator/board.cpp``); this one is its independent oracle in the tests (each rule test
runs against both, and a randomized differential test compares them byte for byte).

Decisions where protocol.md leaves room (stated in the README too):

* A COMMAND the tripped watchdog ignores is still a valid COMMAND for transport: it updates the
  last accepted seq and the STATE destination (a restarted host keeps receiving STATEs that show
  the trip), but not the set-points, the enable or ``cmd_seq``.
* While the watchdog is tripped no COMMAND's set-points are in force: ``cmd_seq`` is 0.
* During an e-stop (pressed, or released but not yet reset) COMMANDs are applied as usual
  (``cmd_seq`` names them) but the amplifiers stay off.
* RESET_FAULT without ENABLE clears nothing (rules 4 and 5 require both); while no host holds
  the board it still makes the board forget its last accepted seq (rule 2).
* An encoder fault only freezes that axis's count and sets status bit 3; the board does not
  disable the amplifiers (protocol.md gives it no such rule: the host must react).
* Rule 7: the holder is taken when a COMMAND is applied (at the tick), not when it is received:
  of two hosts whose ENABLE COMMANDs arrive within one tick, the one whose COMMAND the board
  applies (rule 2's newest; a new source makes the board forget the other's seq) holds it. The
  holder exists exactly while the amplifiers are on. A dropped foreign COMMAND counts in
  ``rx_errors`` (reason ``foreign`` in the totals), changes nothing else and is not stale.
* Freshness at the board (the project's figure, not a protocol field): for every STATE sent, the
  age ``seq - state_seq`` of the COMMAND in force in packets (1 = computed from the previous
  STATE), in :attr:`BoardCounters.state_age`; a COMMAND with ``state_seq`` 0 (a hello) or none
  in force counts as ``state_age_none``, one naming a STATE not yet sent as ``state_age_invalid``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

from ..protocol import (
    DAC_MAX,
    STATUS_ENABLED,
    STATUS_ENCODER_FAULT,
    STATUS_ESTOP,
    STATUS_WATCHDOG,
    Command,
    ProtocolError,
    State,
    decode_command,
    encode_state,
    seq_newer,
    seq_next,
    seq_packets_between,
)

Address = tuple[str, int]
#: ``callback(name, fields)``; fields always hold ``seq`` and ``tick_us`` (see :class:`Board`).
EventCallback = Callable[[str, dict[str, Any]], None]

_RX_ERRORS_MAX = 255
AXES = ("phi", "psi", "d")


class BoardError(ValueError):
    """A call to the board with an impossible argument (e.g. an unknown encoder axis)."""


@dataclass
class BoardCounters:
    """Totals since boot (for the exit summary and the tests)."""

    commands_accepted: int = 0
    commands_applied: int = 0
    stale_dropped: int = 0
    ignored_while_tripped: int = 0
    rx_errors: int = 0
    rx_error_reasons: dict[str, int] = field(default_factory=dict)
    states_sent: int = 0
    watchdog_trips: int = 0
    foreign_dropped: int = 0
    holders: int = 0
    #: age (packets) -> STATEs sent with the COMMAND in force computed from that many STATEs back
    state_age: dict[int, int] = field(default_factory=dict)
    state_age_none: int = 0
    state_age_invalid: int = 0


class Board:
    """The board's state machine: command intake, watchdog, e-stop latch, STATE building.

    Events (``name``: extra fields) passed to ``on_event`` or, without it, appended to
    :attr:`events` as ``(name, fields)``; ``seq`` is the seq of the last STATE sent (for events
    decided in :meth:`tick`, the STATE of that tick) and ``tick_us`` the board clock of it:

    * ``first_command``, ``new_source``: ``source`` (``"host:port"``), ``cmd_seq``;
    * ``stale_command``: ``cmd_seq``, ``last_seq``;
    * ``rx_error``: ``reason`` (one per invalid datagram);
    * ``enabled``, ``disabled``: ``cmd_seq`` (``disabled`` also ``reason``: command, watchdog,
      estop);
    * ``watchdog_trip``: ``ticks_since_command``, ``last_cmd_seq``;
    * ``reset_fault``: ``cleared`` (list of ``watchdog``, ``estop``), ``cmd_seq``;
    * ``estop_pressed``, ``estop_released``; ``encoder_fault_start``, ``encoder_fault_end``
      (``axis``);
    * rule 7: ``foreign_command``: ``source``, ``holder``, ``cmd_seq`` (a dropped COMMAND of
      another host); ``holder_acquired``: ``source``, ``cmd_seq`` (right after ``enabled``);
      ``holder_released``: ``source``, ``reason`` (right after ``disabled``).
    """

    def __init__(self, *, watchdog_ticks: int = 20, on_event: EventCallback | None = None):
        """Args:
            watchdog_ticks: trip on this many consecutive ticks without a new valid COMMAND
                (``emulator.watchdog_ticks`` of console.yaml; protocol.md says 20).

        Raises:
            BoardError: ``watchdog_ticks`` is not an integer >= 1.
        """
        if (
            isinstance(watchdog_ticks, bool)
            or not isinstance(watchdog_ticks, int)
            or watchdog_ticks < 1
        ):
            raise BoardError(f"watchdog_ticks must be an integer >= 1, got {watchdog_ticks!r}")
        self.watchdog_ticks = watchdog_ticks
        self.events: list[tuple[str, dict[str, Any]]] = []
        self._on_event = on_event if on_event is not None else self._append_event
        self.counters = BoardCounters()
        self._source: Address | None = None  # source of the last valid COMMAND
        self._last_seq: int | None = None  # last accepted seq (None: forgotten)
        self._destination: Address | None = None  # where STATEs go
        self._holder: Address | None = None  # rule 7: the host that has the amplifiers on
        self._pending: Command | None = None  # newest accepted COMMAND since the last tick
        self._pending_source: Address | None = None
        self._in_force: Command | None = None  # set-points in force (None: none)
        self._enabled = False
        self._tripped = False
        self._estop_pressed = False
        self._estop_latched = False  # pressed at some time, not yet reset
        self._ticks_since_command = 0
        self._rx_errors = 0  # since the previous STATE
        self._fault_axis: int | None = None
        self._fault_count: int | None = None
        self._seq = 0  # last STATE seq sent (0: none yet)
        self._tick_us = 0
        self._last_state: State | None = None

    # ------------------------------------------------------------------ what the board shows
    @property
    def enabled(self) -> bool:
        """Amplifiers enabled (status bit 0)."""
        return self._enabled

    @property
    def watchdog_tripped(self) -> bool:
        return self._tripped

    @property
    def estop_pressed(self) -> bool:
        return self._estop_pressed

    @property
    def destination(self) -> Address | None:
        """Where STATEs go: the source of the most recent valid, non-stale COMMAND."""
        return self._destination

    @property
    def holder(self) -> Address | None:
        """The host that holds the board (rule 7): set exactly while the amplifiers are on."""
        return self._holder

    @property
    def pending_command(self) -> Command | None:
        """The newest COMMAND accepted since the last tick (applied at the next tick), if any."""
        return self._pending

    @property
    def command_in_force(self) -> Command | None:
        """The COMMAND whose set-points are in force (None before the first and while tripped)."""
        return self._in_force

    @property
    def applied_dac(self) -> tuple[int, int, int]:
        """DAC codes in force: the command's (-32768 as -32767), zero when amplifiers are off."""
        if not self._enabled or self._in_force is None:
            return (0, 0, 0)
        low = -DAC_MAX
        a, b, c = self._in_force.dac
        return (max(a, low), max(b, low), max(c, low))

    @property
    def status(self) -> int:
        """Status bits as the next STATE would show them."""
        status = 0
        if self._enabled:
            status |= STATUS_ENABLED
        if self._tripped:
            status |= STATUS_WATCHDOG
        if self._estop_pressed:
            status |= STATUS_ESTOP
        if self._fault_axis is not None:
            status |= STATUS_ENCODER_FAULT
        return status

    @property
    def seq(self) -> int:
        """seq of the last STATE sent (0 before the first)."""
        return self._seq

    @property
    def last_state(self) -> State | None:
        """The last STATE built by :meth:`tick` and sent."""
        return self._last_state

    @property
    def ticks_since_command(self) -> int:
        return self._ticks_since_command

    # ------------------------------------------------------------------ inputs
    def receive(self, data: bytes, source: Address) -> None:
        """One datagram from ``source``: validate, rule 7, drop stale, keep the newest (rule 2).

        Never raises for any bytes: an invalid datagram is counted in ``rx_errors``.
        """
        try:
            command = decode_command(data)
        except ProtocolError as exc:
            self._rx_errors += 1
            self.counters.rx_errors += 1
            reasons = self.counters.rx_error_reasons
            reasons[exc.reason] = reasons.get(exc.reason, 0) + 1
            self._emit("rx_error", reason=exc.reason)
            return
        source = (str(source[0]), int(source[1]))
        if self._holder is not None and source != self._holder:
            # Rule 7: while a host holds the board, a COMMAND from anyone else changes nothing.
            self._rx_errors += 1
            self.counters.rx_errors += 1
            self.counters.foreign_dropped += 1
            reasons = self.counters.rx_error_reasons
            reasons["foreign"] = reasons.get("foreign", 0) + 1
            self._emit(
                "foreign_command",
                source=_format_address(source),
                holder=_format_address(self._holder),
                cmd_seq=command.seq,
            )
            return
        if self._source is None:
            self._emit("first_command", source=_format_address(source), cmd_seq=command.seq)
        elif source != self._source:
            self._emit(
                "new_source",
                source=_format_address(source),
                cmd_seq=command.seq,
                previous=_format_address(self._source),
            )
            self._last_seq = None  # rule 2: a restarted host is never locked out (no holder here)
        self._source = source
        if command.reset_fault and self._holder is None:
            self._last_seq = None
        if self._last_seq is not None and not seq_newer(command.seq, self._last_seq):
            self.counters.stale_dropped += 1
            self._emit("stale_command", cmd_seq=command.seq, last_seq=self._last_seq)
            return
        self._last_seq = command.seq
        self._destination = source
        self._pending = command
        self._pending_source = source
        self.counters.commands_accepted += 1

    def press_estop(self) -> None:
        """The e-stop button is pressed: amplifiers off at once, latched until reset (rule 5)."""
        if self._estop_pressed:
            return
        self._estop_pressed = True
        self._estop_latched = True
        self._emit("estop_pressed")
        self._set_enabled(False, reason="estop")

    def release_estop(self) -> None:
        """The e-stop is released: bit 2 clears; amplifiers stay off until RESET_FAULT+ENABLE."""
        if not self._estop_pressed:
            return
        self._estop_pressed = False
        self._emit("estop_released")

    def set_encoder_fault(self, axis: int | str | None) -> None:
        """Freeze one axis's count (a stuck channel, status bit 3), or clear the fault (None).

        Raises:
            BoardError: unknown axis.
        """
        if axis is None:
            if self._fault_axis is not None:
                self._emit("encoder_fault_end", axis=AXES[self._fault_axis])
            self._fault_axis = None
            self._fault_count = None
            return
        index = _axis_index(axis)
        if self._fault_axis is not None and self._fault_axis != index:
            self.set_encoder_fault(None)
        if self._fault_axis is None:
            self._fault_axis = index
            self._fault_count = None  # frozen at the next latch
            self._emit("encoder_fault_start", axis=AXES[index])

    # ------------------------------------------------------------------ the tick
    def tick(self, counts, buttons: int, now_us: int) -> tuple[bytes | None, Address | None]:
        """One 1 ms tick: latch, apply the newest COMMAND, watchdog, build the STATE (rule 1).

        Args:
            counts: the encoder counts latched now (3 ints).
            buttons: button bits (0 handle, 1 pedal).
            now_us: the board clock [us] (the STATE's ``tick_us``).

        Returns:
            ``(state bytes, destination)``, or ``(None, None)`` before the first valid COMMAND
            (the board sends nothing then, and no seq is used).
        """
        self._tick_us = int(now_us)
        latched = [int(c) for c in counts]
        if self._fault_axis is not None:
            if self._fault_count is None:
                self._fault_count = latched[self._fault_axis]
            latched[self._fault_axis] = self._fault_count
        sending = self._destination is not None
        next_seq = seq_next(self._seq) if sending else self._seq
        command, self._pending = self._pending, None
        if command is not None:
            self._ticks_since_command = 0
            self._apply(command, self._pending_source, next_seq)
        else:
            self._ticks_since_command += 1
            if self._enabled and self._ticks_since_command >= self.watchdog_ticks:
                self._trip(next_seq)
        if not sending:
            return None, None
        state = State(
            seq=next_seq,
            tick_us=self._tick_us,
            counts=(latched[0], latched[1], latched[2]),
            cmd_seq=self._in_force.seq if self._in_force is not None else 0,
            status=self.status,
            buttons=int(buttons) & 0xFF,
            rx_errors=min(self._rx_errors, _RX_ERRORS_MAX),
        )
        self._rx_errors = 0
        self._seq = next_seq
        self._last_state = state
        self.counters.states_sent += 1
        self._count_age(next_seq)
        return encode_state(state), self._destination

    # ------------------------------------------------------------------ internals
    def _count_age(self, seq: int) -> None:
        counters = self.counters
        if self._in_force is None or self._in_force.state_seq == 0:
            counters.state_age_none += 1
            return
        age = seq_packets_between(seq, self._in_force.state_seq)
        if age <= 0:
            counters.state_age_invalid += 1
        else:
            counters.state_age[age] = counters.state_age.get(age, 0) + 1

    def _apply(self, command: Command, source: Address | None, seq: int) -> None:
        reset = command.reset_fault and command.enable
        if self._tripped and not reset:
            self.counters.ignored_while_tripped += 1
            return
        if reset:
            cleared = []
            if self._tripped:
                self._tripped = False
                cleared.append("watchdog")
            if self._estop_latched and not self._estop_pressed:
                self._estop_latched = False
                cleared.append("estop")
            self._emit("reset_fault", seq=seq, cleared=cleared, cmd_seq=command.seq)
        self._in_force = command
        self.counters.commands_applied += 1
        allowed = not (self._tripped or self._estop_pressed or self._estop_latched)
        self._set_enabled(
            command.enable and allowed,
            reason="command",
            seq=seq,
            cmd_seq=command.seq,
            source=source,
        )

    def _trip(self, seq: int) -> None:
        self._tripped = True
        self.counters.watchdog_trips += 1
        last = self._in_force.seq if self._in_force is not None else 0
        self._emit(
            "watchdog_trip",
            seq=seq,
            ticks_since_command=self._ticks_since_command,
            last_cmd_seq=last,
        )
        self._in_force = None
        self._set_enabled(False, reason="watchdog", seq=seq, cmd_seq=last)

    def _set_enabled(
        self,
        enabled: bool,
        *,
        reason: str,
        seq: int | None = None,
        cmd_seq: int = 0,
        source: Address | None = None,
    ) -> None:
        if enabled == self._enabled:
            return
        self._enabled = enabled
        if enabled:
            self._emit("enabled", seq=seq, cmd_seq=cmd_seq)
            # Rule 7: the COMMAND that turned the amplifiers on makes its source the holder.
            assert source is not None, "only a COMMAND enables"
            self._holder = source
            self.counters.holders += 1
            self._emit("holder_acquired", seq=seq, source=_format_address(source), cmd_seq=cmd_seq)
            return
        self._emit("disabled", seq=seq, cmd_seq=cmd_seq, reason=reason)
        if self._holder is not None:  # rule 7: amplifiers off releases the board
            holder, self._holder = self._holder, None
            self._emit("holder_released", seq=seq, source=_format_address(holder), reason=reason)

    def _emit(self, name: str, seq: int | None = None, **fields: Any) -> None:
        self._on_event(
            name, {"seq": self._seq if seq is None else seq, "tick_us": self._tick_us, **fields}
        )

    def _append_event(self, name: str, fields: dict[str, Any]) -> None:
        self.events.append((name, fields))


def _axis_index(axis: int | str) -> int:
    if isinstance(axis, str):
        if axis in AXES:
            return AXES.index(axis)
        if axis.isdigit():
            axis = int(axis)
    if isinstance(axis, int) and not isinstance(axis, bool) and 0 <= axis < len(AXES):
        return axis
    raise BoardError(f"unknown encoder axis {axis!r}: use one of {list(AXES)} or 0..2")


def _format_address(address: Address) -> str:
    return f"{address[0]}:{address[1]}"
