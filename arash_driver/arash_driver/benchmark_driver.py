"""Latency benchmark of the driver node against the emulator (prints figures, asserts nothing).

    python -m arash_driver.benchmark_driver [--duration 10] [--executors single,multi,events]
        [--flood-hz 0,2000] [--switch-interval 0.005,0.0005] [--priority 0] [--plot FILE.png]

For every combination it starts the emulator (real time, 1 kHz) and the driver node as
processes, and in this process a controller stand-in that answers every ``measured_js`` with a
``servo_jf`` (same stamp), plus optionally a flood of extra ``servo_jf`` messages (unknown
stamps: parsed and dropped by the driver) as DDS load on the driver's executor. It reads the
driver's own figures from ``/diagnostics`` (p50/p99 over each second):

* ``receive_to_publish``: kernel receive timestamp of a STATE -> ``measured_js`` published
  (includes the wake-up of the receive thread and the COMMAND it sends first);
* ``servo_to_send``: ``servo_jf`` callback entry -> COMMAND sent;
* ``dds_to_send``: DDS reception of the ``servo_jf`` (rmw ``received_timestamp``) -> COMMAND
  sent (adds the executor's queueing);
* freshness: STATE.seq - state_seq of the command in force (1 = computed from the previous
  tick's sample).

Each figure is reported as the median over the 1 s windows of the run, with the worst window's
p99. Processes run with the ROS_DOMAIN_ID of the environment (ros_ws/benchmark_driver.sh gives
each run its own, localhost only).
"""

from __future__ import annotations

import argparse
import itertools
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState

from arash_dynamics.ros_common import STREAM_QOS, make_joint_state, stamp_to_ns

_READY = re.compile(r"EMULATOR READY port=(\d+)")
FIGURES = ("receive_to_publish", "wakeup", "process", "servo_to_send", "dds_to_send")


class BenchmarkError(RuntimeError):
    """A process of the benchmark did not start or died; the message says which and why."""


@dataclass
class RunResult:
    """Figures of one configuration (lists: one value per 1 s diagnostics window)."""

    label: str
    windows: dict[str, list[float]] = field(default_factory=dict)
    rate: list[float] = field(default_factory=list)
    freshness_1: list[float] = field(default_factory=list)
    counters: dict[str, str] = field(default_factory=dict)
    answered: int = 0

    def median(self, key: str) -> float:
        values = self.windows.get(key, [])
        return float(np.median(values)) if values else float("nan")

    def worst(self, key: str) -> float:
        values = self.windows.get(key, [])
        return float(np.max(values)) if values else float("nan")


class _Process:
    """A child process in its own process group; its output goes to a log file."""

    def __init__(self, cmd: list[str], log: Path):
        self.log_path = log
        self._log = open(log, "wb")
        self.proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT, start_new_session=True)

    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> None:
        for sig, wait in ((signal.SIGINT, 10.0), (signal.SIGKILL, 3.0)):
            if not self.alive():
                break
            try:
                os.killpg(self.proc.pid, sig)
                self.proc.wait(wait)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                continue
        self._log.close()

    def __enter__(self) -> "_Process":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


class _StandIn:
    """Controller stand-in and /diagnostics reader, in this process."""

    def __init__(self, context, namespace: str, flood_hz: float):
        self.node = rclpy.create_node("driver_benchmark", context=context)
        self.namespace = namespace
        self.lock = threading.Lock()
        self.diagnostics: list[dict[str, str]] = []
        self.answered = 0
        self.recording = False
        self.servo = self.node.create_publisher(JointState, f"{namespace}/servo_jf", STREAM_QOS)
        self.node.create_subscription(JointState, f"{namespace}/measured_js", self._on_measured, STREAM_QOS)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)
        self._stop = threading.Event()
        self._flood = threading.Thread(target=self._flood_loop, args=(flood_hz,), daemon=True) if flood_hz > 0 else None
        if self._flood is not None:
            self._flood.start()

    def _on_measured(self, msg: JointState) -> None:
        self.servo.publish(make_joint_state(stamp_to_ns(msg.header.stamp), effort=(0.0, 0.0, 0.0)))
        self.answered += 1

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == f"{self.namespace}/driver" and self.recording:
                with self.lock:
                    self.diagnostics.append({kv.key: kv.value for kv in status.values})

    def _flood_loop(self, rate_hz: float) -> None:
        burst = max(1, int(rate_hz / 100))    # 100 bursts per second
        while not self._stop.wait(0.01):
            for _ in range(burst):
                self.servo.publish(make_joint_state(1, effort=(0.0, 0.0, 0.0)))

    def close(self) -> None:
        self._stop.set()
        if self._flood is not None:
            self._flood.join(2.0)
        self.node.destroy_node()


def _wait(predicate, timeout: float, what: str, process: _Process | None = None) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        if process is not None and not process.alive():
            raise BenchmarkError(f"{what}: the process died:\n{process.output()[-2000:]}")
        time.sleep(0.05)
    raise BenchmarkError(f"{what}: not within {timeout:.0f} s")


def run_once(*, executor: str, flood_hz: float, switch_interval: float, priority: int, duration: float,
             warmup: float, workdir: Path) -> RunResult:
    """One configuration: emulator + driver processes, stand-in here; figures from /diagnostics."""
    label = f"{executor:6s} flood={flood_hz:5.0f}/s switch={switch_interval * 1e3:.1f}ms prio={priority}"
    namespace = f"/bench{os.getpid()}"
    tag = re.sub(r"[^a-z0-9]+", "_", label.lower())
    python = sys.executable
    with _Process([python, "-m", "arash_driver.emulator", "--port", "0", "--quiet"], workdir / f"emulator_{tag}.log") as emu:
        _wait(lambda: _READY.search(emu.output()) is not None, 60, "emulator READY", emu)
        port = _READY.search(emu.output()).group(1)  # type: ignore[union-attr]
        driver_cmd = [python, "-m", "arash_driver.driver_node", "--executor", executor,
                      "--switch-interval", str(switch_interval), "--ros-args", "-r", f"__ns:={namespace}",
                      "-p", f"board_port:={port}", "-p", f"receive_thread_priority:={priority}"]
        with _Process(driver_cmd, workdir / f"driver_{tag}.log") as driver:
            context = rclpy.Context()
            rclpy.init(context=context)
            stand_in = _StandIn(context, namespace, flood_hz)
            spinner = SingleThreadedExecutor(context=context)
            spinner.add_node(stand_in.node)
            thread = threading.Thread(target=spinner.spin, daemon=True)
            thread.start()
            try:
                _wait(lambda: stand_in.answered > 500, 120, "driver streaming measured_js", driver)
                time.sleep(warmup)
                stand_in.recording = True
                started = time.monotonic()
                while time.monotonic() - started < duration:
                    time.sleep(1.0)
                    if not driver.alive():
                        raise BenchmarkError(f"driver died:\n{driver.output()[-2000:]}")
                    print(f"  {label}: {time.monotonic() - started:4.0f}/{duration:.0f} s, "
                          f"{len(stand_in.diagnostics)} diagnostics windows", file=sys.stderr, flush=True)
                stand_in.recording = False
                with stand_in.lock:
                    windows = list(stand_in.diagnostics)
            finally:
                spinner.shutdown(timeout_sec=2.0)
                stand_in.close()
                rclpy.try_shutdown(context=context)
                thread.join(5.0)
    result = RunResult(label=label, answered=stand_in.answered)
    for key in FIGURES:
        for suffix in ("p50", "p99"):
            values = [float(w[f"{key}_{suffix}_us"]) for w in windows if w.get(f"{key}_{suffix}_us")]
            result.windows[f"{key}_{suffix}"] = values
    result.rate = [float(w["rate_hz"]) for w in windows if "rate_hz" in w]
    result.freshness_1 = [float(w["freshness_1_fraction"]) for w in windows if "freshness_1_fraction" in w]
    result.counters = windows[-1] if windows else {}
    return result


# ---------------------------------------------------------------- the executor-polled alternative
def timer_probe(executor: str, namespace: str, seconds: float) -> dict[str, float]:
    """Run in a child process: a 1 kHz timer on ``executor`` with a ``servo_jf`` subscription
    (which the flood loads), as an executor-driven UDP poll would be; how late each tick runs
    relative to its 1 ms grid [us]. The lower bound of what such a design adds per STATE."""
    from rclpy.experimental import EventsExecutor
    from rclpy.executors import MultiThreadedExecutor

    rclpy.init()
    node = rclpy.create_node("timer_probe")
    node.create_subscription(JointState, f"{namespace}/servo_jf", lambda _msg: None, STREAM_QOS)
    stamps: list[int] = []
    node.create_timer(0.001, lambda: stamps.append(time.monotonic_ns()))
    spinner = {"single": SingleThreadedExecutor, "multi": MultiThreadedExecutor, "events": EventsExecutor}[executor]()
    spinner.add_node(node)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        spinner.spin_once(timeout_sec=0.05)
    node.destroy_node()
    rclpy.try_shutdown()
    ticks = np.array(stamps[len(stamps) // 10:], dtype=np.int64)   # after a warm-up
    if ticks.size < 10:
        return {"p50": float("nan"), "p99": float("nan"), "rate": 0.0}
    grid = ticks[0] + 1_000_000 * np.round((ticks - ticks[0]) / 1e6)
    late = (ticks - grid) / 1e3
    late -= late.min()
    return {"p50": float(np.percentile(late, 50)), "p99": float(np.percentile(late, 99)),
            "rate": float(ticks.size / ((ticks[-1] - ticks[0]) / 1e9))}


def run_timer_probe(*, executor: str, flood_hz: float, seconds: float) -> dict[str, float]:
    """The timer probe in a child process, with this process flooding its subscription."""
    import json

    namespace = f"/probe{os.getpid()}"
    context = rclpy.Context()
    rclpy.init(context=context)
    stand_in = _StandIn(context, namespace, flood_hz)
    try:
        out = subprocess.run([sys.executable, "-m", "arash_driver.benchmark_driver", "--timer-probe",
                              f"{executor},{namespace},{seconds}"], capture_output=True, text=True, timeout=seconds + 60)
    finally:
        stand_in.close()
        rclpy.try_shutdown(context=context)
    lines = [line for line in out.stdout.splitlines() if line.startswith("{")]
    if out.returncode != 0 or not lines:
        raise BenchmarkError(f"timer probe failed: {out.stderr[-1000:]}")
    return json.loads(lines[-1])


def _floats(text: str) -> list[float]:
    try:
        return [float(item) for item in text.split(",") if item.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of numbers") from None


def _executors(text: str) -> list[str]:
    names = [item.strip() for item in text.split(",") if item.strip()]
    bad = [n for n in names if n not in ("single", "multi", "events")]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"executors must be from single, multi, events; got {text!r}")
    return names


def print_table(results: list[RunResult]) -> None:
    header = (f"{'configuration':44s} {'rate':>5s} | {'recv->pub p50':>13s} {'p99':>6s} {'worst':>6s} | "
              f"{'wakeup p50':>10s} {'p99':>6s} | {'process p50':>11s} {'p99':>6s} | "
              f"{'servo->send p50':>15s} {'p99':>6s} {'worst':>6s} | {'dds->send p50':>13s} {'p99':>6s} | "
              f"{'fresh=1':>7s}")
    print(header)
    print("-" * len(header))
    for r in results:
        print(
            f"{r.label:44s} {np.median(r.rate) if r.rate else float('nan'):5.0f} | "
            f"{r.median('receive_to_publish_p50'):13.0f} {r.median('receive_to_publish_p99'):6.0f} "
            f"{r.worst('receive_to_publish_p99'):6.0f} | "
            f"{r.median('wakeup_p50'):10.0f} {r.median('wakeup_p99'):6.0f} | "
            f"{r.median('process_p50'):11.0f} {r.median('process_p99'):6.0f} | "
            f"{r.median('servo_to_send_p50'):15.0f} {r.median('servo_to_send_p99'):6.0f} "
            f"{r.worst('servo_to_send_p99'):6.0f} | "
            f"{r.median('dds_to_send_p50'):13.0f} {r.median('dds_to_send_p99'):6.0f} | "
            f"{np.median(r.freshness_1) if r.freshness_1 else float('nan'):7.3f}"
        )
    print("(us; p50/p99: median over 1 s windows; worst: the largest 1 s p99; recv->pub = wakeup (kernel receive "
          "timestamp -> receive thread running) + process (the driver's work); dds->send: not available with the "
          "events executor; fresh=1: share of ticks whose command was computed from the previous tick's sample)")


def plot(results: list[RunResult], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 0.5 * len(results) + 2.5), sharey=True)
    labels = [r.label for r in results]
    y = np.arange(len(results))
    for ax, key in zip(axes, ("receive_to_publish", "servo_to_send")):
        ax.barh(y - 0.2, [r.median(f"{key}_p50") for r in results], 0.4, label="p50")
        ax.barh(y + 0.2, [r.median(f"{key}_p99") for r in results], 0.4, label="p99")
        ax.axvline(200, color="k", linestyle="--", linewidth=1, label="target p99 200 us")
        ax.set_xlabel(f"{key} [us]")
        ax.legend(loc="lower right")
    axes[0].set_yticks(y, labels, fontsize=8)
    fig.suptitle("driver latency at 1 kHz against the emulator (median of 1 s windows)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="benchmark_driver", description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=10.0, help="s recorded per configuration (default 10)")
    parser.add_argument("--warmup", type=float, default=2.0, help="s before recording (default 2)")
    parser.add_argument("--executors", type=_executors, default=["single", "multi", "events"])
    parser.add_argument("--flood-hz", type=_floats, default=[0.0, 2000.0],
                        help="extra servo_jf messages per second as DDS load (comma list, default 0,2000)")
    parser.add_argument("--switch-interval", type=_floats, default=[0.005],
                        help="driver's sys.setswitchinterval [s] (comma list, default 0.005 = Python's)")
    parser.add_argument("--priority", type=_floats, default=[0.0],
                        help="receive thread SCHED_FIFO priority, 0 = normal (comma list, default 0)")
    parser.add_argument("--plot", type=Path, default=None, help="write a PNG of the figures")
    parser.add_argument("--logs", type=Path, default=None, help="folder for the process logs (default: a temp dir)")
    parser.add_argument("--timer-probes", action="store_true",
                        help="also measure a 1 kHz executor timer (the executor-polled alternative) per executor and flood")
    parser.add_argument("--timer-probe", default=None, help=argparse.SUPPRESS)   # child-process mode
    options = parser.parse_args(argv)
    if options.timer_probe:
        import json

        executor, namespace, seconds = options.timer_probe.split(",")
        print(json.dumps(timer_probe(executor, namespace, float(seconds))))
        return 0
    workdir = options.logs or Path(tempfile.mkdtemp(prefix="benchmark_driver_"))
    workdir.mkdir(parents=True, exist_ok=True)
    print(f"benchmark_driver: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}, logs in {workdir}",
          file=sys.stderr)
    results = []
    combos = list(itertools.product(options.executors, options.flood_hz, options.switch_interval, options.priority))
    for index, (executor, flood, switch, priority) in enumerate(combos, 1):
        print(f"[{index}/{len(combos)}] executor={executor} flood={flood:.0f}/s switch={switch}s priority={priority:.0f}",
              file=sys.stderr, flush=True)
        try:
            results.append(run_once(executor=executor, flood_hz=flood, switch_interval=switch, priority=int(priority),
                                    duration=options.duration, warmup=options.warmup, workdir=workdir))
        except BenchmarkError as exc:
            print(f"  failed: {exc}", file=sys.stderr)
    probes = []
    if options.timer_probes:
        for executor, flood in itertools.product(options.executors, options.flood_hz):
            print(f"timer probe: executor={executor} flood={flood:.0f}/s", file=sys.stderr, flush=True)
            try:
                probes.append((executor, flood, run_timer_probe(executor=executor, flood_hz=flood, seconds=options.duration)))
            except (BenchmarkError, subprocess.TimeoutExpired) as exc:
                print(f"  failed: {exc}", file=sys.stderr)
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at the end")
    print_table(results)
    if probes:
        print("\nexecutor-polled alternative: a 1 kHz timer's lateness on its grid [us] (a lower bound of what "
              "polling the socket from the executor adds per STATE)")
        for executor, flood, figures in probes:
            print(f"  {executor:6s} flood={flood:5.0f}/s  rate {figures['rate']:6.0f} Hz  p50 {figures['p50']:7.0f}  "
                  f"p99 {figures['p99']:7.0f}")
    if options.plot is not None and results:
        plot(results, options.plot)
        print(f"plot: {options.plot}")
    return 0 if results else 1


if __name__ == "__main__":
    raise SystemExit(main())
