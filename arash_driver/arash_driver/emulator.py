"""The emulated console as a process: the native board and plant (``arash_driver._native``) in a
tick thread of their own, and this thin Python face.

    python -m arash_driver.emulator [--port 7701] [--lockstep] [--cpu N] [...]   (ros_ws/emulator.sh)

The tick loop is C++ (``native/emulator/emulator.cpp``, ``board.cpp``, ``plant.cpp``): one tick per 1 ms
on absolute CLOCK_MONOTONIC deadlines, in a thread with SCHED_FIFO on a CPU of its own, where the
CPU plan puts the board (``config/realtime.yaml``, :mod:`arash_dynamics.placement`; ``--priority``
and ``--cpu`` override it), memory locked; it never takes the GIL. Each
tick: scenario, latch the counts, board rules 1-7, STATE through the wire faults, integrate the
plant. A tick late by ``resync_late`` x period or more is a stall: the world pauses (no physics
for the missed time), the timeline resynchronises to now, ``tick_us`` jumps by the real time,
and a ``stall`` event is logged. Lock-step mode (``--lockstep``) waits for the COMMAND that
answers each STATE (``state_seq`` = its seq), at most ``--lockstep-timeout`` s of wall time.

This module builds the native emulator from the configuration and the command line, prints
exactly one ``EMULATOR READY port=<port> mode=<realtime|lockstep>`` line on stdout once the
socket is bound, and drains the native rings (truth rows, events) into the truth CSV and the
event JSONL, with progress and events on stderr. SIGINT/SIGTERM/SIGHUP/SIGQUIT end the run
cleanly (logs flushed and closed, exit code 0). At exit one stderr line gives the stalled
fraction and flags a run whose real-time figures are not valid (above
``emulator.max_stalled_fraction``, 0.1 %). No rclpy here: the driver node is the ROS side.
The scenario and the wire faults are built in :mod:`arash_driver.emulator_faults`, the log
writers are in :mod:`arash_driver.emulator_logs` (their public names are re-exported here).

The Python :class:`~arash_driver.reference.board.Board` and :class:`~arash_driver.reference.plant.ConsolePlant` are
not used here: they are the tests' independent oracles and libraries for in-process simulation.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from arash_dynamics import console_spec, placement
from arash_dynamics.config import (
    ConfigError,
    ConsoleConfig,
    MechanismConfig,
    number,
    save_parameter_set,
)
from arash_dynamics.model import ConsoleModel
from arash_dynamics.realtime_plan import RealtimeConfig

from . import _native
from .emulator_faults import EmulatorError, Interval, Scenario, add_native_faults, build_scenario  # noqa: F401 - re-exported: public API
from .emulator_faults import HandTable, add_hand_arguments, add_native_hand, load_hand
from .emulator_logs import TRUTH_LOG_COLUMNS, EventLog, TruthLog, note  # noqa: F401 - re-exported: public API
from .plant import Perturbation, PlantError, PlantOptions, native_plant

_MIN_SUBSTEPS = 10
#: Wall-time period of the Python drain loop [s]: the rings hold > 60 s, so this is only latency.
_DRAIN_PERIOD = 0.01
#: The same in lock-step, where no one waits on the logs' latency: each wake-up of this loop
#: costs CPU (about 0.8 % of one at 100 Hz here), and a lock-step run is as long as the machine
#: makes it.
_LOCKSTEP_DRAIN_PERIOD = 0.05
_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)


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
    priority: int  # the board's tick thread: config/realtime.yaml's board_tick
    resync_late: float
    max_stalled_fraction: float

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
        fraction = (
            number(raw, "max_stalled_fraction", where, positive=True)
            if "max_stalled_fraction" in raw
            else 0.001
        )
        # The emulator stands for the board: its tick and its watchdog are protocol.md's.
        period = number(raw, "period", where, positive=True)
        if not math.isclose(period, console_spec.TICK_PERIOD, rel_tol=1e-9):
            raise ConfigError(
                f"{where}: 'period' {period!r} s differs from the board's tick {console_spec.TICK_PERIOD} s "
                "of docs/spec/protocol.md"
            )
        watchdog = integer("watchdog_ticks", 1)
        if watchdog != console_spec.WATCHDOG_TICKS:
            raise ConfigError(
                f"{where}: 'watchdog_ticks' {watchdog} differs from the board's "
                f"{console_spec.WATCHDOG_TICKS} of docs/spec/protocol.md (rule 4)"
            )
        return cls(
            host=str(raw.get("host", "127.0.0.1")),
            port=port,
            period=period,
            substeps=integer("substeps", _MIN_SUBSTEPS),
            truth_params=str(raw.get("truth_params", "identified")),
            watchdog_ticks=watchdog,
            lockstep_timeout=number(raw, "lockstep_timeout", where, positive=True),
            log_flush_period=number(raw, "log_flush_period", where, positive=True),
            progress_period=number(raw, "progress_period", where, positive=True),
            event_echo_period=number(raw, "event_echo_period", where, positive=True),
            priority=RealtimeConfig.load().priorities.board_tick,
            resync_late=number(raw, "resync_late", where, positive=True)
            if "resync_late" in raw
            else 1.0,
            max_stalled_fraction=fraction,
        )


# ---------------------------------------------------------------------- the native emulator
def native_options(
    args: argparse.Namespace,
    settings: EmulatorSettings,
    scenario: Scenario,
    *,
    truth_rows: bool,
    hand: HandTable | None = None,
) -> "_native.emulator.EmulatorOptions":
    """``arash_driver._native.emulator.EmulatorOptions`` of the command line and configuration."""
    options = _native.emulator.EmulatorOptions()
    options.host = args.host
    options.port = args.port
    options.period_s = settings.period
    options.watchdog_ticks = settings.watchdog_ticks
    options.resync_late = settings.resync_late
    options.lockstep = args.lockstep
    options.lockstep_timeout_s = args.lockstep_timeout
    options.max_ticks = (
        -1 if args.duration is None else int(math.ceil(args.duration / settings.period - 1e-9))
    )
    # Lock-step is not real time: at SCHED_FIFO the board and the host's core ping-pong on both
    # CPUs and starve every other process (the controller it waits for among them).
    options.priority = 0 if args.lockstep else args.priority
    options.cpu = args.cpu
    options.truth_rows = truth_rows
    options.hold_until_enabled = args.hold_until_enabled
    add_native_faults(options, args, scenario)
    if hand is not None:
        add_native_hand(options, hand)
    return options


def _fresh_fraction(counters: dict[str, Any]) -> float | None:
    """Share of the STATEs sent whose COMMAND in force was computed from the previous STATE."""
    sent = counters["states_sent"]
    return counters["state_age"].get(1, 0) / sent if sent else None


def cpu_times(cpu: int, stat: str = "/proc/stat") -> tuple[int, int] | None:
    """(steal, total) jiffies of CPU ``cpu`` from ``/proc/stat``; None if unknown (no such
    CPU, no steal column: not a VM kernel, or not Linux)."""
    try:
        with open(stat, encoding="ascii") as handle:
            for line in handle:
                name, *values = line.split()
                if name == f"cpu{cpu}" and len(values) >= 8:
                    counts = [int(v) for v in values[:8]]  # user .. steal (guest is in user)
                    return counts[7], sum(counts)
    except (OSError, ValueError):
        return None
    return None


def steal_fraction(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """The share of the CPU's time the hypervisor ran something else (steal) between two
    :func:`cpu_times` readings; None if unknown."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return (after[0] - before[0]) / (after[1] - before[1])


class _Face:
    """The Python side of one run: drains the native rings into the logs, progress on stderr."""

    def __init__(
        self,
        emulator: "_native.emulator.Emulator",
        *,
        settings: EmulatorSettings,
        truth_log: TruthLog | None,
        events: EventLog,
        quiet: bool,
        hand: bool = False,
        drain_period: float = _DRAIN_PERIOD,
    ):
        self.emulator = emulator
        self.hand = hand
        self.drain_period = drain_period
        self.settings = settings
        self.truth_log = truth_log
        self.events = events
        self.quiet = quiet
        self.stop_signal: int | None = None
        self._period = settings.period
        self.board_cpu = -1  # the tick thread's CPU (-1: not pinned, steal not measured)
        self._cpu_at_start: tuple[int, int] | None = None

    def on_signal(self, signum: int, _frame: object) -> None:
        """SIGINT/SIGTERM/SIGHUP/SIGQUIT: end the run (the tick thread stops within a tick)."""
        self.stop_signal = signum
        self.emulator.request_stop()

    def drain(self) -> int:
        """Move everything waiting in the rings into the logs; returns the records moved."""
        moved = 0
        while True:
            rows = self.emulator.pop_truth(4096)
            if self.truth_log is not None:
                period = self._period
                for r in rows:
                    self.truth_log.write(
                        [
                            r[0],
                            r[1],
                            f"{r[2] * period:.6f}",
                            *(repr(x) for x in r[3:9]),
                            r[9],
                            r[10],
                            r[11],
                            *(repr(x) for x in r[12:15]),
                            *r[15:23],
                            *(repr(x) for x in r[23:29]),
                        ]
                    )
            events = self.emulator.pop_events(4096)
            for name, fields in events:
                self.events.write(name, fields)
            moved += len(rows) + len(events)
            if len(rows) < 4096 and len(events) < 4096:
                return moved

    def flush(self) -> None:
        """Flush both logs (every ``emulator.log_flush_period`` of wall time)."""
        if self.truth_log is not None:
            self.truth_log.flush()
        self.events.flush()

    def progress(self) -> None:
        """One progress line on stderr from the tick thread's live counters."""
        p = self.emulator.progress()
        q = p["q"]
        note(
            f"t={p['ticks'] * self._period:.3f} s states={p['states_sent']} commands={p['commands_accepted']} "
            f"stalls={p['stalls']} rx_errors={p['rx_errors']} status=0x{p['status']:x} "
            f"q=[{q[0]:.4f} rad, {q[1]:.4f} rad, {q[2] * 1e3:.3f} mm]"
        )

    def run(self) -> None:
        """Start the tick thread and serve it until it finishes (signal, --duration, failure)."""
        emulator = self.emulator
        if self.board_cpu >= 0:
            self._cpu_at_start = cpu_times(self.board_cpu)
        emulator.start()
        while not emulator.started and not emulator.finished:
            time.sleep(0.001)
        refused = emulator.setup_refused
        if refused:
            note(
                f"real-time set-up of the tick thread refused: {refused}; it runs with what was granted"
            )
        placement.report("emulator", say=note)  # where the tick thread and the rest went
        last_flush = last_progress = time.monotonic()
        while not emulator.finished:
            time.sleep(self.drain_period)
            self.drain()
            now = time.monotonic()
            if now - last_flush >= self.settings.log_flush_period:
                last_flush = now
                self.flush()
            if not self.quiet and now - last_progress >= self.settings.progress_period:
                last_progress = now
                self.progress()
        emulator.join()
        self.drain()

    def exit_event(self, stats: dict[str, Any], mode: str) -> dict[str, Any]:
        """The ``exit`` event: board totals, loop totals, timing, freshness at the board."""
        board = stats["board"]
        ticks = stats["ticks"]
        if stats["end"] == "error":
            reason = "error: " + stats["failure"]
        else:
            reason = (
                "signal"
                if self.stop_signal is not None or stats["end"] == "signal"
                else "duration"
            )
        age = board["state_age"]
        fields = {
            "seq": stats["last_seq"],
            "tick_us": stats["last_tick_us"],
            "t": round(ticks * self._period, 6),
            "states_sent": board["states_sent"],
            "commands_accepted": board["commands_accepted"],
            "commands_applied": board["commands_applied"],
            "stale_dropped": board["stale_dropped"],
            "rx_errors": board["rx_errors"],
            "rx_error_reasons": board["rx_error_reasons"],
            "foreign_dropped": board["foreign_dropped"],
            "holders": board["holders"],
            "watchdog_trips": board["watchdog_trips"],
            "stalls": stats["stalls"],
            "missed_ticks": stats["missed_ticks"],
            "stalled_fraction": stats["stalls"] / ticks if ticks else 0.0,
            "lockstep_timeouts": stats["lockstep_timeouts"],
            "ticks": ticks,
            "send_errors": stats["send_errors"],
            "datagrams_sent": stats["datagrams_sent"],
            "reason": reason,
            "mode": mode,
            "tick_compute_us": stats["tick_compute_us"],
            "wake_late_us": stats["wake_late_us"],
            # Freshness counted at the board: for each STATE sent, seq - state_seq of the COMMAND
            # in force ("1": computed from the previous STATE; the last bin holds that age or older).
            "state_age": {str(k): v for k, v in sorted(age.items())},
            "state_age_none": board["state_age_none"],
            "state_age_invalid": board["state_age_invalid"],
            "fresh_fraction": _fresh_fraction(board),
            "ticks_with_new_command": board["commands_applied"],
            "truth_rows_dropped": stats["truth_rows_dropped"],
            "events_dropped": stats["events_dropped"],
            "outbox_overflows": stats["outbox_overflows"],
            # The emulated hand (--hand-table): ticks it acted, max and RMS of |F| [N].
            "hand": stats["hand"] if self.hand else None,
            # In a VM: the share of the board's CPU the hypervisor gave to others (steal); a
            # stall in it is the host machine's, not this machine's load
            "board_cpu": self.board_cpu,
            "board_cpu_steal_fraction": steal_fraction(
                self._cpu_at_start, cpu_times(self.board_cpu) if self.board_cpu >= 0 else None
            ),
        }
        return fields

    def summary(self, fields: dict[str, Any], mode: str) -> str:
        """The one stderr line at exit: stalls and, in real time, whether the figures are valid."""
        fraction = fields["stalled_fraction"]
        fresh = fields["fresh_fraction"]
        fresh_text = (
            "no STATE sent"
            if fresh is None
            else f"{100.0 * fresh:.2f} % of STATEs commanded from the previous STATE"
        )
        line = (
            f"summary: {fields['ticks']} ticks, {fields['stalls']} stalls ({100.0 * fraction:.3f} % of ticks), "
            f"watchdog trips {fields['watchdog_trips']}, freshness at the board {fresh_text}"
        )
        hand = fields["hand"]
        if hand is not None:
            line += (
                f", hand |F| max {hand['max_n']:.3f} N RMS {hand['rms_n']:.3f} N "
                f"over {hand['ticks']} ticks"
            )
        steal = fields.get("board_cpu_steal_fraction")
        if steal is not None and mode != "lockstep":
            line += f", steal on the board's CPU {100.0 * steal:.2f} % (the hypervisor's)"
        if mode == "lockstep":
            return line + " (lock-step: no real-time figures)"
        if fraction > self.settings.max_stalled_fraction:
            return (
                line
                + f"; STALLS ABOVE {100.0 * self.settings.max_stalled_fraction:.1f} %: real-time figures of "
                "this run are not valid"
            )
        return (
            line
            + f"; stalls within {100.0 * self.settings.max_stalled_fraction:.1f} %: real-time figures valid"
        )

    def warn_drops(self, fields: dict[str, Any]) -> None:
        """A warning on stderr for every record the rings had to drop."""
        for key, what in (("truth_rows_dropped", "truth rows"), ("events_dropped", "events")):
            if fields[key]:
                note(
                    f"WARNING: {fields[key]} {what} were dropped (the log writer fell more than 60 s behind)"
                )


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
    net.add_argument(
        "--host", default=settings.host, help="UDP listen address (default %(default)s)"
    )
    net.add_argument(
        "--port",
        type=_port,
        default=settings.port,
        help="UDP listen port; 0: any free one (default %(default)s)",
    )
    net.add_argument(
        "--lockstep",
        action="store_true",
        help="wait for the answer to each STATE before the next tick",
    )
    net.add_argument(
        "--lockstep-timeout",
        type=_nonnegative_float,
        default=settings.lockstep_timeout,
        help="wall-time seconds a lock-step tick waits for its answer (default %(default)s)",
    )
    net.add_argument(
        "--duration",
        type=_nonnegative_float,
        default=None,
        help="emulated seconds to run (default: forever)",
    )
    phys = parser.add_argument_group("physics")
    phys.add_argument(
        "--initial-pose",
        type=float,
        nargs=3,
        metavar=("PHI", "PSI", "D"),
        default=None,
        help="start at rest here [rad, rad, m] (default: emulator.initial_pose of console.yaml)",
    )
    phys.add_argument(
        "--params",
        default=settings.truth_params,
        help="rigid-body truth: identified, cad or a parameter file (default %(default)s)",
    )
    phys.add_argument(
        "--perturb",
        type=_ranged(int, 0, 2**31 - 1, "a seed (integer >= 0)"),
        default=None,
        metavar="SEED",
        help="a console that is not its model: the truth of --params with its masses and joint "
        "losses drawn from emulator.perturbation of console.yaml with this seed (logged as the "
        "'perturbation' event)",
    )
    phys.add_argument(
        "--truth-output",
        default=None,
        metavar="FILE.yaml",
        help="write the truth the plant runs (e.g. the perturbed one) as a parameter file",
    )
    phys.add_argument("--no-viscous", action="store_true")
    phys.add_argument("--no-coulomb", action="store_true")
    phys.add_argument("--no-elasticity", action="store_true")
    phys.add_argument("--no-friction", action="store_true", help="= --no-viscous --no-coulomb")
    phys.add_argument(
        "--no-losses", action="store_true", help="= --no-viscous --no-coulomb --no-elasticity"
    )
    phys.add_argument("--no-end-stops", action="store_true")
    for term, what in (("viscous", "Fv"), ("coulomb", "Fc"), ("elasticity", "Ke")):
        phys.add_argument(
            f"--{term}-scale",
            type=float,
            nargs="+",
            default=None,
            metavar="K",
            help=f"truth's {what} times K (one factor, or three: phi psi d); default 1",
        )
    phys.add_argument(
        "--friction-scale",
        type=float,
        nargs="+",
        default=None,
        metavar="K",
        help="= --viscous-scale K --coulomb-scale K (unless those are given)",
    )
    phys.add_argument(
        "--encoder-scale",
        type=_positive_int,
        default=1,
        help="K: counts = floor(K x motor counts); configure the driver with K x counts_per_motor_rev",
    )
    phys.add_argument(
        "--no-dac-quantisation",
        action="store_true",
        help="accepted for symmetry: over UDP the DAC code is the resolution, so it changes nothing",
    )
    wire = parser.add_argument_group("faults on the STATEs sent")
    wire.add_argument(
        "--seed", type=int, default=0, help="seed of every random choice (default %(default)s)"
    )
    wire.add_argument("--loss", type=_probability, default=0.0)
    wire.add_argument("--duplicate", type=_probability, default=0.0)
    wire.add_argument("--reorder", type=_probability, default=0.0)
    wire.add_argument("--corrupt", type=_probability, default=0.0)
    wire.add_argument(
        "--delay-ms", type=_nonnegative_float, default=0.0, help="wall-time delay of every STATE"
    )
    scen = parser.add_argument_group(
        "scenario (emulated time, seconds)",
        "A + before a time counts it from the enable tick, the first tick on which the amplifiers "
        "were enabled (--encoder-fault psi:+1:+1.5: from 1 s to 1.5 s of board time after it), "
        "whatever the ratio of wall to emulated time; such a window is not active before the "
        "tick after the enable tick. "
        "Both ends of a window are relative or neither.",
    )
    scen.add_argument(
        "--estop",
        action="append",
        default=[],
        metavar="[+]PRESS_S[:[+]RELEASE_S]",
        help="the e-stop pressed (no release: to the end of the run); repeatable",
    )
    scen.add_argument(
        "--encoder-fault",
        action="append",
        default=[],
        metavar="AXIS:[+]START_S[:[+]END_S]",
        help="stuck channel: the axis's count freezes, status bit 3 (AXIS phi, psi, d or 0..2)",
    )
    scen.add_argument(
        "--hand-force",
        type=float,
        nargs=3,
        metavar=("FX", "FY", "FZ"),
        default=None,
        help="force at the tip [N], base frame (X up)",
    )
    scen.add_argument("--hand-force-window", default=None, metavar="[+]START_S[:[+]END_S]")
    scen.add_argument(
        "--hold-until-enabled",
        action="store_true",
        help="hold the mechanism at rest (no physics) until the amplifiers are first enabled",
    )
    scen.add_argument(
        "--button-schedule",
        default="",
        metavar="SPEC",
        help='NAME:[+]START_S:[+]END_S,... e.g. "handle:1.0:2.0,pedal:+0.5:+1"',
    )
    add_hand_arguments(parser)
    logs = parser.add_argument_group("logs")
    logs.add_argument("--truth-log", default=None, metavar="FILE.csv")
    logs.add_argument("--event-log", default=None, metavar="FILE.jsonl")
    logs.add_argument("--quiet", action="store_true", help="no progress or event lines on stderr")
    parser.add_argument(
        "--priority",
        type=_ranged(int, 0, 99, "a SCHED_FIFO priority (0: normal scheduling)"),
        default=None,
        metavar="N",
        help="SCHED_FIFO priority of the native tick thread (it stands in for a dedicated "
        f"board); 0 = normal scheduling (default: the CPU plan's, {settings.priority}, "
        "config/realtime.yaml)",
    )
    parser.add_argument(
        "--cpu",
        type=_ranged(int, -1, 4095, "a CPU number (-1: not pinned)"),
        default=None,
        metavar="N",
        help="pin the native tick thread to this CPU; -1: not pinned (default: the CPU plan's: "
        "the last CPU, of its own, as a real board is separate hardware)",
    )
    return parser


def _loss_scale(args: argparse.Namespace, term: str) -> tuple[float, float, float]:
    """The per-joint scale of one loss term from ``--<term>-scale`` (or ``--friction-scale``).

    Raises:
        EmulatorError: not one or three finite numbers >= 0.
    """
    values = getattr(args, f"{term}_scale")
    option = f"--{term}-scale"
    if values is None and term in ("viscous", "coulomb"):
        values, option = args.friction_scale, "--friction-scale"
    if values is None:
        return (1.0, 1.0, 1.0)
    if len(values) not in (1, 3) or not all(math.isfinite(v) and v >= 0.0 for v in values):
        raise EmulatorError(f"{option}: one or three finite factors >= 0, got {values}")
    return tuple(values * 3) if len(values) == 1 else tuple(values)


def plant_options(args: argparse.Namespace, settings: EmulatorSettings) -> PlantOptions:
    """PlantOptions of the command line.

    Raises:
        EmulatorError: a malformed loss scale.
    """
    return PlantOptions(
        viscous=not (args.no_viscous or args.no_friction or args.no_losses),
        coulomb=not (args.no_coulomb or args.no_friction or args.no_losses),
        elasticity=not (args.no_elasticity or args.no_losses),
        end_stops=not args.no_end_stops,
        dac_quantisation=not args.no_dac_quantisation,
        substeps=settings.substeps,
        truth_params=args.params,
        encoder_scale=args.encoder_scale,
        viscous_scale=_loss_scale(args, "viscous"),
        coulomb_scale=_loss_scale(args, "coulomb"),
        elasticity_scale=_loss_scale(args, "elasticity"),
    )


def _place(options: argparse.Namespace, settings: EmulatorSettings) -> None:
    """Place this process where the CPU plan puts the board (its Python on the side CPUs, the
    tick thread on the board's own CPU); ``--cpu`` / ``--priority`` left out take the plan's.

    Raises:
        ConfigError: config/realtime.yaml or the environment is malformed.
    """
    planned = placement.place_this_process("emulator", lockstep=options.lockstep, say=note)
    if options.cpu is None:
        options.cpu = planned.pinned_cpu("board_tick") if planned is not None else -1
    if options.priority is None:
        options.priority = (
            planned.priority("board_tick") if planned is not None else settings.priority
        )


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
        _place(options, settings)
    except ConfigError as exc:
        print(f"emulator: configuration error: {exc}", file=sys.stderr)
        return 2
    try:
        scenario = build_scenario(options, settings.period)
        hand = load_hand(options)
        plant_opts = plant_options(options, settings)
        model = ConsoleModel.load(plant_opts.truth_params, mechanism=mechanism)
        perturbation = None
        if options.perturb is not None:
            model, perturbation = Perturbation.from_config(console).truth(options.perturb, model)
        if options.truth_output:
            save_parameter_set(model.params, options.truth_output)
        plant = native_plant(
            plant_opts,
            initial_pose=options.initial_pose,
            model=model,
            mechanism=mechanism,
            console=console,
        )
        if options.cpu >= (os.cpu_count() or 1):
            raise EmulatorError(
                f"--cpu: CPU {options.cpu} does not exist (this machine has {os.cpu_count()})"
            )
    except (EmulatorError, PlantError, ConfigError) as exc:
        parser.error(str(exc))
    mode = "lockstep" if options.lockstep else "realtime"
    truth_log = None
    try:
        events = EventLog(
            options.event_log, quiet=options.quiet, echo_period=settings.event_echo_period
        )
        if options.truth_log:
            truth_log = TruthLog(options.truth_log)
    except OSError as exc:
        parser.error(f"cannot open a log file: {exc}")
    with events, truth_log or contextlib.nullcontext():
        try:
            emulator = _native.emulator.Emulator(
                native_options(
                    options, settings, scenario, truth_rows=truth_log is not None, hand=hand
                ),
                plant,
            )
        except ValueError as exc:
            parser.error(str(exc))
        try:
            port = emulator.bind()
        except OSError as exc:
            print(
                f"emulator: cannot bind UDP {options.host}:{options.port}: {exc}", file=sys.stderr
            )
            return 1
        face = _Face(
            emulator,
            settings=settings,
            truth_log=truth_log,
            events=events,
            quiet=options.quiet,
            hand=hand is not None,
            drain_period=_LOCKSTEP_DRAIN_PERIOD if options.lockstep else _DRAIN_PERIOD,
        )
        face.board_cpu = options.cpu if options.cpu is not None else -1
        previous = {sig: signal.signal(sig, face.on_signal) for sig in _STOP_SIGNALS}
        if hand is not None and hand.start_on_signal:
            # before READY: SIGUSR1's default action would end the process
            previous[signal.SIGUSR1] = signal.signal(
                signal.SIGUSR1, lambda _signum, _frame: emulator.start_hand()
            )
        try:
            print(f"EMULATOR READY port={port} mode={mode}", flush=True)
            if perturbation is not None:
                events.write("perturbation", perturbation)
            if not options.quiet:
                q = plant.q
                note(
                    f"listening on {options.host}:{port}, mode {mode}, truth {model.params.name}, "
                    f"pose {q.tolist()}, encoder scale {plant_opts.encoder_scale}; native tick thread "
                    + (
                        f"SCHED_FIFO {options.priority}"
                        if options.priority > 0 and not options.lockstep
                        else "normal scheduling"
                    )
                    + (f" on CPU {options.cpu}" if options.cpu >= 0 else " (not pinned)")
                )
                scales = {
                    term: getattr(plant_opts, f"{term}_scale")
                    for term in ("viscous", "coulomb", "elasticity")
                }
                if any(scale != (1.0, 1.0, 1.0) for scale in scales.values()):
                    note(
                        "truth's joint losses scaled: "
                        + ", ".join(f"{k} {list(v)}" for k, v in scales.items())
                    )
                if perturbation is not None:
                    factors = perturbation["loss_factors"]
                    note(
                        f"perturbed console, seed {perturbation['seed']} (masses x U(1 +- "
                        f"{perturbation['mass_fraction']:g}), losses x U(1 +- "
                        f"{perturbation['loss_fraction']:g})): mass factors "
                        + ", ".join(f"{v:.3f}" for v in perturbation["mass_factors"].values())
                        + "; loss factors (phi, psi, d) "
                        + ", ".join(
                            f"{term} " + "/".join(f"{v:.3f}" for v in values)
                            for term, values in factors.items()
                        )
                    )
                if options.no_dac_quantisation:
                    note(
                        "--no-dac-quantisation: DAC codes are integers over UDP; each code's effort is applied exactly"
                    )
                if hand is not None:
                    note(hand.describe())
                if options.encoder_scale != 1:
                    note(
                        f"encoder scale {options.encoder_scale}: configure the driver with "
                        f"{options.encoder_scale} x counts_per_motor_rev"
                    )
            face.run()
        finally:
            emulator.request_stop()
            emulator.join()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        stats = emulator.stats()
        fields = face.exit_event(stats, mode)
        events.write("exit", fields)
        face.warn_drops(fields)
        note(face.summary(fields, mode))
        if truth_log is not None:
            truth_log.close()
        events.flush()
    if stats["end"] == "error":
        print(f"emulator: the physics failed, stopping: {stats['failure']}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
