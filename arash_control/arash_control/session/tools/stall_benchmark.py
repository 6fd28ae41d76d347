"""How many messages a stalled reliable reader loses, and why (a benchmark: prints, asserts nothing).

    python -m arash_control.session.tools.stall_benchmark [--rate 1000] [--history 1000] [--stall 0.5]
        [--every 2.0] [--duration 10]

One process publishes ``sensor_msgs/JointState`` at ``--rate`` Hz with STREAM_PUBLISHER_QOS and a
history of ``--history`` messages (the driver's ``measured_js_history``); a reader subprocess
(reliable, a very deep queue, like the bag recorder) is stopped with SIGSTOP for ``--stall`` s
every ``--every`` s, as a starved process on a loaded machine is. The reader counts what it got
by the publisher's sequence numbers (rmw MessageInfo), so every loss is one DDS did not repair.

What it shows on this machine (README, section bags): a stopped reader's receive queue holds
about 512 messages; the rest is repaired only if the writer still holds it when the reader
comes back, i.e. while ``stall * rate`` is below the history. Lock-step runs at 3-5 kHz, so
a 1000-message history covers only 0.2-0.3 s of stall there.

Run it with the project's environment and an own domain, e.g.
``source ros_ws/env.sh; ROS_DOMAIN_ID=91 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST python -m ...``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from arash_dynamics.ros_common import STREAM_PUBLISHER_QOS, make_joint_state, qos_with_depth

from .bag_benchmark import publish_paced

TOPIC = "/arash_stall_benchmark/js"
READER_QOS = QoSProfile(depth=1_000_000, reliability=ReliabilityPolicy.RELIABLE)
END_FRAME = "end"  # frame_id of the last message: the reader stops when it has it
READER_IDLE_S = 10.0  # the reader gives up this long after its last message


def _reader() -> int:
    """The reader subprocess: prints READY once subscribed, then one JSON line at the end."""
    rclpy.init()
    node = rclpy.create_node("stall_benchmark_reader")
    sequences: list[int] = []
    done = threading.Event()

    def on_message(msg: JointState, info: dict) -> None:
        sequences.append(int(info.get("publication_sequence_number", 0)))
        if msg.header.frame_id == END_FRAME:
            done.set()

    node.create_subscription(JointState, TOPIC, on_message, READER_QOS)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    print("READY", flush=True)
    last_count, last_change = 0, time.monotonic()
    try:
        while not done.is_set() and time.monotonic() - last_change < READER_IDLE_S:
            executor.spin_once(timeout_sec=0.1)
            if len(sequences) != last_count:
                last_count, last_change = len(sequences), time.monotonic()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        print(json.dumps({"sequences": sequences, "complete": done.is_set()}), flush=True)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _stall_loop(
    pid: int, stall: float, every: float, stop: threading.Event, count: list[int]
) -> None:
    """SIGSTOP the reader for ``stall`` s every ``every`` s until ``stop``; always resumes it."""
    while not stop.wait(every - stall):
        os.kill(pid, signal.SIGSTOP)
        try:
            count[0] += 1
            stop.wait(stall)
        finally:
            os.kill(pid, signal.SIGCONT)


def losses(sequences: list[int], published: int) -> tuple[int, int]:
    """(messages lost, longest run lost) from the sequence numbers a reader got, counted from
    the first it got to the last published (earlier ones precede its subscription)."""
    got = sorted(set(sequences))
    if not got:
        return published, published
    missing, longest = 0, 0
    for before, after in zip(got, got[1:] + [published + 1]):
        gap = after - before - 1
        missing += gap
        longest = max(longest, gap)
    return missing, longest


def main(args: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--rate", type=float, default=1000.0, help="messages per second (default %(default)s)"
    )
    parser.add_argument(
        "--history", type=int, default=1000, help="publisher history depth (default %(default)s)"
    )
    parser.add_argument(
        "--stall",
        type=float,
        default=0.5,
        help="s the reader is stopped each time (default %(default)s)",
    )
    parser.add_argument(
        "--every", type=float, default=2.0, help="s between stalls (default %(default)s)"
    )
    parser.add_argument(
        "--duration", type=float, default=10.0, help="s of publishing (default %(default)s)"
    )
    parser.add_argument("--reader", action="store_true", help=argparse.SUPPRESS)
    options = parser.parse_args(args)
    if options.reader:
        return _reader()
    if not (
        options.rate > 0
        and options.history > 0
        and 0 < options.stall < options.every
        and options.duration > 0
    ):
        parser.error("need --rate > 0, --history > 0, 0 < --stall < --every, --duration > 0")
    total = int(options.rate * options.duration)
    reader = subprocess.Popen(
        [sys.executable, "-m", "arash_control.session.tools.stall_benchmark", "--reader"],
        stdout=subprocess.PIPE,
        text=True,
    )
    stop, stalls = threading.Event(), [0]
    rclpy.init()
    node = rclpy.create_node("stall_benchmark_writer")
    try:
        if reader.stdout is None or reader.stdout.readline().strip() != "READY":
            raise SystemExit("stall_benchmark: the reader did not start")
        publisher = node.create_publisher(
            JointState, TOPIC, qos_with_depth(STREAM_PUBLISHER_QOS, options.history)
        )
        deadline = time.monotonic() + 30.0
        while publisher.get_subscription_count() < 1:
            if time.monotonic() > deadline:
                raise SystemExit("stall_benchmark: the reader did not match within 30 s")
            time.sleep(0.05)
        time.sleep(0.5)  # the reader's side of the match
        staller = threading.Thread(
            target=_stall_loop, args=(reader.pid, options.stall, options.every, stop, stalls)
        )
        staller.start()

        def publish_one(index: int) -> None:
            publisher.publish(
                make_joint_state(
                    time.time_ns(),
                    position=(float(index), 0.0, 0.0),
                    frame_id=END_FRAME if index == total - 1 else "",
                )
            )

        elapsed = publish_paced(publish_one, rate=options.rate, count=total)
        stop.set()
        staller.join()
        out, _ = reader.communicate(timeout=READER_IDLE_S + options.stall + 20.0)
        result = json.loads(out.strip().splitlines()[-1])
    finally:
        stop.set()
        if reader.poll() is None:
            os.kill(reader.pid, signal.SIGCONT)
            reader.terminate()
            reader.wait(10.0)
        node.destroy_node()
        rclpy.try_shutdown()
    lost, longest = losses(result["sequences"], total)
    first = min(result["sequences"], default=0)
    span = total - first + 1 if first else total
    print(
        f"rate {options.rate:.0f} Hz (achieved {total / elapsed:.0f}), history {options.history}, "
        f"{stalls[0]} stalls of {options.stall} s: reader got {len(result['sequences'])} of {span} "
        f"published after it matched; lost {lost} ({100.0 * lost / span:.2f} %), "
        f"longest run lost {longest}{'' if result['complete'] else ', reader gave up before the end'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
