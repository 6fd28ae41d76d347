"""The URDF's kinematic tree in plain numpy: what ``robot_state_publisher`` computes. No rclpy.

:class:`UrdfTree` reads a URDF's joints (fixed, revolute, continuous, prismatic; ``<mimic>``
resolved as ``value = multiplier * leader + offset``) and gives each joint's transform, parent
link to child link, for given joint positions. It shares no code with the Pinocchio model (it
is what the TF publisher sends and what a ROS tool draws from ``robot_description``), so the
tests can hold its tip frame against the spec's forward kinematics.

Transforms are 4x4 homogeneous matrices [m]; ``rpy`` is URDF's fixed-axis roll, pitch, yaw:
``R = Rz(yaw) Ry(pitch) Rx(roll)``.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

MOVING_KINDS = ("revolute", "continuous", "prismatic")


class UrdfError(ValueError):
    """The URDF cannot be used (unsupported joint, a loop, a bad mimic) or a position is missing;
    the message names the joint."""


@dataclass(frozen=True)
class Mimic:
    joint: str
    multiplier: float
    offset: float


@dataclass(frozen=True)
class Joint:
    """One URDF joint: ``origin`` is parent link -> joint frame (4x4), ``axis`` a unit vector."""

    name: str
    kind: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    mimic: Mimic | None


def _floats(text: str | None, default: tuple[float, ...]) -> np.ndarray:
    if text is None:
        return np.array(default, dtype=float)
    values = np.array([float(v) for v in text.split()], dtype=float)
    if values.shape != (len(default),) or not np.all(np.isfinite(values)):
        raise UrdfError(f"expected {len(default)} finite numbers, got {text!r}")
    return values


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF's rotation ``Rz(yaw) Ry(pitch) Rx(roll)`` (3x3)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: the rotation by ``angle`` [rad] about the unit ``axis`` (3x3)."""
    x, y, z = axis
    c, s = math.cos(angle), math.sin(angle)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def quaternion_xyzw(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w), w >= 0, of a rotation matrix (Shepperd's method)."""
    m = rotation
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = (
            (m[2, 1] - m[1, 2]) / s,
            (m[0, 2] - m[2, 0]) / s,
            (m[1, 0] - m[0, 1]) / s,
            0.25 * s,
        )
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = (0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s)
    norm = math.sqrt(sum(v * v for v in q))
    sign = -1.0 if q[3] < 0.0 else 1.0
    x, y, z, w = (sign * v / norm for v in q)
    return x, y, z, w


class UrdfTree:
    """The joints of a URDF robot and their transforms.

    Args:
        xml_text: the URDF.

    Raises:
        UrdfError: not a URDF robot, an unsupported joint type (floating, planar), a link with
            two parents, a mimic of an unknown or a mimic joint.
    """

    def __init__(self, xml_text: str):
        try:
            root = ET.fromstring(xml_text)
        except ET.ParseError as exc:
            raise UrdfError(f"not XML: {exc}") from exc
        if root.tag != "robot":
            raise UrdfError(f"the root element is <{root.tag}>, not <robot>")
        self.name = root.get("name", "")
        self.links = [link.get("name", "") for link in root.findall("link")]
        joints: list[Joint] = []
        for element in root.findall("joint"):
            name, kind = element.get("name", ""), element.get("type", "")
            if kind not in MOVING_KINDS + ("fixed",):
                raise UrdfError(f"joint {name!r}: type {kind!r} is not supported")
            origin = element.find("origin")
            transform = np.eye(4)
            if origin is not None:
                try:
                    xyz = _floats(origin.get("xyz"), (0.0, 0.0, 0.0))
                    rpy = _floats(origin.get("rpy"), (0.0, 0.0, 0.0))
                except UrdfError as exc:
                    raise UrdfError(f"joint {name!r}: origin: {exc}") from exc
                transform[:3, :3] = rpy_matrix(*rpy)
                transform[:3, 3] = xyz
            axis_element = element.find("axis")
            axis = _floats(
                axis_element.get("xyz") if axis_element is not None else None, (1.0, 0.0, 0.0)
            )
            norm = float(np.linalg.norm(axis))
            if kind in MOVING_KINDS and norm == 0.0:
                raise UrdfError(f"joint {name!r}: zero axis")
            mimic_element = element.find("mimic")
            mimic = None
            if mimic_element is not None:
                mimic = Mimic(
                    mimic_element.get("joint", ""),
                    float(mimic_element.get("multiplier", "1")),
                    float(mimic_element.get("offset", "0")),
                )
            parent, child = element.find("parent"), element.find("child")
            if parent is None or child is None:
                raise UrdfError(f"joint {name!r}: needs a parent and a child link")
            joints.append(
                Joint(
                    name,
                    kind,
                    parent.get("link", ""),
                    child.get("link", ""),
                    transform,
                    axis / norm if norm else axis,
                    mimic,
                )
            )
        self.joints = {joint.name: joint for joint in joints}
        self._parent_joint: dict[str, Joint] = {}
        for joint in joints:
            if joint.child in self._parent_joint:
                raise UrdfError(f"link {joint.child!r} has two parent joints (a loop)")
            self._parent_joint[joint.child] = joint
        for joint in joints:
            if joint.mimic is None:
                continue
            leader = self.joints.get(joint.mimic.joint)
            if leader is None or leader.mimic is not None or leader.kind not in MOVING_KINDS:
                raise UrdfError(
                    f"joint {joint.name!r} mimics {joint.mimic.joint!r}, which is not a moving, "
                    "non-mimic joint of this URDF"
                )
        roots = [link for link in self.links if link not in self._parent_joint]
        if len(roots) != 1:
            raise UrdfError(f"expected one root link, found {roots}")
        self.root = roots[0]

    @classmethod
    def from_file(cls, path: str | Path) -> "UrdfTree":
        """Raises: UrdfError (also for a file that cannot be read, with the OS reason)."""
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as exc:
            raise UrdfError(f"cannot read {path}: {exc.strerror or exc}") from exc
        return cls(text)

    @property
    def fixed_joints(self) -> list[Joint]:
        return [j for j in self.joints.values() if j.kind == "fixed"]

    @property
    def moving_joints(self) -> list[Joint]:
        """The joints that move (mimic joints included)."""
        return [j for j in self.joints.values() if j.kind in MOVING_KINDS]

    @property
    def actuated_names(self) -> list[str]:
        """The moving joints that are not mimic joints: the positions a caller gives."""
        return [j.name for j in self.moving_joints if j.mimic is None]

    def position_of(self, joint: Joint, positions: Mapping[str, float]) -> float:
        """The joint's position (mimic resolved) [rad or m].

        Raises:
            UrdfError: no position for it (or its leader).
        """
        name = joint.mimic.joint if joint.mimic is not None else joint.name
        if name not in positions:
            raise UrdfError(f"no position for joint {name!r}")
        value = float(positions[name])
        if joint.mimic is not None:
            value = joint.mimic.multiplier * value + joint.mimic.offset
        return value

    def transform(self, joint: Joint, positions: Mapping[str, float] | None = None) -> np.ndarray:
        """Parent link -> child link of ``joint`` (4x4) at ``positions`` (unused if fixed)."""
        if joint.kind == "fixed":
            return joint.origin
        value = self.position_of(joint, positions or {})
        motion = np.eye(4)
        if joint.kind == "prismatic":
            motion[:3, 3] = joint.axis * value
        else:
            motion[:3, :3] = axis_rotation(joint.axis, value)
        return joint.origin @ motion

    def moving_transforms(self, positions: Mapping[str, float]) -> list[tuple[Joint, np.ndarray]]:
        """Every moving joint with its transform at ``positions`` (keyed by actuated name)."""
        return [(joint, self.transform(joint, positions)) for joint in self.moving_joints]

    def chain(self, frame: str, base: str | None = None) -> list[Joint]:
        """The joints from ``base`` (default: the root) down to ``frame``.

        Raises:
            UrdfError: ``frame`` is not a link below ``base``.
        """
        base = self.root if base is None else base
        joints: list[Joint] = []
        link = frame
        while link != base:
            joint = self._parent_joint.get(link)
            if joint is None:
                raise UrdfError(f"link {frame!r} is not below {base!r}")
            joints.append(joint)
            link = joint.parent
        return joints[::-1]

    def pose(
        self, frame: str, positions: Mapping[str, float], base: str | None = None
    ) -> np.ndarray:
        """``frame`` in ``base`` (4x4) at ``positions``."""
        out = np.eye(4)
        for joint in self.chain(frame, base):
            out = out @ self.transform(joint, positions)
        return out
