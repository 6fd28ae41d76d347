"""The 1 kHz path judged the way the board sees it: a console run on the emulated board with the
recorder, a ``ros2 topic echo``-like subscriber and optional CPU burners beside it.

``ros_ws/benchmark_realtime.sh [--seconds 600] [--arrangement combined|separate|scripts[,...]]
[--burners N] [--no-record] [--no-echo] [--no-floor] [--run-dir DIR] [launcher options ...]``

Arrangements: ``combined`` and ``separate`` through the launcher (``ros_ws/launch_console.py``);
``scripts``: the README's per-node scripts (``emulator.sh``, ``driver_node.sh``,
``controller_node.sh``, ``dynamics_node.sh``, ``record.sh``) each started through its own script
in a session of its own, as terminals would, with nothing telling them where to go (each places
itself by the CPU plan, ``config/realtime.yaml``). Several, comma-separated, run one after the
other into sub-folders. Then the **floor**: the same emulated board answered by a compiled host
with no ROS (``arash_floor_host``, ``arash_driver/tools/floor_host.cpp``, where the plan puts
the core) for as long; the console's misses are printed as a multiple of the floor's.

The emulated board's tick thread runs on a CPU of its own at SCHED_FIFO (the CPU plan), as a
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
import importlib
import json
import re
import socket
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from .run_summary import SummaryError, summarise
from ..session.bag_reader import bag_info

REPO = Path(__file__).resolve().parents[3]  # <repo>/arash_control/arash_control/tools/
LAUNCHER = REPO / "ros_ws" / "launch_console.py"
#: Issue 10's targets (printed beside the figures; a benchmark, not a test, judges them).
TARGETS = {
    "combined": {"fresh_fraction": 0.999, "watchdog_trips": 0, "tip_error_max_um": 25.0},
    "combined+burners": {"fresh_fraction": 0.995, "watchdog_trips": 0},
    "separate": {"watchdog_trips": 0, "tip_error_max_um": 100.0},
    "scripts": {"watchdog_trips": 0, "tip_error_max_um": 100.0},  # as separate (issue 21)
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


def stall_figures(stall_ms: list[float]) -> dict[str, Any]:
    """The board's longest stall [ms] and how many lasted the driver's ``link_timeout`` or more:
    a "link lost" FAULT at such a stall is the board's, not the console's (the emulated world
    paused, no STATE was sent)."""
    from arash_driver.settings import default_parameters

    link_timeout_ms = 1e3 * float(default_parameters()["link_timeout"])
    return {
        "emulator_longest_stall_ms": max(stall_ms) if stall_ms else 0.0,
        "emulator_stalls_over_link_timeout": sum(1 for ms in stall_ms if ms >= link_timeout_ms),
    }


def collect(run_dir: Path, *, arrangement: str, burners: int) -> dict[str, Any]:
    """The figures of one finished run folder (see the module docstring)."""
    events = _emulator_events(run_dir)
    exit_event = _exit_event(run_dir, events)
    stall_seqs = [int(e["seq"]) for e in events if e.get("event") == "stall" and "seq" in e]
    stall_ms = [float(e["missed_ms"]) for e in events if e.get("event") == "stall"]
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
        "board_cpu_steal_fraction": exit_event.get("board_cpu_steal_fraction"),
        **stall_figures(stall_ms),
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
        else f"{100 * stalled:.4f} % of {figures['emulator_ticks']} ticks, longest "
        f"{figures.get('emulator_longest_stall_ms', 0.0):.1f} ms"
        + (
            f" ({figures['emulator_stalls_over_link_timeout']} as long as the link timeout:"
            " a link-lost FAULT there is the board's)"
            if figures.get("emulator_stalls_over_link_timeout")
            else ""
        )
        + (
            f"; the hypervisor's steal on its CPU {100 * figures['board_cpu_steal_fraction']:.2f} %"
            if figures.get("board_cpu_steal_fraction") is not None
            else ""
        ),
        "valid (<= 0.1 %)"
        if figures["valid"]
        else "NOT VALID: the board stalled on more than 0.1 % of its ticks",
    )
    return "\n".join(lines)


ARRANGEMENTS = ("combined", "separate", "scripts")
#: s of enabled running beyond ``--seconds``: the start-up move and the fade-in (as before).
STARTUP_S = 6.0
BURNER = "while True: pass"


def _launcher_cmd(
    run_dir: Path, arrangement: str, options: argparse.Namespace, extra: list[str]
) -> list[str]:
    cmd = [
        sys.executable,
        str(LAUNCHER),
        "--enable",
        "--duration",
        str(options.seconds + STARTUP_S),
        "--run-dir",
        str(run_dir),
        "--arrangement",
        arrangement,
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
        *extra,
    ]
    if not options.no_record:
        cmd.append("--record")
    if not options.no_echo:
        cmd.append("--echo")
    return cmd


def _say(text: str) -> None:
    print(f"[benchmark] {text}", file=sys.stderr, flush=True)


class _Terminals:
    """Processes started as a user starts them in terminals: each through its own script, in a
    session of its own (``setsid``), with the caller's environment and nothing that tells it
    where to go; ended with SIGINT (Ctrl-C), then SIGTERM, then SIGKILL."""

    def __init__(self, run_dir: Path):
        self.run_dir = run_dir
        self.processes: dict[str, tuple[subprocess.Popen, Any]] = {}

    def start(self, name: str, cmd: list[str]) -> subprocess.Popen:
        from arash_dynamics.processes import die_with_parent

        log = open(self.run_dir / f"{name}.log", "wb")
        log.write(f"# {' '.join(cmd)}\n".encode())
        log.flush()
        process = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # setsid: its own session, as a terminal's
            preexec_fn=die_with_parent,  # nothing outlives the benchmark
        )
        self.processes[name] = (process, log)
        _say(f"started {name} (pid {process.pid}): {' '.join(cmd)}")
        return process

    def log_text(self, name: str) -> str:
        return (self.run_dir / f"{name}.log").read_text(errors="replace")

    def wait_for_log(self, name: str, text: str, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.log_text(name):
                return True
            if self.processes[name][0].poll() is not None:
                return False
            time.sleep(0.1)
        return False

    def dead(self) -> list[str]:
        return [n for n, (p, _log) in self.processes.items() if p.poll() is not None]

    def stop(self, order: list[str]) -> dict[str, int | None]:
        from arash_dynamics.processes import stop_process_group

        names = [n for n in order if n in self.processes]
        names += [n for n in self.processes if n not in names]
        codes = {}
        for name in names:
            process, log = self.processes[name]
            codes[name] = stop_process_group(process, 10.0)
            log.close()
        return codes


def run_scripts(run_dir: Path, options: argparse.Namespace) -> int:
    """The README's per-node scripts as three (or more) terminals would run them: emulator,
    driver, controller, dynamics node, recorder, an echo; enable, track ``--seconds`` (+ the
    start-up), disable, Ctrl-C each. The run folder gets what the launcher's would (truth log,
    events, sample logs, stats, bag, echo) for :func:`collect`. Returns 0, or 1 if a process
    died or the console did not come up."""
    # The launcher's light window on the console (state, enable, disable): a file of the source
    # tree's ros_ws/, as the launcher and the per-node scripts this runs are, not a package.
    sys.path.insert(0, str(REPO / "ros_ws"))
    ConsoleMonitor = importlib.import_module("console_monitor").ConsoleMonitor

    scripts = REPO / "ros_ws"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    terminals = _Terminals(run_dir)
    code = 1
    try:
        terminals.start(
            "emulator",
            [str(scripts / "emulator.sh"), "--port", str(port),
             "--truth-log", str(run_dir / "truth.csv"),
             "--event-log", str(run_dir / "emulator_events.jsonl")],
        )  # fmt: skip
        if not terminals.wait_for_log("emulator", "EMULATOR READY", 120):
            raise RuntimeError("the emulator did not start; see emulator.log")
        terminals.start(
            "driver",
            [str(scripts / "driver_node.sh"), "--board", f"127.0.0.1:{port}",
             "--sample-log", str(run_dir / "sample_log.csv"),
             "--stats-out", str(run_dir / "stats.json")],
        )  # fmt: skip
        terminals.start(
            "controller",
            [str(scripts / "controller_node.sh"), "--mode", "track", "--trajectory", "tracking",
             "--gains", "tuned", "--feedforward",
             "--sample-log", str(run_dir / "controller_log.csv")],
        )  # fmt: skip
        terminals.start("dynamics", [str(scripts / "dynamics_node.sh")])
        if not options.no_record:
            terminals.start(
                "recorder",
                [str(scripts / "record.sh"), "--ns", "/arash",
                 "--output", str(run_dir / "session_bag")],
            )  # fmt: skip
        if not options.no_echo:  # `ros2 topic echo` in a fourth terminal: placed by nobody
            terminals.start(
                "echo",
                [sys.executable, "-m", "arash_control.tools.topic_echo", "/arash/measured_js",
                 "--output", str(run_dir / "echo.yaml")],
            )  # fmt: skip
        for index in range(options.burners):
            terminals.start(f"burner{index}", [sys.executable, "-c", BURNER])
        with ConsoleMonitor("/arash", log=_say) as monitor:
            if not monitor.wait_operating_state(
                120, abandon=lambda: bool({"driver", "controller"} & set(terminals.dead()))
            ):
                raise RuntimeError("no operating_state from the driver; see driver.log")
            # as the launcher does: enable once the controller answers
            if not terminals.wait_for_log("controller", " controller on ", 120):
                raise RuntimeError("the controller did not come up; see controller.log")
            ok, message = monitor.enable(timeout=10.0)
            _say(f"enable: {'ok' if ok else 'REFUSED'} {message}")
            if not ok:
                raise RuntimeError(f"the driver refused to enable: {message}")
            started = time.monotonic()
            duration = options.seconds + STARTUP_S
            code = 0
            while time.monotonic() - started < duration:
                time.sleep(1.0)
                _say(monitor.progress_line(time.monotonic() - started, duration))
                died = {"driver", "controller", "emulator"} & set(terminals.dead())
                if died:
                    _say(f"PROCESS DIED: {sorted(died)}")
                    code = 1
                    break
            ok, message = monitor.call_trigger("disable", timeout=3.0)
            _say(f"disable: {'ok' if ok else 'failed'} {message}")
            monitor.write_summary(run_dir / "monitor.json")
    except RuntimeError as exc:
        _say(f"ERROR: {exc}")
    finally:
        terminals.stop(["driver", "controller", "dynamics", "recorder", "echo", "emulator"])
    return code


def run_floor(run_dir: Path, seconds: float, burners: int) -> dict[str, Any]:
    """The floor: the same emulated board (the emulator places itself as always) answered by
    the compiled host with no ROS (``arash_floor_host``, where the plan puts the core) for
    ``seconds``, with ``burners`` beside it. Returns its figures at the board.

    Raises:
        SummaryError: the floor host is not built or the run left no figures.
    """
    from arash_dynamics.placement import load_config, machine_cpus
    from arash_dynamics.realtime_plan import plan

    host = Path(sys.executable).parent / "arash_floor_host"
    if not host.is_file():
        raise SummaryError(f"{host} is missing: run ros_ws/setup.sh (it builds the floor host)")
    config = load_config()
    where = plan(machine_cpus(config), "floor_host", board_is_local=True,
                 priorities=config.priorities)  # fmt: skip
    run_dir.mkdir(parents=True, exist_ok=True)
    terminals = _Terminals(run_dir)
    try:
        emulator = terminals.start(
            "emulator",
            [sys.executable, "-m", "arash_driver.emulator", "--port", "0", "--quiet",
             "--duration", str(seconds), "--truth-log", str(run_dir / "truth.csv"),
             "--event-log", str(run_dir / "emulator_events.jsonl")],
        )  # fmt: skip
        if not terminals.wait_for_log("emulator", "EMULATOR READY", 120):
            raise SummaryError("the floor's emulator did not start; see floor/emulator.log")
        port = re.search(r"EMULATOR READY port=(\d+)", terminals.log_text("emulator")).group(1)
        for index in range(burners):
            terminals.start(f"burner{index}", [sys.executable, "-c", BURNER])
        terminals.start(
            "floor_host",
            [str(host), "--port", port, "--seconds", str(seconds + 30),
             "--cpu", str(where.pinned_cpu("core")), "--priority", str(where.priority("core"))],
        )  # fmt: skip
        emulator.wait(seconds + 120)
    finally:
        terminals.stop(["floor_host", "emulator"])
    events = _emulator_events(run_dir)
    exit_event = _exit_event(run_dir, events)
    board = board_freshness(run_dir / "truth.csv")
    stall_ms = [float(e["missed_ms"]) for e in events if e.get("event") == "stall"]
    return {
        **stall_figures(stall_ms),
        "board_fresh_fraction": board["fresh_fraction"],
        "board_enabled_ticks": board["enabled_ticks"],
        "board_age_histogram": board["age_histogram"],
        "watchdog_trips": exit_event.get("watchdog_trips"),
        "emulator_stalled_fraction": exit_event.get("stalled_fraction"),
        "emulator_ticks": exit_event.get("ticks"),
        "board_cpu_steal_fraction": exit_event.get("board_cpu_steal_fraction"),
        "host": f"CPU {where.pinned_cpu('core')}, SCHED_FIFO {where.priority('core')}",
    }


def _misses(figures: dict[str, Any]) -> int | None:
    """Enabled ticks at the board whose COMMAND was not computed from the previous STATE."""
    fresh, ticks = figures.get("board_fresh_fraction"), figures.get("board_enabled_ticks")
    if fresh is None or not ticks:
        return None
    return int(round((1.0 - fresh) * ticks))


def faults(run_dir: Path) -> int | None:
    """FAULTs the driver counted (stats.json), None without its stats."""
    path = run_dir / "stats.json"
    if not path.is_file():
        return None
    driver = json.loads(path.read_text()).get("driver") or {}
    return int(sum((driver.get("faults") or {}).values()))


def format_comparison(results: dict[str, dict[str, Any]], floor: dict[str, Any] | None) -> str:
    """One row per arrangement (and the floor): freshness at the board, misses and their
    multiple of the floor's, trips, FAULTs, the board's stalls."""
    lines = [
        "arrangements side by side (judged at the board, the same way):",
        f"  {'':<10} {'fresh':>9} {'misses':>8} {'x floor':>8} {'trips':>6} {'FAULTs':>7} "
        f"{'stalled':>9} {'longest':>9}",
    ]
    floor_misses = _misses(floor) if floor else None
    rows = list(results.items()) + ([("floor", floor)] if floor else [])
    for name, f in rows:
        fresh = f.get("board_fresh_fraction")
        misses = _misses(f)
        if name == "floor" or misses is None or floor_misses is None:
            multiple = ""
        elif floor_misses == 0:
            multiple = "inf" if misses else "1"
        else:
            multiple = f"{misses / floor_misses:.1f}"
        stalled = f.get("emulator_stalled_fraction")
        lines.append(
            f"  {name:<10} {'n/a' if fresh is None else f'{100 * fresh:.3f} %':>9} "
            f"{'n/a' if misses is None else misses:>8} {multiple:>8} "
            f"{str(f.get('watchdog_trips')):>6} {str(f.get('faults', '')):>7} "
            f"{'n/a' if stalled is None else f'{100 * stalled:.3f} %':>9} "
            f"{f.get('emulator_longest_stall_ms', 0.0):>6.1f} ms"
        )
    if "scripts" in results and "separate" in results:
        a, b = results["scripts"], results["separate"]
        if a.get("board_fresh_fraction") is not None and b.get("board_fresh_fraction") is not None:
            gap = 100 * (b["board_fresh_fraction"] - a["board_fresh_fraction"])
            lines.append(
                f"  scripts vs separate: {gap:+.3f} points below (target <= 0.5); board stalls "
                f"{100 * (a.get('emulator_stalled_fraction') or 0):.3f} % vs "
                f"{100 * (b.get('emulator_stalled_fraction') or 0):.3f} % (target: no more)"
            )
    if "separate" in results and "combined" in results:
        sep, com = _misses(results["separate"]), _misses(results["combined"])
        if sep is not None and com:
            lines.append(f"  separate / combined misses: {sep / com:.1f} (target <= 3)")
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
    parser.add_argument(
        "--arrangement",
        default="combined",
        help="combined (default), separate, scripts (the README's per-node scripts started as "
        "in terminals), or several, comma-separated, run one after the other",
    )
    parser.add_argument(
        "--burners", type=int, default=0, help="CPU-burning processes at normal priority"
    )
    parser.add_argument("--no-record", action="store_true", help="no session recorder")
    parser.add_argument("--no-echo", action="store_true", help="no topic-echo subscriber")
    parser.add_argument(
        "--no-floor",
        action="store_true",
        help="do not run the compiled no-ROS host against the same board (the floor)",
    )
    parser.add_argument("--run-dir", type=Path, default=None)
    # The scripts arrangement runs in a process of its own, as the launcher's do: its rclpy
    # window must not share a process with the figures of earlier runs (seen: a segfault in
    # rclpy's start-up after collect() had read a bag and drawn the plots).
    parser.add_argument("--scripts-into", type=Path, default=None, help=argparse.SUPPRESS)
    options, launcher_args = parser.parse_known_args(argv)
    if options.scripts_into is not None:
        return run_scripts(options.scripts_into, options)
    arrangements = [a for a in options.arrangement.split(",") if a]
    if not arrangements or any(a not in ARRANGEMENTS for a in arrangements):
        parser.error(f"--arrangement: one or more of {', '.join(ARRANGEMENTS)}, comma-separated")
    if not options.seconds > 0 or options.burners < 0:
        parser.error("--seconds must be > 0 and --burners >= 0")
    if "scripts" in arrangements and launcher_args:
        parser.error(f"launcher options {launcher_args} do not apply to --arrangement scripts")
    run_dir = (
        options.run_dir or REPO / "runs" / f"benchmark_{datetime.now():%Y-%m-%dT%H-%M-%S}"
    ).resolve()
    if run_dir.exists() and any(run_dir.iterdir()):
        parser.error(
            f"--run-dir {run_dir} is not empty: a benchmark needs a fresh folder (its bag, logs)"
        )
    run_dir.mkdir(parents=True, exist_ok=True)
    code = 0
    results: dict[str, dict[str, Any]] = {}
    for arrangement in arrangements:
        folder = run_dir if len(arrangements) == 1 else run_dir / arrangement
        folder.mkdir(parents=True, exist_ok=True)
        started = time.monotonic()
        if arrangement == "scripts":
            print(f"benchmark: per-node scripts into {folder}", file=sys.stderr, flush=True)
            cmd = [sys.executable, "-m", "arash_control.tools.realtime_benchmark",
                   "--scripts-into", str(folder), "--seconds", str(options.seconds),
                   "--burners", str(options.burners)]  # fmt: skip
            cmd += ["--no-record"] * options.no_record + ["--no-echo"] * options.no_echo
            run_code = subprocess.call(cmd)
        else:
            cmd = _launcher_cmd(folder, arrangement, options, launcher_args)
            print(f"benchmark: {' '.join(cmd[1:])}", file=sys.stderr, flush=True)
            run_code = subprocess.call(cmd)
        code = code or run_code
        if not (folder / "emulator_events.jsonl").exists():
            print(
                f"benchmark: the {arrangement} run left no emulator event log in {folder} "
                f"(exit code {run_code}): no figures; its output is above",
                file=sys.stderr,
            )
            code = code or 1
            continue
        figures = collect(folder, arrangement=arrangement, burners=options.burners)
        figures["faults"] = faults(folder)
        figures["launcher_exit_code"] = run_code
        figures["wall_s"] = round(time.monotonic() - started, 1)
        (folder / "benchmark.json").write_text(json.dumps(figures, indent=2, default=str))
        print(format_table(figures))
        print(f"  run folder {folder}")
        results[arrangement] = figures
    floor = None
    if not options.no_floor:
        print("benchmark: the floor (compiled host, no ROS, same board)", file=sys.stderr)
        floor = run_floor(run_dir / "floor", options.seconds + STARTUP_S, options.burners)
        (run_dir / "floor" / "benchmark.json").write_text(json.dumps(floor, indent=2))
        for figures in results.values():
            misses, floor_misses = _misses(figures), _misses(floor)
            figures["floor_fresh_fraction"] = floor["board_fresh_fraction"]
            figures["misses_over_floor"] = (
                misses / floor_misses if misses is not None and floor_misses else None
            )
    (run_dir / "comparison.json").write_text(
        json.dumps({"arrangements": results, "floor": floor}, indent=2, default=str)
    )
    print(format_comparison(results, floor))
    print(f"  run folder {run_dir}")
    return code


if __name__ == "__main__":
    sys.exit(main())
