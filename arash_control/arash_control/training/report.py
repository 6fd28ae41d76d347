"""Report of a dual-user training session bag: metrics, plots, report.md and report.json. No rclpy.

``ros_ws/training_report.sh BAG [--out DIR]`` (``python -m arash_control.training.report``;
default ``DIR = BAG/report``).

What it reads (the consoles' namespaces from the bag's ``training`` metadata, else
``/trainer`` and ``/trainee``): each console's ``measured_js`` (tip positions by forward
kinematics of the measured joints, :meth:`arash_dynamics.ConsoleModel.tip_position`) and the
other console topics the single-console report reads (through
:func:`~arash_control.session.session_report.load_consoles`); ``/training/authority``
(``std_msgs/Float64``), ``/training/tip_distance`` (``std_msgs/Float64``, um: the coupling
node's own figure, compared with the one computed here), ``/training/trainer_force`` and
``/training/trainee_force`` (``geometry_msgs/WrenchStamped``, N, base frame: what each hand
felt). Messages without a header are put on the samples' clock through the receive times of
the trainee's ``measured_js``.

Both consoles' ``measured_js`` and ``/training/authority`` are required (an error names the
missing one); without the other topics the report says what it could not compute
(``missing_topics``, ``unavailable``).

Metrics: see :mod:`arash_control.training.metrics` and :data:`DEFINITIONS` (the same text goes
into report.md and report.json); the settings come from ``config/training.yaml``'s ``report``
block (:class:`TrainingReportSettings`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from arash_dynamics import ConsoleModel
from arash_dynamics.config import ConfigError, check_number, config_dir, load_yaml

from ..session.bag_metadata import (
    DEFAULT_TRAINING_NAMESPACES,
    TrainingMetadataError,
    read_training_metadata,
)
from ..session.bag_reader import RawMessage, bag_info
from ..session.session_report import (
    Report,
    ReportError,
    ReportSettings,
    SessionData,
    Series,
    integrity_summary,
    json_default,
    load_consoles,
    on_sample_clock,
    open_report,
    plot_writer,
    run_report_cli,
    task_block,
    write_text,
)
from . import metrics as mx

ROLES = ("trainer", "trainee")
AUTHORITY_TOPIC = "/training/authority"
TIP_DISTANCE_TOPIC = "/training/tip_distance"
FORCE_TOPICS = {"trainer": "/training/trainer_force", "trainee": "/training/trainee_force"}
FLOAT64 = "std_msgs/msg/Float64"
WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
TRAINING_TOPICS = (AUTHORITY_TOPIC, TIP_DISTANCE_TOPIC, *FORCE_TOPICS.values())

#: What each metric is, with its unit (report.md and report.json carry this text).
DEFINITIONS = {
    "tremor_rms_um": (
        "RMS [um] of the magnitude of the tip position band-passed per axis to the tremor band "
        "(zero-phase Butterworth magnitude response of the configured order at each edge, "
        "applied by FFT after odd-reflection extension; the first and last filter_settle "
        "seconds left out)"
    ),
    "tremor_ratio": "trainee's tremor RMS / trainer's tremor RMS",
    "path_length_mm": "sum of the tip displacements between consecutive samples [mm]",
    "time_on_task_s": (
        "from the first to the last moment the tip speed exceeds speed_threshold [s]; the speed "
        "is that of the tip low-passed at speed_cutoff (zero phase), so tremor is not motion"
    ),
    "tip_distance_um": (
        "|p_trainee(t) - p_trainer(t)| [um] at the trainee's samples, the trainer's tip "
        "interpolated linearly onto them: RMS and max over the overlap"
    ),
    "lag_s": (
        "the shift tau [s] minimising the RMS of |p_trainee(t) - p_trainer(t - tau)| over "
        "|tau| <= max_lag (> 0: the trainee follows behind); rms_at_lag_um is that RMS [um]"
    ),
    "shape_deviation_um": (
        "mean distance [um] from each trainee tip point to the nearest point of the trainer's "
        "path (a polyline resampled every shape_spacing of arc length): ignores lag"
    ),
    "authority": (
        "the authority a in force (1: the trainer leads, 0: the trainee leads): initial, final, "
        "min, max, time-weighted mean, time with a < 0.5 (trainee_led_s) and a > 0.5 "
        "(trainer_led_s) [s], each ramp's start and end [s] at the topic's sample resolution; "
        "the schedule's t = 0 (schedule_origin_s) is aligned with the ramps it caused"
    ),
    "force_N": (
        "the force the coupling applied at each console's tip (what that hand felt from the "
        "other) [N]: max, RMS and time-weighted mean of |F|, RMS of each component"
    ),
    "recorded_tip_distance_um": (
        "the coupling node's /training/tip_distance [um] against the distance computed here, "
        "at its samples: RMS and max of the difference (the node uses the latest states, so a "
        "transport delay shows here)"
    ),
}
PLOTS = (
    "tip_paths.png",
    "tip_distance.png",
    "authority.png",
    "forces.png",
    "tremor.png",
    "path_length.png",
    "time_on_task.png",
    "deviation.png",
)


class TrainingReportError(ReportError):
    """A bag cannot give a training report (a required topic missing, bad metadata); says why."""


@dataclass(frozen=True)
class TrainingReportSettings:
    """The report's settings, from ``config/training.yaml``'s ``report`` block. Units: Hz, s,
    m/s, m."""

    tremor_band_hz: tuple[float, float] = (8.0, 12.0)
    filter_order: int = 4
    filter_settle_s: float = 0.5
    speed_cutoff_hz: float = 3.0
    speed_threshold_m_s: float = 0.001
    max_lag_s: float = 1.0
    shape_spacing_m: float = 5e-6
    shape_max_points: int = 20000
    progress_period_s: float = 2.0
    params: str = "cad"  # model parameter set (kinematics only: every set gives the same tip)

    @classmethod
    def load(cls, path: str | Path | None = None) -> "TrainingReportSettings":
        """The ``report`` block of ``config/training.yaml`` (or of ``path``).

        Raises:
            ConfigError: the file or the block is missing, or a value is out of range (names
                the field).
        """
        path = Path(path) if path is not None else config_dir() / "training.yaml"
        block = load_yaml(path).get("report")
        where = f"{path}: report"
        if not isinstance(block, dict):
            raise ConfigError(f"{where}: missing mapping")

        def number(key: str, **kw: bool) -> float:
            if key not in block:
                raise ConfigError(f"{where}: missing field '{key}'")
            return check_number(block[key], f"{where}.{key}", **kw)

        band = block.get("tremor_band")
        if not (isinstance(band, list) and len(band) == 2):
            raise ConfigError(f"{where}.tremor_band must be [low, high] in Hz, got {band!r}")
        low = check_number(band[0], f"{where}.tremor_band[0]", positive=True)
        high = check_number(band[1], f"{where}.tremor_band[1]", positive=True)
        if not low < high:
            raise ConfigError(f"{where}.tremor_band must have low < high, got {band!r}")

        def integer(key: str, lowest: int) -> int:
            value = number(key)
            if value != int(value) or value < lowest:
                raise ConfigError(f"{where}.{key} must be an integer >= {lowest}, got {value!r}")
            return int(value)

        order, max_points = integer("filter_order", 1), integer("shape_max_points", 2)
        return cls(
            tremor_band_hz=(low, high),
            filter_order=order,
            filter_settle_s=number("filter_settle", nonnegative=True),
            speed_cutoff_hz=number("speed_cutoff", positive=True),
            speed_threshold_m_s=number("speed_threshold", positive=True),
            max_lag_s=number("max_lag", positive=True),
            shape_spacing_m=number("shape_spacing", positive=True),
            shape_max_points=max_points,
            progress_period_s=number("progress_period", nonnegative=True),
        )


@dataclass
class TrainingData:
    """What the report reads from a training bag."""

    bag: Path
    custom: dict[str, str]
    training: dict[str, Any] | None
    namespaces: dict[str, str]
    topic_counts: dict[str, int]
    consoles: dict[str, SessionData]  # role -> the console's data
    authority: Series | None = None  # (n, 1) a; on the samples' clock
    tip_distance: Series | None = None  # (n, 1) um, the coupling node's figure
    forces: dict[str, Series] = field(default_factory=dict)  # role -> (n, 3) N
    skipped: dict[str, int] = field(default_factory=dict)


# -------------------------------------------------------------------------------------- reading
def load_training(
    bag: str | Path,
    *,
    settings: TrainingReportSettings | None = None,
    progress: Callable[[str], None] | None = None,
) -> TrainingData:
    """Read a training bag in one pass (progress every ``progress_period_s``).

    Raises:
        BagError: the bag cannot be read; TrainingReportError: a required topic is missing or
            has no messages (or fewer than 2 valid measured_js), or the training metadata is
            malformed.
    """
    settings = settings or TrainingReportSettings.load()
    bag = Path(bag)
    info = bag_info(bag)
    try:
        training = read_training_metadata(info.custom_data)
    except TrainingMetadataError as exc:
        raise TrainingReportError(f"{bag}: {exc}") from exc
    namespaces = dict(training["namespaces"] if training else DEFAULT_TRAINING_NAMESPACES)
    counts = {t: s.count for t, s in info.topics.items()}
    required = [f"{namespaces[r].rstrip('/')}/measured_js" for r in ROLES] + [AUTHORITY_TOPIC]
    for topic in required:
        if counts.get(topic, 0) == 0:
            where = "has no messages on" if topic in counts else "has no topic"
            raise TrainingReportError(
                f"{bag} {where} {topic}: a training session bag records both consoles' "
                f"measured_js and {AUTHORITY_TOPIC} (topics in the bag: {sorted(counts)})"
            )
    rows: dict[str, list[tuple[int, Any]]] = {t: [] for t in TRAINING_TOPICS}
    skipped: dict[str, int] = {}

    def on_other(raw: RawMessage, msg: Any) -> None:
        if raw.topic in FORCE_TOPICS.values() and raw.msgtype == WRENCH_STAMPED:
            stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            force = msg.wrench.force
            rows[raw.topic].append((stamp or -raw.timestamp, [force.x, force.y, force.z]))
        elif raw.topic in (AUTHORITY_TOPIC, TIP_DISTANCE_TOPIC) and raw.msgtype == FLOAT64:
            rows[raw.topic].append((-raw.timestamp, [float(msg.data)]))  # < 0: receive time
        else:
            key = f"{raw.topic}: unexpected type {raw.msgtype}"
            skipped[key] = skipped.get(key, 0) + 1

    consoles = load_consoles(
        bag,
        [namespaces[r] for r in ROLES],
        info=info,
        settings=ReportSettings(progress_period_s=settings.progress_period_s),
        progress=progress,
        other_topics=TRAINING_TOPICS,
        on_other=on_other,
    )
    data = TrainingData(
        bag=bag,
        custom=info.custom_data,
        training=training,
        namespaces=namespaces,
        topic_counts=counts,
        consoles={role: consoles[namespaces[role]] for role in ROLES},
        skipped=skipped,
    )
    for console in data.consoles.values():
        if console.position is None or len(console.position) < 2:
            raise TrainingReportError(
                f"{bag}: {console.namespace}/measured_js has fewer than 2 valid samples "
                f"(skipped: {console.skipped})"
            )
    trainee = data.consoles["trainee"]

    def series(topic: str) -> Series | None:
        if not rows[topic]:
            return None
        # Header stamps as they are; receive times (stored negated) onto the samples' clock.
        stamps = np.array([s for s, _ in rows[topic]], dtype=np.int64)
        received = stamps < 0
        stamps[received] = on_sample_clock(trainee, -stamps[received])
        values = np.array([v for _, v in rows[topic]], dtype=float)
        order = np.argsort(stamps, kind="stable")
        return Series(stamps[order], values[order])

    data.authority = series(AUTHORITY_TOPIC)
    data.tip_distance = series(TIP_DISTANCE_TOPIC)
    for role, topic in FORCE_TOPICS.items():
        forces = series(topic)
        if forces is not None:
            data.forces[role] = forces
    return data


# -------------------------------------------------------------------------------------- metrics
def compute_training_metrics(
    data: TrainingData, *, model: ConsoleModel, settings: TrainingReportSettings
) -> tuple[dict[str, Any], dict[str, str], dict[str, Any]]:
    """The session's metrics.

    Returns:
        ``(metrics, unavailable, arrays)``: the metrics (SI units unless the key says), the
        reason per metric that could not be computed, and the series the plots use.

    Every console has 2 valid measured samples or more (:func:`load_training` checks it).
    """
    metrics: dict[str, Any] = {}
    unavailable: dict[str, str] = {}
    arrays: dict[str, Any] = {}
    t0 = min(int(c.position.t_ns[0]) for c in data.consoles.values())
    arrays["t0_ns"] = t0
    tips: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for role, console in data.consoles.items():
        t = (console.position.t_ns - t0) / 1e9
        tip = np.array([model.tip_position(q) for q in console.position.values])
        tips[role] = (t, tip)
        arrays[f"{role}_t"], arrays[f"{role}_tip"] = t, tip
        if console.setpoint is not None and role == "trainee":
            # In the coupled mode the setpoint is the virtual instrument q_v.
            arrays["virtual_tip"] = np.array(
                [model.tip_position(q) for q in console.setpoint.values]
            )
        metrics[role] = _console_metrics(role, t, tip, settings, unavailable, arrays)
    metrics["duration_s"] = float(
        max(t[-1] for t, _ in tips.values()) - min(t[0] for t, _ in tips.values())
    )
    trainee, trainer = metrics["trainee"], metrics["trainer"]
    if "tremor_rms_um" in trainee and "tremor_rms_um" in trainer:
        metrics["tremor_ratio"] = (
            trainee["tremor_rms_um"] / trainer["tremor_rms_um"]
            if trainer["tremor_rms_um"] > 0
            else None
        )
        if metrics["tremor_ratio"] is None:
            unavailable["tremor_ratio"] = "the trainer's tremor RMS is 0"
    scenario = (data.training or {}).get("scenario") or {}
    if "duration" in scenario:
        metrics["scenario_duration_s"] = float(scenario["duration"])
    coupled = _coupled_spans(data, t0)
    if coupled == []:
        metrics["deviation"] = {}
        for key in ("tip_distance_um", "lag_s", "shape_deviation_um"):
            unavailable[key] = "the two consoles were never ENABLED at the same time"
    else:
        metrics["deviation"] = _deviation(_within(tips, coupled), settings, unavailable, arrays)
    if coupled:
        metrics["deviation"]["coupled_s"] = float(
            sum(min(end, metrics["duration_s"]) - max(start, 0.0) for start, end in coupled)
        )
    if data.tip_distance is not None and "distance_t" in arrays:
        t_rec = (data.tip_distance.t_ns - t0) / 1e9
        computed = np.interp(t_rec, arrays["distance_t"], arrays["distance"] * 1e6)
        inside = (t_rec >= arrays["distance_t"][0]) & (t_rec <= arrays["distance_t"][-1])
        recorded = data.tip_distance.values[:, 0]
        arrays["recorded_distance"] = (t_rec, recorded)
        if np.any(inside):
            diff = recorded[inside] - computed[inside]
            metrics["recorded_tip_distance_um"] = {
                "rms": float(np.sqrt(np.mean(recorded**2))),
                "max": float(np.max(recorded)),
                "difference_rms": float(np.sqrt(np.mean(diff**2))),
                "difference_max": float(np.max(np.abs(diff))),
                "samples": int(np.sum(inside)),
            }
    elif data.tip_distance is None:
        unavailable["recorded_tip_distance_um"] = f"no {TIP_DISTANCE_TOPIC} in the bag"
    if data.authority is not None:
        t_a = (data.authority.t_ns - t0) / 1e9
        a = data.authority.values[:, 0]
        arrays["authority"] = (t_a, a)
        metrics["authority"] = mx.authority_summary(t_a, a)
        origin, source = _schedule_origin(data, metrics["authority"]["ramps"])
        metrics["authority"]["schedule_origin_s"] = origin
        metrics["authority"]["schedule_origin"] = source
    forces: dict[str, Any] = {}
    for role in ROLES:
        series = data.forces.get(role)
        if series is None:
            unavailable[f"force_N.{role}"] = f"no {FORCE_TOPICS[role]} in the bag"
            continue
        t_f = (series.t_ns - t0) / 1e9
        arrays[f"{role}_force"] = (t_f, series.values)
        forces[role] = mx.magnitude_summary(t_f, series.values)
    if forces:
        metrics["force_N"] = forces
    return metrics, unavailable, arrays


def _schedule_origin(data: TrainingData, ramps: list[dict[str, Any]]) -> tuple[float, str]:
    """Where the schedule's t = 0 lies [s from the first sample].

    The coupling node starts the scenario's clock once both consoles are coupled, which the bag
    does not record (and the latched operating_state arrives when the recorder subscribes, not
    when it changed); but each change of the schedule starts a ramp of the authority in force.
    So: the median of (ramp start - scheduled time) over the schedule's changes and the ramps
    seen, in order; 0 (the first sample) when there is no ramp or no schedule."""
    schedule = (data.training or {}).get("authority_schedule") or []
    changes = [t for (t, a), (_, a_prev) in zip(schedule[1:], schedule) if a != a_prev]
    pairs = list(zip(changes, ramps))
    if not pairs:
        return 0.0, "the first sample (no ramp of the authority to align the schedule with)"
    offsets = [ramp["start_s"] - t for t, ramp in pairs]
    return float(np.median(offsets)), f"the start of {len(pairs)} ramp(s) of the authority"


def _console_metrics(
    role: str,
    t: np.ndarray,
    tip: np.ndarray,
    settings: TrainingReportSettings,
    unavailable: dict[str, str],
    arrays: dict[str, Any],
) -> dict[str, Any]:
    out: dict[str, Any] = {"samples": int(len(t))}
    cumulative = mx.path_length(tip)
    arrays[f"{role}_path"] = cumulative
    out["path_length_mm"] = float(cumulative[-1] * 1e3)
    try:
        tremor = mx.tremor(
            t,
            tip,
            band=settings.tremor_band_hz,
            order=settings.filter_order,
            settle=settings.filter_settle_s,
        )
        out["tremor_rms_um"] = tremor.rms * 1e6
        arrays[f"{role}_tremor"] = tremor
    except mx.MetricsError as exc:
        unavailable[f"{role}.tremor_rms_um"] = str(exc)
    try:
        grid, speed = mx.tip_speed(
            t, tip, cutoff=settings.speed_cutoff_hz, order=settings.filter_order
        )
        arrays[f"{role}_speed"] = (grid, speed)
        span = mx.time_on_task(grid, speed, settings.speed_threshold_m_s)
        if span is None:
            unavailable[f"{role}.time_on_task_s"] = (
                f"the tip never moved faster than {settings.speed_threshold_m_s} m/s"
            )
        else:
            out["time_on_task_s"] = span[1] - span[0]
            out["task_start_s"], out["task_end_s"] = span
        out["peak_speed_m_s"] = float(np.max(speed))
    except mx.MetricsError as exc:
        unavailable[f"{role}.time_on_task_s"] = str(exc)
    return out


def _enabled_spans(console: SessionData, t0: int) -> list[tuple[float, float]] | None:
    """The console's ENABLED intervals [s from ``t0``, on the samples' clock] from the
    operating_state it recorded (receive times mapped onto the samples' clock); an interval
    still open at the end runs to infinity. None when the bag holds no operating_state."""
    if not console.states:
        return None
    spans: list[tuple[float, float]] = []
    start: float | None = None
    for received, state in sorted(console.states):
        t_s = (on_sample_clock(console, received) - t0) / 1e9
        if state == "ENABLED" and start is None:
            start = t_s
        elif state != "ENABLED" and start is not None:
            spans.append((start, t_s))
            start = None
    if start is not None:
        spans.append((start, math.inf))
    return spans


def _coupled_spans(data: TrainingData, t0: int) -> list[tuple[float, float]] | None:
    """Where both consoles were ENABLED [s from ``t0``]: the only time the coupling holds them
    together (after the launcher disables them, the hands go on and gravity takes the
    instruments apart). None when a console recorded no operating_state (older bags: the
    whole recording counts)."""
    per_role = [_enabled_spans(data.consoles[role], t0) for role in ROLES]
    if any(spans is None for spans in per_role):
        return None
    first, second = per_role
    return [
        (max(a0, b0), min(a1, b1))
        for a0, a1 in first
        for b0, b1 in second
        if max(a0, b0) < min(a1, b1)
    ]


def _within(
    tips: dict[str, tuple[np.ndarray, np.ndarray]], spans: list[tuple[float, float]] | None
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The tip samples inside ``spans`` (all of them for None)."""
    if spans is None:
        return tips
    out = {}
    for role, (t, tip) in tips.items():
        inside = np.zeros(len(t), dtype=bool)
        for start, end in spans:
            inside |= (t >= start) & (t <= end)
        out[role] = (t[inside], tip[inside])
    return out


def _deviation(
    tips: dict[str, tuple[np.ndarray, np.ndarray]],
    settings: TrainingReportSettings,
    unavailable: dict[str, str],
    arrays: dict[str, Any],
) -> dict[str, Any]:
    (t_e, tip_e), (t_r, tip_r) = tips["trainee"], tips["trainer"]
    out: dict[str, Any] = {}
    if min(len(t_e), len(t_r)) < 2:
        for key in ("tip_distance_um", "lag_s", "shape_deviation_um"):
            unavailable[key] = "fewer than 2 samples of a console while both were ENABLED"
        return out
    try:
        t_d, distance = mx.tip_distance(t_e, tip_e, t_r, tip_r)
    except mx.MetricsError as exc:
        for key in ("tip_distance_um", "lag_s", "shape_deviation_um"):
            unavailable[key] = str(exc)
        return out
    arrays["distance_t"], arrays["distance"] = t_d, distance
    out["tip_distance_um"] = {
        "rms": float(np.sqrt(np.mean(distance**2)) * 1e6),
        "max": float(np.max(distance) * 1e6),
        "samples": int(len(distance)),
    }
    try:
        shift, rms = mx.lag(t_e, tip_e, t_r, tip_r, max_lag=settings.max_lag_s)
        out["lag_s"] = shift
        out["rms_at_lag_um"] = rms * 1e6
    except mx.MetricsError as exc:
        unavailable["lag_s"] = str(exc)
    index, nearest = mx.shape_deviation(
        tip_e, tip_r, spacing=settings.shape_spacing_m, max_points=settings.shape_max_points
    )
    arrays["shape_t"], arrays["shape"] = t_e[index], nearest
    out["shape_deviation_um"] = float(np.mean(nearest) * 1e6)
    out["shape_deviation_max_um"] = float(np.max(nearest) * 1e6)
    out["shape_points"] = int(len(index))
    return out


# ---------------------------------------------------------------------------------------- plots
def make_training_plots(
    data: TrainingData, metrics: dict[str, Any], arrays: dict[str, Any], out: Path, *, model
) -> list[str]:
    """Write the PNG plots the data allows (a subset of :data:`PLOTS`); returns their names."""
    plt, save, written = plot_writer(out)
    colors = {"trainer": "C0", "trainee": "C3"}
    names = _names(data)
    mm = 1e3

    # Both tip paths, three projections.
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.4))
    rcm = model.rcm_position() * mm
    for ax, (i, j) in zip(axes, ((0, 1), (0, 2), (1, 2))):
        for role in ROLES:
            tip = arrays[f"{role}_tip"] * mm
            ax.plot(tip[:, i], tip[:, j], lw=0.8, color=colors[role], label=names[role])
        if "virtual_tip" in arrays:
            v = arrays["virtual_tip"] * mm
            ax.plot(v[:, i], v[:, j], "--", lw=0.5, color="gray", label="virtual instrument")
        ax.scatter(rcm[i], rcm[j], color="k", marker="*", s=60, label="RCM")
        ax.set_xlabel(f"{'xyz'[i]} [mm]")
        ax.set_ylabel(f"{'xyz'[j]} [mm]")
        ax.set_aspect("equal", adjustable="datalim")
    axes[0].legend(fontsize=7)
    fig.suptitle("Tip paths (base frame; x up)")
    save(fig, "tip_paths.png")

    deviation = metrics.get("deviation", {})
    if "distance" in arrays:
        fig, ax = plt.subplots(figsize=(9, 3.6))
        ax.plot(arrays["distance_t"], arrays["distance"] * 1e6, lw=0.8, label="computed")
        if "recorded_distance" in arrays:
            t_rec, recorded = arrays["recorded_distance"]
            ax.plot(t_rec, recorded, lw=0.6, alpha=0.7, label=TIP_DISTANCE_TOPIC)
        d = deviation["tip_distance_um"]
        ax.axhline(d["rms"], color="C1", ls="--", lw=0.8, label=f"RMS {d['rms']:.1f} um")
        ax.set_title(f"Trainer-trainee tip distance: max {d['max']:.1f} um")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("tip distance [um]")
        ax.legend(fontsize=8)
        save(fig, "tip_distance.png")

    if "authority" in arrays:
        t_a, a = arrays["authority"]
        fig, ax = plt.subplots(figsize=(9, 3))
        ax.plot(t_a, a, lw=1.0, label="a in force (ramped)")
        schedule = (data.training or {}).get("authority_schedule")
        if schedule:
            origin = metrics["authority"]["schedule_origin_s"]
            ts = [origin + s[0] for s in schedule] + [max(t_a[-1], origin + schedule[-1][0])]
            ax.step(
                ts,
                [s[1] for s in schedule] + [schedule[-1][1]],
                where="post",
                ls="--",
                lw=0.8,
                color="gray",
                label="schedule",
            )
        ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("authority a")
        ax.set_title("Authority (1: the trainer leads, 0: the trainee leads)")
        ax.legend(fontsize=8)
        save(fig, "authority.png")

    if data.forces:
        fig, axes = plt.subplots(len(ROLES), 1, figsize=(9, 5.5), sharex=True, squeeze=False)
        for ax, role in zip(axes[:, 0], ROLES):
            if f"{role}_force" not in arrays:
                ax.set_title(f"{names[role]}: no {FORCE_TOPICS[role]}")
                continue
            t_f, force = arrays[f"{role}_force"]
            ax.plot(t_f, np.linalg.norm(force, axis=1), color="k", lw=1.0, label="|F|")
            for k, axis in enumerate("xyz"):
                ax.plot(t_f, force[:, k], lw=0.6, label=f"F{axis}")
            ax.set_ylabel("force [N]")
            peak = metrics["force_N"][role]["max"]
            ax.set_title(f"Force felt by {names[role]}: max |F| {peak:.3f} N")
            ax.legend(fontsize=7, ncol=4)
        axes[-1, 0].set_xlabel("t [s]")
        save(fig, "forces.png")

    if any(f"{role}_tremor" in arrays for role in ROLES):
        fig, ax = plt.subplots(figsize=(9, 3.6))
        for role in ROLES:
            tremor = arrays.get(f"{role}_tremor")
            if tremor is None:
                continue
            ax.plot(
                tremor.t,
                np.linalg.norm(tremor.band_signal, axis=1) * 1e6,
                lw=0.6,
                color=colors[role],
                label=f"{names[role]}: RMS {tremor.rms * 1e6:.3f} um",
            )
        low, high = arrays["settings"].tremor_band_hz
        ax.set_title(f"Tip position band-passed to {low:g}-{high:g} Hz (|p_bp|)")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("|p_bp| [um]")
        ax.legend(fontsize=8)
        save(fig, "tremor.png")

    fig, ax = plt.subplots(figsize=(9, 3.4))
    for role in ROLES:
        ax.plot(
            arrays[f"{role}_t"],
            arrays[f"{role}_path"] * mm,
            color=colors[role],
            label=f"{names[role]}: {metrics[role]['path_length_mm']:.1f} mm",
        )
    ax.set_title("Path length (cumulative)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("path length [mm]")
    ax.legend(fontsize=8)
    save(fig, "path_length.png")

    if any(f"{role}_speed" in arrays for role in ROLES):
        fig, ax = plt.subplots(figsize=(9, 3.4))
        threshold = arrays["settings"].speed_threshold_m_s * mm
        for role in ROLES:
            if f"{role}_speed" not in arrays:
                continue
            grid, speed = arrays[f"{role}_speed"]
            m = metrics[role]
            label = names[role]
            if "time_on_task_s" in m:
                label += f": on task {m['time_on_task_s']:.2f} s"
                ax.axvspan(m["task_start_s"], m["task_end_s"], color=colors[role], alpha=0.08)
            ax.plot(grid, speed * mm, color=colors[role], lw=0.8, label=label)
        ax.axhline(threshold, color="k", ls=":", lw=0.8, label=f"threshold {threshold:g} mm/s")
        ax.set_title("Tip speed (low-passed) and time on task (shaded)")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("speed [mm/s]")
        ax.legend(fontsize=8)
        save(fig, "time_on_task.png")

    if "shape" in arrays:
        fig, ax = plt.subplots(figsize=(9, 3.6))
        ax.plot(
            arrays["distance_t"],
            arrays["distance"] * 1e6,
            lw=0.6,
            alpha=0.6,
            label="time-aligned distance",
        )
        ax.plot(
            arrays["shape_t"],
            arrays["shape"] * 1e6,
            lw=0.8,
            color="C2",
            label=f"to the trainer's path: mean {deviation['shape_deviation_um']:.1f} um",
        )
        title = "Deviation from the trainer's path"
        if "lag_s" in deviation:
            title += f" (lag {deviation['lag_s'] * 1e3:.0f} ms)"
        ax.set_title(title)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("distance [um]")
        ax.legend(fontsize=8)
        save(fig, "deviation.png")
    return written


def _names(data: TrainingData) -> dict[str, str]:
    return {
        role: f"{data.custom[role]} ({role})" if data.custom.get(role) else role for role in ROLES
    }


# --------------------------------------------------------------------------------------- report
def write_training_report(
    bag: str | Path,
    out: str | Path | None = None,
    *,
    settings: TrainingReportSettings | None = None,
    progress: Callable[[str], None] | None = None,
) -> Report:
    """Check the bag, read it, compute the metrics, write ``report.json``, ``report.md`` and the
    plots into ``out`` (default ``BAG/report``).

    Raises:
        BagCorruptError: the storage file is damaged; nothing is written.
        BagError: the bag cannot be read; TrainingReportError: a required topic is missing, the
            metadata is malformed, or the output cannot be written.
        ConfigError: config/training.yaml's report block is malformed.
    """
    settings = settings or TrainingReportSettings.load()
    bag, out, check, data = open_report(
        bag, out, lambda path: load_training(path, settings=settings, progress=progress), progress
    )
    model = ConsoleModel.load(settings.params)
    metrics, unavailable, arrays = compute_training_metrics(data, model=model, settings=settings)
    arrays["settings"] = settings
    if progress is not None:
        progress("plotting")
    plots = make_training_plots(data, metrics, arrays, out, model=model)
    expected = [
        f"{data.namespaces[r].rstrip('/')}/{name}"
        for r in ROLES
        for name in ("measured_js", "setpoint_js", "servo_jf")
    ] + list(TRAINING_TOPICS)
    skipped = dict(data.skipped)
    for role, console in data.consoles.items():
        skipped.update(console.skipped)
    task = task_block(bag, model, unavailable)
    content = {
        "bag": str(bag),
        "integrity": integrity_summary(check, data.custom),
        "session": {
            k: data.custom[k]
            for k in (
                "trainee",
                "trainer",
                "note",
                "software_version",
                "start_time",
                "stop_reason",
            )
            if k in data.custom
        },
        "training": data.training,
        **({"task": task} if task is not None else {}),
        "topics": data.topic_counts,
        "missing_topics": [t for t in expected if data.topic_counts.get(t, 0) == 0],
        "metrics": metrics,
        "unavailable": unavailable,
        "definitions": DEFINITIONS,
        "skipped_messages": skipped,
        "plots": plots,
        "settings": asdict(settings),
    }
    text = json.dumps(content, indent=2, default=json_default) + "\n"
    write_text(out / "report.json", text)
    write_text(out / "report.md", report_markdown(content))
    return Report(out, content, plots)


def _fmt(value: Any, digits: int = 2) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}" if math.isfinite(value) else str(value)
    return str(value)


def report_markdown(content: dict[str, Any]) -> str:
    """report.md: the session, the trainee's metrics beside the trainer's, each with its
    definition and its plot."""
    m = content["metrics"]
    session = content["session"]
    training = content.get("training") or {}
    lines = [
        f"# Training session report: {session.get('trainee', 'trainee')}",
        "",
        f"Bag `{content['bag']}`; trainer **{session.get('trainer') or '-'}**, trainee "
        f"**{session.get('trainee') or '-'}**; {_fmt(m['duration_s'])} s; started "
        f"{session.get('start_time', '-')}; software {session.get('software_version', '-')}.",
        "",
    ]
    if training:
        scenario = training.get("scenario") or {}
        lines += [
            f"Scenario **{scenario.get('name', '-')}** (duration "
            f"{_fmt(scenario.get('duration'))} s), arrangement `{training.get('arrangement')}`, "
            f"authority schedule (t [s], a) {training.get('authority_schedule')}.",
            "",
        ]
    lines += [
        "## The trainee's metrics",
        "",
        "| metric | trainee | trainer | plot |",
        "|---|---|---|---|",
    ]
    te, tr = m["trainee"], m["trainer"]
    rows = [
        ("tremor RMS [um]", "tremor_rms_um", "tremor.png"),
        ("path length [mm]", "path_length_mm", "path_length.png"),
        ("time on task [s]", "time_on_task_s", "time_on_task.png"),
    ]
    for label, key, plot in rows:
        lines.append(f"| {label} | {_fmt(te.get(key))} | {_fmt(tr.get(key))} | [{plot}]({plot}) |")
    lines.append(f"| tremor ratio (trainee / trainer) | {_fmt(m.get('tremor_ratio'))} | | |")
    dev = m.get("deviation", {})
    if "tip_distance_um" in dev:
        d = dev["tip_distance_um"]
        lines.append(
            f"| tip distance RMS / max [um] | {_fmt(d['rms'], 1)} / {_fmt(d['max'], 1)} | | "
            "[tip_distance.png](tip_distance.png) |"
        )
    if "lag_s" in dev:
        lines.append(
            f"| lag behind the trainer [ms] (RMS distance there [um]) | "
            f"{_fmt(dev['lag_s'] * 1e3, 1)} ({_fmt(dev['rms_at_lag_um'], 1)}) | | "
            "[deviation.png](deviation.png) |"
        )
    if "shape_deviation_um" in dev:
        lines.append(
            f"| shape deviation [um] | {_fmt(dev['shape_deviation_um'], 1)} | | "
            "[deviation.png](deviation.png) |"
        )
    if "authority" in m:
        a = m["authority"]
        lines += [
            "",
            "## Authority",
            "",
            f"Initial {_fmt(a['initial'])}, final {_fmt(a['final'])}, time-weighted mean "
            f"{_fmt(a['mean'], 3)}; the trainee led (a < 0.5) {_fmt(a['trainee_led_s'])} s, the "
            f"trainer (a > 0.5) {_fmt(a['trainer_led_s'])} s. The schedule's t = 0 at "
            f"{_fmt(a['schedule_origin_s'])} s ({a['schedule_origin']}). Ramps: "
            + (
                "; ".join(
                    f"{_fmt(r['from'])} -> {_fmt(r['to'])} from {_fmt(r['start_s'])} s to "
                    f"{_fmt(r['end_s'])} s"
                    for r in a["ramps"]
                )
                or "none"
            )
            + ".",
            "",
            "![authority](authority.png)",
        ]
    if "force_N" in m:
        lines += [
            "",
            "## Forces each hand felt",
            "",
            "| console | max |F| [N] | RMS |F| [N] | mean |F| [N] |",
            "|---|---|---|---|",
        ]
        for role, f in m["force_N"].items():
            lines.append(
                f"| {role} | {_fmt(f['max'], 3)} | {_fmt(f['rms'], 3)} | {_fmt(f['mean'], 3)} |"
            )
        lines += ["", "![forces](forces.png)"]
    lines += ["", "## Plots", ""]
    lines += [
        f"![{p[:-4]}]({p})" for p in content["plots"] if p not in ("authority.png", "forces.png")
    ]
    lines += ["", "## Definitions", ""]
    lines += [f"- `{k}`: {v}." for k, v in content["definitions"].items()]
    if content["missing_topics"] or content["unavailable"]:
        lines += ["", "## Not in this bag", ""]
        lines += [f"- missing topic `{t}`" for t in content["missing_topics"]]
        lines += [f"- not computed: `{k}`: {v}" for k, v in content["unavailable"].items()]
    return "\n".join(lines) + "\n"


def summary_text(report: Report) -> str:
    """The few lines printed at the end of ``training_report.sh``."""
    c = report.content
    m = c["metrics"]
    lines = [f"report in {report.out}: report.md, report.json + {', '.join(report.plots)}"]
    for role in ("trainee", "trainer"):
        r = m[role]
        lines.append(
            f"  {role}: tremor RMS {_fmt(r.get('tremor_rms_um'), 3)} um, path "
            f"{_fmt(r.get('path_length_mm'), 1)} mm, time on task {_fmt(r.get('time_on_task_s'))} s"
        )
    dev = m.get("deviation", {})
    if "tip_distance_um" in dev:
        lines.append(
            f"  tip distance RMS {dev['tip_distance_um']['rms']:.1f} um, max "
            f"{dev['tip_distance_um']['max']:.1f} um; lag {_fmt(dev.get('lag_s', math.nan) * 1e3, 1)} ms; "
            f"shape deviation {_fmt(dev.get('shape_deviation_um'), 1)} um"
        )
    if "authority" in m:
        lines.append(
            f"  authority mean {m['authority']['mean']:.3f}, {len(m['authority']['ramps'])} ramp(s)"
        )
    if c["missing_topics"]:
        lines.append(f"  missing topics: {', '.join(c['missing_topics'])}")
    for key, reason in c["unavailable"].items():
        lines.append(f"  not computed: {key}: {reason}")
    return "\n".join(lines)


def main(args: Sequence[str] | None = None) -> int:
    """CLI of ``ros_ws/training_report.sh``: 0 written, 1 the bag cannot be read or is not a
    training bag (the error names the missing topic), 2 the configuration is malformed,
    3 the storage file is damaged."""
    parser = argparse.ArgumentParser(
        prog="training_report.sh",
        description="Report (report.md, report.json, plots) of a dual-user training session bag.",
    )
    parser.add_argument("bag", help="bag folder")
    parser.add_argument("--out", help="output folder (default BAG/report)")
    cli = parser.parse_args(args)
    try:
        settings = TrainingReportSettings.load()
    except ConfigError as exc:
        print(f"training_report: error: {exc}", file=sys.stderr)
        return 2
    return run_report_cli(
        "training_report",
        lambda progress: write_training_report(
            cli.bag, cli.out, settings=settings, progress=progress
        ),
        summary_text,
    )


if __name__ == "__main__":
    sys.exit(main())
