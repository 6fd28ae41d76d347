"""Recorder load benchmark, and the load publisher the recorder tests use.

``python -m arash_control.session.tools.bag_benchmark [--duration 600] [--rate 1000] [--topics 3] [--storage mcap]
[--console]`` starts a recorder process and a load publisher process (``--topics`` JointState topics at
``--rate`` Hz each, ``STREAM_QOS``, every message numbered; with ``--console`` also the console on
the emulator, enabled, tracking, whose topics are recorded too), stops the recorder with SIGINT, reads
the bag back and prints, per topic, messages published, in the bag, missing, duplicated, and the
recorder's CPU time and queue high-water mark. Not a test: the figures depend on the machine.

``python -m arash_control.session.tools.bag_benchmark publish --ns NS --rate HZ --count N --topics K`` is the
publisher alone: it waits until each topic has ``--wait-subscribers`` subscribers, publishes N
messages per topic (``position[0]`` = the message's number, header stamp = the wall clock), prints
``PUBLISHED <topic> <count>`` per topic and lingers ``--linger`` s so reliable delivery can finish.
"""

from __future__ import annotations

import argparse
import gc
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from arash_dynamics.processes import die_with_parent, stop_process_group

from ..bag_metadata import DEFAULT_STORAGE, STORAGE_CHOICES
from ..bag_reader import bag_info, deserialize, iter_raw

LOAD_TOPIC_PREFIX = "load_js_"


def load_topics(namespace: str, count: int) -> list[str]:
    """Absolute names of the load publisher's topics."""
    return [f"{namespace.rstrip('/')}/{LOAD_TOPIC_PREFIX}{i}" for i in range(count)]


def publish_paced(publish_one: Callable[[int], None], *, rate: float, count: int) -> float:
    """Call ``publish_one(index)`` for index 0..count-1 at ``rate`` Hz of wall time (each call
    on its slot, none skipped when late); returns the seconds it took."""
    period = 1.0 / rate
    start = time.monotonic()
    for index in range(count):
        delay = start + index * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        publish_one(index)
    return time.monotonic() - start


def publish(args: argparse.Namespace) -> int:
    """The load publisher (rclpy)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from arash_dynamics.ros_common import STREAM_QOS, make_joint_state, qos_with_depth

    rclpy.init()
    node = Node("bag_load_publisher")
    qos = qos_with_depth(STREAM_QOS, args.depth) if args.depth else STREAM_QOS
    publishers = [
        node.create_publisher(JointState, topic, qos)
        for topic in load_topics(args.ns, args.topics)
    ]
    sent = [0] * len(publishers)
    gc.freeze()  # see bag_recorder.main: full collections would pause the 1 kHz loop
    try:
        deadline = time.monotonic() + args.wait_timeout
        while min(p.get_subscription_count() for p in publishers) < args.wait_subscribers:
            if time.monotonic() > deadline:
                print("publish: timed out waiting for subscribers", file=sys.stderr)
                return 1
            time.sleep(0.01)  # graph discovery has no event to wait on in rclpy
        time.sleep(args.settle)
        print(f"PUBLISHING {len(publishers)} topics", flush=True)

        def publish_all(index: int) -> None:
            now_ns = time.time_ns()
            for k, publisher in enumerate(publishers):
                publisher.publish(make_joint_state(now_ns, position=(float(index), float(k), 0.0)))
                sent[k] += 1

        elapsed = publish_paced(publish_all, rate=args.rate, count=args.count)
        for publisher, count in zip(publishers, sent):
            print(f"PUBLISHED {publisher.topic_name} {count}", flush=True)
        print(f"publish: {args.count} x {len(publishers)} messages in {elapsed:.3f} s", flush=True)
        time.sleep(args.linger)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _process_cpu(pid: int) -> float:
    """CPU time [s] (user + system) a running process has used, from /proc; nan if unknown."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Processes:
    """Child processes of a benchmark or fixture run: each in its own session, its output in
    ``<work>/<name>.log``; :meth:`stop_all` (also on leaving a ``with`` block) ends them all."""

    def __init__(self, work: Path):
        self.work = work
        self.children: dict[str, subprocess.Popen] = {}

    def __enter__(self) -> "Processes":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.stop_all()

    def start(self, name: str, cmd: list[str]) -> subprocess.Popen:
        with (self.work / f"{name}.log").open("wb") as log:
            self.children[name] = subprocess.Popen(
                cmd,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                preexec_fn=die_with_parent,
            )
        return self.children[name]

    def log(self, name: str) -> str:
        path = self.work / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def wait_log(self, name: str, needle: str, timeout: float) -> str:
        """The log once it holds ``needle``.

        Raises:
            RuntimeError: the process ended, or ``timeout`` s passed, without it.
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            text = self.log(name)
            if needle in text:
                return text
            if self.children[name].poll() is not None:
                raise RuntimeError(
                    f"{name} exited (code {self.children[name].returncode}):\n{text}"
                )
            time.sleep(0.05)  # a log file has no event to wait on
        raise RuntimeError(f"{name}: no '{needle}' after {timeout} s:\n{self.log(name)}")

    def stop(self, name: str, timeout: float = 20.0) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL to the process group; returns the exit code."""
        return stop_process_group(self.children[name], timeout, term_wait=5.0, kill_wait=5.0)

    def stop_all(self, order: Sequence[str] = (), timeout: float = 20.0) -> dict[str, int | None]:
        """Stop ``order`` first, in that order, then the rest (newest first)."""
        names = [n for n in order if n in self.children] + [
            n for n in reversed(self.children) if n not in order
        ]
        return {name: self.stop(name, timeout) for name in names}


def call_trigger(node, service: str, timeout: float = 20.0, *, client=None) -> str:
    """Call a ``std_srvs/Trigger`` service; its message. ``client``: one made (and discovered)
    beforehand, so that the call goes out at once; else a new one is made and destroyed.

    Raises:
        RuntimeError: the service is not there, does not answer, or answers failure.
    """
    from std_srvs.srv import Trigger

    from arash_dynamics.ros_common import call_trigger as call

    own = client is None
    client = node.create_client(Trigger, service) if own else client
    try:
        ok, message = call(client, timeout, node=node)
        if not ok:
            raise RuntimeError(f"{service} failed: {message}")
        return message
    finally:
        if own:
            node.destroy_client(client)


def start_console(processes: Processes, ns: str) -> None:
    """Emulator (real time), driver, dynamics node, controller (track) in ``ns``; enabled."""
    import rclpy

    py = [sys.executable, "-P", "-m"]
    ros = ["--ros-args", "-r", f"__ns:={ns}"]
    processes.start("emulator", py + ["arash_driver.emulator", "--port", "0"])
    port = (
        processes.wait_log("emulator", "EMULATOR READY", 60)
        .split("EMULATOR READY port=")[1]
        .split()[0]
    )
    processes.start(
        "driver", py + ["arash_driver.driver_node"] + ros + ["-p", f"board_port:={port}"]
    )
    processes.start("dynamics", py + ["arash_dynamics.dynamics_node"] + ros)
    processes.start(
        "controller", py + ["arash_control.controller_node"] + ros + ["-p", "mode:=track"]
    )
    processes.wait_log("controller", "controller on", 120)
    rclpy.init()
    node = rclpy.create_node("bag_benchmark_enable")
    try:
        for _ in range(10):  # the link may need a moment (or a reset) on a loaded machine
            try:
                print(
                    f"bag_benchmark: console enabled: {call_trigger(node, f'{ns}/enable')}",
                    file=sys.stderr,
                )
                return
            except RuntimeError as exc:
                print(f"bag_benchmark: {exc}; resetting", file=sys.stderr)
                try:
                    call_trigger(node, f"{ns}/reset_fault")
                except RuntimeError:
                    pass
            time.sleep(1.0)
        raise RuntimeError("the console could not be enabled")
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def benchmark(args: argparse.Namespace) -> int:
    """Recorder + load publisher (+ the console); prints the loss table."""
    work = Path(tempfile.mkdtemp(prefix="arash-bag-bench-"))
    bag = work / "bench"
    topics = load_topics(args.ns, args.topics)
    count = int(round(args.duration * args.rate))
    recorded = list(topics)
    if args.console:
        from ..bag_recorder import DEFAULT_TOPICS, resolve_topic

        recorded += [resolve_topic(t, args.ns) for t in DEFAULT_TOPICS]
    publisher = None
    recorder_cpu = float("nan")
    with Processes(work) as processes:
        recorder = processes.start(
            "recorder",
            [
                sys.executable,
                "-P",
                "-m",
                "arash_control.session.bag_recorder",
                "--output",
                str(bag),
                "--storage",
                args.storage,
                "--ns",
                args.ns,
                *recorded,
            ],
        )
        try:
            processes.wait_log("recorder", "RECORDER READY", 60)
            if args.console:
                start_console(processes, args.ns)
            print(
                f"bag_benchmark: publishing {args.topics} x {args.rate:g} Hz for {args.duration:g} s (logs in {work})",
                file=sys.stderr,
            )
            cpu_start = _process_cpu(recorder.pid)
            publisher = subprocess.run(
                [
                    sys.executable,
                    "-P",
                    "-m",
                    "arash_control.session.tools.bag_benchmark",
                    "publish",
                    "--ns",
                    args.ns,
                    "--rate",
                    str(args.rate),
                    "--count",
                    str(count),
                    "--topics",
                    str(args.topics),
                    "--linger",
                    "2",
                    "--depth",
                    str(args.publisher_depth),
                ],
                capture_output=True,
                text=True,
                timeout=args.duration * 3 + 120,
            )
            recorder_cpu = _process_cpu(recorder.pid) - cpu_start
        finally:
            for name in ("controller", "driver", "dynamics", "emulator"):
                if name in processes.children:
                    processes.stop(name)
            processes.stop("recorder", 120.0)  # last, and with time to write what is queued
    print(publisher.stdout if publisher else "", end="")
    published = {}
    for line in (publisher.stdout if publisher else "").splitlines():
        if line.startswith("PUBLISHED "):
            _, topic, n = line.split()
            published[topic] = int(n)
    seen: dict[str, list[int]] = {t: [] for t in topics}
    for msg in iter_raw(bag, topics):
        seen[msg.topic].append(int(deserialize(msg).position[0]))
    print(
        f"\nrecorder benchmark: {args.topics} topics x {args.rate:g} Hz x {args.duration:g} s, storage {args.storage}, "
        f"publisher depth {args.publisher_depth or 'STREAM_QOS (100)'}"
        + (
            ", console running (emulator, driver, dynamics node, controller; recorded too)"
            if args.console
            else ""
        )
    )
    print(f"{'topic':<32}{'published':>12}{'in bag':>12}{'missing':>10}{'duplicated':>12}")
    total_missing = 0
    for topic in topics:
        numbers = seen[topic]
        unique = set(numbers)
        missing = published.get(topic, 0) - len(unique)
        total_missing += missing
        print(
            f"{topic:<32}{published.get(topic, 0):>12}{len(numbers):>12}{missing:>10}{len(numbers) - len(unique):>12}"
        )
    info = bag_info(bag)
    if args.console:
        for topic in sorted(set(recorded) - set(topics)):
            if topic in info.topics:
                print(f"{topic:<32}{'':>12}{info.topics[topic].count:>12}")
    log = (work / "recorder.log").read_text(errors="replace")
    print(
        "\n".join(
            line
            for line in log.splitlines()
            if "high-water" in line or "sequence gaps" in line or "pauses" in line
        )
    )
    print(
        f"recorder CPU {recorder_cpu:.1f} s over the {args.duration:g} s of publishing "
        f"({100 * recorder_cpu / args.duration:.0f} % of one core)"
    )
    print(
        f"bag: {bag} ({sum(f.stat().st_size for f in bag.iterdir()) / 1e6:.1f} MB); logs in {work}"
    )
    print(f"LOSS total_missing={total_missing} of {sum(published.values())}")
    return 0 if total_missing == 0 and published else 1


def main(args: list[str] | None = None) -> int:
    argv = sys.argv[1:] if args is None else args
    if argv[:1] == ["publish"]:
        parser = argparse.ArgumentParser(prog="bag_benchmark publish")
        parser.add_argument("--ns", default="/arash")
        parser.add_argument("--rate", type=float, default=1000.0)
        parser.add_argument("--count", type=int, default=3000)
        parser.add_argument("--topics", type=int, default=3)
        parser.add_argument("--wait-subscribers", type=int, default=1)
        parser.add_argument("--wait-timeout", type=float, default=30.0)
        parser.add_argument(
            "--settle", type=float, default=0.5, help="s after the subscribers are matched"
        )
        parser.add_argument("--linger", type=float, default=1.0)
        parser.add_argument(
            "--depth", type=int, default=0, help="publisher history depth (0: STREAM_QOS, 100)"
        )
        return publish(parser.parse_args(argv[1:]))
    parser = argparse.ArgumentParser(prog="bag_benchmark", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--duration", type=float, default=600.0, help="s of publishing (default 600)"
    )
    parser.add_argument("--rate", type=float, default=1000.0, help="Hz per topic (default 1000)")
    parser.add_argument("--topics", type=int, default=3)
    parser.add_argument("--storage", choices=STORAGE_CHOICES, default=DEFAULT_STORAGE)
    parser.add_argument("--ns", default="/arash_bench")
    parser.add_argument(
        "--publisher-depth",
        type=int,
        default=0,
        help="the load publishers' history depth (0: STREAM_QOS, 100)",
    )
    parser.add_argument(
        "--console",
        action="store_true",
        help="also run the console (emulator, driver, dynamics, controller) and record it",
    )
    return benchmark(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
