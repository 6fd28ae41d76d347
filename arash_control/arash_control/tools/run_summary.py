"""Summary of a console run: tip error, deadlines, latency; plots like the paper's Figs. 8-10.

``python -m arash_control.tools.run_summary RUN_DIR`` reads what the launcher left in the run folder:

* ``sample_log.csv`` (the in-process controller's per-sample log, :mod:`arash_control.run_log`),
* ``truth.csv`` (the emulator's ground truth, one row per STATE, same ``seq``),
* ``stats.json`` (the driver's counters and latency figures at exit, optional),
* ``emulator_events.jsonl`` (optional: stalls),

and writes ``summary.json``, ``tracking.png`` (Fig. 8), ``tip_error.png`` (Fig. 9),
``control_effort.png`` (Fig. 10), and prints a table. No rclpy.

Tip error: ``|p(q_true) - p(q_desired)|`` in um (console.md), over the samples whose controller
segment is the trajectory itself (after the start-up move). "Fresh" ticks: the command in force
during tick ``k`` was computed from sample ``k - 1`` (``seq - cmd_state_seq == 1`` in the truth
log); every other commanded tick is a missed deadline.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from arash_dynamics import ConsoleModel
from arash_driver.run_log import CONTROLLER_COLUMNS

JOINT_LABELS = ("phi [deg]", "psi [deg]", "d [mm]")
JOINT_SCALE = np.array([180.0 / math.pi, 180.0 / math.pi, 1000.0])  # SI -> plotted units
NOT_TRAJECTORY = ("", "move", "hold", "gravity", "fade to zero", "disabled", "stop")


class SummaryError(RuntimeError):
    """The run folder lacks what a summary needs (the message says what)."""


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="", encoding="utf-8") as handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None:
            raise SummaryError(f"{path} is empty")
        rows = [row for row in reader if len(row) == len(header)]
    columns: dict[str, np.ndarray] = {}
    for index, name in enumerate(header):
        values = [row[index] for row in rows]
        for kind in (np.int64, float):  # integers exact (stamps in ns exceed float's 53 bits)
            try:
                columns[name] = np.array(values, dtype=kind)
                break
            except ValueError:
                continue
        else:
            columns[name] = np.array(values, dtype=object)
    return columns


def _joints(columns: dict[str, np.ndarray], prefix: str) -> np.ndarray:
    return np.column_stack([columns[f"{prefix}_{j}"] for j in ("phi", "psi", "d")])


#: The controller log's value columns (all but the stamp it is joined by and the segment).
CONTROLLER_VALUE_COLUMNS = tuple(c for c in CONTROLLER_COLUMNS if c not in ("stamp_ns", "segment"))


def _join_controller_log(log: dict[str, np.ndarray], controller: dict[str, np.ndarray]) -> None:
    """The separate arrangement: the driver's sample log has no controller columns; take them
    from the controller node's log, by the sample stamp both carry (in place)."""
    if controller["stamp_ns"].size == 0:
        return
    by_stamp = {int(stamp): i for i, stamp in enumerate(controller["stamp_ns"])}
    index = np.array([by_stamp.get(int(stamp), -1) for stamp in log["stamp_ns"]])
    found = index >= 0
    for name in CONTROLLER_VALUE_COLUMNS:
        column = np.full(index.size, np.nan)
        column[found] = controller[name].astype(float)[index[found]]
        log[name] = column
    segment = np.array([""] * index.size, dtype=object)
    segment[found] = controller["segment"][index[found]]
    log["segment"] = segment


def summarise(
    run_dir: Path, *, model: ConsoleModel | None = None, plots: bool = True
) -> dict[str, Any]:
    """Compute the summary of one run folder (and write its plots if ``plots``).

    Raises:
        SummaryError: ``sample_log.csv`` or ``truth.csv`` is missing or holds no tracked sample.
    """
    sample_path, truth_path = run_dir / "sample_log.csv", run_dir / "truth.csv"
    for path in (sample_path, truth_path):
        if not path.is_file():
            raise SummaryError(
                f"{path} is missing (was the run made by ros_ws/console.sh on the emulator?)"
            )
    log = _read_csv(sample_path)
    controller_path = run_dir / "controller_log.csv"
    if controller_path.is_file():
        _join_controller_log(log, _read_csv(controller_path))
    truth = _read_csv(truth_path)
    model = model or ConsoleModel.load(
        "cad"
    )  # geometry only: the tip position does not depend on masses

    truth_index = {int(seq): i for i, seq in enumerate(truth["seq"])}
    seqs = log["seq"].astype(np.int64)
    segment = log["segment"]
    tracked = np.array([str(s) not in NOT_TRAJECTORY for s in segment], dtype=bool)
    tracked &= np.isfinite(log["qdes_phi"].astype(float))
    in_truth = np.array([int(s) in truth_index for s in seqs], dtype=bool)
    rows = np.flatnonzero(tracked & in_truth)
    if rows.size == 0:
        raise SummaryError(
            f"{sample_path}: no sample on the trajectory (after the start-up move) with ground truth"
        )

    truth_rows = np.array([truth_index[int(s)] for s in seqs[rows]])
    q_true = _joints(truth, "q")[truth_rows]
    q_des = _joints(log, "qdes")[rows]
    q_meas = _joints(log, "q")[rows]
    t = (log["tick_us"][rows] - log["tick_us"][rows[0]]) * 1e-6
    tip_error = (
        np.array(
            [
                np.linalg.norm(model.tip_position(a) - model.tip_position(b))
                for a, b in zip(q_true, q_des)
            ]
        )
        * 1e6
    )
    joint_error = q_true - q_des

    # Command freshness over every commanded tick of the tracked window (truth log: what the board applied).
    first, last = truth_rows[0], truth_rows[-1]
    cmd_state_seq = truth["cmd_state_seq"][first : last + 1].astype(np.int64)
    tick_seq = truth["seq"][first : last + 1].astype(np.int64)
    freshness = tick_seq - cmd_state_seq
    commanded = cmd_state_seq > 0
    fresh = int(np.count_nonzero(freshness[commanded] == 1))
    histogram: dict[str, int] = {}
    for value, count in zip(*np.unique(freshness[commanded], return_counts=True)):
        histogram[str(int(value))] = int(count)

    summary: dict[str, Any] = {
        "run_dir": str(run_dir),
        "trajectory": sorted({str(s) for s in segment[rows]}),
        "tracked_duration_s": float(t[-1]),
        "tracked_samples": int(rows.size),
        "tip_error_um": {
            "max": float(tip_error.max()),
            "rms": float(np.sqrt(np.mean(tip_error**2))),
        },
        "joint_error_max": {
            "phi_rad": float(np.abs(joint_error[:, 0]).max()),
            "psi_rad": float(np.abs(joint_error[:, 1]).max()),
            "d_m": float(np.abs(joint_error[:, 2]).max()),
        },
        "joint_error_max_display": {
            "phi_deg": float(np.degrees(np.abs(joint_error[:, 0]).max())),
            "psi_deg": float(np.degrees(np.abs(joint_error[:, 1]).max())),
            "d_um": float(np.abs(joint_error[:, 2]).max() * 1e6),
        },
        "ticks_in_window": int(tick_seq.size),
        "commanded_ticks": int(np.count_nonzero(commanded)),
        "fresh_fraction": fresh / max(1, int(np.count_nonzero(commanded))),
        "missed_deadlines": int(np.count_nonzero(commanded)) - fresh,
        "uncommanded_ticks": int(np.count_nonzero(~commanded)),
        "freshness_histogram": histogram,
        "samples_lost_by_driver": int(tick_seq.size - rows.size),
    }
    stats_path = run_dir / "stats.json"
    if stats_path.is_file():
        stats = json.loads(stats_path.read_text())
        summary["command_latency_us"] = stats.get("command_latency_us")
        summary["driver"] = stats.get("driver")
        summary["controller_step_us"] = stats.get("controller_step_us")
    events_path = run_dir / "emulator_events.jsonl"
    if events_path.is_file():
        stalls = 0
        for line in events_path.read_text().splitlines():
            try:
                event = json.loads(line)
            except json.JSONDecodeError:
                continue
            if event.get("event") == "exit":
                stalls = int(event.get("stalls", stalls))
                # The native emulator's figures (absent in logs of older runs).
                for key in (
                    "stalled_fraction",
                    "fresh_fraction",
                    "state_age",
                    "watchdog_trips",
                    "mode",
                ):
                    if key in event:
                        summary[f"emulator_{key}"] = event[key]
        summary["emulator_stalls"] = stalls
    if plots:
        effort = _joints(log, "effort")[rows]
        _plot(run_dir, t, q_true, q_des, q_meas, tip_error, effort)
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def _plot(run_dir: Path, t, q_true, q_des, q_meas, tip_error, effort) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for j, ax in enumerate(axes):
        ax.plot(t, q_des[:, j] * JOINT_SCALE[j], "k--", lw=1.2, label="desired")
        ax.plot(t, q_true[:, j] * JOINT_SCALE[j], "C0", lw=1.0, label="actual (emulator truth)")
        ax.set_ylabel(JOINT_LABELS[j])
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[0].set_title("Motion tracking (cf. paper Fig. 8)")
    axes[-1].set_xlabel("t [s] (from the end of the start-up move)")
    fig.tight_layout()
    fig.savefig(run_dir / "tracking.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(t, tip_error, "C3", lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("tip error [um]")
    ax.set_title(
        f"Instrument-tip error (cf. paper Fig. 9): max {tip_error.max():.1f} um, "
        f"RMS {np.sqrt(np.mean(tip_error**2)):.1f} um"
    )
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(run_dir / "tip_error.png", dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for j, (ax, label) in enumerate(zip(axes, ("tau_phi [N m]", "tau_psi [N m]", "f_d [N]"))):
        ax.plot(t, effort[:, j], "C2", lw=0.8)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_title("Control effort (cf. paper Fig. 10)")
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(run_dir / "control_effort.png", dpi=110)
    plt.close(fig)


def format_table(summary: dict[str, Any]) -> str:
    """A human-readable table of the summary."""

    def row(name: str, value: str) -> str:
        return f"  {name:<44} {value}"

    lat = summary.get("command_latency_us") or {}
    jd = summary["joint_error_max_display"]
    lines = [
        "run summary " + summary["run_dir"],
        row(
            "trajectory (after the start-up move)",
            f"{', '.join(summary['trajectory'])}, {summary['tracked_duration_s']:.1f} s",
        ),
        row("max tip error", f"{summary['tip_error_um']['max']:.1f} um"),
        row("RMS tip error", f"{summary['tip_error_um']['rms']:.1f} um"),
        row(
            "max joint errors phi, psi, d",
            f"{jd['phi_deg']:.4f} deg, {jd['psi_deg']:.4f} deg, {jd['d_um']:.1f} um",
        ),
        row(
            "ticks commanded from the previous STATE",
            f"{100 * summary['fresh_fraction']:.3f} % of {summary['commanded_ticks']} ticks (board's truth log)",
        ),
        row(
            "missed deadlines",
            f"{summary['missed_deadlines']}  (freshness histogram {summary['freshness_histogram']})",
        ),
        row("samples not seen by the controller", str(summary["samples_lost_by_driver"])),
    ]
    if lat:
        lines.append(
            row(
                "command latency p50 / p99 (receive -> send)",
                f"{lat.get('p50', float('nan')):.0f} / {lat.get('p99', float('nan')):.0f} us",
            )
        )
    if "emulator_stalls" in summary:
        lines.append(
            row("emulator stalls (late ticks resynchronised)", str(summary["emulator_stalls"]))
        )
    if summary.get("emulator_fresh_fraction") is not None:
        lines.append(
            row(
                "the whole run at the board (before enable too)",
                f"{100 * summary['emulator_fresh_fraction']:.3f} % of STATEs commanded from the previous STATE",
            )
        )
    if "emulator_stalled_fraction" in summary and summary.get("emulator_mode") != "lockstep":
        fraction = summary["emulator_stalled_fraction"]
        limit = _max_stalled_fraction()
        verdict = (
            "real-time figures valid"
            if fraction <= limit
            else f"STALLS ABOVE {100 * limit:.1f} %: real-time figures of this run are not valid"
        )
        lines.append(
            row("emulator stalled fraction", f"{100 * fraction:.3f} % of ticks: {verdict}")
        )
    return "\n".join(lines)


def _max_stalled_fraction() -> float:
    """``emulator.max_stalled_fraction`` of console.yaml (console.md: 0.1 %)."""
    from arash_dynamics.config import ConsoleConfig

    return float(ConsoleConfig.load().emulator.get("max_stalled_fraction", 0.001))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Summarise a console run folder (summary.json, plots, table)."
    )
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--no-plots", action="store_true")
    args = parser.parse_args(argv)
    try:
        summary = summarise(args.run_dir, plots=not args.no_plots)
    except SummaryError as exc:
        print(f"run_summary: {exc}", file=sys.stderr)
        return 1
    print(format_table(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
