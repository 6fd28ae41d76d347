"""Session report of a bag: metrics for the trainer (``report.json``) and PNG plots. No rclpy.

``ros_ws/report.sh BAG [--out DIR]`` (default ``DIR = BAG/report``).

What it reads (topics in the session's console namespace, from the bag's custom data or found
by name): ``measured_js`` (tip from the joint positions with :class:`arash_dynamics.ConsoleModel`,
tip velocity ``Jv(q) qd`` from the recorded velocity, or by differences when there is none),
``setpoint_js`` (the desired tip), ``servo_jf`` (the commanded effort), ``buttons``
(``sensor_msgs/Joy``, buttons = [handle, pedal]; by receive time), ``operating_state`` (crtk_msgs/OperatingState; std_msgs/String in older bags) and
``controller_config`` (the controller's parameters: mode changes; these, the buttons and the
operating state are placed on the samples' clock through the receive times of measured_js, which matters when the
console ran lock-step). A bag without some of them
gives the metrics it can, and ``missing_topics`` / ``unavailable`` say what was not there.

Metrics (SI units unless the key says otherwise):

- ``duration_s``; ``tip_path_length_m`` (sum of tip displacements);
- ``tip_error_um`` ``{max, rms}``: ``|p(q) - p(q_d)|`` at the measured samples that have a
  setpoint with the same stamp (within half a sample period);
- ``tip_speed_m_s`` ``{mean, peak}``;
- ``time_near_limits_s``: time with any joint within ``limit_margin`` of a workspace limit;
- ``tremor_index``: power of the tip velocity in the 6-12 Hz band over its total power (the mean
  of ``|v|^2``, i.e. including the steady motion), by Welch's method (Hann windows of
  ``welch_segment_s``, half overlap) on the velocity resampled uniformly at the sample rate;
- ``buttons``: per button, ``presses`` (released -> pressed transitions) and ``held_s``;
- ``joint_error`` (max/RMS per joint, rad or m) and ``effort`` (RMS/peak per joint, N m or N).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from arash_dynamics import JOINT_NAMES, ConsoleConfig, ConsoleModel

from .bag_metadata import CONTROLLER_CONFIG_TOPIC, BagError
from .bag_reader import BagInfo, RawMessage, bag_info, deserialize, iter_raw
from .bag_recovery import BagCheck, BagCorruptError, check_bag

JOINT_STATE = "sensor_msgs/msg/JointState"
JOY = "sensor_msgs/msg/Joy"
STRING = "std_msgs/msg/String"
OPERATING_STATE = "crtk_msgs/msg/OperatingState"
BUTTON_NAMES = ("handle", "pedal")
#: Console topics the report uses (relative to the namespace).
REPORT_TOPICS = (
    "measured_js",
    "setpoint_js",
    "servo_jf",
    "buttons",
    "operating_state",
    CONTROLLER_CONFIG_TOPIC,
)
JOINT_UNITS = ("rad", "rad", "m")


class ReportError(BagError):
    """The bag cannot give a report (no console data at all, unreadable); says why."""


@dataclass(frozen=True)
class ReportSettings:
    """Analysis settings (keyword-only). Units: Hz, rad/rad/m, s."""

    tremor_band_hz: tuple[float, float] = (6.0, 12.0)
    #: "near a limit": within this of a workspace limit (5 deg, 5 deg, 2 mm).
    limit_margin: tuple[float, float, float] = (math.radians(5.0), math.radians(5.0), 0.002)
    welch_segment_s: float = 2.0
    progress_period_s: float = 2.0
    params: str = "cad"  # parameter set of the model (kinematics only: any set gives the same tip)


@dataclass
class Series:
    """A time series: stamps [ns] and values (n, k)."""

    t_ns: np.ndarray
    values: np.ndarray

    def __len__(self) -> int:
        return len(self.t_ns)


@dataclass
class SessionData:
    """What the report reads from a bag."""

    bag: Path
    namespace: str
    custom: dict[str, str]
    topic_counts: dict[str, int]
    position: Series | None = None  # measured q (n, 3)
    velocity: Series | None = None  # measured qd (n, 3), same stamps as position
    measured_effort: Series | None = None  # effort in force (n, 3)
    setpoint: Series | None = None  # q_d (n, 3)
    command: Series | None = None  # servo_jf effort (n, 3)
    buttons: Series | None = None  # (n, 2) 0/1
    states: list[tuple[int, str]] = field(default_factory=list)  # (receive t_ns, state)
    configs: list[tuple[int, dict[str, Any]]] = field(
        default_factory=list
    )  # (receive t_ns, parameters)
    #: (receive time, header stamp) [ns] of every measured_js: maps a receive time onto the
    #: samples' clock (they differ when the console runs lock-step or the recording lags).
    clock_bridge: tuple[np.ndarray, np.ndarray] | None = None
    skipped: dict[str, int] = field(default_factory=dict)  # reason -> count


# -------------------------------------------------------------------------------------- reading
def console_namespace(info: BagInfo) -> str:
    """The console namespace of a bag: its custom data, else the prefix of ``*/measured_js``."""
    ns = info.custom_data.get("namespace")
    if ns:
        return "/" + ns.strip("/")
    for topic in sorted(info.topics):
        if topic.endswith("/measured_js"):
            return topic[: -len("/measured_js")] or "/"
    return "/arash"


def _stamp(msg: Any, fallback: int) -> int:
    stamp = msg.header.stamp
    ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    return ns if ns > 0 else fallback


def _joint_fields(msg: Any) -> dict[str, np.ndarray] | None:
    """The JointState's fields in [phi, psi, d] order; None if names or lengths are wrong."""
    names = list(msg.name)
    if sorted(names) != sorted(JOINT_NAMES):
        return None
    order = [names.index(j) for j in JOINT_NAMES]
    out = {}
    for name in ("position", "velocity", "effort"):
        values = np.asarray(getattr(msg, name), dtype=float)
        if len(values) == 0:
            continue
        if len(values) != 3 or not np.all(np.isfinite(values)):
            return None
        out[name] = values[order]
    return out


def load_session(
    bag: str | Path,
    *,
    settings: ReportSettings = ReportSettings(),
    progress: Callable[[str], None] | None = None,
) -> SessionData:
    """Read the topics the report needs from a bag (progress every ``progress_period_s``).

    Raises:
        BagError: the bag cannot be read.
    """
    info = bag_info(bag)
    ns = console_namespace(info)
    return load_consoles(bag, [ns], info=info, settings=settings, progress=progress)[ns]


#: Called for a message of ``other_topics`` in :func:`load_consoles`: (raw message, decoded).
OtherHandler = Callable[[RawMessage, Any], None]


def load_consoles(
    bag: str | Path,
    namespaces: Sequence[str],
    *,
    info: BagInfo | None = None,
    settings: ReportSettings = ReportSettings(),
    progress: Callable[[str], None] | None = None,
    other_topics: Sequence[str] = (),
    on_other: OtherHandler | None = None,
) -> dict[str, SessionData]:
    """Read the report's topics of several consoles (and ``other_topics``) in one pass.

    Args:
        namespaces: console namespaces, e.g. ``["/trainer", "/trainee"]``.
        info: the bag's :func:`bag_info` when the caller has it already.
        other_topics: further topics to read; each decoded message goes to ``on_other``
            (undecodable ones are counted in the first console's ``skipped``).

    Returns:
        A :class:`SessionData` per namespace (the keys as given).

    Raises:
        BagError: the bag cannot be read.
    """
    bag = Path(bag)
    info = info if info is not None else bag_info(bag)
    readers = {ns: _ConsoleRows(bag, ns, info) for ns in namespaces}
    route = {topic: reader for reader in readers.values() for topic in reader.kind_of}
    others = {t for t in other_topics if t in info.topics}
    wanted = {t for t in route if t in info.topics} | others
    first = readers[namespaces[0]] if namespaces else None
    total = max(1, sum(info.topics[t].count for t in wanted))
    done = 0
    last_report = time.monotonic()
    for raw in iter_raw(bag, wanted):
        done += 1
        if progress is not None and time.monotonic() - last_report >= settings.progress_period_s:
            last_report = time.monotonic()
            progress(f"reading {bag.name}: {100.0 * done / total:.0f} % ({done}/{total} messages)")
        reader = route.get(raw.topic)
        try:
            msg = deserialize(raw)
        except BagError:
            if reader is not None or first is not None:
                (reader or first).skip(f"{raw.topic}: undecodable")
            continue
        if reader is not None:
            reader.add(raw, msg)
        elif on_other is not None:
            on_other(raw, msg)
    if progress is not None:
        progress(f"reading {bag.name}: 100 % ({done} messages)")
    return {ns: reader.finish() for ns, reader in readers.items()}


class _ConsoleRows:
    """The rows of one console's topics while a bag is read (see :func:`load_consoles`)."""

    def __init__(self, bag: Path, ns: str, info: BagInfo):
        self.topic_of = {name: f"{ns.rstrip('/')}/{name}" for name in REPORT_TOPICS}
        self.kind_of = {topic: name for name, topic in self.topic_of.items()}
        self.data = SessionData(
            bag=bag,
            namespace=ns,
            custom=info.custom_data,
            topic_counts={t: s.count for t, s in info.topics.items()},
        )
        self.rows: dict[str, list] = {
            "measured_js": [],
            "setpoint_js": [],
            "servo_jf": [],
            "buttons": [],
        }
        self.bridge: list[tuple[int, int]] = []

    def skip(self, reason: str) -> None:
        self.data.skipped[reason] = self.data.skipped.get(reason, 0) + 1

    def add(self, raw: RawMessage, msg: Any) -> None:
        kind = self.kind_of[raw.topic]
        data = self.data
        if kind in ("measured_js", "setpoint_js", "servo_jf") and raw.msgtype == JOINT_STATE:
            fields = _joint_fields(msg)
            if fields is None:
                self.skip(f"{raw.topic}: wrong names, lengths or non-finite values")
                return
            self.rows[kind].append((_stamp(msg, raw.timestamp), fields))
            if kind == "measured_js":
                self.bridge.append((raw.timestamp, self.rows[kind][-1][0]))
        elif kind == "buttons" and raw.msgtype == JOY:
            pressed = [int(b) != 0 for b in list(msg.buttons)[: len(BUTTON_NAMES)]]
            pressed += [False] * (len(BUTTON_NAMES) - len(pressed))
            self.rows["buttons"].append((raw.timestamp, pressed))  # receive time: clock bridge
        elif kind == "operating_state" and raw.msgtype == STRING:  # bags before crtk_msgs
            data.states.append((raw.timestamp, str(msg.data)))
        elif kind == "operating_state" and raw.msgtype == OPERATING_STATE:
            data.states.append((raw.timestamp, str(msg.state)))
        elif kind == CONTROLLER_CONFIG_TOPIC and raw.msgtype == STRING:
            try:
                config = yaml.safe_load(msg.data) or {}
            except yaml.YAMLError:
                self.skip(f"{raw.topic}: not YAML")
                return
            data.configs.append((raw.timestamp, config if isinstance(config, dict) else {}))
        else:
            self.skip(f"{raw.topic}: unexpected type {raw.msgtype}")

    def finish(self) -> SessionData:
        data, rows, bridge = self.data, self.rows, self.bridge

        def series(items: list, key: str) -> Series | None:
            picked = [(t, f[key]) for t, f in items if key in f]
            if not picked:
                return None
            picked.sort(key=lambda item: item[0])
            return Series(
                np.array([t for t, _ in picked], dtype=np.int64), np.array([v for _, v in picked])
            )

        if bridge:
            bridge.sort()
            data.clock_bridge = (
                np.array([r for r, _ in bridge], dtype=np.int64),
                np.array([s for _, s in bridge], dtype=np.int64),
            )
        data.position = series(rows["measured_js"], "position")
        if data.position is not None:
            with_velocity = [
                (t, f) for t, f in rows["measured_js"] if "position" in f and "velocity" in f
            ]
            if len(with_velocity) == len(data.position):
                data.velocity = series(with_velocity, "velocity")
        data.measured_effort = series(rows["measured_js"], "effort")
        data.setpoint = series(rows["setpoint_js"], "position")
        data.command = series(rows["servo_jf"], "effort")
        if rows["buttons"]:
            rows["buttons"].sort(key=lambda item: item[0])
            data.buttons = Series(
                np.array([on_sample_clock(data, t) for t, _ in rows["buttons"]], dtype=np.int64),
                np.array([b for _, b in rows["buttons"]], dtype=float),
            )
        return data


# -------------------------------------------------------------------------------------- metrics
def sample_intervals(t_s: np.ndarray) -> np.ndarray:
    """Time each sample stands for [s]: the gap to the next one (the last gets the median), with
    gaps longer than 10 median periods (a pause in the recording) counted as one period."""
    if len(t_s) < 2:
        return np.zeros(len(t_s))
    gaps = np.diff(t_s)
    period = float(np.median(gaps))
    gaps = np.where(gaps > 10 * period, period, gaps)
    return np.append(gaps, period)


def welch_psd(signal: np.ndarray, fs: float, segment: int) -> tuple[np.ndarray, np.ndarray]:
    """One-sided power spectral density of ``signal`` (n, k), summed over columns.

    Hann windows of ``segment`` samples, half overlap, scaled so that ``sum(psd) * df`` equals the
    mean of ``|signal|^2`` (Parseval; the mean is kept, it is part of the total power).
    """
    n = len(signal)
    segment = min(segment, n)
    step = max(1, segment // 2)
    window = np.hanning(segment)
    scale = 1.0 / (fs * np.sum(window**2))
    freqs = np.fft.rfftfreq(segment, 1.0 / fs)
    total = np.zeros(len(freqs))
    count = 0
    for start in range(0, n - segment + 1, step):
        chunk = signal[start : start + segment] * window[:, None]
        spectrum = np.abs(np.fft.rfft(chunk, axis=0)) ** 2 * scale
        spectrum[1:] *= 2.0  # one-sided
        if segment % 2 == 0:
            spectrum[-1] /= 2.0  # the Nyquist bin is not doubled
        total += spectrum.sum(axis=1)
        count += 1
    return freqs, total / max(count, 1)


def _edges(pressed: np.ndarray) -> int:
    return int(np.sum((pressed[1:] > 0.5) & (pressed[:-1] <= 0.5)) + (pressed[0] > 0.5))


def compute_metrics(
    data: SessionData, *, model: ConsoleModel, settings: ReportSettings = ReportSettings()
) -> tuple[dict[str, Any], dict[str, str], dict[str, np.ndarray]]:
    """Metrics of a session.

    Returns:
        ``(metrics, unavailable, arrays)``: the report's metrics, the reason per metric that could
        not be computed, and the time series the plots use (tip positions etc.).
    """
    metrics: dict[str, Any] = {}
    unavailable: dict[str, str] = {}
    arrays: dict[str, np.ndarray] = {}
    t0 = _session_start(data)
    arrays["t0_ns"] = np.array([t0])
    if data.position is None or len(data.position) < 2:
        for key in (
            "duration_s",
            "tip_path_length_m",
            "tip_speed_m_s",
            "time_near_limits_s",
            "tremor_index",
            "tip_error_um",
            "joint_error",
        ):
            unavailable[key] = "no measured_js positions in the bag"
    else:
        q = data.position.values
        t = (data.position.t_ns - t0) / 1e9
        arrays["t"] = t
        arrays["q"] = q
        tip = np.array([model.tip_position(qi) for qi in q])
        arrays["tip"] = tip
        metrics["duration_s"] = float(t[-1] - t[0])
        metrics["samples"] = int(len(t))
        metrics["sample_rate_hz"] = float(1.0 / np.median(np.diff(t))) if len(t) > 1 else None
        metrics["tip_path_length_m"] = float(np.sum(np.linalg.norm(np.diff(tip, axis=0), axis=1)))
        if data.velocity is not None:
            tip_velocity = np.array(
                [model.jacobian(qi)[:3] @ qdi for qi, qdi in zip(q, data.velocity.values)]
            )
            metrics["tip_velocity_source"] = "Jv(q) qd from measured_js velocity"
        else:
            tip_velocity = np.gradient(tip, t, axis=0)
            metrics["tip_velocity_source"] = (
                "differences of the tip positions (measured_js has no velocity)"
            )
        arrays["tip_velocity"] = tip_velocity
        speed = np.linalg.norm(tip_velocity, axis=1)
        arrays["speed"] = speed
        dt = sample_intervals(t)
        metrics["tip_speed_m_s"] = {
            "mean": float(np.sum(speed * dt) / np.sum(dt)),
            "peak": float(np.max(speed)),
        }
        margin = np.asarray(settings.limit_margin)
        near = np.any(
            (q <= model.workspace_lower + margin) | (q >= model.workspace_upper - margin), axis=1
        )
        arrays["near_limit"] = near
        metrics["time_near_limits_s"] = float(np.sum(dt[near]))
        metrics["limit_margin"] = {name: float(m) for name, m in zip(JOINT_NAMES, margin)}
        metrics.update(_tremor(t, tip_velocity, settings, unavailable, arrays))
        if data.setpoint is None:
            unavailable["tip_error_um"] = "no setpoint_js in the bag (nothing to compare with)"
            unavailable["joint_error"] = unavailable["tip_error_um"]
        else:
            index = _match(data.position.t_ns, data.setpoint.t_ns)
            ok = index >= 0
            if not np.any(ok):
                unavailable["tip_error_um"] = "no setpoint_js stamp matches a measured_js stamp"
                unavailable["joint_error"] = unavailable["tip_error_um"]
            else:
                q_d = data.setpoint.values[index[ok]]
                tip_d = np.array([model.tip_position(qi) for qi in q_d])
                error = np.linalg.norm(tip[ok] - tip_d, axis=1) * 1e6
                arrays["t_error"] = t[ok]
                arrays["tip_error_um"] = error
                arrays["q_desired"] = q_d
                arrays["tip_desired"] = tip_d
                metrics["tip_error_um"] = {
                    "max": float(np.max(error)),
                    "rms": float(np.sqrt(np.mean(error**2))),
                    "samples": int(np.sum(ok)),
                }
                joint_error = q[ok] - q_d
                arrays["joint_error"] = joint_error
                metrics["joint_error"] = {
                    name: {
                        "max": float(np.max(np.abs(joint_error[:, i]))),
                        "rms": float(np.sqrt(np.mean(joint_error[:, i] ** 2))),
                        "unit": unit,
                    }
                    for i, (name, unit) in enumerate(zip(JOINT_NAMES, JOINT_UNITS))
                }
    if data.command is None:
        unavailable["effort"] = "no servo_jf in the bag"
    else:
        effort = data.command.values
        arrays["t_command"] = (data.command.t_ns - t0) / 1e9
        arrays["command"] = effort
        metrics["effort"] = {
            name: {
                "rms": float(np.sqrt(np.mean(effort[:, i] ** 2))),
                "peak": float(np.max(np.abs(effort[:, i]))),
                "unit": unit,
            }
            for i, (name, unit) in enumerate(zip(JOINT_NAMES, ("N m", "N m", "N")))
        }
    if data.buttons is None:
        unavailable["buttons"] = "no buttons in the bag"
    else:
        metrics["buttons"] = _button_use(data, t0)
    metrics["operating_states"] = [
        {"t_s": (on_sample_clock(data, t) - t0) / 1e9, "state": s} for t, s in data.states
    ]
    metrics["controller_modes"] = _mode_changes(data, t0)
    return metrics, unavailable, arrays


def on_sample_clock(data: SessionData, receive_ns: Any) -> Any:
    """A receive time [ns] (an int, or an array of them) as a time on the samples' clock: the
    stamp of the measured_js received at that moment (interpolated; clamped to the first and
    last sample)."""
    if data.clock_bridge is None:
        return receive_ns
    received, stamps = data.clock_bridge
    mapped = np.interp(receive_ns, received, stamps)
    return int(mapped) if np.ndim(mapped) == 0 else mapped.astype(np.int64)


def _session_start(data: SessionData) -> int:
    if data.position is not None and len(data.position):
        return int(data.position.t_ns[0])  # t = 0 at the first measured sample
    firsts = [
        s.t_ns[0] for s in (data.setpoint, data.command, data.buttons) if s is not None and len(s)
    ]
    firsts += [on_sample_clock(data, t) for t, _ in data.states[:1] + data.configs[:1]]
    return int(min(firsts)) if firsts else 0


def _match(t_ref: np.ndarray, t_other: np.ndarray) -> np.ndarray:
    """Index into ``t_other`` of the stamp nearest each ``t_ref`` within half a sample period
    of ``t_ref``; -1 where none is."""
    if len(t_other) == 0:
        return np.full(len(t_ref), -1)
    period = float(np.median(np.diff(t_ref))) if len(t_ref) > 1 else 1e6
    pos = (
        np.clip(np.searchsorted(t_other, t_ref), 1, len(t_other) - 1)
        if len(t_other) > 1
        else np.zeros(len(t_ref), dtype=int)
    )
    if len(t_other) > 1:
        left = pos - 1
        pick = np.where(np.abs(t_other[left] - t_ref) <= np.abs(t_other[pos] - t_ref), left, pos)
    else:
        pick = pos
    return np.where(np.abs(t_other[pick] - t_ref) <= period / 2, pick, -1)


def _tremor(t, tip_velocity, settings, unavailable, arrays) -> dict[str, Any]:
    low, high = settings.tremor_band_hz
    if len(t) < 4:
        unavailable["tremor_index"] = "too few samples"
        return {}
    fs = 1.0 / float(np.median(np.diff(t)))
    if fs < 2.0 * high:
        unavailable["tremor_index"] = (
            f"sample rate {fs:.1f} Hz is below twice the band's upper edge {high} Hz"
        )
        return {}
    segment = int(round(settings.welch_segment_s * fs))
    uniform_t = np.arange(t[0], t[-1], 1.0 / fs)
    if len(uniform_t) < segment:
        unavailable["tremor_index"] = (
            f"session shorter than one analysis window ({settings.welch_segment_s} s)"
        )
        return {}
    resampled = np.column_stack([np.interp(uniform_t, t, tip_velocity[:, k]) for k in range(3)])
    freqs, psd = welch_psd(resampled, fs, segment)
    arrays["psd_f"], arrays["psd"] = freqs, psd
    band = (freqs >= low) & (freqs <= high)
    total = float(np.sum(psd))
    index = float(np.sum(psd[band]) / total) if total > 0 else 0.0
    return {
        "tremor_index": index,
        "tremor_band_hz": [low, high],
        "tremor_band_power_m2_s2": float(np.sum(psd[band]) * (freqs[1] - freqs[0])),
        "tip_velocity_power_m2_s2": float(total * (freqs[1] - freqs[0])),
    }


def _button_use(data: SessionData, t0: int) -> dict[str, Any]:
    t = (data.buttons.t_ns - t0) / 1e9
    end = t[-1]
    if data.position is not None and len(data.position):
        end = max(end, (data.position.t_ns[-1] - t0) / 1e9)
    held_until = np.append(t[1:], end)  # a state holds until the next message
    out = {}
    for i, name in enumerate(BUTTON_NAMES):
        pressed = data.buttons.values[:, i]
        out[name] = {
            "presses": _edges(pressed),
            "held_s": float(np.sum((held_until - t)[pressed > 0.5])),
            "press_times_s": [
                float(t[k])
                for k in range(len(t))
                if pressed[k] > 0.5 and (k == 0 or pressed[k - 1] <= 0.5)
            ],
        }
    return out


def _mode_changes(data: SessionData, t0: int) -> list[dict[str, Any]]:
    out = []
    last = None
    for t, config in data.configs:
        key = (config.get("mode"), config.get("control_law"), config.get("trajectory"))
        if key != last:
            out.append(
                {
                    "t_s": (on_sample_clock(data, t) - t0) / 1e9,
                    "mode": key[0],
                    "control_law": key[1],
                    "trajectory": key[2],
                }
            )
            last = key
    return out


# ---------------------------------------------------------------------------------------- plots
def plot_writer(out: Path) -> tuple[Any, Callable[[Any, str], None], list[str]]:
    """The reports' plotting set-up: ``(pyplot, save, written)``.

    ``pyplot`` uses the Agg backend (no display); ``save(fig, name)`` lays the figure out, writes
    ``out/name`` (PNG, 90 dpi), closes it and appends ``name`` to ``written``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written: list[str] = []

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        fig.savefig(out / name, dpi=90)
        plt.close(fig)
        written.append(name)

    return plt, save, written


def make_plots(
    data: SessionData,
    metrics: dict[str, Any],
    arrays: dict[str, np.ndarray],
    out: Path,
    *,
    model: ConsoleModel,
) -> list[str]:
    """Write the PNG plots that the data allows; returns their file names."""
    plt, save, written = plot_writer(out)
    t_events = _event_lines(data, metrics)
    if "tip" in arrays:
        tip = arrays["tip"] * 1e3
        rcm = model.rcm_position() * 1e3
        fig = plt.figure(figsize=(6.4, 5.6))
        ax = fig.add_subplot(projection="3d")
        ax.plot(tip[:, 0], tip[:, 1], tip[:, 2], lw=0.8, label="tip (measured)")
        if "tip_desired" in arrays:
            desired = arrays["tip_desired"] * 1e3
            ax.plot(
                desired[:, 0],
                desired[:, 1],
                desired[:, 2],
                "--",
                lw=0.6,
                color="gray",
                label="tip (setpoint)",
            )
        ax.scatter(*rcm, color="red", marker="*", s=120, label="RCM")
        ax.scatter(*tip[0], color="green", s=25, label="start")
        ax.scatter(*tip[-1], color="black", s=25, label="end")
        ax.set_xlabel("x [mm] (up)")
        ax.set_ylabel("y [mm]")
        ax.set_zlabel("z [mm]")
        ax.set_title(f"Instrument-tip path, {metrics.get('tip_path_length_m', 0) * 1e3:.1f} mm")
        ax.legend(loc="upper left", fontsize=8)
        save(fig, "tip_path.png")

        t = arrays["t"]
        q = arrays["q"]
        scale = (180.0 / math.pi, 180.0 / math.pi, 1e3)
        units = ("deg", "deg", "mm")
        columns = 2 if "q_desired" in arrays else 1
        fig, axes = plt.subplots(
            3, columns, figsize=(10 if columns == 2 else 7, 7), sharex=True, squeeze=False
        )
        for i, name in enumerate(JOINT_NAMES):
            ax = axes[i, 0]
            ax.plot(t, q[:, i] * scale[i], lw=0.8, label="measured")
            if "q_desired" in arrays:
                ax.plot(
                    arrays["t_error"],
                    arrays["q_desired"][:, i] * scale[i],
                    "--",
                    lw=0.8,
                    label="setpoint",
                )
                err_ax = axes[i, 1]
                err_ax.plot(
                    arrays["t_error"],
                    arrays["joint_error"][:, i] * scale[i] * (1e3 if i == 2 else 1.0),
                    lw=0.8,
                    color="C3",
                )
                err_ax.set_ylabel(f"error {name} [{'um' if i == 2 else 'deg'}]")
            ax.axhline(model.workspace_lower[i] * scale[i], color="k", lw=0.5, ls=":")
            ax.axhline(model.workspace_upper[i] * scale[i], color="k", lw=0.5, ls=":")
            ax.set_ylabel(f"{name} [{units[i]}]")
        axes[0, 0].legend(fontsize=8)
        axes[0, 0].set_title("Joints (dotted: workspace limits)")
        if columns == 2:
            axes[0, 1].set_title("Tracking error q - q_d")
        for ax in axes[-1]:
            ax.set_xlabel("t [s]")
        save(fig, "joint_tracking.png")

    if "tip_error_um" in arrays:
        fig, ax = plt.subplots(figsize=(8, 3.5))
        ax.plot(arrays["t_error"], arrays["tip_error_um"], lw=0.8)
        err = metrics["tip_error_um"]
        ax.axhline(err["rms"], color="C1", ls="--", lw=0.8, label=f"RMS {err['rms']:.1f} um")
        ax.set_title(f"Tip error |p(q) - p(q_d)|: max {err['max']:.1f} um")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("tip error [um]")
        _draw_events(ax, t_events)
        ax.legend(fontsize=8)
        save(fig, "tip_error.png")

    if "command" in arrays:
        limits = ConsoleConfig.load().effort_limit
        fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
        for i, (name, unit) in enumerate(zip(JOINT_NAMES, ("N m", "N m", "N"))):
            axes[i].plot(arrays["t_command"], arrays["command"][:, i], lw=0.8, label="servo_jf")
            if data.measured_effort is not None:
                axes[i].plot(
                    (data.measured_effort.t_ns - arrays["t0_ns"][0]) / 1e9,
                    data.measured_effort.values[:, i],
                    lw=0.6,
                    alpha=0.7,
                    label="applied",
                )
            for sign in (-1, 1):
                axes[i].axhline(sign * limits[i], color="r", lw=0.6, ls=":")
            axes[i].set_ylabel(f"{name} [{unit}]")
        axes[0].set_title("Control effort (dotted: rated limits)")
        axes[0].legend(fontsize=8)
        axes[-1].set_xlabel("t [s]")
        save(fig, "control_effort.png")

    if "psd" in arrays:
        low, high = metrics["tremor_band_hz"]
        fig, ax = plt.subplots(figsize=(7, 3.5))
        ax.semilogy(arrays["psd_f"][1:], arrays["psd"][1:] + 1e-30, lw=0.8)
        ax.axvspan(
            low,
            high,
            color="C1",
            alpha=0.2,
            label=f"tremor band, index {metrics['tremor_index']:.3f}",
        )
        ax.set_xlim(0, min(50.0, arrays["psd_f"][-1]))
        ax.set_xlabel("f [Hz]")
        ax.set_ylabel("tip-velocity PSD [m^2/s^2/Hz]")
        ax.set_title("Tip-velocity spectrum")
        ax.legend(fontsize=8)
        save(fig, "tremor_spectrum.png")

    if data.buttons is not None or data.states or data.configs:
        fig, ax = plt.subplots(figsize=(8, 3))
        if data.buttons is not None:
            tb = (data.buttons.t_ns - arrays["t0_ns"][0]) / 1e9
            end = arrays["t"][-1] if "t" in arrays else tb[-1]
            for i, name in enumerate(BUTTON_NAMES):
                ax.step(
                    np.append(tb, end),
                    np.append(data.buttons.values[:, i], data.buttons.values[-1, i]) * 0.8 + 2 * i,
                    where="post",
                    label=name,
                )
            ax.set_yticks([0.4, 2.4], list(BUTTON_NAMES))
        _draw_events(ax, t_events, annotate=True)
        ax.set_xlabel("t [s]")
        ax.set_title("Buttons, operating state and controller mode")
        ax.set_ylim(-0.5, 4.0)
        save(fig, "events.png")
    return written


def _event_lines(data: SessionData, metrics: dict[str, Any]) -> list[tuple[float, str, str]]:
    lines = [(e["t_s"], e["state"], "C2") for e in metrics.get("operating_states", [])]
    lines += [(e["t_s"], f"mode {e['mode']}", "C4") for e in metrics.get("controller_modes", [])]
    return lines


def _draw_events(ax, events, annotate: bool = False) -> None:
    for t, label, color in events:
        ax.axvline(t, color=color, lw=0.7, ls="--")
        if annotate:
            ax.text(t, 3.6, label, rotation=90, fontsize=7, va="top", ha="right", color=color)


# --------------------------------------------------------------------------------------- report
@dataclass
class Report:
    """A written report: its folder, the JSON content and the plot files."""

    out: Path
    content: dict[str, Any]
    plots: list[str]


def write_report(
    bag: str | Path,
    out: str | Path | None = None,
    *,
    settings: ReportSettings = ReportSettings(),
    progress: Callable[[str], None] | None = None,
) -> Report:
    """Check the bag's storage file, read it, compute the metrics, write ``report.json`` and the
    plots into ``out``.

    Raises:
        BagCorruptError: the storage file is damaged (a chunk CRC that does not match, a broken
            record; the message names each damaged part); nothing is written.
        BagError: the bag cannot be read; ReportError: the output folder cannot be written.
    """
    bag, out, check, data = open_report(
        bag, out, lambda path: load_session(path, settings=settings, progress=progress), progress
    )
    model = ConsoleModel.load(settings.params)
    metrics, unavailable, arrays = compute_metrics(data, model=model, settings=settings)
    expected = [f"{data.namespace.rstrip('/')}/{name}" for name in REPORT_TOPICS]
    missing = [t for t in expected if data.topic_counts.get(t, 0) == 0]
    if progress is not None:
        progress("plotting")
    plots = make_plots(data, metrics, arrays, out, model=model)
    session_keys = (
        "trainee",
        "trainer",
        "note",
        "namespace",
        "software_version",
        "start_time",
        "stop_reason",
    )
    task = task_block(bag, model, unavailable)
    content = {
        "bag": str(bag),
        "integrity": integrity_summary(check, data.custom),
        "session": {k: data.custom.get(k) for k in session_keys if k in data.custom},
        **({"task": task} if task is not None else {}),
        "topics": data.topic_counts,
        "missing_topics": missing,
        "metrics": metrics,
        "unavailable": unavailable,
        "skipped_messages": data.skipped,
        "plots": plots,
        "settings": asdict(settings),
    }
    write_text(out / "report.json", json.dumps(content, indent=2, default=json_default) + "\n")
    return Report(out, content, plots)


def open_report(
    bag: str | Path,
    out: str | Path | None,
    load: Callable[[Path], Any],
    progress: Callable[[str], None] | None = None,
) -> tuple[Path, Path, BagCheck, Any]:
    """The first steps of a report: check the bag (:func:`check_storage`), read it with
    ``load(bag)``, then create the output folder (default ``BAG/report``), so that a bad bag
    creates nothing. Returns ``(bag, out, check, data)``.

    Raises:
        BagError, BagCorruptError: from :func:`check_storage` or ``load``; ReportError: the
            folder cannot be created.
    """
    bag = Path(bag)
    out = Path(out) if out is not None else bag / "report"
    check = check_storage(bag, progress)
    data = load(bag)
    make_folder(out)
    if progress is not None:
        progress("computing metrics")
    return bag, out, check, data


def task_block(bag: Path, model: ConsoleModel, unavailable: dict[str, str]) -> dict | None:
    """The report's ``task`` key of a task session bag (custom data ``eye_task``): its scores
    from :func:`arash_control.eye.scoring.report_task`; None for another bag. A task that
    cannot be scored leaves the rest of the report as it is: the reason goes into
    ``unavailable['task']``."""
    from arash_dynamics.config import ConfigError

    from ..eye.scoring import ScoringError, report_task

    try:
        return report_task(bag, model=model)
    except (ScoringError, ConfigError, BagError) as exc:
        unavailable["task"] = str(exc)
        return None


def check_storage(bag: Path, progress: Callable[[str], None] | None = None) -> BagCheck:
    """Check a bag before a report: its metadata, then its storage file.

    Raises:
        BagError: not a bag, or one not closed cleanly (said as such).
        BagCorruptError: the storage file is damaged (each damaged part named).
    """
    bag_info(bag)  # first: not a bag, or an unrecovered one, is said as such
    if progress is not None:
        progress(f"checking {bag.name}")
    check = check_bag(bag)
    if not check.ok:
        # Figures from damaged data would look like a trainee's: refuse, name the damage.
        raise BagCorruptError(check)
    return check


def integrity_summary(check: BagCheck, custom: dict[str, str]) -> dict[str, Any]:
    """The ``integrity`` block of a report: what was checked, and what recovery skipped."""
    return {
        "storage": check.storage,
        "intact": True,
        "checked": (
            "chunk, data and summary CRCs"
            if check.crc_checked
            else "structure only (no CRCs in this bag)"
        )
        if check.storage == "mcap"
        else "sqlite3 quick_check (no checksums of the data)",
        "chunks": check.chunks,
        "messages": check.messages,
        # A bag rebuilt by recover_bag from damaged parts: what was skipped then.
        "recovery_damage": yaml.safe_load(custom.get("recovery_damage", "")) or [],
    }


def write_text(path: Path, text: str) -> None:
    """Write one report file.

    Raises:
        ReportError: it cannot be written (the OS reason).
    """
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise ReportError(f"cannot write {path}: {exc.strerror or exc}") from exc


def make_folder(out: Path) -> None:
    """Create the report folder.

    Raises:
        ReportError: it cannot be created (the OS reason).
    """
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ReportError(f"cannot create the report folder {out}: {exc.strerror or exc}") from exc


def json_default(value: Any) -> Any:
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def summary_text(report: Report) -> str:
    """The few lines printed at the end of ``report.sh``."""
    m = report.content["metrics"]
    lines = [f"report in {report.out}: report.json + {', '.join(report.plots) or 'no plots'}"]
    integrity = report.content.get("integrity", {})
    if integrity:
        lines.append(f"  storage file intact ({integrity['checked']})")
    for damage in integrity.get("recovery_damage", []):
        lines.append(f"  RECOVERED WITH LOSSES: {damage}")
    if "duration_s" in m:
        lines.append(
            f"  duration {m['duration_s']:.1f} s, tip path {m['tip_path_length_m'] * 1e3:.1f} mm, "
            f"tip speed mean {m['tip_speed_m_s']['mean'] * 1e3:.1f} mm/s peak {m['tip_speed_m_s']['peak'] * 1e3:.1f} mm/s"
        )
        lines.append(f"  time near workspace limits {m['time_near_limits_s']:.2f} s")
    if "tip_error_um" in m:
        lines.append(
            f"  tip error max {m['tip_error_um']['max']:.1f} um, RMS {m['tip_error_um']['rms']:.1f} um"
        )
    if "tremor_index" in m:
        lines.append(
            f"  tremor index ({m['tremor_band_hz'][0]:g}-{m['tremor_band_hz'][1]:g} Hz) {m['tremor_index']:.3f}"
        )
    for name, use in m.get("buttons", {}).items():
        lines.append(f"  {name}: {use['presses']} presses, held {use['held_s']:.2f} s")
    if report.content["missing_topics"]:
        lines.append(f"  missing topics: {', '.join(report.content['missing_topics'])}")
    for key, reason in report.content["unavailable"].items():
        lines.append(f"  not computed: {key}: {reason}")
    return "\n".join(lines)


def main(args: Sequence[str] | None = None) -> int:
    """CLI of ``ros_ws/report.sh``: 0 on success, 1 when the bag cannot be read, 3 when its
    storage file is damaged (each damaged part named; no report written)."""
    parser = argparse.ArgumentParser(
        prog="report.sh", description="Session report (plots + report.json) of a bag."
    )
    parser.add_argument("bag", help="bag folder")
    parser.add_argument("--out", help="output folder (default BAG/report)")
    cli = parser.parse_args(args)
    return run_report_cli(
        "report", lambda progress: write_report(cli.bag, cli.out, progress=progress), summary_text
    )


def run_report_cli(
    prog: str, write: Callable[[Callable[[str], None]], Any], summary: Callable[[Any], str]
) -> int:
    """Run a report for a CLI: progress on stderr as ``prog: ...``, the summary on stdout.

    Returns:
        0 written; 1 the bag cannot be read or the report written; 3 the storage file is
        damaged (the error names each damaged part; nothing written).
    """
    try:
        report = write(lambda text: print(f"{prog}: {text}", file=sys.stderr, flush=True))
    except BagCorruptError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 3
    except BagError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1
    print(summary(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
