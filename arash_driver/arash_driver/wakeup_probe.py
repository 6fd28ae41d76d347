"""The machine's floor under the core's answer time, with no console running.

A sender thread stands in for the board (its priority and CPU: the CPU plan's board tick,
``config/realtime.yaml``) and sends one loopback datagram per period; a receiver thread stands
in for the core (the plan's core priority and CPU) and blocks in
``poll()``. What is printed is the same wake-up the core's figure contains (the kernel's receive
stamp to ``poll`` returning), so the core's "STATE in -> COMMAND out" can be read against it: a
machine whose bare wake-up exceeds 500 us cannot give the core a 500 us maximum.

Usage: ``ros_ws/benchmark_wakeup.sh [--seconds 600]``. Prints figures, asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from arash_dynamics.config import ConsoleConfig
from arash_dynamics.percentiles import histogram_percentiles_us
from arash_dynamics.placement import load_config, machine_cpus
from arash_dynamics.realtime_plan import plan

from . import _native
from .emulator import EmulatorSettings
from .settings import DriverSettings


def default_cpus() -> tuple[int, int]:
    """(receiver, sender) CPUs where the CPU plan places the core and the emulated board."""
    cpus = machine_cpus(load_config())
    core = plan(cpus, "console", board_is_local=True).pinned_cpu("core")
    board = plan(cpus, "emulator", board_is_local=True).pinned_cpu("board_tick")
    return core, board


def run(
    *,
    seconds: float,
    period: float,
    receiver_cpu: int,
    receiver_priority: int,
    sender_cpu: int,
    sender_priority: int,
    idle_poll: tuple[str, ...] = (),
) -> dict[str, Any]:
    """Runs the probe (blocks ``seconds``) and returns its figures: ``wakeup_us`` percentiles,
    datagrams sent and received, sender periods late, and what the thread set-up was refused.
    ``idle_poll`` names the CPUs kept out of idle (``"receiver"``, ``"sender"``)."""
    raw = _native.wakeup_probe(
        seconds,
        period,
        sender_cpu,
        sender_priority,
        receiver_cpu,
        receiver_priority,
        idle_poll_receiver="receiver" in idle_poll,
        idle_poll_sender="sender" in idle_poll,
    )
    return {
        "seconds": seconds,
        "receiver": {"cpu": receiver_cpu, "priority": receiver_priority},
        "sender": {"cpu": sender_cpu, "priority": sender_priority},
        "idle_poll": list(idle_poll),
        "wakeup_us": histogram_percentiles_us(raw["wakeup_us"]),
        "sent": raw["sent"],
        "received": raw["received"],
        "sender_late": raw["sender_late"],
        "refusals": raw["refusals"],
    }


def format_figures(figures: dict[str, Any]) -> str:
    wake = figures["wakeup_us"]
    lines = [
        f"wake-up probe: {figures['seconds']:.0f} s, receiver CPU {figures['receiver']['cpu']} "
        f"FIFO {figures['receiver']['priority']}, sender CPU {figures['sender']['cpu']} "
        f"FIFO {figures['sender']['priority']}",
        f"  datagrams sent / received          {figures['sent']} / {figures['received']}",
    ]
    if wake:
        lines.append(
            f"  receive stamp -> awake p50/p99/max {wake['p50']:.0f} / {wake['p99']:.0f} / "
            f"{wake['max']:.0f} us ({wake['over_500us']} over 500, {wake['over_2ms']} at 2 ms or more)"
        )
    lines.append(f"  sender woke a period late          {figures['sender_late']} times")
    if figures["refusals"]:
        lines.append(f"  refused: {figures['refusals']} (figures with normal scheduling)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    receiver_cpu, sender_cpu = default_cpus()
    driver = DriverSettings.from_parameters({})
    emulator = EmulatorSettings.from_config(ConsoleConfig.load())
    parser = argparse.ArgumentParser(
        prog="benchmark_wakeup.sh", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--seconds", type=float, default=60.0, help="how long (default 60 s)")
    parser.add_argument("--receiver-cpu", type=int, default=receiver_cpu)
    parser.add_argument("--sender-cpu", type=int, default=sender_cpu)
    parser.add_argument(
        "--idle-poll",
        choices=("none", "receiver", "sender", "both"),
        default="none",
        help="keep these CPUs out of idle with a SCHED_IDLE spinner (default none)",
    )
    parser.add_argument("--json", default=None, help="also write the figures to this file")
    options = parser.parse_args(argv)
    if not options.seconds > 0:
        parser.error(f"--seconds must be > 0, got {options.seconds}")
    figures = run(
        seconds=options.seconds,
        period=emulator.period,
        receiver_cpu=options.receiver_cpu,
        receiver_priority=driver.core_priority,
        sender_cpu=options.sender_cpu,
        sender_priority=emulator.priority,
        idle_poll={
            "none": (),
            "receiver": ("receiver",),
            "sender": ("sender",),
            "both": ("receiver", "sender"),
        }[options.idle_poll],
    )
    print(format_figures(figures))
    if options.json:
        with open(options.json, "w", encoding="utf-8") as handle:
            json.dump(figures, handle, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
