"""Identify the console's dynamics from session bags: ``ros_ws/identify.sh``. No rclpy.

::

    ros_ws/identify.sh BAG [BAG...] --output FILE.yaml [--validate BAG] [--report DIR]

Reads ``<ns>/measured_js`` of each bag (``sensor_msgs/JointState``: position from the encoders,
effort = the effort in force during that tick, stamp = the tick's time; the combined console
records it from the real-time core, every STATE), keeps by default the longest unbroken run of
samples with the amplifiers on (any effort != 0; ``--window`` picks seconds instead), and hands
them to the estimator (:mod:`.samples`, :mod:`.regressor`, :mod:`.least_squares`, :mod:`.consistency`).
It writes the parameter file that ``ConsoleModel.load(params=FILE)`` and the controller's
``model_params:=FILE`` take, and prints the figures. Exit codes: 0 done; 2 bad input (the
message names the bag and the problem: no ``measured_js``, too short, gaps, no excitation, ...).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from arash_dynamics.config import JOINT_NAMES, ConfigError
from arash_dynamics.model import ConsoleModel

from .least_squares import Fit, IdentificationResult, identify
from .parameter_file import write_parameter_file
from .samples import SessionSamples, fill_short_gaps, prepare_session
from .settings import IdentificationError, IdentificationSettings
from .validation import validate
from ..session.bag_metadata import BagError
from ..session.bag_reader import bag_info, deserialize, joint_state_from_cdr, ordered_messages

JOINT_STATE = "sensor_msgs/msg/JointState"
MEASURED_TOPIC = "measured_js"


@dataclass(frozen=True)
class RecordedSession:
    """``measured_js`` of a bag as arrays: time [s from the first sample], position (N, 3)
    [rad, rad, m], effort (N, 3) [N m, N m, N] (joint order phi, psi, d)."""

    time: np.ndarray
    position: np.ndarray
    effort: np.ndarray
    topic: str
    source: str
    start_ns: int


def measured_topic(path: Path, topic: str | None = None) -> str:
    """The ``measured_js`` topic of a bag (``topic`` if given).

    Raises:
        IdentificationError: not a bag, no such topic, or one of another type; names the topics
            the bag has.
    """
    try:
        info = bag_info(path)
    except BagError as exc:
        raise IdentificationError(str(exc)) from exc
    listing = (
        ", ".join(f"{name} ({t.msgtype})" for name, t in sorted(info.topics.items())) or "none"
    )
    if topic is not None:
        found = info.topics.get(topic)
        if found is None:
            raise IdentificationError(f"{path}: no topic {topic}; the bag has: {listing}")
        candidates = [found]
    else:
        candidates = [
            t for name, t in info.topics.items() if name.rsplit("/", 1)[-1] == MEASURED_TOPIC
        ]
        if not candidates:
            raise IdentificationError(
                f"{path}: no {MEASURED_TOPIC} topic (the console's JointState of positions and efforts); "
                f"the bag has: {listing}"
            )
        if len(candidates) > 1:
            raise IdentificationError(
                f"{path}: several {MEASURED_TOPIC} topics ({', '.join(t.name for t in candidates)}): choose one with --topic"
            )
    chosen = candidates[0]
    if chosen.msgtype != JOINT_STATE:
        raise IdentificationError(
            f"{path}: {chosen.name} is a {chosen.msgtype}, not a {JOINT_STATE}"
        )
    if chosen.count == 0:
        raise IdentificationError(f"{path}: {chosen.name} holds no messages")
    return chosen.name


def read_session(path: str | Path, *, topic: str | None = None) -> RecordedSession:
    """``measured_js`` of one bag, in header-stamp order.

    Raises:
        IdentificationError: from :func:`measured_topic`; a message without the three joints or
            without position and effort; duplicate stamps.
    """
    path = Path(path)
    name = measured_topic(path, topic)
    stamps: list[int] = []
    positions: list[list[float]] = []
    efforts: list[list[float]] = []
    try:
        for k, raw in enumerate(ordered_messages(path, order="header", topics=[name])):
            fields = joint_state_from_cdr(raw.data)  # None: not the usual bytes, decode them
            if fields is None:
                msg = deserialize(raw)
                stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                fields = (stamp, list(msg.name), msg.position, msg.velocity, msg.effort)
            stamp, names, position, _, effort = fields
            try:
                index = [names.index(joint) for joint in JOINT_NAMES]
            except ValueError as exc:
                raise IdentificationError(
                    f"{path}: {name} message {k} names {names}, not the joints {list(JOINT_NAMES)}"
                ) from exc
            if len(position) != len(names) or len(effort) != len(names):
                raise IdentificationError(
                    f"{path}: {name} message {k} has {len(position)} positions and {len(effort)} efforts "
                    f"for {len(names)} joints (identification needs both)"
                )
            stamps.append(stamp)
            positions.append([float(position[i]) for i in index])
            efforts.append([float(effort[i]) for i in index])
    except BagError as exc:
        raise IdentificationError(str(exc)) from exc
    stamp_array = np.array(stamps, dtype=np.int64)
    if np.any(np.diff(stamp_array) == 0):
        k = int(np.flatnonzero(np.diff(stamp_array) == 0)[0])
        raise IdentificationError(f"{path}: {name} has two messages with the stamp of message {k}")
    return RecordedSession(
        time=(stamp_array - stamp_array[0]) * 1e-9,
        position=np.array(positions).reshape(-1, 3),
        effort=np.array(efforts).reshape(-1, 3),
        topic=name,
        source=str(path),
        start_ns=int(stamp_array[0]),
    )


def enabled_window(session: RecordedSession) -> slice:
    """The longest run of samples with the amplifiers on (any effort != 0); the whole session
    if no sample has an effort (then the checks report it)."""
    on = np.any(session.effort != 0.0, axis=1)
    if not on.any():
        return slice(0, len(on))
    edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(np.int8), [0]])))
    starts, ends = edges[::2], edges[1::2]
    longest = int(np.argmax(ends - starts))
    return slice(int(starts[longest]), int(ends[longest]))


def _parse_window(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        start, end = (float(v) if v else None for v in text.split(":"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(
            f"--window must be START:END in seconds, got {text!r}"
        ) from exc
    return (start or 0.0, end if end is not None else float("inf"))


def session_samples(
    path: str | Path,
    settings: IdentificationSettings,
    *,
    topic: str | None = None,
    window: tuple[float, float] | None = None,
    split_at_gaps: bool = False,
    fill_gaps: int = 0,
) -> list[SessionSamples]:
    """Read a bag and prepare its samples (enabled window, or ``window`` seconds from its start).

    With ``split_at_gaps`` a recording with gaps (lost samples; on the emulator also a stall of
    its tick thread, which pauses the world while the stamps jump) is cut at each gap into
    unbroken runs, and every run long enough for the filter and ``min_duration`` is used on its
    own; shorter runs are left out. Without it a gap is an error. ``fill_gaps`` N > 0 first
    fills gaps of at most N lost samples by interpolation (``fill_short_gaps``).

    Raises:
        IdentificationError: see :func:`read_session` and ``prepare_session``; with
            ``split_at_gaps``, no run long enough.
    """
    session = read_session(path, topic=topic)
    if window is None:
        span = enabled_window(session)
    else:
        inside = np.flatnonzero((session.time >= window[0]) & (session.time <= window[1]))
        if inside.size == 0:
            raise IdentificationError(f"{path}: no sample in the window {window[0]}:{window[1]} s")
        span = slice(int(inside[0]), int(inside[-1]) + 1)
    t, q, e = session.time[span], session.position[span], session.effort[span]
    if fill_gaps > 0:
        t, q, e, _ = fill_short_gaps(t, q, e, fill_gaps, settings.max_gap_periods)
    if not split_at_gaps or len(t) < 3:
        try:
            return [prepare_session(t, q, e, settings, source=session.source)]
        except IdentificationError as exc:
            if "gap in the data" in str(exc):
                raise IdentificationError(
                    f"{exc} (fill short gaps by interpolation: --fill-gaps N; or cut it at its gaps: --split-at-gaps)"
                ) from exc
            raise
    steps = np.diff(t)
    period = float(np.median(steps))
    cuts = np.flatnonzero(steps > settings.max_gap_periods * period) + 1
    bounds = np.concatenate([[0], cuts, [len(t)]])
    runs: list[SessionSamples] = []
    for k, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
        try:
            runs.append(
                prepare_session(
                    t[a:b],
                    q[a:b],
                    e[a:b],
                    settings,
                    source=f"{session.source} [{t[a]:.3f}, {t[b - 1]:.3f}] s",
                )
            )
        except IdentificationError as exc:
            if "too short" not in str(exc):
                raise
    if not runs:
        raise IdentificationError(
            f"{path}: {len(cuts)} gaps cut the recording into runs that are all too short "
            f"(the longest {np.max(np.diff(bounds)) * period:.3f} s)"
        )
    return runs


def describe(result: IdentificationResult, validation: Mapping[str, Fit]) -> str:
    """The figures as printed by the CLI."""
    fit = result.fit
    lines = [
        f"identified {result.base.rank} base parameters + 9 joint losses from {fit.samples} samples "
        f"({fit.rows} rows; {result.slow_rows} slow rows dropped, {result.rejected} outliers rejected)",
        f"  condition number {result.condition_number:.4g}; relative residual {fit.relative_residual:.4g}; "
        f"sigma " + ", ".join(f"{n} {s:.3g}" for n, s in zip(JOINT_NAMES, result.sigma)),
        "  fit FP % " + ", ".join(f"{n} {v:.2f}" for n, v in zip(JOINT_NAMES, fit.fit_percent)),
    ]
    for name, vfit in validation.items():
        lines.append(
            f"  validation on {name}: relative residual {vfit.relative_residual:.4g}; FP % "
            + ", ".join(f"{n} {v:.2f}" for n, v in zip(JOINT_NAMES, vfit.fit_percent))
        )
    for i, term in enumerate(("viscous", "coulomb", "elasticity")):
        values = result.losses[3 * i : 3 * i + 3]
        stds = result.losses_std[3 * i : 3 * i + 3]
        lines.append(
            f"  {term:10s} "
            + ", ".join(f"{n} {v:.5g} +- {s:.2g}" for n, v, s in zip(JOINT_NAMES, values, stds))
        )
    if result.fixed_at_zero:
        lines.append(
            f"  fixed at 0 (the LS made them negative): {', '.join(result.fixed_at_zero)}"
        )
    c = result.consistency
    lines.append(
        f"  consistency: {c.method}; physical: {c.physical}"
        + (
            f" (not physical before: {', '.join(c.unconstrained_violations)}; base moved by up to "
            f"{c.base_shift_sigma:.2g} std)"
            if c.unconstrained_violations
            else ""
        )
    )
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ros_ws/identify.sh", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument(
        "bags",
        nargs="+",
        metavar="BAG",
        help="session bags (excitation sessions) to identify from",
    )
    parser.add_argument(
        "--output", required=True, type=Path, metavar="FILE.yaml", help="parameter file to write"
    )
    parser.add_argument(
        "--validate",
        action="append",
        default=[],
        metavar="BAG",
        help="a bag for the cross-validation figures (repeatable), not used in the fit",
    )
    parser.add_argument(
        "--topic", default=None, help="the JointState topic (default: the bag's */measured_js)"
    )
    parser.add_argument(
        "--window",
        default=None,
        metavar="START:END",
        help="seconds from the bag's first sample (default: the longest enabled run)",
    )
    parser.add_argument(
        "--split-at-gaps",
        action="store_true",
        help="cut a recording with gaps (lost samples, emulator stalls) into unbroken runs and use "
        "those long enough (default: a gap is an error)",
    )
    parser.add_argument(
        "--fill-gaps",
        type=int,
        default=0,
        metavar="N",
        help="fill gaps of at most N lost samples by linear interpolation first (e.g. a bag "
        "recorded through DDS; default 0: none)",
    )
    parser.add_argument(
        "--settings",
        default=None,
        metavar="FILE",
        help="identification settings (default config/identification.yaml)",
    )
    parser.add_argument(
        "--report",
        default=None,
        type=Path,
        metavar="DIR",
        help="also write plots and report.json there",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    started = time.perf_counter()
    try:
        window = _parse_window(args.window)
        settings = IdentificationSettings.load(args.settings)
        model = ConsoleModel.load(settings.prior)

        def read(bag: str) -> list[SessionSamples]:
            return session_samples(
                bag,
                settings,
                topic=args.topic,
                window=window,
                split_at_gaps=args.split_at_gaps,
                fill_gaps=args.fill_gaps,
            )

        data = [run for bag in args.bags for run in read(bag)]
        result = identify(data, model=model, settings=settings)
        checks = {run.source: run for bag in args.validate for run in read(bag)}
        validation = {name: validate(result, samples) for name, samples in checks.items()}
        path = write_parameter_file(
            result, args.output, validation=validation, created=datetime.now(timezone.utc)
        )
        ConsoleModel.load(params=str(path))  # the file must load as the controller will load it
    except (IdentificationError, ConfigError, argparse.ArgumentTypeError) as exc:
        print(f"identify: error: {exc}", file=sys.stderr)
        return 2
    print(describe(result, validation))
    if args.report is not None:
        from .report import write_report

        write_report(result, data, checks, args.report)
        print(f"report: {args.report}")
    print(f"wrote {path} ({time.perf_counter() - started:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
