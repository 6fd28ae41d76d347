"""The CRTK face of the console, without rclpy: the rules its ROS endpoints apply.

CRTK (https://crtk-robotics.readthedocs.io) names a robot's interface: ``operating_state`` and
``state_command``, ``measured_js/cp/cv/cf``, ``servo_jf/jp/cp/cf``, ``move_jp/cp``. The driver
node hosts them (docs/crtk.md); this module holds what they compute, so it can be tested on its
own: the tip pose and twist of ``measured_cp``/``measured_cv``, the efforts a ``servo_cf``
wrench maps to (the Jacobian transpose; moments dropped), the estimate of ``measured_cf``, the
state commands and the operating state a CRTK client reads.

Frames: every Cartesian quantity is in the model's base frame (``arash_base``, the paper's
``B``: X up, :data:`arash_dynamics.urdf.BASE_FRAME`), at the instrument tip; the tip frame's z
axis is the tool axis ``u`` (mechanism.md, ``R = Ry(theta) Rz(phi) Ry(psi + alpha)``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .model import ConsoleModel, joint_vector
from .operating_state import STATE_DISABLED, STATE_ENABLED, STATE_FAULT

#: The state commands of CRTK's ``state_command`` (crtk_msgs/StringStamped.string) the console
#: takes. ``unhome`` is refused (the board keeps the encoder reference: protocol.md rule 6).
STATE_COMMANDS = ("enable", "disable", "home", "unhome", "pause", "resume")
#: CRTK's state of a console whose amplifiers were turned off by ``pause`` (``resume`` enables).
STATE_PAUSED = "PAUSED"


class CrtkCommandError(ValueError):
    """A CRTK command the console cannot carry out; the message says why."""


@dataclass(frozen=True)
class CrtkOperatingState:
    """What ``operating_state`` (crtk_msgs/OperatingState) carries."""

    state: str
    is_homed: bool
    is_busy: bool


def crtk_operating_state(
    core_state: str, *, paused: bool, homed: bool, busy: bool
) -> CrtkOperatingState:
    """The CRTK operating state of the console.

    Args:
        core_state: the driver core's ``DISABLED``, ``ENABLED`` or ``FAULT``.
        paused: ``pause`` turned the amplifiers off and no other command followed.
        homed: the board streams (its counts are referenced at the homed pose, protocol.md
            rule 6: there is no homing motion).
        busy: a planned move (``move_jp``/``move_cp``) runs.
    """
    state = core_state
    if core_state == STATE_DISABLED and paused:
        state = STATE_PAUSED
    return CrtkOperatingState(state=state, is_homed=homed, is_busy=busy and state == STATE_ENABLED)


def state_command_request(command: str) -> str:
    """The driver request (``enable`` or ``disable``) a ``state_command`` string stands for, or
    ``"home"`` (nothing to do: the console is homed whenever the board streams).

    ``pause`` is ``disable`` (amplifiers off; the state reads PAUSED until the next command),
    ``resume`` is ``enable``.

    Raises:
        CrtkCommandError: an unknown command, or ``unhome``.
    """
    if command not in STATE_COMMANDS:
        raise CrtkCommandError(
            f"unknown state_command {command!r}; the console takes {', '.join(STATE_COMMANDS)}"
        )
    if command == "unhome":
        raise CrtkCommandError(
            "unhome refused: the board keeps the encoders referenced to the homed pose "
            "(protocol.md rule 6); there is nothing to unhome"
        )
    return {"enable": "enable", "resume": "enable", "disable": "disable", "pause": "disable"}.get(
        command, "home"
    )


def rotation_to_quaternion(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of a rotation matrix (3, 3), ``w >= 0`` (Shepperd's method)."""
    m = np.asarray(rotation, dtype=float)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = (s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s)
    x, y, z, w = (float(v) for v in q)
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    sign = 1.0 if w >= 0.0 else -1.0
    return (sign * x / norm, sign * y / norm, sign * z / norm, sign * w / norm)


def quaternion_to_rotation(x: float, y: float, z: float, w: float) -> np.ndarray:
    """The rotation matrix (3, 3) of a quaternion (normalised first).

    Raises:
        CrtkCommandError: a zero or non-finite quaternion.
    """
    values = np.array([x, y, z, w], dtype=float)
    norm = float(np.linalg.norm(values))
    if not (math.isfinite(norm) and norm > 1e-9):
        raise CrtkCommandError(f"orientation {values.tolist()} is not a rotation")
    x, y, z, w = values / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass(frozen=True)
class TipState:
    """``measured_cp`` and ``measured_cv`` of one sample: base frame, at the tip."""

    position: np.ndarray  # (3,) m
    quaternion: tuple[float, float, float, float]  # x, y, z, w; the tip frame's z = tool axis
    linear_velocity: np.ndarray  # (3,) m/s
    angular_velocity: np.ndarray  # (3,) rad/s


def tip_state(model: ConsoleModel, q, qd) -> TipState:
    """The tip's pose (forward kinematics) and twist (``J qd``) for joints ``q``, ``qd``.

    Raises:
        ModelInputError: ``q`` or ``qd`` malformed.
    """
    position, rotation, jacobian = model.forward_kinematics_and_jacobian(q)
    twist = jacobian @ joint_vector(qd, "qd")
    return TipState(
        position=position,
        quaternion=rotation_to_quaternion(rotation),
        linear_velocity=twist[:3],
        angular_velocity=twist[3:],
    )


@dataclass(frozen=True)
class WrenchEffort:
    """The joint effort of a ``servo_cf`` wrench and what was left out of it."""

    effort: np.ndarray  # (3,) N m, N m, N
    moment_dropped: bool  # the wrench had a moment, which the console does not render


def wrench_to_effort(
    model: ConsoleModel, q, force, moment=(0.0, 0.0, 0.0), *, compensate_gravity: bool = False
) -> WrenchEffort:
    """``servo_cf``: the joint effort that exerts ``force`` [N] (base frame) at the tip,
    ``tau = Jv(q)^T f``; with ``compensate_gravity`` plus the model's gravity ``g(q)`` (the
    console weightless under a zero wrench, as the dVRK's MTM with its gravity compensation on).

    A 3-DOF RCM console renders a force at the tip; a moment about the tip is not rendered (the
    tool's orientation follows from its position, so a moment would only distort the force):
    it is dropped, and ``moment_dropped`` says so when it was not zero.

    Raises:
        ModelInputError: ``q``, ``force`` or ``moment`` malformed (NaN, inf, wrong length).
    """
    f = joint_vector(force, "force")
    m = joint_vector(moment, "moment")
    jacobian = model.jacobian(q)
    effort = jacobian[:3].T @ f
    if compensate_gravity:
        effort = effort + model.gravity(q)
    return WrenchEffort(effort=effort, moment_dropped=bool(np.any(m != 0.0)))


def estimated_tip_force(model: ConsoleModel, q, qd, effort, *, rcond: float = 1e-6) -> np.ndarray:
    """``measured_cf``: the force [N] (base frame) the motors exert at the tip beyond the model's
    gravity and joint losses, estimated from the efforts in force: ``Jv^T f = tau - g(q) -
    tau_loss(q, qd)``, solved in the least-squares sense. Quasi-static: the inertial and
    Coriolis terms are not removed (a hand moving the tool fast reads them as force). At the RCM
    (``d = 0``) phi and psi do not move the tip and their torques give no force (the
    pseudo-inverse drops them).

    Raises:
        ModelInputError: malformed input.
    """
    q = joint_vector(q, "q")
    qd = joint_vector(qd, "qd")
    tau = joint_vector(effort, "effort")
    losses = model.joint_losses
    tau_loss = losses.viscous * qd + losses.coulomb * np.sign(qd) + losses.elasticity * q
    residual = tau - model.gravity(q) - tau_loss
    jv = model.jacobian(q)[:3]
    return np.linalg.lstsq(jv.T, residual, rcond=rcond)[0]


def inverse_kinematics_checked(
    model: ConsoleModel, position, *, reference=None, tolerance: float = 1e-9
) -> np.ndarray:
    """``servo_cp``/``move_cp``: the joints that put the tip at ``position`` [m] (base frame),
    closed-form inverse kinematics of the RCM mechanism, checked against the forward
    kinematics (the tip of the result must be within ``tolerance`` [m] of ``position``).

    The orientation of a 3-DOF RCM tool follows from its position (its axis passes through the
    RCM), so a commanded orientation is not used.

    Raises:
        WorkspaceError: the position is outside the workspace.
        CrtkCommandError: the forward kinematics of the result misses the position.
        ModelInputError: malformed input.
    """
    q = model.inverse_kinematics(position, reference=reference)
    miss = float(np.linalg.norm(model.tip_position(q) - joint_vector(position, "position")))
    if not miss <= tolerance:
        raise CrtkCommandError(
            f"inverse kinematics of {list(position)} gives q = {q.tolist()}, whose tip is "
            f"{miss * 1e6:.3f} um away (tolerance {tolerance * 1e6:.3f} um)"
        )
    return q


#: The figures of ``period_statistics``, with the names of the dVRK's cisst_msgs/IntervalStatistics.
INTERVAL_STATISTICS_FIELDS = (
    "period_avg",
    "period_std_dev",
    "period_min",
    "period_max",
    "compute_time_avg",
    "compute_time_std_dev",
    "compute_time_min",
    "compute_time_max",
    "number_of_samples",
    "number_of_overruns",
    "statistics_interval",
)


def interval_statistics(periods_s, compute_times_s, period: float) -> dict[str, float]:
    """``period_statistics``: the core's period (between the kernel receive times of successive
    STATEs) and its compute time (a STATE's receive time to its COMMAND's send), mean, standard
    deviation, min and max [s]; ``number_of_overruns``: compute times over half the nominal
    ``period`` [s] (the COMMAND would reach the board late for its next tick); the interval
    covered [s]. Empty inputs give zeros."""
    periods = np.asarray(periods_s, dtype=float)
    compute = np.asarray(compute_times_s, dtype=float)

    def four(values: np.ndarray) -> tuple[float, float, float, float]:
        if values.size == 0:
            return (0.0, 0.0, 0.0, 0.0)
        return (
            float(values.mean()),
            float(values.std()),
            float(values.min()),
            float(values.max()),
        )

    figures = four(periods) + four(compute)
    return dict(
        zip(
            INTERVAL_STATISTICS_FIELDS,
            (
                *figures,
                float(periods.size),
                float(np.count_nonzero(compute > 0.5 * period)),
                float(periods.sum()),
            ),
        )
    )


__all__ = [
    "INTERVAL_STATISTICS_FIELDS",
    "STATE_COMMANDS",
    "STATE_DISABLED",
    "STATE_ENABLED",
    "STATE_FAULT",
    "STATE_PAUSED",
    "CrtkCommandError",
    "CrtkOperatingState",
    "TipState",
    "WrenchEffort",
    "crtk_operating_state",
    "estimated_tip_force",
    "interval_statistics",
    "inverse_kinematics_checked",
    "quaternion_to_rotation",
    "rotation_to_quaternion",
    "state_command_request",
    "tip_state",
    "wrench_to_effort",
]
