"""The CDR of a ``sensor_msgs/JointState`` by rosbags' generic serializer: the oracle the hand
laid-out bytes of :func:`arash_control.identification.excitation_bag.joint_state_cdr` (which
the session and identification tests write their bags with) are checked against, byte for byte.
"""

from __future__ import annotations

import numpy as np

from arash_control.session.bag_metadata import TYPESTORE


def rosbags_joint_state_cdr(
    ns: int, position=None, velocity=None, effort=None, names=("phi", "psi", "d")
) -> bytes:
    """A sensor_msgs/JointState (empty frame_id) stamped ``ns`` [ns], serialized by rosbags."""

    def arr(values):
        return np.asarray(values if values is not None else [], dtype=np.float64)

    types = TYPESTORE.types
    msg = types["sensor_msgs/msg/JointState"](
        header=types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](
                sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000
            ),
            frame_id="",
        ),
        name=list(names),
        position=arr(position),
        velocity=arr(velocity),
        effort=arr(effort),
    )
    return bytes(TYPESTORE.serialize_cdr(msg, "sensor_msgs/msg/JointState"))
