"""Recorder load benchmark, and the load publisher the recorder tests use.

``python -m arash_control.bag_benchmark [--duration 600] [--rate 1000] [--topics 3] [--storage mcap]``
starts a recorder process and a load publisher process (``--topics`` JointState topics at
``--rate`` Hz each, ``STREAM_QOS``, every message numbered), stops the recorder with SIGINT, reads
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
import resource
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


def benchmark(args: argparse.Namespace) -> int:
    """Recorder + load publisher; prints the loss table."""
    work = Path(tempfile.mkdtemp(prefix="arash-bag-bench-"))
    bag = work / "bench"
    topics = load_topics(args.ns, args.topics)
    count = int(round(args.duration * args.rate))
    env = dict(os.environ)
    recorder_log = (work / "recorder.log").open("wb")
    recorder = subprocess.Popen(
        [sys.executable, "-P", "-m", "arash_control.bag_recorder", "--output", str(bag), "--storage", args.storage,
         "--ns", args.ns, *topics],
        stdout=recorder_log, stderr=subprocess.STDOUT, env=env, start_new_session=True,
    )
    publisher = None
    try:
        publisher = subprocess.run(
            [sys.executable, "-P", "-m", "arash_control.bag_benchmark", "publish", "--ns", args.ns,
             "--rate", str(args.rate), "--count", str(count), "--topics", str(args.topics), "--linger", "2"],
            capture_output=True, text=True, env=env, timeout=args.duration * 3 + 120,
        )
    finally:
        recorder_cpu = _process_cpu(recorder.pid)
        os.killpg(recorder.pid, signal.SIGINT)
        try:
            recorder.wait(120)
        except subprocess.TimeoutExpired:
            os.killpg(recorder.pid, signal.SIGKILL)
            recorder.wait()
        recorder_log.close()
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    print(publisher.stdout if publisher else "", end="")
    published = {}
    for line in (publisher.stdout if publisher else "").splitlines():
        if line.startswith("PUBLISHED "):
            _, topic, n = line.split()
            published[topic] = int(n)
    seen: dict[str, list[int]] = {t: [] for t in topics}
    for msg in bagio.iter_raw(bag, topics):
        seen[msg.topic].append(int(bagio.deserialize(msg).position[0]))
    print(f"\nrecorder benchmark: {args.topics} topics x {args.rate:g} Hz x {args.duration:g} s, storage {args.storage}")
    print(f"{'topic':<28}{'published':>12}{'in bag':>12}{'missing':>10}{'duplicated':>12}")
    total_missing = 0
    for topic in topics:
        numbers = seen[topic]
        unique = set(numbers)
        missing = published.get(topic, 0) - len(unique)
        total_missing += missing
        print(f"{topic:<28}{published.get(topic, 0):>12}{len(numbers):>12}{missing:>10}{len(numbers) - len(unique):>12}")
    log = (work / "recorder.log").read_text(errors="replace")
    tail = [line for line in log.splitlines() if "high-water" in line or "sequence gaps" in line]
    print("\n".join(tail))
    print(
        f"recorder CPU {recorder_cpu:.1f} s over {args.duration:g} s of publishing "
        f"({100 * recorder_cpu / args.duration:.0f} % of one core; includes start-up and the final flush); "
        f"all children: user {usage.ru_utime:.1f} s, system {usage.ru_stime:.1f} s"
    )
    print(f"bag: {bag} ({sum(f.stat().st_size for f in bag.iterdir()) / 1e6:.1f} MB), recorder log {work / 'recorder.log'}")
    print(f"LOSS total_missing={total_missing} of {sum(published.values())}")
    return 0 if total_missing == 0 else 1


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
    return benchmark(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
