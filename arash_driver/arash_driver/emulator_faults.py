"""Fault injection of the emulated console: what the emulator does to the console and to the wire.

Two kinds, both carried out by the native tick thread (``native/emulator.cpp``) and configured
here from the command line of ``python -m arash_driver.emulator``:

- the scenario, in emulated time (:class:`Scenario` of :class:`Interval` windows in ticks, from
  ``--estop``, ``--encoder-fault``, ``--button-schedule``, ``--hand-force``/``--hand-force-window``:
  :func:`build_scenario`);
- the wire faults on the STATEs sent (``--loss``, ``--duplicate``, ``--reorder``, ``--corrupt``
  with ``--seed``, ``--delay-ms``).

:func:`add_native_faults` hands both to the native ``EmulatorOptions``. Times on the command line
are seconds; a window starts at the first tick at or after its start time. Malformed values raise
:class:`EmulatorError` naming the option.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .board import AXES
from .protocol import BUTTON_HANDLE, BUTTON_PEDAL

if TYPE_CHECKING:
    from . import _native

_BUTTON_BITS = {"handle": BUTTON_HANDLE, "pedal": BUTTON_PEDAL}


class EmulatorError(ValueError):
    """Bad emulator settings or command-line values; the message names the option."""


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
            raise EmulatorError(
                f"--encoder-fault: axis {axis!r} in {text!r} must be one of {list(AXES)} or 0..2"
            )
        if not window:
            raise EmulatorError(f"--encoder-fault: {text!r} must be AXIS:START_S[:END_S]")
        faults.append(
            (
                AXES.index(axis) if axis in AXES else int(axis),
                _window(window, "--encoder-fault", period),
            )
        )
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
    window = (
        _window(args.hand_force_window, "--hand-force-window", period)
        if args.hand_force_window
        else Interval(0)
    )
    return Scenario(tuple(estops), tuple(faults), tuple(buttons), force, window)


# ---------------------------------------------------------------------- to the native emulator
def add_native_faults(
    options: "_native.emulator.EmulatorOptions", args: argparse.Namespace, scenario: Scenario
) -> None:
    """Set the wire faults of the command line and the scenario's windows on ``options``
    (``arash_driver._native.emulator.EmulatorOptions``; an open end is -1)."""
    options.loss, options.duplicate, options.reorder, options.corrupt = (
        args.loss,
        args.duplicate,
        args.reorder,
        args.corrupt,
    )
    options.seed = args.seed & 0xFFFFFFFFFFFFFFFF
    options.delay_s = args.delay_ms * 1e-3

    def end(window: Interval) -> int:
        return -1 if window.end is None else window.end

    for window in scenario.estops:
        options.add_estop(window.start, end(window))
    for axis, window in scenario.encoder_faults:
        options.add_encoder_fault(axis, window.start, end(window))
    for bit, window in scenario.buttons:
        options.add_button(bit, window.start, end(window))
    if scenario.hand_force is not None:
        window = scenario.hand_force_window
        options.set_hand_force(scenario.hand_force, window.start, end(window))
