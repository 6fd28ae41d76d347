"""Recorder load benchmark, and the load publisher the recorder tests use.

``python -m arash_control.bag_benchmark [--duration 600] [--rate 1000] [--topics 3] [--storage mcap]
[--console]`` starts a recorder process and a load publisher process (``--topics`` JointState topics at
``--rate`` Hz each, ``STREAM_QOS``, every message numbered; with ``--console`` also the console on
the emulator, enabled, tracking, whose topics are recorded too), stops the recorder with SIGINT, reads
the bag back and prints, per topic, messages published, in the bag, missing, duplicated, and the
recorder's CPU time and queue high-water mark. Not a test: the figures depend on the machine.

``python -m arash_control.bag_benchmark publish --ns NS --rate HZ --count N --topics K`` is the
publisher alone: it waits until each topic has ``--wait-subscribers`` subscribers, publishes N
messages per topic (``position[0]`` = the message's number, header stamp = the wall clock), prints
``PUBLISHED <topic> <count>`` per topic and lingers ``--linger`` s so reliable delivery can finish.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from . import bagio

LOAD_TOPIC_PREFIX = "load_js_"


def load_topics(namespace: str, count: int) -> list[str]:
    """Absolute names of the load publisher's topics."""
    return [f"{namespace.rstrip('/')}/{LOAD_TOPIC_PREFIX}{i}" for i in range(count)]


def publish(args: argparse.Namespace) -> int:
    """The load publisher (rclpy)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from arash_dynamics.ros_common import STREAM_QOS, make_joint_state

    rclpy.init()
    node = Node("bag_load_publisher")
    publishers = [node.create_publisher(JointState, topic, STREAM_QOS) for topic in load_topics(args.ns, args.topics)]
    sent = [0] * len(publishers)
    try:
        deadline = time.monotonic() + args.wait_timeout
        while min(p.get_subscription_count() for p in publishers) < args.wait_subscribers:
            if time.monotonic() > deadline:
                print("publish: timed out waiting for subscribers", file=sys.stderr)
                return 1
            time.sleep(0.01)  # graph discovery has no event to wait on in rclpy
        time.sleep(args.settle)
        print(f"PUBLISHING {len(publishers)} topics", flush=True)
        period = 1.0 / args.rate
        start = time.monotonic()
        for index in range(args.count):
            target = start + index * period
            delay = target - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            now_ns = time.time_ns()
            for k, publisher in enumerate(publishers):
                publisher.publish(make_joint_state(now_ns, position=(float(index), float(k), 0.0)))
                sent[k] += 1
        elapsed = time.monotonic() - start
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


def _start(work: Path, name: str, cmd: list[str], children: dict[str, subprocess.Popen]) -> subprocess.Popen:
    log = (work / f"{name}.log").open("wb")
    children[name] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    return children[name]


def _stop(process: subprocess.Popen, timeout: float = 60.0) -> None:
    for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        if process.poll() is not None:
            return
        os.killpg(process.pid, sig)
        try:
            process.wait(wait)
        except subprocess.TimeoutExpired:
            continue


def _wait_log(path: Path, needle: str, timeout: float) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        text = path.read_text(errors="replace") if path.exists() else ""
        if needle in text:
            return text
        time.sleep(0.05)
    raise RuntimeError(f"no '{needle}' in {path} after {timeout} s")


def _start_console(work: Path, ns: str, children: dict[str, subprocess.Popen]) -> None:
    """Emulator (real time), driver, dynamics node, controller (track) in ``ns``; enabled."""
    py = [sys.executable, "-P", "-m"]
    ros = ["--ros-args", "-r", f"__ns:={ns}"]
    _start(work, "emulator", py + ["arash_driver.emulator", "--port", "0"], children)
    port = _wait_log(work / "emulator.log", "EMULATOR READY", 60).split("EMULATOR READY port=")[1].split()[0]
    _start(work, "driver", py + ["arash_driver.driver_node"] + ros + ["-p", f"board_port:={port}"], children)
    _start(work, "dynamics", py + ["arash_dynamics.dynamics_node"] + ros, children)
    _start(work, "controller", py + ["arash_control.controller_node"] + ros + ["-p", "mode:=track"], children)
    _wait_log(work / "controller.log", "controller on", 120)

    import rclpy
    from std_srvs.srv import Trigger

    rclpy.init()
    node = rclpy.create_node("bag_benchmark_enable")
    try:
        client = node.create_client(Trigger, f"{ns}/enable")
        for _ in range(10):  # the link may need a moment (or a reset) on a loaded machine
            if not client.wait_for_service(timeout_sec=30.0):
                raise RuntimeError(f"{ns}/enable not available")
            future = client.call_async(Trigger.Request())
            rclpy.spin_until_future_complete(node, future, timeout_sec=10.0)
            if future.done() and future.result().success:
                print(f"bag_benchmark: console enabled: {future.result().message}", file=sys.stderr)
                return
            reset = node.create_client(Trigger, f"{ns}/reset_fault")
            if reset.wait_for_service(timeout_sec=5.0):
                rclpy.spin_until_future_complete(node, reset.call_async(Trigger.Request()), timeout_sec=10.0)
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
    children: dict[str, subprocess.Popen] = {}
    recorded = list(topics)
    if args.console:
        from .bag_recorder import DEFAULT_TOPICS, resolve_topic

        recorded += [resolve_topic(t, args.ns) for t in DEFAULT_TOPICS]
    recorder = _start(
        work, "recorder",
        [sys.executable, "-P", "-m", "arash_control.bag_recorder", "--output", str(bag), "--storage", args.storage,
         "--ns", args.ns, *recorded],
        children,
    )
    publisher = None
    recorder_cpu = float("nan")
    try:
        _wait_log(work / "recorder.log", "RECORDER READY", 60)
        if args.console:
            _start_console(work, args.ns, children)
        print(f"bag_benchmark: publishing {args.topics} x {args.rate:g} Hz for {args.duration:g} s (logs in {work})", file=sys.stderr)
        cpu_start = _process_cpu(recorder.pid)
        publisher = subprocess.run(
            [sys.executable, "-P", "-m", "arash_control.bag_benchmark", "publish", "--ns", args.ns,
             "--rate", str(args.rate), "--count", str(count), "--topics", str(args.topics), "--linger", "2"],
            capture_output=True, text=True, timeout=args.duration * 3 + 120,
        )
        recorder_cpu = _process_cpu(recorder.pid) - cpu_start
    finally:
        for name in ("controller", "driver", "dynamics", "emulator", "recorder"):
            if name in children:
                _stop(children[name], 120.0 if name == "recorder" else 20.0)
    print(publisher.stdout if publisher else "", end="")
    published = {}
    for line in (publisher.stdout if publisher else "").splitlines():
        if line.startswith("PUBLISHED "):
            _, topic, n = line.split()
            published[topic] = int(n)
    seen: dict[str, list[int]] = {t: [] for t in topics}
    for msg in bagio.iter_raw(bag, topics):
        seen[msg.topic].append(int(bagio.deserialize(msg).position[0]))
    print(f"\nrecorder benchmark: {args.topics} topics x {args.rate:g} Hz x {args.duration:g} s, storage {args.storage}"
          + (", console running (emulator, driver, dynamics node, controller; recorded too)" if args.console else ""))
    print(f"{'topic':<32}{'published':>12}{'in bag':>12}{'missing':>10}{'duplicated':>12}")
    total_missing = 0
    for topic in topics:
        numbers = seen[topic]
        unique = set(numbers)
        missing = published.get(topic, 0) - len(unique)
        total_missing += missing
        print(f"{topic:<32}{published.get(topic, 0):>12}{len(numbers):>12}{missing:>10}{len(numbers) - len(unique):>12}")
    info = bagio.bag_info(bag)
    if args.console:
        for topic in sorted(set(recorded) - set(topics)):
            if topic in info.topics:
                print(f"{topic:<32}{'':>12}{info.topics[topic].count:>12}")
    log = (work / "recorder.log").read_text(errors="replace")
    print("\n".join(line for line in log.splitlines() if "high-water" in line or "sequence gaps" in line))
    print(f"recorder CPU {recorder_cpu:.1f} s over the {args.duration:g} s of publishing "
          f"({100 * recorder_cpu / args.duration:.0f} % of one core)")
    print(f"bag: {bag} ({sum(f.stat().st_size for f in bag.iterdir()) / 1e6:.1f} MB); logs in {work}")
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
        parser.add_argument("--settle", type=float, default=0.5, help="s after the subscribers are matched")
        parser.add_argument("--linger", type=float, default=1.0)
        return publish(parser.parse_args(argv[1:]))
    parser = argparse.ArgumentParser(prog="bag_benchmark", description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=600.0, help="s of publishing (default 600)")
    parser.add_argument("--rate", type=float, default=1000.0, help="Hz per topic (default 1000)")
    parser.add_argument("--topics", type=int, default=3)
    parser.add_argument("--storage", choices=bagio.STORAGE_CHOICES, default=bagio.DEFAULT_STORAGE)
    parser.add_argument("--ns", default="/arash_bench")
    parser.add_argument("--console", action="store_true", help="also run the console (emulator, driver, dynamics, controller) and record it")
    return benchmark(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
