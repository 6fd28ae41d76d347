"""Fault injection of the emulated console: what the emulator does to the console and to the wire.

Two kinds, both carried out by the native tick thread (``native/emulator/emulator.cpp``) and configured
here from the command line of ``python -m arash_driver.emulator``:

- the scenario, in emulated time (:class:`Scenario` of :class:`Interval` windows in ticks, from
  ``--estop``, ``--encoder-fault``, ``--button-schedule``, ``--hand-force``/``--hand-force-window``:
  :func:`build_scenario`);
- the wire faults on the STATEs sent (``--loss``, ``--duplicate``, ``--reorder``, ``--corrupt``
  with ``--seed``, ``--delay-ms``);
- the operator's hand (``--hand-table FILE.npy`` and its sidecar ``FILE.json``, ``--hand-period``,
  ``--hand-stiffness``, ``--hand-damping``, ``--hand-grip``, ``--hand-epoch-ns``): a
  spring-damper between the instrument where the hand holds it (``grip`` m back from the tip
  along the instrument, 0: the tip) and a target that plays the table (:func:`load_hand`, :func:`write_hand_table`; the paths
  themselves are built by ``arash_control.training.hands``).

:func:`add_native_faults` and :func:`add_native_hand` hand them to the native ``EmulatorOptions``. Times on the command line
are seconds; a window starts at the first tick at or after its start time. A ``+`` before a time
makes it count from the enable tick, the first tick on which the amplifiers were enabled
(``--encoder-fault psi:+1:+1.5``: from 1 s to 1.5 s of board time after it), whatever the ratio of
wall to emulated time; a relative window is not active before that tick is known (on it and
before it), and both ends of a window are relative or neither. Malformed values raise
:class:`EmulatorError` naming the option.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

from arash_dynamics.config import ConfigError, check_number, config_dir, load_yaml

from arash_dynamics.config import JOINT_NAMES as AXES
from .protocol import BUTTON_HANDLE, BUTTON_PEDAL

if TYPE_CHECKING:
    from . import _native

_BUTTON_BITS = {"handle": BUTTON_HANDLE, "pedal": BUTTON_PEDAL}


class EmulatorError(ValueError):
    """Bad emulator settings or command-line values; the message names the option."""


# ---------------------------------------------------------------------- scenario (emulated time)
@dataclass(frozen=True)
class Interval:
    """Ticks ``[start, end)`` of emulated time (``end`` None: to the end of the run); with
    ``relative``, both count from the enable tick (the first tick on which the amplifiers were
    enabled)."""

    start: int
    end: int | None = None
    relative: bool = False

    def contains(self, tick: int, enabled_tick: int | None = None) -> bool:
        """Whether ``tick`` is in the window, ``enabled_tick`` the enable tick (None: no enable
        yet). A relative window is not active on the enable tick or before it: the scenario acts
        at the start of a tick, before the board applies the COMMAND that enables it (the oracle
        of ``Interval::contains`` in native/emulator/emulator.hpp)."""
        if self.relative:
            if enabled_tick is None or tick <= enabled_tick:
                return False
            tick -= enabled_tick
        return self.start <= tick and (self.end is None or tick < self.end)


@dataclass(frozen=True)
class Scenario:
    """What happens to the console at given emulated times (converted to tick numbers).

    The native tick thread runs it (``Scenario`` of native/emulator/emulator.hpp); these methods
    are its Python oracle for the tests. ``enabled_tick``: the enable tick (None: no enable yet),
    which relative windows count from."""

    estops: tuple[Interval, ...] = ()
    encoder_faults: tuple[tuple[int, Interval], ...] = ()
    buttons: tuple[tuple[int, Interval], ...] = ()
    hand_force: np.ndarray | None = None
    hand_force_window: Interval = Interval(0)

    def estop_pressed(self, tick: int, enabled_tick: int | None = None) -> bool:
        return any(window.contains(tick, enabled_tick) for window in self.estops)

    def encoder_fault_axis(self, tick: int, enabled_tick: int | None = None) -> int | None:
        axis = None
        for index, window in self.encoder_faults:
            if window.contains(tick, enabled_tick):
                axis = index
        return axis

    def button_bits(self, tick: int, enabled_tick: int | None = None) -> int:
        bits = 0
        for bit, window in self.buttons:
            if window.contains(tick, enabled_tick):
                bits |= bit
        return bits

    def force_at(self, tick: int, enabled_tick: int | None = None) -> np.ndarray | None:
        if self.hand_force is None or not self.hand_force_window.contains(tick, enabled_tick):
            return None
        return self.hand_force


def _seconds(text: str, option: str) -> tuple[float, bool]:
    """``[+]SECONDS`` -> (seconds, relative to the enable tick)."""
    relative = text.startswith("+")
    body = text[1:] if relative else text
    try:
        if body.startswith("+"):  # float() would take a second sign
            raise ValueError(body)
        value = float(body)
    except ValueError:
        raise EmulatorError(f"{option}: {text!r} is not a time in seconds ([+]S)") from None
    if not math.isfinite(value) or value < 0.0:
        raise EmulatorError(f"{option}: time {text!r} must be finite and >= 0 s")
    return value, relative


def _window(text: str, option: str, period: float) -> Interval:
    """``[+]START[:[+]END]`` [s] -> ticks (the first tick at or after each time); ``+``: from the
    enable tick, on both ends or neither.

    Raises:
        EmulatorError: malformed, an end not after its start, or only one end relative.
    """
    parts = text.split(":")
    if len(parts) not in (1, 2) or not parts[0]:
        raise EmulatorError(f"{option}: {text!r} must be [+]START_S[:[+]END_S]")
    start, start_relative = _seconds(parts[0], option)
    end, end_relative = (
        _seconds(parts[1], option) if len(parts) == 2 and parts[1] else (None, start_relative)
    )
    if start_relative != end_relative:
        which = "end" if end_relative else "start"
        raise EmulatorError(
            f"{option}: only the {which} of {text!r} counts from the enable (+): "
            "write +START_S:+END_S (both from the first enable) or neither"
        )
    if end is not None and end <= start:
        raise EmulatorError(f"{option}: end {end} s must be after start {start} s in {text!r}")
    to_tick = lambda s: int(math.ceil(s / period - 1e-9))  # noqa: E731
    return Interval(to_tick(start), None if end is None else to_tick(end), start_relative)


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
            raise EmulatorError(f"--encoder-fault: {text!r} must be AXIS:[+]START_S[:[+]END_S]")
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
                    f"--button-schedule: {item!r} must be NAME:[+]START_S:[+]END_S with NAME in {sorted(_BUTTON_BITS)}"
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
    (``arash_driver._native.emulator.EmulatorOptions``; an open end is -1, ``relative``: from the
    enable tick)."""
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
        options.add_estop(window.start, end(window), window.relative)
    for axis, window in scenario.encoder_faults:
        options.add_encoder_fault(axis, window.start, end(window), window.relative)
    for bit, window in scenario.buttons:
        options.add_button(bit, window.start, end(window), window.relative)
    if scenario.hand_force is not None:
        window = scenario.hand_force_window
        options.set_hand_force(scenario.hand_force, window.start, end(window), window.relative)


# ---------------------------------------------------------------------- the operator's hand
#: The sidecar of a hand table ``FILE.npy`` is ``FILE.json`` (:func:`write_hand_table`).
HAND_TABLE_FORMAT = "arash-hand-table"
HAND_TABLE_VERSION = 1


def hand_sidecar(path: str | os.PathLike[str]) -> Path:
    """The sidecar ``FILE.json`` of the hand table ``FILE.npy``."""
    return Path(path).with_suffix(".json")


def write_hand_table(
    path: str | os.PathLike[str],
    targets: np.ndarray,
    *,
    period: float,
    stiffness: float,
    damping: float,
    grip: float = 0.0,
    **meta: Any,
) -> Path:
    """Write a hand table: ``path`` (.npy, N x 3 float64 targets [m, base frame] of the
    instrument's point ``grip`` m back from the tip, one row every ``period`` s) and its sidecar
    ``path`` with ``.json`` (format, version, period [s], stiffness [N/m], damping [N s/m], grip
    [m], rows, and ``meta``: role, scenario, the hand's spec...). Returns the sidecar's path.

    Raises:
        EmulatorError: ``targets`` not N x 3 finite (N >= 1), or a bad period, stiffness, damping.
        OSError: the files cannot be written.
    """
    table = np.ascontiguousarray(targets, dtype=np.float64)
    if table.ndim != 2 or table.shape[1] != 3 or table.shape[0] < 1:
        raise EmulatorError(f"a hand table must be N x 3 (N >= 1), got shape {table.shape}")
    if not np.isfinite(table).all():
        raise EmulatorError("a hand table must hold finite tip positions [m]")
    period = check_number(period, "hand table period [s]", positive=True, error=EmulatorError)
    stiffness = check_number(
        stiffness, "hand stiffness [N/m]", nonnegative=True, error=EmulatorError
    )
    damping = check_number(damping, "hand damping [N s/m]", nonnegative=True, error=EmulatorError)
    grip = check_number(grip, "hand grip [m]", nonnegative=True, error=EmulatorError)
    path = Path(path)
    if path.suffix != ".npy":
        raise EmulatorError(f"a hand table is a .npy file, got {str(path)!r}")
    np.save(path, table, allow_pickle=False)
    sidecar = hand_sidecar(path)
    header = {
        "format": HAND_TABLE_FORMAT,
        "version": HAND_TABLE_VERSION,
        "period": period,
        "stiffness": stiffness,
        "damping": damping,
        "grip": grip,
        "rows": int(table.shape[0]),
        **meta,
    }
    sidecar.write_text(json.dumps(header, indent=2) + "\n", encoding="utf-8")
    return sidecar


@dataclass(frozen=True)
class HandTable:
    """The hand one emulator plays: targets (N x 3) [m], period [s], K [N/m], B [N s/m], grip
    [m], its clock (``epoch_ns`` > 0: CLOCK_MONOTONIC - epoch; ``start_on_signal``: from the tick
    after SIGUSR1; else from the first enabled tick), and where each value came from."""

    path: Path
    targets: np.ndarray
    period: float
    stiffness: float
    damping: float
    grip: float
    epoch_ns: int
    sources: Mapping[str, str]
    start_on_signal: bool = False

    def describe(self) -> str:
        """One line for stderr: the table and its parameters."""
        clock = (
            f"epoch {self.epoch_ns} ns"
            if self.epoch_ns
            else "from the tick after SIGUSR1"
            if self.start_on_signal
            else "from the first enabled tick"
        )
        return (
            f"hand {self.path.name}: {len(self.targets)} rows every {self.period} s "
            f"({(len(self.targets) - 1) * self.period:.3f} s), K {self.stiffness} N/m "
            f"({self.sources['stiffness']}), B {self.damping} N s/m ({self.sources['damping']}), "
            f"grip {self.grip} m from the tip ({self.sources['grip']}), hand time {clock}"
        )


def _training_hands() -> Mapping[str, Any]:
    """The ``hands:`` block of ``config/training.yaml`` (the emulator's defaults).

    Raises:
        ConfigError: the file or the block is missing or malformed.
    """
    path = config_dir() / "training.yaml"
    hands = load_yaml(path).get("hands")
    if not isinstance(hands, Mapping):
        raise ConfigError(f"{path}: 'hands' must be a mapping")
    return hands


def add_hand_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``hand`` option group of ``python -m arash_driver.emulator``."""
    group = parser.add_argument_group(
        "operator's hand (a spring-damper between the tip and a scripted target)"
    )
    group.add_argument(
        "--hand-table",
        default=None,
        metavar="FILE.npy",
        help="N x 3 float64 tip targets [m, base frame] (python -m arash_control.training.hands "
        "writes one, with its sidecar FILE.json: period, stiffness, damping)",
    )
    group.add_argument(
        "--hand-period",
        type=float,
        default=None,
        metavar="S",
        help="seconds between rows (default: the sidecar's, else hands.table_period of training.yaml)",
    )
    group.add_argument(
        "--hand-stiffness",
        type=float,
        default=None,
        metavar="N_PER_M",
        help="K [N/m], 0: a passive damper (default: the sidecar's, else hands.trainer of training.yaml)",
    )
    group.add_argument(
        "--hand-damping",
        type=float,
        default=None,
        metavar="NS_PER_M",
        help="B [N s/m] (default: the sidecar's, else hands.trainer of training.yaml)",
    )
    group.add_argument(
        "--hand-grip",
        type=float,
        default=None,
        metavar="M",
        help="where the hand holds the instrument: m back from the tip along it, 0: the tip "
        "(default: the sidecar's, else hands.grip of training.yaml)",
    )
    group.add_argument(
        "--hand-epoch-ns",
        type=int,
        default=0,
        metavar="NS",
        help="hand time = CLOCK_MONOTONIC - NS (give two emulators one epoch: one clock for both "
        "hands); 0 (default): from the first tick with the amplifiers enabled",
    )
    group.add_argument(
        "--hand-start-on-signal",
        action="store_true",
        help="hand time from the tick after the process gets SIGUSR1 (the first row at rest "
        "until then): one signal to two emulators starts both hands together, whenever each "
        "console was enabled (ros_ws/launch_training.py does so once both are enabled)",
    )


def load_hand(args: argparse.Namespace) -> HandTable | None:
    """The hand of the command line (None without ``--hand-table``). Each of period, stiffness,
    damping, grip comes from its option, else the table's sidecar, else ``config/training.yaml``
    (``hands.table_period``, ``hands.trainer.stiffness``/``damping``, ``hands.grip``).

    Raises:
        EmulatorError: a hand option without ``--hand-table``; a table that cannot be read or is
            not N x 3 finite; a malformed sidecar; a bad value, naming the option.
        ConfigError: the configuration is needed and malformed.
    """
    given = {
        "--hand-period": args.hand_period,
        "--hand-stiffness": args.hand_stiffness,
        "--hand-damping": args.hand_damping,
        "--hand-grip": args.hand_grip,
    }
    if args.hand_table is None:
        extra = [name for name, value in given.items() if value is not None]
        if args.hand_epoch_ns:
            extra.append("--hand-epoch-ns")
        if args.hand_start_on_signal:
            extra.append("--hand-start-on-signal")
        if extra:
            raise EmulatorError(f"{', '.join(extra)} needs --hand-table FILE.npy")
        return None
    path = Path(args.hand_table)
    try:
        table = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise EmulatorError(f"--hand-table: cannot read {str(path)!r}: {exc}") from None
    if table.ndim != 2 or table.shape[1] != 3 or table.shape[0] < 1:
        raise EmulatorError(
            f"--hand-table: {str(path)!r} must hold an N x 3 array (N >= 1), got shape {table.shape}"
        )
    if not np.issubdtype(table.dtype, np.floating) or not np.isfinite(table).all():
        raise EmulatorError(
            f"--hand-table: {str(path)!r} must hold finite float tip positions [m]"
        )
    sidecar: dict[str, Any] = {}
    side_path = hand_sidecar(path)
    if side_path.is_file():
        try:
            sidecar = json.loads(side_path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise EmulatorError(
                f"--hand-table: cannot read the sidecar {side_path}: {exc}"
            ) from None
        if not isinstance(sidecar, dict) or sidecar.get("format") != HAND_TABLE_FORMAT:
            raise EmulatorError(
                f"--hand-table: {side_path} is not a hand table sidecar (format {HAND_TABLE_FORMAT!r})"
            )
    config: Mapping[str, Any] | None = None

    def value(
        key: str, option: str, config_key: tuple[str, ...], **check: bool
    ) -> tuple[float, str]:
        nonlocal config
        if given[option] is not None:
            raw, source = given[option], option
        elif key in sidecar:
            raw, source = sidecar[key], side_path.name
        else:
            if config is None:
                config = _training_hands()
            raw = config
            for part in config_key:
                raw = raw.get(part) if isinstance(raw, Mapping) else None
            source = "training.yaml hands." + ".".join(config_key)
        return check_number(raw, f"{option} ({source})", error=EmulatorError, **check), source

    period, period_from = value("period", "--hand-period", ("table_period",), positive=True)
    stiffness, stiffness_from = value(
        "stiffness", "--hand-stiffness", ("trainer", "stiffness"), nonnegative=True
    )
    damping, damping_from = value(
        "damping", "--hand-damping", ("trainer", "damping"), nonnegative=True
    )
    grip, grip_from = value("grip", "--hand-grip", ("grip",), nonnegative=True)
    if args.hand_epoch_ns < 0:
        raise EmulatorError(f"--hand-epoch-ns: {args.hand_epoch_ns} must be >= 0 (0: none)")
    if args.hand_epoch_ns and args.hand_start_on_signal:
        raise EmulatorError("--hand-epoch-ns and --hand-start-on-signal: one hand clock, not both")
    targets = np.ascontiguousarray(table, dtype=np.float64)
    targets.setflags(write=False)
    return HandTable(
        path=path,
        targets=targets,
        period=period,
        stiffness=stiffness,
        damping=damping,
        grip=grip,
        epoch_ns=int(args.hand_epoch_ns),
        start_on_signal=bool(args.hand_start_on_signal),
        sources={
            "period": period_from,
            "stiffness": stiffness_from,
            "damping": damping_from,
            "grip": grip_from,
        },
    )


def add_native_hand(options: "_native.emulator.EmulatorOptions", hand: HandTable) -> None:
    """Give ``options`` (``arash_driver._native.emulator.EmulatorOptions``) the hand."""
    options.set_hand(
        hand.stiffness,
        hand.damping,
        hand.targets,
        hand.period,
        hand.epoch_ns,
        hand.grip,
        start_on_request=hand.start_on_signal,
    )
