"""``ros_ws/foxglove.sh``: the Foxglove WebSocket server carrying the console's topics.

Real processes: the bridge (the ``foxglove-sdk`` server, rclpy), real DDS publishers, and a
client speaking ``foxglove.sdk.v1`` over a real WebSocket on loopback (``foxglove_client``,
written from the protocol). Verdicts by counts: every message of three 1 kHz topics reaches
the client, in order, byte for byte what was published; latched topics reach a late client.
"""

from __future__ import annotations

import os
import signal
import socket
import sys

import pytest
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from arash_control.session.bag_metadata import TYPESTORE
from fixtures.foxglove_client import FoxgloveClient
from support import REPO, ManagedProcess, wait_for

NS = f"/fox_{os.getpid()}"
COUNT = 3000  # 3 s of three 1 kHz topics

#: A publisher that waits for SIGUSR1 before it publishes: the test starts it once the client
#: has subscribed, so that every message has a subscriber at the WebSocket end.
PUBLISHER = r"""
import signal, sys, time
import rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from arash_dynamics.ros_common import LATCHED_QOS, STREAM_QOS, make_joint_state, qos_with_depth
from arash_control.session.tools.bag_benchmark import publish_paced
ns, count = sys.argv[1], int(sys.argv[2])
signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGUSR1})
rclpy.init()
node = Node("fox_load")
qos = qos_with_depth(STREAM_QOS, 1000)
topics = [f"{ns}/measured_js", f"{ns}/setpoint_js", f"{ns}/servo_jf"]
pubs = [node.create_publisher(JointState, t, qos) for t in topics]
if len(sys.argv) < 4:  # argv[3] "nolatched": the state publisher owns robot_description
    latched = node.create_publisher(String, f"{ns}/robot_description", LATCHED_QOS)
    latched.publish(String(data="<robot name='latched'/>"))
print("READY", flush=True)
signal.sigwait({signal.SIGUSR1})
# the bridge's readers are created on discovery; on a loaded machine one may not be matched yet
# when the client has its channel (seen: 0 of 3000 on one topic at load 11): wait for all
deadline = time.monotonic() + 60.0
while min(p.get_subscription_count() for p in pubs) < 1 and time.monotonic() < deadline:
    time.sleep(0.05)
print("MATCHED", [p.get_subscription_count() for p in pubs], flush=True)
def one(i):
    now = time.time_ns()
    for k, p in enumerate(pubs):
        p.publish(make_joint_state(now, position=(float(i), float(k), 0.0)))
elapsed = publish_paced(one, rate=1000.0, count=count)
print(f"PUBLISHED {count} in {elapsed:.3f} s", flush=True)
signal.sigwait({signal.SIGUSR1})
node.destroy_node()
rclpy.try_shutdown()
"""


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture
def bridge(tmp_path):
    port = free_port()
    process = ManagedProcess(
        [str(REPO / "ros_ws" / "foxglove.sh"), "--port", str(port), "--ns", NS],
        tmp_path / "bridge.log",
    )
    try:
        assert wait_for(lambda: "FOXGLOVE READY" in process.output(), 90), process.output()
        yield process, f"ws://127.0.0.1:{port}"
    finally:
        process.stop()


@pytest.mark.slow
def subscribe_once_forwarded(client: FoxgloveClient, bridge_process, topics: list[str]) -> None:
    """Subscribe once the bridge has logged each channel made. The SDK advertises a channel
    before its server can take a subscription to it: a client that subscribed at once was told
    "unknown channel" in a suite run, and that subscription was lost."""
    assert wait_for(
        lambda: all(f"forwarding {t} " in bridge_process.output() for t in topics), 30
    ), bridge_process.output()
    client.subscribe(*topics)


def test_three_1khz_topics_reach_a_websocket_client_every_message(bridge, tmp_path):
    process, url = bridge
    publisher = ManagedProcess(
        [sys.executable, "-P", "-c", PUBLISHER, NS, str(COUNT)], tmp_path / "publisher.log"
    )
    topics = [f"{NS}/measured_js", f"{NS}/setpoint_js", f"{NS}/servo_jf"]
    client = None
    try:
        assert wait_for(lambda: "READY" in publisher.output(), 60), publisher.output()
        client = FoxgloveClient(url)
        assert client.wait_for(lambda: set(topics) <= set(client.channels), 30), (
            client.channels.keys(),
            process.output(),
        )
        assert client.server_info.get("name") == "arash-console"
        for topic in topics:
            channel = client.channels[topic]
            assert channel["encoding"] == "cdr" and channel["schemaName"] == (
                "sensor_msgs/msg/JointState"
            )
            assert channel["schemaEncoding"] == "ros2msg"
            assert (
                channel["schema"]
                == TYPESTORE.generate_msgdef("sensor_msgs/msg/JointState", ros_version=2)[0]
            )
        subscribe_once_forwarded(client, process, topics)
        # every subscription has reached the server (its log says) before the first message
        assert client.wait_for(
            lambda: all(f"a client subscribed to {t}" in process.output() for t in topics), 30
        ), process.output()
        publisher.signal(signal.SIGUSR1)
        assert client.wait_for(
            lambda: all(len(client.messages.get(t, [])) >= COUNT for t in topics), 120
        ), ({t: len(client.messages.get(t, [])) for t in topics}, process.output())
        assert wait_for(lambda: "PUBLISHED" in publisher.output(), 30)
        client.pump(0.5)
        for k, topic in enumerate(topics):
            received = client.messages[topic]
            decoded = [deserialize_message(r.payload, JointState) for r in received]
            # Every message, once, in order: the positions carry (index, topic number, 0).
            assert [m.position[0] for m in decoded] == [float(i) for i in range(COUNT)]
            assert all(m.position[1] == float(k) for m in decoded)
            times = [r.log_time_ns for r in received]
            assert times == sorted(times)
    finally:
        if client is not None:
            client.close()
        publisher.signal(signal.SIGUSR1)
        publisher.stop()
    assert process.stop() == 0
    summary = process.output()
    for topic in topics:
        assert f"{topic} {COUNT}" in summary, summary


@pytest.mark.slow
def test_a_latched_topic_reaches_a_client_that_comes_later(bridge, tmp_path):
    process, url = bridge
    publisher = ManagedProcess(
        [sys.executable, "-P", "-c", PUBLISHER, NS, "1"], tmp_path / "publisher.log"
    )
    topic = f"{NS}/robot_description"
    try:
        assert wait_for(lambda: "READY" in publisher.output(), 60), publisher.output()
        first = FoxgloveClient(url)
        assert first.wait_for(lambda: topic in first.channels, 30), process.output()
        first.close()
        # A client that connects after the value was forwarded still gets it.
        late = FoxgloveClient(url)
        assert late.wait_for(lambda: topic in late.channels, 30)
        late.subscribe(topic)
        assert late.wait_for(lambda: late.messages.get(topic), 15), process.output()
        (value,) = {deserialize_message(r.payload, String).data for r in late.messages[topic]}
        assert value == "<robot name='latched'/>"
        late.close()
    finally:
        publisher.signal(signal.SIGUSR1)
        publisher.stop()
    assert process.stop() == 0


@pytest.mark.slow
def test_bad_arguments_and_a_port_in_use_exit_2(tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        process = ManagedProcess(
            [str(REPO / "ros_ws" / "foxglove.sh"), "--port", str(port)], tmp_path / "busy.log"
        )
        assert wait_for(lambda: not process.alive(), 90), process.output()
        assert process.stop() == 2 and "cannot serve" in process.output()


@pytest.mark.slow
def test_the_console_for_the_3d_panel_robot_description_and_tf(bridge, tmp_path):
    """What Foxglove's 3D panel needs: the URDF on robot_description and the frames on /tf and
    /tf_static, from the state publisher, through the bridge to a late client."""
    process, url = bridge
    states = ManagedProcess(
        [
            sys.executable,
            "-P",
            "-m",
            "arash_dynamics.state_publisher_node",
            "--ros-args",
            "-r",
            f"__ns:={NS}",
        ],
        tmp_path / "state_publisher.log",
    )
    publisher = ManagedProcess(
        [sys.executable, "-P", "-c", PUBLISHER, NS, "60000", "nolatched"],
        tmp_path / "publisher.log",
    )
    topics = [f"{NS}/robot_description", "/tf_static", "/tf"]
    client = None
    try:
        assert wait_for(lambda: "READY" in publisher.output(), 60), publisher.output()
        publisher.signal(signal.SIGUSR1)  # measured_js at 1 kHz (stopped below): /tf follows
        client = FoxgloveClient(url)
        assert client.wait_for(lambda: set(topics) <= set(client.channels), 60), (
            client.channels.keys(),
            states.output(),
            process.output(),
        )
        assert client.channels["/tf"]["schemaName"] == "tf2_msgs/msg/TFMessage"
        subscribe_once_forwarded(client, process, topics)
        assert client.wait_for(lambda: all(client.messages.get(t) for t in topics), 30), (
            {t: len(client.messages.get(t, [])) for t in topics},
            process.output(),
        )
    finally:
        if client is not None:
            client.close()
        publisher.signal(signal.SIGUSR1)
        publisher.stop()
        states.stop()
    description = deserialize_message(client.messages[topics[0]][-1].payload, String).data
    assert description == (REPO / "config" / "arash.urdf").read_text(encoding="utf-8")
    static = deserialize_message(client.messages["/tf_static"][-1].payload, TFMessage)
    assert {t.child_frame_id for t in static.transforms} >= {"base_link", "instrument_tip"}
    moving = deserialize_message(client.messages["/tf"][-1].payload, TFMessage)
    assert {t.child_frame_id for t in moving.transforms} == {
        "yoke",
        "parallelogram_link",
        "coupler_a",
        "coupler_b",
        "insertion_carriage",
    }
    assert process.stop() == 0
