"""The native board (``arash_driver._native.emulator.Board``) behind the Python API of
``arash_driver.board.Board``, so that every rule test of test_board.py runs against both.

Only conversions here (tuples, events, counters): each rule lives once in native/board.cpp and
once, independently, in arash_driver/board.py.
"""

from __future__ import annotations

from typing import Any

from arash_driver import _native
from arash_driver import protocol as P
from arash_driver.board import Address, BoardCounters, BoardError, EventCallback, _axis_index


def _command(native) -> P.Command | None:
    if native is None:
        return None
    return P.Command(native.seq, native.state_seq, tuple(native.dac), native.flags)


class NativeBoard:
    """``Board(watchdog_ticks=20, on_event=None)`` of board.py, backed by the native board."""

    def __init__(self, *, watchdog_ticks: int = 20, on_event: EventCallback | None = None):
        if isinstance(watchdog_ticks, bool) or not isinstance(watchdog_ticks, int):
            raise BoardError(f"watchdog_ticks must be an integer >= 1, got {watchdog_ticks!r}")
        try:
            self._board = _native.emulator.Board(watchdog_ticks)
        except ValueError as exc:
            raise BoardError(str(exc)) from exc
        self.watchdog_ticks = watchdog_ticks
        self.events: list[tuple[str, dict[str, Any]]] = []
        self._on_event = on_event
        self._last_state: P.State | None = None

    def _collect(self) -> None:
        for name, fields in self._board.pop_events():
            if self._on_event is not None:
                self._on_event(name, fields)
            else:
                self.events.append((name, fields))

    # ------------------------------------------------------------------ inputs
    def receive(self, data: bytes, source: Address) -> None:
        self._board.receive(bytes(data), (str(source[0]), int(source[1])))
        self._collect()

    def tick(self, counts, buttons: int, now_us: int) -> tuple[bytes | None, Address | None]:
        data, destination = self._board.tick(
            tuple(int(c) for c in counts), int(buttons), int(now_us)
        )
        self._collect()
        if data is not None:
            self._last_state = P.decode_state(data)
        return data, destination

    def press_estop(self) -> None:
        self._board.press_estop()
        self._collect()

    def release_estop(self) -> None:
        self._board.release_estop()
        self._collect()

    def set_encoder_fault(self, axis) -> None:
        self._board.set_encoder_fault(-1 if axis is None else _axis_index(axis))
        self._collect()

    # ------------------------------------------------------------------ what the board shows
    enabled = property(lambda self: self._board.enabled)
    watchdog_tripped = property(lambda self: self._board.watchdog_tripped)
    estop_pressed = property(lambda self: self._board.estop_pressed)
    destination = property(lambda self: self._board.destination)
    holder = property(lambda self: self._board.holder)
    applied_dac = property(lambda self: tuple(self._board.applied_dac))
    status = property(lambda self: self._board.status)
    seq = property(lambda self: self._board.seq)
    ticks_since_command = property(lambda self: self._board.ticks_since_command)
    last_state = property(lambda self: self._last_state)

    @property
    def pending_command(self) -> P.Command | None:
        return _command(self._board.pending_command)

    @property
    def command_in_force(self) -> P.Command | None:
        return _command(self._board.command_in_force)

    @property
    def counters(self) -> BoardCounters:
        return BoardCounters(**self._board.counters)

    # board.py's tests fast-forward the STATE counter through the private attribute.
    @property
    def _seq(self) -> int:
        return self._board.seq

    @_seq.setter
    def _seq(self, value: int) -> None:
        self._board.set_seq_for_test(value)
