"""The interface packages of ``interfaces/`` (crtk_msgs, tf2_msgs), as ros_ws/setup.sh builds them.

Each message's type hash (RIHS01, which rosidl computes from the definitions and DDS advertises
with every endpoint) is checked three ways: the hash rclpy's publisher advertises for the type
rosidl built here; the hash the ``rosbags`` library (an independent implementation of
REP-2011's hashing) computes from the ``.msg`` files of ``interfaces/``; and the hash of the
upstream definitions (crtk_msgs 1.3.0 of collaborative-robotics/crtk_msgs, hashed with rosbags
when the package was added; tf2_msgs: rosbags' own store of ROS 2 Jazzy's definitions). A lab's
installed crtk_msgs or Jazzy's tf2_msgs advertise the same hashes, so their readers match ours.
A message serialised by rclpy (rosidl's type support) is read back by rosbags' CDR
deserialiser field for field.
"""

from __future__ import annotations

import importlib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
INTERFACES = REPO / "interfaces"

#: RIHS01 of upstream crtk_msgs 1.3.0 (collaborative-robotics/crtk_msgs, commit 14b04fc),
#: computed with rosbags from the upstream .msg files.
UPSTREAM_CRTK_HASHES = {
    "crtk_msgs/msg/CartesianImpedance": "RIHS01_9b4e8adf1c59d8045d9bab6c639f8851ec89024ff8bc744fb5b3965143dde7d0",
    "crtk_msgs/msg/CartesianImpedanceHalfPlaneGains": "RIHS01_ab886080cad5164b93d0fb8de83181067f78df6fe72e7d5e0bf15028c7984560",
    "crtk_msgs/msg/CartesianServo": "RIHS01_0acfd530851bb1e631c6f590b6c51d151e2d1af0b34ee0665ac4322f054c7427",
    "crtk_msgs/msg/CartesianState": "RIHS01_edd33cdbe17e19f486ed3cba80b3c894627ea819a8f2b6ad9bdb8db55eac58e6",
    "crtk_msgs/msg/JointServo": "RIHS01_a09603ce45ff956c65ff7faf7b8cc9009ba4bc11e0741f9e5f03716747a0b1fe",
    "crtk_msgs/msg/OperatingState": "RIHS01_5cc57eea589b217fe5194bf2735b91d4a7f2dd5ac1245ae657f7ea7590c2c80e",
    "crtk_msgs/msg/SetpointMode": "RIHS01_3e679d1b5c3c04d77b57ea150b3363e26520f33efa75758631f0d80cc525fc12",
    "crtk_msgs/msg/StringStamped": "RIHS01_83efb802e6596e03f69ac322e3231037329946f2bd13ed48874d97f5b8f5db1d",
}
CRTK_SERVICES = ("QueryForwardKinematics", "QueryInverseKinematics", "TriggerOperatingState")


def message_types(package: str) -> list[str]:
    return sorted(
        f"{package}/msg/{path.stem}" for path in (INTERFACES / package / "msg").glob("*.msg")
    )


def rosbags_store(*packages: str):
    """rosbags' Jazzy store with the ``.msg`` files of ``interfaces/<package>`` registered (over
    any definition of the same name in the store)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ours = {}
    for package in packages:
        for name in message_types(package):
            path = INTERFACES / package / "msg" / f"{name.rsplit('/', 1)[1]}.msg"
            ours.update(get_types_from_msg(path.read_text(), name))
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    store = get_typestore(Stores.EMPTY)
    store.register({name: jazzy.fielddefs[name] for name in jazzy.fielddefs if name not in ours})
    store.register(ours)
    return store


def python_type(name: str):
    package, kind, type_name = name.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), type_name)


def test_crtk_msgs_has_upstream_messages_and_services():
    assert message_types("crtk_msgs") == sorted(UPSTREAM_CRTK_HASHES)
    srv = importlib.import_module("crtk_msgs.srv")
    for name in CRTK_SERVICES:
        service = getattr(srv, name)
        assert service.Request and service.Response


def test_definitions_hash_as_upstream():
    from rosbags.typesys import Stores, get_typestore

    ours = rosbags_store("crtk_msgs", "tf2_msgs")
    for name, upstream in UPSTREAM_CRTK_HASHES.items():
        assert ours.hash_rihs01(name) == upstream, name
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    for name in ("tf2_msgs/msg/TFMessage", "tf2_msgs/msg/TF2Error"):
        assert ours.hash_rihs01(name) == jazzy.hash_rihs01(name), name


@pytest.mark.ros
def test_dds_advertises_the_upstream_hashes():
    """rosidl's hash of the built types, as DDS advertises it, equals the definitions' hash."""
    import rclpy
    from rclpy.qos import QoSProfile

    store = rosbags_store("crtk_msgs", "tf2_msgs")
    names = message_types("crtk_msgs") + message_types("tf2_msgs")
    rclpy.init()
    node = rclpy.create_node("interface_hash_probe")
    try:
        advertised = {}
        for index, name in enumerate(names):
            topic = f"interface_hash_probe_{index}"
            node.create_publisher(python_type(name), topic, QoSProfile(depth=1))
            (info,) = node.get_publishers_info_by_topic(topic)
            advertised[name] = (info.topic_type, str(info.topic_type_hash))
        for name in names:
            assert advertised[name] == (name, store.hash_rihs01(name)), name
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def test_rclpy_serialisation_reads_back_in_rosbags():
    """rosidl's CDR of filled messages, read by rosbags' deserialiser: the same fields."""
    from geometry_msgs.msg import TransformStamped
    from rclpy.serialization import serialize_message

    from crtk_msgs.msg import CartesianServo, OperatingState, SetpointMode, StringStamped
    from tf2_msgs.msg import TFMessage

    store = rosbags_store("crtk_msgs", "tf2_msgs")
    state = OperatingState(state="ENABLED", is_homed=True, is_busy=True)
    state.header.stamp.sec, state.header.stamp.nanosec, state.header.frame_id = 12, 345, "tip"
    read = store.deserialize_cdr(serialize_message(state), "crtk_msgs/msg/OperatingState")
    assert (read.state, read.is_homed, read.is_busy) == ("ENABLED", True, True)
    assert (read.header.stamp.sec, read.header.stamp.nanosec, read.header.frame_id) == (
        12,
        345,
        "tip",
    )

    command = StringStamped(string="home")
    read = store.deserialize_cdr(serialize_message(command), "crtk_msgs/msg/StringStamped")
    assert read.string == "home"

    servo = CartesianServo()
    servo.pose.position.x, servo.wrench.force.z = 0.25, -3.5
    servo.axis_mode = [SetpointMode(value=SetpointMode.PF)] * 6
    read = store.deserialize_cdr(serialize_message(servo), "crtk_msgs/msg/CartesianServo")
    assert read.pose.position.x == 0.25 and read.wrench.force.z == -3.5
    assert [mode.value for mode in read.axis_mode] == [SetpointMode.PF] * 6

    transform = TransformStamped(child_frame_id="tool_tip")
    transform.header.frame_id = "base_link"
    transform.transform.translation.y = 0.125
    read = store.deserialize_cdr(
        serialize_message(TFMessage(transforms=[transform, transform])), "tf2_msgs/msg/TFMessage"
    )
    assert [t.child_frame_id for t in read.transforms] == ["tool_tip", "tool_tip"]
    assert read.transforms[1].transform.translation.y == 0.125
    assert read.transforms[0].header.frame_id == "base_link"
