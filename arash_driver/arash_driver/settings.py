"""The driver's parameters: defaults from config/, validation, and the native core's settings.

``DriverSettings.from_parameters`` validates what a user gives (``--params-file``, ``-p``,
``ros2 param set``) against the console's own configuration: calibration and rated limits of
``config/console.yaml``, the workspace of ``config/mechanism.yaml``; limits may be lowered,
never raised. :func:`core_config` turns validated settings into the native core's
``CoreConfig``. No rclpy.
"""

from __future__ import annotations

import errno
import ipaddress
import math
import os
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from arash_dynamics.config import (
    Calibration,
    ConfigError,
    ConsoleConfig,
    MechanismConfig,
    check_integer,
    check_number,
    check_vector,
    config_dir,
    load_yaml,
)
from arash_dynamics.realtime_plan import RealtimeConfig

from arash_dynamics import console_spec as spec

from . import _native
from .calibration import DriveTrain

__all__ = [
    "CALIBRATION_KEYS",
    "MAX_ENCODER_SCALE",
    "UPPER_BOUNDS",
    "PARAMETER_DESCRIPTIONS",
    "DriverCoreError",
    "DriverSettings",
    "core_config",
    "default_parameters",
    "driver_parameters_path",
    "load_parameters_file",
    "rated_dac_limit",
    "resolve_board",
    "spec_notes",
    "velocity_filter_lag",
]


class DriverCoreError(ValueError):
    """A driver setting is invalid; the message names it."""


#: Driver parameters whose defaults come from config/console.yaml and config/mechanism.yaml.
CALIBRATION_KEYS = (
    "counts_per_motor_rev",
    "joint_per_motor_rev",
    "torque_constant",
    "full_scale_current",
)


#: The board's watchdog time (protocol.md rule 4: 20 ticks of 1 ms): the host holds no guard's
#: decision longer than the board itself would hold a set-point.
WATCHDOG_TIME = spec.WATCHDOG_TICKS * spec.TICK_PERIOD

#: Upper bounds of the driver's time and size parameters, each with the reason: past it the
#: guard the parameter sets is blind (a timeout of 1e9 s never fires) or a tick's work grows
#: without bound (docs/driver.md, "Which values are refused"). key -> (bound, why).
UPPER_BOUNDS: dict[str, tuple[float, str]] = {
    "command_timeout": (
        WATCHDOG_TIME,
        "an effort is re-sent at most as long as the board's watchdog holds one (protocol.md rule 4)",
    ),
    "max_command_age": (
        spec.WATCHDOG_TICKS,
        "an effort computed from an older STATE is older than the board's watchdog time",
    ),
    "keepalive_period": (spec.KEEPALIVE_PERIOD, "protocol.md: hellos 10 per second"),
    "link_timeout": (10.0, "a board that stopped streaming is a FAULT within seconds"),
    "lockstep_link_timeout": (60.0, "a lock-step board that stopped is a FAULT within a minute"),
    "enable_timeout": (1.0, "the board shows its amplifiers on at its next tick"),
    "silence_disable": (10.0, "a silent controller's amplifiers go off within seconds"),
    "lockstep_wait": (2.0, "the lock-step board itself gives up after 2 s (console.yaml)"),
    "clock_window": (10.0, "the clock mapping follows drift, and its window is kept in memory"),
    "stamp_history": (1024, "one second of ticks; every servo_jf looks its stamp up in it"),
    "measured_js_history": (100_000, "messages the publisher preallocates and keeps"),
    "diagnostics_period": (10.0, "a FAULT reaches /diagnostics within seconds"),
    "log_throttle": (60.0, "a repeated fault is logged at least once a minute"),
}

#: encoder_scale pairs with the emulator's --encoder-scale, which only an emulator has: K > 1 on
#: a real board would show the guards 1/K of every true position and speed.
MAX_ENCODER_SCALE = 64


def driver_parameters_path() -> Path:
    """``config/driver.yaml`` of :func:`arash_dynamics.config.config_dir`."""
    return config_dir() / "driver.yaml"


def load_parameters_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The ``ros__parameters`` mapping of a ROS 2 ``--params-file`` (first node entry).

    Raises:
        ConfigError: unreadable file, or no ``<node>: {ros__parameters: {...}}`` entry.
    """
    raw = load_yaml(path)
    for node_key, entry in raw.items():
        if isinstance(entry, Mapping) and isinstance(entry.get("ros__parameters"), Mapping):
            return dict(entry["ros__parameters"])
        raise ConfigError(f"{path}: entry {node_key!r} has no 'ros__parameters' mapping")
    raise ConfigError(f"{path}: no node entry with 'ros__parameters'")


def default_parameters(
    *,
    console: ConsoleConfig | None = None,
    mechanism: MechanismConfig | None = None,
    path: str | os.PathLike[str] | None = None,
) -> dict[str, Any]:
    """Every driver parameter with its default: console calibration and rated limits from
    ``console.yaml``, joint travel from the workspace of ``mechanism.yaml``, the real-time
    priorities from ``realtime.yaml``, the rest (and any override of those) from ``driver.yaml``.

    Raises:
        ConfigError: a configuration file is missing or malformed.
    """
    console = console or ConsoleConfig.load()
    mechanism = mechanism or MechanismConfig.load()
    cal = console.calibration
    params: dict[str, Any] = {
        key: [float(v) for v in getattr(cal, key)] for key in CALIBRATION_KEYS
    }
    params["dac_full_scale_code"] = int(cal.dac_full_scale_code)
    params["effort_limit"] = [float(v) for v in console.effort_limit]
    params["velocity_limit"] = [float(v) for v in console.velocity_limit]
    params["joint_lower"] = [float(v) for v in mechanism.workspace_lower]
    params["joint_upper"] = [float(v) for v in mechanism.workspace_upper]
    priorities = RealtimeConfig.load().priorities  # the CPU plan's (config/realtime.yaml)
    params["core_priority"] = priorities.core
    params["dds_priority"] = priorities.dds
    params.update(load_parameters_file(path or driver_parameters_path()))
    return params


def _as_vector(
    params: Mapping[str, Any], key: str, *, positive: bool = False, nonnegative: bool = False
) -> np.ndarray:
    return check_vector(
        params[key],
        f"parameter {key}",
        positive=positive,
        nonnegative=nonnegative,
        error=DriverCoreError,
        shape_hint=" [phi, psi, d]",
    )


def _as_number(
    params: Mapping[str, Any], key: str, *, positive: bool = False, nonnegative: bool = False
) -> float:
    return check_number(
        params[key],
        f"parameter {key}",
        positive=positive,
        nonnegative=nonnegative,
        error=DriverCoreError,
    )


def _as_int(params: Mapping[str, Any], key: str, lo: int, hi: int) -> int:
    return check_integer(params[key], f"parameter {key}", lo, hi, error=DriverCoreError)


def _refuse_calibration_overrides(params: Mapping[str, Any], console: ConsoleConfig) -> None:
    """The calibration is the console's (``config/console.yaml``), not a run-time setting: a
    parameter that differs from it is refused, naming the file (a wrong torque constant maps
    efforts to the wrong currents: 5 N asked, 76 N applied on the d axis)."""
    cal = console.calibration
    own = {key: np.asarray(getattr(cal, key), dtype=float) for key in CALIBRATION_KEYS}
    own["dac_full_scale_code"] = np.asarray(cal.dac_full_scale_code, dtype=float)
    for key, value in own.items():
        given = params.get(key)
        try:
            same = np.shape(given) == value.shape and np.array_equal(
                np.asarray(given, dtype=float), value
            )
        except (TypeError, ValueError):
            same = False
        if not same:
            raise DriverCoreError(
                f"parameter {key} {given!r} differs from the console's calibration {value.tolist()} in "
                f"{console.source}: the calibration is the console's, not a parameter; put a real console's "
                f"datasheet values into that file"
            )


def _as_host(params: Mapping[str, Any], key: str) -> str:
    value = params[key]
    if not isinstance(value, str) or not value or any(c.isspace() for c in value):
        raise DriverCoreError(
            f"parameter {key} must be a host name or IPv4 address, got {value!r}"
        )
    return value


def _as_topic(params: Mapping[str, Any], key: str) -> str:
    value = params[key]
    if not isinstance(value, str) or any(c.isspace() for c in value):
        raise DriverCoreError(f"parameter {key} must be a topic name or empty, got {value!r}")
    return value


def _as_eye_task(params: Mapping[str, Any], key: str) -> str:
    """A task's name or empty (that it is one of config/tasks.yaml is checked at configure,
    where the eye is loaded)."""
    value = params[key]
    if not isinstance(value, str) or any(c.isspace() for c in value):
        raise DriverCoreError(f"parameter {key} must be a task name or empty, got {value!r}")
    return value


def _as_bool(params: Mapping[str, Any], key: str) -> bool:
    value = params[key]
    if not isinstance(value, bool):
        raise DriverCoreError(f"parameter {key} must be true or false, got {value!r}")
    return value


@dataclass(frozen=True, kw_only=True)
class DriverSettings:
    """Validated driver parameters (SI units; see ``config/driver.yaml`` for each one's meaning)."""

    board_host: str
    board_port: int
    local_port: int
    encoder_scale: int
    calibration: Calibration  # with encoder_scale applied to counts_per_motor_rev
    effort_limit: np.ndarray  # N m, N m, N
    velocity_limit: np.ndarray  # rad/s, rad/s, m/s
    joint_lower: np.ndarray  # rad, rad, m
    joint_upper: np.ndarray
    guard_margin: np.ndarray  # rad, rad, m
    period: float  # s, board tick
    command_timeout: float  # s (lock-step: round(command_timeout / period) ticks)
    max_command_age: int  # samples
    link_timeout: float  # s
    lockstep_link_timeout: float  # s, wall: the link timeout in lock-step
    keepalive_period: float  # s
    enable_timeout: float  # s (lock-step: ticks)
    lockstep: bool
    lockstep_wait: float  # s, wall
    external_wait: float  # s, wall: real time, after a STATE, for the effort computed from it
    autostart: bool
    velocity_filter_frequency: np.ndarray  # Hz
    velocity_filter_damping: float
    clock_window: float  # s of board time
    stamp_history: int  # recent measured_js stamps kept for servo_jf -> seq
    measured_js_history: int  # messages the measured_js publisher keeps for a late reader
    diagnostics_period: float  # s
    log_throttle: float  # s
    silence_disable: float  # s: a commanding controller silent this long -> DISABLED
    contention_window: float  # s: a STATE stream this old is this driver's (two hosts, rule 7)
    reclaim_after: float  # s: such a stream paused this long while not enabled: reclaim it
    contention_backoff: float  # s between hellos after another host took a young stream
    local_host: str  # address of the interface that reaches the board
    core_priority: int  # SCHED_FIFO priority of the real-time core thread, 0 = normal
    core_cpu: int  # CPU the core thread is pinned to, -1 = the CPU plan's (none without a plan)
    lock_memory: bool  # mlockall(MCL_CURRENT) from the core thread
    slow_answer_threshold: float  # s: core answers slower than this are traced
    dds_priority: int  # SCHED_FIFO of those threads and Fast DDS's own, 0 = normal
    peer_topic: str  # dual-user training: the peer console's measured_js ("" = none)
    control_stream: bool  # measured_js also on control/measured_js for an external controller
    crtk_command_timeout: float  # s: a CRTK effort (no names, by arrival) is used this long
    crtk_stamp_window: float  # s: a CRTK effort's stamp within this of the newest sample's
    crtk_rate: float  # Hz: measured_cp, measured_cv, measured_cf (0: not published)
    model_params: str  # the CRTK face's model (FK, Jacobian, gravity): cad, identified, a file
    eye_task: str  # the virtual eye: a task of config/tasks.yaml rendered in the core ("" = off)
    crtk_move_tolerance: np.ndarray  # rad, rad, m: a move is done within this of its goal
    crtk_move_timeout: float  # s: a move not done by then ends (not busy)

    @property
    def command_timeout_ticks(self) -> int:
        return max(1, int(round(self.command_timeout / self.period)))

    @property
    def silence_disable_ticks(self) -> int:
        """Lock-step counts silence_disable in ticks, as it does command_timeout."""
        return max(1, int(round(self.silence_disable / self.period)))

    @property
    def enable_timeout_ticks(self) -> int:
        return max(1, int(round(self.enable_timeout / self.period)))

    @classmethod
    def from_parameters(
        cls,
        params: Mapping[str, Any] | None = None,
        *,
        console: ConsoleConfig | None = None,
        mechanism: MechanismConfig | None = None,
    ) -> "DriverSettings":
        """Validate parameters; missing ones take :func:`default_parameters`.

        Limits may be lowered, never raised above the rated ones of ``console.yaml`` nor the
        workspace of ``mechanism.yaml``.

        Raises:
            DriverCoreError: an unknown parameter or a bad value (the message names it).
            ConfigError: a configuration file is missing or malformed.
        """
        console = console or ConsoleConfig.load()
        mechanism = mechanism or MechanismConfig.load()
        merged = default_parameters(console=console, mechanism=mechanism)
        unknown = sorted(set(params or {}) - set(merged))
        if unknown:
            raise DriverCoreError(
                f"unknown driver parameter(s) {unknown}; known: {sorted(merged)}"
            )
        merged.update(params or {})
        _refuse_calibration_overrides(merged, console)
        host = _as_host(merged, "board_host")
        scale = _as_int(merged, "encoder_scale", 1, MAX_ENCODER_SCALE)
        code = _as_int(merged, "dac_full_scale_code", 1, 32767)
        calibration = Calibration(
            counts_per_motor_rev=_as_vector(merged, "counts_per_motor_rev", positive=True) * scale,
            joint_per_motor_rev=_as_vector(merged, "joint_per_motor_rev", positive=True),
            torque_constant=_as_vector(merged, "torque_constant", positive=True),
            full_scale_current=_as_vector(merged, "full_scale_current", positive=True),
            dac_full_scale_code=code,
        )
        effort = _as_vector(merged, "effort_limit", nonnegative=True)
        console.check_effort(effort, "parameter effort_limit", error=DriverCoreError)
        velocity = _as_vector(merged, "velocity_limit", positive=True)
        console.check_velocity(velocity, "parameter velocity_limit", error=DriverCoreError)
        lower = _as_vector(merged, "joint_lower")
        upper = _as_vector(merged, "joint_upper")
        if (
            np.any(lower < mechanism.workspace_lower)
            or np.any(upper > mechanism.workspace_upper)
            or np.any(lower >= upper)
        ):
            raise DriverCoreError(
                f"parameters joint_lower {lower.tolist()} / joint_upper {upper.tolist()} must lie inside the workspace "
                f"{mechanism.workspace_lower.tolist()} .. {mechanism.workspace_upper.tolist()} of {mechanism.source}"
            )
        margin = _as_vector(merged, "guard_margin", nonnegative=True)
        if np.any(2 * margin >= upper - lower):
            raise DriverCoreError(
                f"parameter guard_margin {margin.tolist()} leaves no travel between the guards"
            )
        settings = cls(
            board_host=host,
            board_port=_as_int(merged, "board_port", 1, 65535),
            local_port=_as_int(merged, "local_port", 0, 65535),
            encoder_scale=scale,
            calibration=calibration,
            effort_limit=effort,
            velocity_limit=velocity,
            joint_lower=lower,
            joint_upper=upper,
            guard_margin=margin,
            period=_as_number(merged, "period", positive=True),
            command_timeout=_as_number(merged, "command_timeout", positive=True),
            max_command_age=_as_int(merged, "max_command_age", 0, 1000),
            link_timeout=_as_number(merged, "link_timeout", positive=True),
            lockstep_link_timeout=_as_number(merged, "lockstep_link_timeout", positive=True),
            keepalive_period=_as_number(merged, "keepalive_period", positive=True),
            enable_timeout=_as_number(merged, "enable_timeout", positive=True),
            lockstep=_as_bool(merged, "lockstep"),
            lockstep_wait=_as_number(merged, "lockstep_wait", positive=True),
            external_wait=_as_number(merged, "external_wait", nonnegative=True),
            autostart=_as_bool(merged, "autostart"),
            velocity_filter_frequency=_as_vector(
                merged, "velocity_filter_frequency", positive=True
            ),
            velocity_filter_damping=_as_number(merged, "velocity_filter_damping", positive=True),
            clock_window=_as_number(merged, "clock_window", positive=True),
            stamp_history=_as_int(merged, "stamp_history", 1, 1 << 20),
            measured_js_history=_as_int(merged, "measured_js_history", 1, 1 << 20),
            diagnostics_period=_as_number(merged, "diagnostics_period", positive=True),
            log_throttle=_as_number(merged, "log_throttle", nonnegative=True),
            silence_disable=_as_number(merged, "silence_disable", positive=True),
            contention_window=_as_number(merged, "contention_window", positive=True),
            reclaim_after=_as_number(merged, "reclaim_after", positive=True),
            contention_backoff=_as_number(merged, "contention_backoff", positive=True),
            local_host=_as_host(merged, "local_host"),
            core_priority=_as_int(merged, "core_priority", 0, 99),
            core_cpu=_as_int(merged, "core_cpu", -1, 4095),
            lock_memory=_as_bool(merged, "lock_memory"),
            slow_answer_threshold=_as_number(merged, "slow_answer_threshold", positive=True),
            dds_priority=_as_int(merged, "dds_priority", 0, 99),
            peer_topic=_as_topic(merged, "peer_topic"),
            control_stream=_as_bool(merged, "control_stream"),
            crtk_command_timeout=_as_number(merged, "crtk_command_timeout", positive=True),
            crtk_stamp_window=_as_number(merged, "crtk_stamp_window", positive=True),
            crtk_rate=_as_number(merged, "crtk_rate", nonnegative=True),
            model_params=str(merged["model_params"]),
            eye_task=_as_eye_task(merged, "eye_task"),
            crtk_move_tolerance=_as_vector(merged, "crtk_move_tolerance", positive=True),
            crtk_move_timeout=_as_number(merged, "crtk_move_timeout", positive=True),
        )
        _check_guard_settings(settings)
        # A stream must be reclaimed before its link is judged lost (that FAULTs).
        if settings.reclaim_after >= settings.link_timeout:
            raise DriverCoreError(
                f"parameter reclaim_after {settings.reclaim_after} s must be below link_timeout "
                f"{settings.link_timeout} s: a paused stream is reclaimed before the link is lost"
            )
        # The COMMAND sent after the wait must still reach the board before its next tick.
        if settings.external_wait > 0.8 * settings.period:
            raise DriverCoreError(
                f"parameter external_wait {settings.external_wait} s must be at most 80 % of the period "
                f"{settings.period} s: the COMMAND must reach the board before its next tick"
            )
        if settings.crtk_rate > 0.5 / settings.period:
            raise DriverCoreError(
                f"parameter crtk_rate {settings.crtk_rate} Hz must be at most half the sample rate "
                f"{1.0 / settings.period:g} Hz (it publishes the newest sample)"
            )
        if settings.stamp_history <= settings.max_command_age:
            raise DriverCoreError(
                f"parameter stamp_history ({settings.stamp_history}) must exceed max_command_age ({settings.max_command_age})"
            )
        return settings


def velocity_filter_lag(frequency: Any, damping: float) -> np.ndarray:
    """s: the constant lag ``2 zeta / omega_n`` of the velocity observer (a tracking observer of
    2nd order lags a ramp by that much; 4.0 ms at 50 Hz, 0.707), per joint."""
    return 2.0 * damping / (2.0 * math.pi * np.asarray(frequency, dtype=float))


def _check_guard_settings(settings: DriverSettings) -> None:
    """The bounds that keep every guard seeing: the tick of protocol.md, the velocity observer
    within the watchdog time, and :data:`UPPER_BOUNDS`.

    Raises:
        DriverCoreError: naming the parameter, its bound and why.
    """
    if not math.isclose(settings.period, spec.TICK_PERIOD, rel_tol=1e-9):
        raise DriverCoreError(
            f"parameter period {settings.period} s differs from the board's tick {spec.TICK_PERIOD} s of "
            "docs/spec/protocol.md: every rate, the velocity and so the speed guard would be off by the ratio"
        )
    nyquist = 0.5 / settings.period
    if np.any(settings.velocity_filter_frequency >= nyquist):
        raise DriverCoreError(
            f"parameter velocity_filter_frequency {settings.velocity_filter_frequency.tolist()} Hz must be below the "
            f"Nyquist frequency {nyquist:g} Hz of the period {settings.period} s"
        )
    lag = velocity_filter_lag(settings.velocity_filter_frequency, settings.velocity_filter_damping)
    if np.any(lag > WATCHDOG_TIME):
        raise DriverCoreError(
            f"parameters velocity_filter_frequency {settings.velocity_filter_frequency.tolist()} Hz / "
            f"velocity_filter_damping {settings.velocity_filter_damping}: the velocity lags by "
            f"{np.max(lag) * 1e3:.1f} ms, more than the board's watchdog time {WATCHDOG_TIME * 1e3:g} ms: "
            "the speed guard would see a runaway too late (lag = 2 damping / (2 pi frequency))"
        )
    for key, (bound, why) in UPPER_BOUNDS.items():
        value = getattr(settings, key)
        if value > bound:
            raise DriverCoreError(f"parameter {key} {value!r} exceeds {bound:g}: {why}")


#: What each parameter means, for ``ros2 param describe`` (units; vectors are [phi, psi, d]).
PARAMETER_DESCRIPTIONS: dict[str, str] = {
    "board_host": "the board's address (host name or IPv4); datagrams from any other source are dropped",
    "board_port": "the board's UDP port",
    "local_host": "the local address the driver's socket is bound to: the interface that reaches the board",
    "local_port": "the driver's UDP port (0: any free port)",
    "encoder_scale": "multiplies counts_per_motor_rev (pairs with the emulator's --encoder-scale)",
    "counts_per_motor_rev": "encoder counts per motor revolution: config/console.yaml's, not settable",
    "joint_per_motor_rev": "joint travel per motor revolution [rad, rad, m]: config/console.yaml's, not settable",
    "torque_constant": "motor torque constants [N m/A]: config/console.yaml's, not settable",
    "full_scale_current": "current at the full-scale DAC code [A]: config/console.yaml's, not settable",
    "dac_full_scale_code": "the full-scale DAC code: config/console.yaml's, not settable",
    "effort_limit": "effort clamp [N m, N m, N]; at most the rating of config/console.yaml",
    "velocity_limit": "speed guard: FAULT above it while enabled [rad/s, rad/s, m/s]; at most the rating",
    "joint_lower": "lower joint-limit guard [rad, rad, m]; inside the workspace of config/mechanism.yaml",
    "joint_upper": "upper joint-limit guard [rad, rad, m]; inside the workspace of config/mechanism.yaml",
    "guard_margin": "distance from a joint limit where effort pushing out is set to zero [rad, rad, m]",
    "period": "the board's tick [s]",
    "command_timeout": "an external effort older than this is not used: zero current [s] (lock-step: ticks)",
    "max_command_age": "an external effort computed from a STATE older than this is not used [samples]",
    "silence_disable": "a controller that commanded and went silent this long (lock-step: as many ticks): DISABLED [s]",
    "contention_window": "a STATE stream that has flowed this long is this driver's: another host's COMMAND "
    "taking it (no holder: protocol.md rule 7) is reclaimed, and a younger one lost makes this driver back off [s]",
    "reclaim_after": "a stream of this driver's paused this long while not enabled: a keepalive takes the "
    "board's STATE destination back (below link_timeout) [s]",
    "contention_backoff": "after another host took a young stream: a hello this often, and enable refused "
    "until STATEs flow for contention_window [s]",
    "link_timeout": "no STATE for this long: FAULT [s]",
    "lockstep_link_timeout": "lock-step: no STATE for this long (wall time): FAULT; the lock-step board waits "
    "for the host, so a pause of the host is not a link loss [s]",
    "keepalive_period": "hello and keepalive period while nobody commands [s]",
    "enable_timeout": "the board must show its amplifiers on this soon after enable [s]",
    "lockstep": "answer every STATE (pairs with the emulator's --lockstep)",
    "lockstep_wait": "lock-step: how long to wait for a commanding controller's answer [s, wall]",
    "external_wait": "real time: how long after a STATE to wait for an external controller's effort computed "
    "from it before answering with the newest one (0: answer at once; at most 80 % of the period) [s]",
    "autostart": "configure and activate at start",
    "velocity_filter_frequency": "natural frequency of the velocity observer [Hz], below Nyquist",
    "velocity_filter_damping": "damping of the velocity observer",
    "clock_window": "clock mapping: offset = min(receive - tick) over this much board time [s]",
    "stamp_history": "recent measured_js stamps kept to map a servo_jf to its STATE",
    "measured_js_history": "measured_js messages the publisher keeps for a reliable reader that missed some",
    "diagnostics_period": "period of /diagnostics [s]",
    "log_throttle": "at most one log line per reason in this time [s]",
    "core_priority": "SCHED_FIFO priority of the real-time core thread (0: normal scheduling)",
    "core_cpu": "CPU the real-time core thread is pinned to (-1: the CPU plan's when the process "
    "placed itself at start, else any)",
    "slow_answer_threshold": "a core answer (STATE in to COMMAND out) slower than this is traced with its phases [s]",
    "lock_memory": "mlockall(MCL_CURRENT) from the core thread",
    "dds_priority": "SCHED_FIFO priority of the control path's native DDS threads (servo_jf in, the "
    "control stream, the peer; the publisher thread always runs at normal scheduling) and of Fast "
    "DDS's reception threads "
    "(0: normal scheduling); below core_priority",
    "control_stream": "with an external controller: measured_js also on control/measured_js, "
    "a writer of its own that no other reader joins (a joining reader blocks a writer)",
    "peer_topic": "dual-user training across processes: the peer console's measured_js, which the in-core "
    "coupling follows (empty: none)",
    "crtk_command_timeout": "a CRTK effort (servo_jf without names, servo_cf) is used this long after it "
    "arrived (lock-step: ticks), then zero current [s]",
    "crtk_stamp_window": "a CRTK effort is taken when its stamp lies within this of the newest measured_js "
    "stamp (else dropped, counted) [s]",
    "crtk_rate": "rate of measured_cp, measured_cv and measured_cf, from the newest sample (0: none) [Hz]",
    "crtk_move_tolerance": "move_jp/move_cp are done (not busy) with the joints within this of the goal "
    "[rad, rad, m] and at rest",
    "crtk_move_timeout": "a move_jp/move_cp not done within this ends, logged (not busy) [s]",
    "eye_task": "the virtual eye (docs/eye.md): the task of config/tasks.yaml whose fixtures the core renders with "
    "the retina's contact, every tick, its efforts added to the controller's before the safety path; "
    "eye/tissue_wrench and eye/rendered_wrench published (empty: off, the console as without an eye)",
    "model_params": "the model the CRTK face computes with (forward kinematics, Jacobian, gravity, losses): "
    "cad, identified or a parameter file",
}


def rated_dac_limit(console: ConsoleConfig | None = None) -> tuple[int, int, int]:
    """The cap the core applies to every code it sends, whatever the parameters say: the DAC
    codes of the rated efforts with the calibration of ``console.yaml`` (not of any parameter),
    and never more than the codes of the spec's rated efforts with the spec's own calibration
    (:func:`arash_dynamics.console_spec.rated_dac_codes`): a torque constant in console.yaml
    below the spec's assumption cannot make the board pass more current than the spec rates."""
    console = console or ConsoleConfig.load()
    per_code = DriveTrain(console.calibration).effort_per_code
    codes = np.floor(np.asarray(console.effort_limit, dtype=float) / per_code + 1e-9)
    codes = np.minimum(codes, console.calibration.dac_full_scale_code)
    codes = np.minimum(codes, spec.rated_dac_codes())
    return (int(codes[0]), int(codes[1]), int(codes[2]))


def spec_notes(console: ConsoleConfig) -> list[str]:
    """What of console.yaml differs from the spec where the spec allows it (the torque constants,
    an assumption of console.md), and what bounds it: lines for the driver's log."""
    notes = []
    given = np.asarray(console.calibration.torque_constant, dtype=float)
    if not np.allclose(given, spec.TORQUE_CONSTANT, rtol=1e-9, atol=0.0):
        notes.append(
            f"{console.source}: torque_constant {given.tolist()} differs from the assumption "
            f"{list(spec.TORQUE_CONSTANT)} N m/A of docs/spec/console.md; the rated DAC cap is "
            f"{list(rated_dac_limit(console))} (the spec's calibration caps it at "
            f"{spec.rated_dac_codes().tolist()})"
        )
    return notes


def _refuse_any_broadcast_multicast(key: str, host: str, address: str) -> None:
    ip = ipaddress.IPv4Address(address)
    if ip.is_unspecified:
        what = (
            "the unspecified address (every interface: the security model binds the one that reaches the board)"
            if key == "local_host"
            else "the unspecified address"
        )
    elif ip == ipaddress.IPv4Address("255.255.255.255"):
        what = "the broadcast address"
    elif ip.is_multicast:
        what = "a multicast address"
    else:
        return
    raise DriverCoreError(
        f"parameter {key} {host!r} ({address}) is {what}: the driver talks to one board on one "
        "interface (docs/spec/protocol.md: the host pins the board's address)"
    )


def _refuse_directed_broadcast(host: str, address: str, port: int) -> None:
    """The kernel knows a subnet's broadcast address: a UDP ``connect`` to it without
    SO_BROADCAST fails with EACCES (no datagram is sent)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.connect((address, port))
        except OSError as exc:
            if exc.errno == errno.EACCES:
                raise DriverCoreError(
                    f"parameter board_host {host!r} ({address}) is a broadcast address of a local "
                    "network: the driver talks to one board (docs/spec/protocol.md: the host pins the "
                    "board's address)"
                ) from None
            # an unreachable network is the socket's business at configure time, not this check's


def resolve_board(settings: DriverSettings) -> tuple[str, str]:
    """``(board IPv4, local IPv4)``: the board's address resolved, and the local one; neither
    the unspecified, a broadcast nor a multicast address, and an ``encoder_scale`` other than 1
    only with a board on the loopback interface (the emulator's ``--encoder-scale`` pairing: no
    real board is there).

    Raises:
        DriverCoreError: a host that does not resolve to an IPv4 address, or one of the above.
    """
    addresses = []
    for key in ("board_host", "local_host"):
        host = getattr(settings, key)
        try:
            infos = socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)
        except OSError as exc:
            raise DriverCoreError(
                f"parameter {key} {host!r} does not resolve to an IPv4 address: {exc}"
            ) from exc
        address = infos[0][4][0]
        _refuse_any_broadcast_multicast(key, host, address)
        addresses.append(address)
    _refuse_directed_broadcast(settings.board_host, addresses[0], settings.board_port)
    if settings.encoder_scale != 1 and not ipaddress.IPv4Address(addresses[0]).is_loopback:
        raise DriverCoreError(
            f"parameter encoder_scale {settings.encoder_scale} needs the board on this host's loopback "
            f"interface (board_host {settings.board_host!r} is {addresses[0]}): it pairs with the "
            "emulator's --encoder-scale; on a real board it would show the guards 1/"
            f"{settings.encoder_scale} of every position and speed"
        )
    return addresses[0], addresses[1]


def core_config(
    settings: DriverSettings, *, console: ConsoleConfig | None = None
) -> "_native.CoreConfig":
    """The native core's configuration for validated settings (host names resolved).

    Raises:
        DriverCoreError: a host name that does not resolve.
    """
    board_ip, local_ip = resolve_board(settings)
    driver = _native.DriverConfig()
    cal = settings.calibration
    driver.counts_per_motor_rev = tuple(float(v) for v in cal.counts_per_motor_rev)
    driver.joint_per_motor_rev = tuple(float(v) for v in cal.joint_per_motor_rev)
    driver.torque_constant = tuple(float(v) for v in cal.torque_constant)
    driver.full_scale_current = tuple(float(v) for v in cal.full_scale_current)
    driver.dac_full_scale_code = int(cal.dac_full_scale_code)
    driver.rated_dac_limit = rated_dac_limit(console)
    for key in (
        "effort_limit",
        "velocity_limit",
        "joint_lower",
        "joint_upper",
        "guard_margin",
        "velocity_filter_frequency",
    ):
        setattr(driver, key, tuple(float(v) for v in getattr(settings, key)))
    for key in (
        "period",
        "command_timeout",
        "link_timeout",
        "keepalive_period",
        "enable_timeout",
        "silence_disable",
        "contention_window",
        "reclaim_after",
        "contention_backoff",
        "velocity_filter_damping",
        "clock_window",
        "log_throttle",
    ):
        setattr(driver, key, float(getattr(settings, key)))
    driver.max_command_age = int(settings.max_command_age)
    driver.stamp_history = int(settings.stamp_history)
    driver.lockstep = bool(settings.lockstep)
    if settings.lockstep:
        driver.link_timeout = float(settings.lockstep_link_timeout)
    driver.external_wait = float(settings.external_wait)
    driver.crtk_command_timeout = float(settings.crtk_command_timeout)
    driver.crtk_stamp_window = float(settings.crtk_stamp_window)
    driver.board_name = f"{settings.board_host}:{settings.board_port}"
    config = _native.CoreConfig()
    config.driver = driver
    config.board_host = board_ip
    config.board_port = int(settings.board_port)
    config.local_host = local_ip
    config.local_port = int(settings.local_port)
    # Lock-step is not real time: the core and the lock-step board would ping-pong at SCHED_FIFO
    # on both CPUs and starve every other process (the tests' controller, the publishers).
    config.priority = 0 if settings.lockstep else int(settings.core_priority)
    config.cpu = int(settings.core_cpu)
    config.lock_memory = bool(settings.lock_memory)
    config.lockstep_wait = float(settings.lockstep_wait)
    config.slow_answer_threshold = float(settings.slow_answer_threshold)
    return config
