"""How well the emulated board keeps its clock: a benchmark (prints, asserts nothing).

    python -m arash_driver.emulator_benchmark [--seconds 30] [--cpu 1] [--host-cpu 0] [--host-priority 0] [--burn 0]

Starts the emulator process (``python -m arash_driver.emulator``, its native tick thread pinned
to ``--cpu`` with SCHED_FIFO ``--priority``) for ``--seconds`` of emulated time, and answers
every STATE from a plain Python raw host in this process (pinned to ``--host-cpu``): an ENABLE
COMMAND with zero current and ``state_seq`` = that STATE's seq, RESET_FAULT after a trip
(``--host-priority``: SCHED_FIFO for it, below the board's).
``--burn N`` adds N CPU-burning processes at normal priority for the run. Then it prints what
the emulator's ``exit`` event says: ticks, stalls and the stalled fraction, tick compute and
wake-up lateness (p50/p99/max), and the freshness counted at the board, with the validity flag
of ``emulator.max_stalled_fraction`` (console.yaml).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence

from arash_dynamics.config import ConsoleConfig
from arash_dynamics.ros_common import set_thread_priority

from . import protocol as P
from .emulator import EmulatorSettings

_READY = re.compile(r"EMULATOR READY port=(\d+)")


def _answer_states(port: int, stop_after_s: float) -> dict[str, int]:
    """The raw host: answer every STATE until the emulator goes silent; returns its counts."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    board = ("127.0.0.1", port)
    seq = 1
    sock.sendto(P.encode_command(P.Command(seq, 0, (0, 0, 0), 0)), board)
    counts = {"states": 0, "invalid": 0, "commands": 1}
    sock.settimeout(5.0)  # the first STATE follows the hello at once; later a silence is the end
    deadline = time.monotonic() + stop_after_s
    try:
        while time.monotonic() < deadline:
            try:
                data = sock.recv(2048)
            except socket.timeout:
                break
            sock.settimeout(1.0)
            try:
                state = P.decode_state(data)
            except P.ProtocolError:
                counts["invalid"] += 1
                continue
            counts["states"] += 1
            seq = P.seq_next(seq)
            flags = P.FLAG_ENABLE | (P.FLAG_RESET_FAULT if state.watchdog_tripped else 0)
            sock.sendto(P.encode_command(P.Command(seq, state.seq, (0, 0, 0), flags)), board)
            counts["commands"] += 1
    finally:
        sock.close()
    return counts


def cpu_times(cpu: int) -> dict[str, int] | None:
    """Jiffies of one CPU from /proc/stat (user .. steal), None if unreadable or cpu < 0."""
    if cpu < 0:
        return None
    names = ("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal")
    try:
        for line in Path("/proc/stat").read_text().splitlines():
            fields = line.split()
            if fields and fields[0] == f"cpu{cpu}":
                return dict(zip(names, (int(x) for x in fields[1:9])))
    except OSError:
        return None
    return None


def run(
    seconds: float,
    *,
    cpu: int,
    host_cpu: int,
    priority: int,
    host_priority: int,
    burn: int,
    workdir: Path,
) -> dict[str, Any]:
    """One benchmark run; returns the emulator's exit event and the host's counts."""
    events = workdir / "emulator_events.jsonl"
    cmd = [
        sys.executable,
        "-m",
        "arash_driver.emulator",
        "--port",
        "0",
        "--quiet",
        "--duration",
        str(seconds),
        "--cpu",
        str(cpu),
        "--priority",
        str(priority),
        "--event-log",
        str(events),
    ]
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(burn)]
    log = open(workdir / "emulator.log", "w+", encoding="utf-8")
    emulator = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log, text=True)
    try:
        if host_cpu >= 0:
            os.sched_setaffinity(0, {host_cpu})
        refused = set_thread_priority(host_priority)
        if refused:
            print(f"emulator benchmark: host {refused}; normal scheduling", file=sys.stderr)
        assert emulator.stdout is not None
        line = emulator.stdout.readline()
        match = _READY.search(line)
        if match is None:
            raise RuntimeError(
                f"the emulator did not start: {line!r}; see {workdir / 'emulator.log'}"
            )
        before = cpu_times(cpu)
        host = _answer_states(int(match.group(1)), seconds * 10 + 30)
        after = cpu_times(cpu)
        emulator.wait(60)
    finally:
        for process in [emulator, *burners]:
            if process.poll() is None:
                process.terminate()
                try:
                    process.wait(10)
                except subprocess.TimeoutExpired:
                    process.kill()
                    process.wait()
        log.close()
    lines = [json.loads(text) for text in events.read_text().splitlines() if text.strip()]
    exit_event = next(e for e in reversed(lines) if e["event"] == "exit")
    summary = next(
        (
            text
            for text in (workdir / "emulator.log").read_text().splitlines()
            if "summary:" in text
        ),
        "",
    )
    spent = None if before is None or after is None else {k: after[k] - before[k] for k in before}
    return {"exit": exit_event, "host": host, "summary": summary, "cpu_jiffies": spent}


def report(
    result: dict[str, Any], *, max_stalled_fraction: float, args: argparse.Namespace
) -> str:
    """The benchmark's printout."""
    e, host = result["exit"], result["host"]
    compute, late = e["tick_compute_us"], e["wake_late_us"]
    ages = e["state_age"]
    sent = e["states_sent"]
    older = sum(v for k, v in ages.items() if int(k) > 2)
    fraction = e["stalled_fraction"]
    valid = fraction <= max_stalled_fraction
    lines = [
        f"emulator benchmark: {args.seconds:g} s emulated, tick thread on CPU {args.cpu} SCHED_FIFO {args.priority}, "
        f"Python raw host on CPU {args.host_cpu} "
        f"({'SCHED_FIFO %d' % args.host_priority if args.host_priority > 0 else 'normal scheduling'}), "
        f"{args.burn} CPU burners",
        f"  ticks {e['ticks']}, stalls {e['stalls']} ({100 * fraction:.4f} % of ticks, {e['missed_ticks']} ticks "
        f"missed), watchdog trips {e['watchdog_trips']}",
        f"  tick compute [us]: p50 {compute.get('p50')}, p99 {compute.get('p99')}, max {compute.get('max')}",
        f"  wake-up lateness [us]: p50 {late.get('p50')}, p99 {late.get('p99')}, max {late.get('max')}",
        f"  freshness at the board: {sent} STATEs, commanded from the previous STATE {ages.get('1', 0)} "
        f"({100 * ages.get('1', 0) / max(sent, 1):.2f} %), from the one before {ages.get('2', 0)}, older {older}, "
        f"none {e['state_age_none']}; host answered {host['commands'] - 1} of {host['states']} STATEs received",
    ]
    spent = result.get("cpu_jiffies")
    if spent:
        total = max(sum(spent.values()), 1)
        lines.append(
            f"  CPU {args.cpu} during the run: steal {100 * spent['steal'] / total:.2f} % (time the hypervisor "
            f"did not run this vCPU), irq+softirq {100 * (spent['irq'] + spent['softirq']) / total:.2f} %, "
            f"idle {100 * spent['idle'] / total:.1f} %"
        )
    lines.append(
        ("  VALID: " if valid else "  NOT VALID: ")
        + f"stalled fraction {100 * fraction:.4f} % vs the {100 * max_stalled_fraction:.1f} % limit"
    )
    return "\n".join(lines)


def main(args: Sequence[str] | None = None) -> int:
    """Entry point: run, print; exit code 0 (1 if the emulator did not run)."""
    settings = EmulatorSettings.from_config(ConsoleConfig.load())
    cpus = os.cpu_count() or 1
    parser = argparse.ArgumentParser(
        prog="python -m arash_driver.emulator_benchmark", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument(
        "--seconds", type=float, default=30.0, help="emulated seconds (default %(default)s)"
    )
    parser.add_argument(
        "--cpu",
        type=int,
        default=cpus - 1,
        help="CPU of the tick thread (default: the last, %(default)s)",
    )
    parser.add_argument(
        "--host-cpu",
        type=int,
        default=0 if cpus > 1 else -1,
        help="CPU of the raw host; -1: not pinned (default %(default)s)",
    )
    parser.add_argument(
        "--priority",
        type=int,
        default=settings.priority,
        help="SCHED_FIFO priority of the tick thread (default: config, %(default)s)",
    )
    parser.add_argument(
        "--host-priority",
        type=int,
        default=0,
        help="SCHED_FIFO priority of the raw host; 0: normal scheduling (default %(default)s)",
    )
    parser.add_argument(
        "--burn", type=int, default=0, help="CPU-burning processes beside it (default %(default)s)"
    )
    options = parser.parse_args(args)
    if not (
        0 < options.seconds <= 600
        and 0 <= options.burn <= 16
        and -1 <= options.cpu < cpus
        and -1 <= options.host_cpu < cpus
        and 0 <= options.priority <= 99
        and 0 <= options.host_priority <= 99
    ):
        parser.error(
            f"need 0 < --seconds <= 600, 0 <= --burn <= 16, --cpu/--host-cpu in -1..{cpus - 1}, "
            "priorities in 0..99"
        )
    with tempfile.TemporaryDirectory(prefix="arash-emulator-benchmark-") as folder:
        try:
            result = run(
                options.seconds,
                cpu=options.cpu,
                host_cpu=options.host_cpu,
                priority=options.priority,
                host_priority=options.host_priority,
                burn=options.burn,
                workdir=Path(folder),
            )
        except (RuntimeError, StopIteration, OSError, subprocess.TimeoutExpired) as exc:
            print(f"emulator_benchmark: {type(exc).__name__}: {exc}", file=sys.stderr)
            return 1
    print(report(result, max_stalled_fraction=settings.max_stalled_fraction, args=options))
    return 0


if __name__ == "__main__":
    sys.exit(main())
