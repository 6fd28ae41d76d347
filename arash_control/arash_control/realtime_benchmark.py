"""The 1 kHz path judged the way the board sees it: a console run on the emulated board with the
recorder, a ``ros2 topic echo``-like subscriber and optional CPU burners beside it.

``ros_ws/benchmark_realtime.sh [--seconds 600] [--arrangement combined|separate] [--burners N]
[--no-record] [--no-echo] [--run-dir DIR] [launcher options ...]``

The emulated board's tick thread runs on a CPU of its own at SCHED_FIFO (console.yaml), as a
real board is separate hardware; its own stalls are counted and a run in which it stalled on
more than 0.1 % of its ticks is flagged as not valid (console.md). Figures, from the run folder:

* freshness counted at the board: the share of the ticks with the amplifiers on whose COMMAND
  in force was computed from the previous STATE (the board's truth log), and its watchdog trips
  (its ``exit`` event);
* the instrument-tip error on the trajectory (run summary);
* inside the core: STATE received (kernel stamp) to COMMAND sent, p50/p99/max (its histogram);
* the bag: measured_js messages against the STATEs the driver took (combined: from the core's
  ring; separate: through DDS).

Prints a table with the issue's targets and writes ``benchmark.json`` into the run folder.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from .run_summary import SummaryError, summarise
from .session.bag_reader import bag_info

REPO = Path(__file__).resolve().parents[2]
LAUNCHER = REPO / "ros_ws" / "launch_console.py"
#: Issue 10's targets (printed beside the figures; a benchmark, not a test, judges them).
TARGETS = {
    "combined": {"fresh_fraction": 0.999, "watchdog_trips": 0, "tip_error_max_um": 25.0},
    "combined+burners": {"fresh_fraction": 0.995, "watchdog_trips": 0},
    "separate": {"watchdog_trips": 0, "tip_error_max_um": 100.0},
    "core": {"p99_us": 100.0, "max_us": 500.0},
}
MAX_STALLED_FRACTION = 0.001


def _emulator_events(run_dir: Path) -> list[dict[str, Any]]:
    """The emulator's event log, in order; a line cut by a crash is left out."""
    events = []
    for line in (run_dir / "emulator_events.jsonl").read_text().splitlines():
        try:
            events.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return events


def _exit_event(run_dir: Path, events: list[dict[str, Any]]) -> dict[str, Any]:
    for event in reversed(events):
        if event.get("event") == "exit":
            return event
    raise SummaryError(
        f"{run_dir / 'emulator_events.jsonl'} has no exit event: did the emulator end cleanly?"
    )


def board_freshness(truth_path: Path) -> dict[str, Any]:
    """Freshness counted at the board over the ticks with the amplifiers on (the truth log is the
    board's record of each STATE: the COMMAND in force and the STATE it was computed from)."""
    enabled = fresh = 0
    ages: dict[int, int] = {}
    with truth_path.open(newline="", encoding="utf-8") as handle:
        reader = csv.reader(handle)
        header = next(reader)
        seq_i, cmd_i, status_i = (
            header.index("seq"),
            header.index("cmd_state_seq"),
            header.index("status"),
        )
        for row in reader:
            if len(row) != len(header) or not int(row[status_i]) & 1:
                continue
            enabled += 1
            age = int(row[seq_i]) - int(row[cmd_i])
            ages[age] = ages.get(age, 0) + 1
            fresh += age == 1
    return {
        "enabled_ticks": enabled,
        "fresh_fraction": fresh / enabled if enabled else None,
        "age_histogram": dict(sorted(ages.items())),
    }


#: A slow answer "at a board stall" when the emulated board logged a stall this many ticks or
#: fewer from the STATE it answered: the whole machine hiccuped, not the console alone.
STALL_NEIGHBOURHOOD_TICKS = 3
#: A slow answer "paused in its work" when its own work (awake -> sent) exceeded the loop
#: thread's CPU time over it by more than this [us] without a context switch.
PAUSE_US = 100.0


def slow_answer_summary(
    slow: dict[str, Any] | None, stall_seqs: list[int]
) -> dict[str, Any] | None:
    """Where the time of the core's slow answers went (the driver's ``stats.json``
    ``slow_answers``): how many, the median and largest wake-up (kernel receive stamp -> the
    loop awake) and own work (awake -> COMMAND sent) [us], and how many fell within
    ``STALL_NEIGHBOURHOOD_TICKS`` of a stall of the emulated board. None without a trace."""
    if slow is None:
        return None
    answers = slow.get("answers") or []
    stalls = np.unique(np.asarray(stall_seqs, dtype=np.int64))
    wake = np.array([a["wake_us"] for a in answers], dtype=float)
    work = np.array([a["sent_us"] - a["wake_us"] - a["waited_us"] for a in answers], dtype=float)
    at_stall = 0
    for answer in answers:
        index = np.searchsorted(stalls, answer["seq"] - STALL_NEIGHBOURHOOD_TICKS)
        at_stall += bool(
            index < stalls.size and stalls[index] <= answer["seq"] + STALL_NEIGHBOURHOOD_TICKS
        )
    return {
        "threshold_us": slow.get("threshold_us"),
        "count": len(answers),
        "dropped": slow.get("dropped", 0),
        "wake_us_median": float(np.median(wake)) if wake.size else None,
        "wake_us_max": float(wake.max()) if wake.size else None,
        "work_us_median": float(np.median(work)) if work.size else None,
        "work_us_max": float(work.max()) if work.size else None,
        "at_board_stall": at_stall,
        "preempted": sum(1 for a in answers if a["involuntary_switches"] > 0),
        # own work far longer than the thread's CPU time with no context switch: the thread was
        # off its CPU without the kernel switching away from it, i.e. the (virtual) CPU paused
        "paused_in_work": int(
            sum(
                1
                for a, w in zip(answers, work)
                if a["involuntary_switches"] == 0 and w - a["thread_cpu_us"] > PAUSE_US
            )
        ),
    }


def collect(run_dir: Path, *, arrangement: str, burners: int) -> dict[str, Any]:
    """The figures of one finished run folder (see the module docstring)."""
    events = _emulator_events(run_dir)
    exit_event = _exit_event(run_dir, events)
    stall_seqs = [int(e["seq"]) for e in events if e.get("event") == "stall" and "seq" in e]
    stats = (
        json.loads((run_dir / "stats.json").read_text())
        if (run_dir / "stats.json").is_file()
        else {}
    )
    figures: dict[str, Any] = {
        "arrangement": arrangement,
        "burners": burners,
        "board_fresh_fraction_all_states": exit_event.get("fresh_fraction"),
        "watchdog_trips": exit_event.get("watchdog_trips"),
        "emulator_stalled_fraction": exit_event.get("stalled_fraction"),
        "emulator_ticks": exit_event.get("ticks"),
        "states_sent": exit_event.get("states_sent"),
        "core_latency_us": stats.get("command_latency_us"),
        "core_wakeup_us": stats.get("wakeup_us"),
        "core_awake_to_send_us": stats.get("awake_to_send_us"),
        "slow_answers": slow_answer_summary(stats.get("slow_answers"), stall_seqs),
    }
    board = board_freshness(run_dir / "truth.csv")
    figures["board_fresh_fraction"] = board["fresh_fraction"]
    figures["board_enabled_ticks"] = board["enabled_ticks"]
    figures["board_age_histogram"] = board["age_histogram"]
    figures["valid"] = (figures["emulator_stalled_fraction"] or 0.0) <= MAX_STALLED_FRACTION
    try:
        summary = summarise(run_dir, plots=True)
        figures["tip_error_um"] = summary["tip_error_um"]
        figures["tracked_duration_s"] = summary["tracked_duration_s"]
        enabled_s = (board["enabled_ticks"] or 0) * 1e-3
        # The tip error covers only the time on the trajectory: a controller that fell back to
        # hold after a gap would otherwise leave a fine figure for a run that did not track.
        figures["tracked_fraction"] = (
            summary["tracked_duration_s"] / enabled_s if enabled_s > 0 else None
        )
    except SummaryError as exc:
        figures["tip_error_um"] = None
        figures["summary_error"] = str(exc)
    echo_log = run_dir / "echo.log"
    if echo_log.is_file():
        found = re.search(
            r"ECHO \S+: (\d+) messages in ([0-9.]+) s", echo_log.read_text(errors="replace")
        )
        figures["echo_messages"] = int(found.group(1)) if found else None  # None: the echo died
    driver = stats.get("driver") or {}
    figures["driver_states"] = driver.get("states")
    bag = run_dir / "session_bag"
    if bag.exists():
        info = bag_info(bag)
        counts = {name.rsplit("/", 1)[-1]: topic.count for name, topic in info.topics.items()}
        figures["bag_counts"] = counts
        figures["bag_measured_js_equals_states"] = (
            figures["driver_states"] is not None
            and counts.get("measured_js") == figures["driver_states"]
        )
    return figures


#: The tip-error figure is judged only when the console tracked this much of the enabled time
#: (the rest: the start-up move and the fade-in).
MIN_TRACKED_FRACTION = 0.95


def format_table(figures: dict[str, Any]) -> str:
    key = figures["arrangement"] + (
        "+burners" if figures["burners"] and figures["arrangement"] == "combined" else ""
    )
    target = TARGETS.get(key, {})
    core = TARGETS["core"]
    lines = [
        f"real-time benchmark: {figures['arrangement']} arrangement, {figures['burners']} CPU burner(s)"
    ]

    def row(name: str, value: str, goal: str = "") -> None:
        lines.append(f"  {name:<46} {value:<28} {goal}")

    fresh = figures["board_fresh_fraction"]
    row(
        "enabled ticks commanded from the previous STATE",
        "n/a" if fresh is None else f"{100 * fresh:.3f} % of {figures['board_enabled_ticks']}",
        f"target >= {100 * target['fresh_fraction']:.1f} %" if "fresh_fraction" in target else "",
    )
    row("watchdog trips (board)", str(figures["watchdog_trips"]), "target 0")
    tip = figures.get("tip_error_um")
    row(
        "max / RMS tip error on the trajectory",
        "n/a" if tip is None else f"{tip['max']:.1f} / {tip['rms']:.1f} um",
        f"target <= {target['tip_error_max_um']:.0f} um" if "tip_error_max_um" in target else "",
    )
    tracked = figures.get("tracked_fraction")
    if tracked is not None:
        row(
            "time on the trajectory (the tip error's span)",
            f"{figures['tracked_duration_s']:.1f} s, {100 * tracked:.1f} % of the enabled time",
            "judged"
            if tracked >= MIN_TRACKED_FRACTION
            else "NOT JUDGED: the controller left the trajectory (controller.log says why)",
        )
    latency = figures.get("core_latency_us")
    if latency:
        row(
            "core: STATE in -> COMMAND out p50 / p99 / max",
            f"{latency['p50']:.0f} / {latency['p99']:.0f} / {latency['max']:.0f} us"
            + (f" ({latency['over_500us']} over 500)" if latency.get("over_500us") else ""),
            f"target p99 <= {core['p99_us']:.0f}, max <= {core['max_us']:.0f} us",
        )
    for name, key in (
        ("  of it the OS's wake-up (receive -> awake)", "core_wakeup_us"),
        ("  of it the core's own work (awake -> out)", "core_awake_to_send_us"),
    ):
        part = figures.get(key)
        if part:
            row(
                name,
                f"{part['p50']:.0f} / {part['p99']:.0f} / {part['max']:.0f} us"
                + (f" ({part['over_500us']} over 500)" if part.get("over_500us") else ""),
            )
    slow = figures.get("slow_answers")
    if slow and slow["count"]:
        row(
            f"  answers over {slow['threshold_us']:.0f} us, traced",
            f"{slow['count']}"
            + (f" (+{slow['dropped']} not kept)" if slow["dropped"] else "")
            + f": wake-up {slow['wake_us_median']:.0f} / {slow['wake_us_max']:.0f} us,"
            f" work {slow['work_us_median']:.0f} / {slow['work_us_max']:.0f} us"
            f" (median / max); {slow['at_board_stall']} at a board stall,"
            f" {slow['preempted']} preempted, {slow.get('paused_in_work', 0)} paused in their work",
        )
    if "bag_counts" in figures:
        row(
            "bag measured_js / STATEs taken by the driver",
            f"{figures['bag_counts'].get('measured_js')} / {figures['driver_states']}",
            "equal" if figures.get("bag_measured_js_equals_states") else "NOT EQUAL",
        )
    if "echo_messages" in figures:
        row(
            "topic-echo subscriber beside it",
            "DIED (see echo.log)"
            if figures["echo_messages"] is None
            else f"{figures['echo_messages']} measured_js printed",
        )
    stalled = figures["emulator_stalled_fraction"]
    row(
        "emulated board stalled",
        "n/a"
        if stalled is None
        else f"{100 * stalled:.4f} % of {figures['emulator_ticks']} ticks",
        "valid (<= 0.1 %)"
        if figures["valid"]
        else "NOT VALID: the board stalled on more than 0.1 % of its ticks",
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="benchmark_realtime.sh", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument(
        "--seconds",
        type=float,
        default=600.0,
        help="tracking time after the start-up move (default 600)",
    )
    parser.add_argument("--arrangement", choices=("combined", "separate"), default="combined")
    parser.add_argument(
        "--burners", type=int, default=0, help="CPU-burning processes at normal priority"
    )
    parser.add_argument("--no-record", action="store_true", help="no session recorder")
    parser.add_argument("--no-echo", action="store_true", help="no topic-echo subscriber")
    parser.add_argument("--run-dir", type=Path, default=None)
    options, launcher_args = parser.parse_known_args(argv)
    if not options.seconds > 0 or options.burners < 0:
        parser.error("--seconds must be > 0 and --burners >= 0")
    run_dir = (
        options.run_dir or REPO / "runs" / f"benchmark_{datetime.now():%Y-%m-%dT%H-%M-%S}"
    ).resolve()
    if run_dir.exists() and any(run_dir.iterdir()):
        parser.error(
            f"--run-dir {run_dir} is not empty: a benchmark needs a fresh folder (its bag, logs)"
        )
    run_dir.mkdir(parents=True, exist_ok=True)
    cmd = [
        sys.executable,
        str(LAUNCHER),
        "--enable",
        "--duration",
        str(options.seconds + 6.0),
        "--run-dir",
        str(run_dir),
        "--arrangement",
        options.arrangement,
        "--mode",
        "track",
        "--trajectory",
        "tracking",
        "--controller-param",
        "gain_set:=tuned",
        "--controller-param",
        "friction_feedforward:=true",
        "--burners",
        str(options.burners),
        *launcher_args,
    ]
    if not options.no_record:
        cmd.append("--record")
    if not options.no_echo:
        cmd.append("--echo")
    print(f"benchmark: {' '.join(cmd[1:])}", file=sys.stderr, flush=True)
    started = time.monotonic()
    code = subprocess.call(cmd)
    figures = collect(run_dir, arrangement=options.arrangement, burners=options.burners)
    figures["launcher_exit_code"] = code
    figures["wall_s"] = round(time.monotonic() - started, 1)
    (run_dir / "benchmark.json").write_text(json.dumps(figures, indent=2, default=str))
    print(format_table(figures))
    print(f"  run folder {run_dir}")
    return code


if __name__ == "__main__":
    sys.exit(main())
