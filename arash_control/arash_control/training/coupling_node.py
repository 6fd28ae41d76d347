"""The training coupling's ROS face: the authority, and what people watch (docs/training.md).

The coupling itself runs in the two consoles' real-time cores (couple mode of the native
controller). This node only

* holds ``authority`` (a in [0, 1], a parameter: ``ros2 param set /training/coupling authority
  0.5``) and forwards each change, with ``authority_ramp_time``, to both controllers' own
  ``authority`` parameters, where the cores ramp it on their tick clocks (no step in force);
* plays a scenario's authority schedule, and in ``automatic`` mode raises a from the
  trainer-trainee tip distance (the seed paper's ref. 14: a trainee who strays hands over);
* publishes at ``publish_rate`` (100 Hz), from the cores' newest sample records:
  ``/training/authority`` (std_msgs/Float64, the a in force in the trainer's core),
  ``/training/tip_distance`` (std_msgs/Float64, um), ``/training/trainer_force`` and
  ``/training/trainee_force`` (geometry_msgs/WrenchStamped, N, base frame: the coupling force
  each console applies at the hand's grip (``hands.grip`` back from the tip),
  J_v^-T tau_coupling: what each hand feels of the other);
* counts the peer-state age each core saw (the delay the coupling sees) for the summary.

The records come from :meth:`CouplingNode.observe` (the training process's sample consumers).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from arash_dynamics.model import ConsoleModel
from arash_dynamics.ros_common import MODEL_QOS

from .hands import HandConfig
from .coupling import CouplingConfig

ROLES = ("trainer", "trainee")
TOPIC_AUTHORITY = "/training/authority"
#: Logged once the core applies the schedule's last step (the training launcher waits for it).
SCHEDULE_PLAYED = "authority schedule played"
TOPIC_TIP_DISTANCE = "/training/tip_distance"
TOPIC_FORCE = "/training/{role}_force"
#: Peer-state age histogram: 10 us bins up to 100 ms (the last bin: 100 ms or more).
AGE_BIN_S = 1e-5
AGE_BINS = 10001

#: ``apply(authority, ramp_time) -> error or None``: forwards an authority change to one console.
AuthorityTarget = Callable[[float, float], "str | None"]


def parameter_target(node: Node) -> AuthorityTarget:
    """An :data:`AuthorityTarget` that sets a controller node's ``authority`` and
    ``authority_ramp_time`` parameters atomically (the node is in this process)."""

    def apply(authority: float, ramp_time: float) -> str | None:
        result = node.set_parameters_atomically(
            [
                Parameter("authority_ramp_time", value=float(ramp_time)),
                Parameter("authority", value=float(authority)),
            ]
        )
        return None if result.successful else result.reason

    return apply


def remote_parameter_target(node: Node, controller: str) -> AuthorityTarget:
    """An :data:`AuthorityTarget` for a controller in another process (``/trainee/controller``):
    an asynchronous SetParameters call; a refusal is logged when its answer arrives."""
    client = AsyncParameterClient(node, controller)

    def done(future: Any) -> None:
        response = future.result()
        for result in [] if response is None else response.results:
            if not result.successful:
                node.get_logger().error(f"{controller} refused the authority: {result.reason}")

    def apply(authority: float, ramp_time: float) -> str | None:
        if not client.services_are_ready():
            return f"{controller} parameter services are not ready"
        future = client.set_parameters_atomically(
            [
                Parameter("authority_ramp_time", value=float(ramp_time)),
                Parameter("authority", value=float(authority)),
            ]
        )
        future.add_done_callback(done)
        return None

    return apply


def automatic_authority(distance_m: float, trainer_force_n: float, settings: Any) -> float:
    """The automatic mode's authority (:class:`~.coupling.AutomaticAuthority` ``settings``):
    the larger of the tip distance's ramp [m] and the trainer's coupling force's ramp [N]."""

    def ramp(x: float, lo: float, hi: float) -> float:
        return float(np.clip((x - lo) / (hi - lo), 0.0, 1.0))

    return max(
        ramp(distance_m, settings.deviation_start, settings.deviation_full),
        ramp(trainer_force_n, settings.force_start, settings.force_full),
    )


class PeerAges:
    """Histograms of the peer-state age each console's core coupled to (the ``peer_age``
    column of its sample records), 10 us bins: the delay the coupling sees."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: dict[str, np.ndarray] = {}

    def observe(self, role: str, batch: Any) -> None:
        """A console's sample records (a ``_native.SampleBatch``), from its consumer thread."""
        ages = np.asarray(batch.peer_age)
        ages = ages[ages >= 0.0]
        if not ages.size:
            return
        bins = np.minimum((ages / AGE_BIN_S).astype(np.int64), AGE_BINS - 1)
        with self._lock:
            counts = self._counts.setdefault(role, np.zeros(AGE_BINS, dtype=np.int64))
            counts += np.bincount(bins, minlength=AGE_BINS)

    def figures(self) -> dict[str, dict[str, float]]:
        """Per role: p50/p99/max [ms] and the count of coupled samples."""
        out = {}
        with self._lock:
            items = [(role, counts.copy()) for role, counts in self._counts.items()]
        for role, counts in items:
            total = int(counts.sum())
            cumulative = np.cumsum(counts)

            def quantile(fraction: float) -> float:
                return float(np.searchsorted(cumulative, fraction * total) * AGE_BIN_S * 1e3)

            out[role] = {
                "p50_ms": quantile(0.5),
                "p99_ms": quantile(0.99),
                "max_ms": float(np.flatnonzero(counts)[-1] * AGE_BIN_S * 1e3),
                "samples": total,
            }
        return out


class _Latest:
    """The newest record of one console (written by its consumer thread, read by the timer)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.stamp_ns = 0
        self.position: np.ndarray | None = None
        self.coupling_effort = np.zeros(3)
        self.authority = math.nan
        self.coupled = False


class RemoteObserver:
    """JointState subscriptions (newest only, BEST_EFFORT) on a node of their own, spun by an
    executor in a thread of their own; :meth:`close` ends both (Jazzy: executor shutdown, then
    the node)."""

    def __init__(
        self, context: Any, name: str, callbacks: dict[str, Callable[[JointState], None]]
    ) -> None:
        self.node = Node(name, context=context, start_parameter_services=False)
        newest = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
        for topic, callback in callbacks.items():
            self.node.create_subscription(JointState, topic, callback, newest)
        self._executor = SingleThreadedExecutor(context=context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, name=f"{name}-spin", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            self._executor.spin()
        except ExternalShutdownException:  # the context shut down: nothing more to take
            pass

    def close(self) -> None:
        self._executor.shutdown(timeout_sec=1.0)
        self._thread.join(timeout=2.0)
        self.node.destroy_node()


class CouplingNode(Node):
    """``/training/coupling``: authority, scenario schedule, topics for people (module docstring)."""

    def __init__(
        self,
        *,
        targets: dict[str, AuthorityTarget],
        model: ConsoleModel | None = None,
        schedule: Sequence[tuple[float, float]] = (),
        epoch_monotonic_ns: int | None = None,
        node_name: str = "coupling",
        namespace: str = "/training",
        **kwargs: Any,
    ):
        """
        Args:
            targets: per role, how an authority change reaches that console's controller.
            model: the kinematics for the tips (default: the identified model).
            schedule: (t [s], a) steps of a scenario, t from ``epoch_monotonic_ns``.
            epoch_monotonic_ns: the scenario's t = 0 on CLOCK_MONOTONIC (default: when both
                consoles are first coupled; the emulated hands start at their enable).

        Raises:
            ConfigError: a malformed config/training.yaml.
        """
        super().__init__(node_name, namespace=namespace, **kwargs)
        self.settings = CouplingConfig.load()
        self._grip = HandConfig.load().grip  # m: where the hand holds the instrument
        self._targets = dict(targets)
        self._model = model or ConsoleModel.load("identified")
        self._latest = {role: _Latest() for role in ROLES}
        self.ages = PeerAges()
        self._schedule = sorted((float(t), float(a)) for t, a in schedule)
        self._next_step = 0
        self._schedule_played = not self._schedule  # its last step reached in the core
        self._epoch_ns = epoch_monotonic_ns  # None: set when both consoles are first coupled
        self._sent = math.nan
        self._last_auto = 0.0
        #: (time since epoch [s], authority sent) of every change forwarded, for the bag/report.
        self.authority_log: list[tuple[float, float]] = []

        def declare(name: str, default: Any, description: str) -> Any:
            return self.declare_parameter(
                name, default, ParameterDescriptor(description=description)
            ).value

        declare(
            "authority",
            self.settings.authority_initial,
            "a in [0, 1]: 1 the trainer leads, 0 the trainee leads; ramped",
        )
        declare(
            "authority_ramp_time",
            self.settings.ramp_time,
            "s: each authority change ramps linearly this long",
        )
        declare(
            "automatic",
            self.settings.automatic.enabled,
            "raise the authority from the trainer-trainee tip distance",
        )
        rate = float(declare("publish_rate", 100.0, "Hz of the /training topics"))
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._pub_authority = self.create_publisher(Float64, TOPIC_AUTHORITY, MODEL_QOS)
        self._pub_distance = self.create_publisher(Float64, TOPIC_TIP_DISTANCE, MODEL_QOS)
        self._pub_force = {
            role: self.create_publisher(WrenchStamped, TOPIC_FORCE.format(role=role), MODEL_QOS)
            for role in ROLES
        }
        self._timer = self.create_timer(1.0 / rate, self._on_timer)
        self._remote: dict[str, RemoteObserver] = {}
        self._mailboxes: dict[str, Any] = {}  # role -> _native.PeerMailbox (observe_remote)
        # The controllers start with the configured authority (their own parameters).
        self._sent = float(self.get_parameter("authority").value)

    def add_target(self, role: str, target: AuthorityTarget) -> None:
        """How authority changes reach ``role``'s controller (before spinning)."""
        self._targets[role] = target

    # ---------------------------------------------------------------- inputs
    def observe(self, role: str, batch: Any) -> None:
        """A console's sample records (a ``_native.SampleBatch``), from its consumer thread."""
        if not len(batch):
            return
        latest = self._latest[role]
        self.ages.observe(role, batch)
        with latest.lock:
            latest.stamp_ns = int(batch.stamp_ns[-1])
            latest.position = np.array(batch.position[-1])
            latest.coupling_effort = np.array(batch.coupling_effort[-1])
            latest.authority = float(batch.authority[-1])
            latest.coupled = bool(batch.coupled[-1])

    def observe_remote(self, role: str, namespace: str, mailbox: Any) -> None:
        """Take ``role``'s newest state (the console runs in another process): its position
        from ``mailbox`` (a ``_native.PeerMailbox`` the local driver's native DDS thread writes
        the peer's control stream into), its ``setpoint_js`` (the coupling effort in its effort
        field). No authority or peer age: those are counted in that process.

        ``setpoint_js`` is a 1 kHz topic: its subscription has a node and an executor thread of
        its own (:class:`RemoteObserver`), so a message wakes a wait set of its own and not this
        process's executor, whose wait set holds every node's entities; the position, from the
        mailbox, costs no Python per message. Both taken by this executor held its 100 Hz timer
        to about 9 Hz on this machine."""
        latest = self._latest[role]
        self._mailboxes[role] = mailbox

        def on_setpoint(msg: JointState) -> None:
            with latest.lock:
                latest.coupled = len(msg.effort) == 3
                if latest.coupled:
                    latest.coupling_effort = np.array(msg.effort)

        self._remote[role] = RemoteObserver(
            self.context,
            f"{self.get_name()}_{role}_observer",
            {f"{namespace}/setpoint_js": on_setpoint},
        )

    def _read_mailboxes(self) -> None:
        for role, mailbox in self._mailboxes.items():
            newest = mailbox.read()
            if newest is None:
                continue
            _version, stamp_ns, position, _velocity = newest
            latest = self._latest[role]
            with latest.lock:
                latest.position = np.array(position)
                latest.stamp_ns = int(stamp_ns)

    def destroy_node(self) -> None:
        for observer in self._remote.values():
            observer.close()
        self._remote.clear()
        super().destroy_node()

    # ---------------------------------------------------------------- authority
    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        for param in params:
            if param.name == "authority":
                value = param.value
                if (
                    isinstance(value, bool)
                    or not isinstance(value, (int, float))
                    or not 0.0 <= value <= 1.0
                ):
                    return SetParametersResult(
                        successful=False,
                        reason=f"authority must be a number in [0, 1], got {value!r}",
                    )
            if param.name == "authority_ramp_time":
                value = param.value
                if (
                    isinstance(value, bool)
                    or not isinstance(value, (int, float))
                    or not 0.0 <= value <= 600.0
                ):
                    return SetParametersResult(
                        successful=False,
                        reason=f"authority_ramp_time must be in [0, 600] s, got {value!r}",
                    )
        for param in params:
            if param.name == "authority":
                self._forward(float(param.value))
        return SetParametersResult(successful=True)

    def _forward(self, authority: float, ramp_time: float | None = None) -> None:
        ramp = (
            float(self.get_parameter("authority_ramp_time").value)
            if ramp_time is None
            else ramp_time
        )
        for role, target in self._targets.items():
            error = target(authority, ramp)
            if error:  # one console's refusal must not keep the other from the change
                self.get_logger().error(
                    f"authority {authority:.3f} not applied on the {role}: {error}"
                )
        self._sent = authority
        since = 0.0 if self._epoch_ns is None else (time.monotonic_ns() - self._epoch_ns) * 1e-9
        self.authority_log.append((since, authority))
        self.get_logger().info(f"authority -> {authority:.3f} (ramp {ramp:.2f} s)")

    def _note_schedule_played(self, applied: float) -> None:
        """Once, when the core applies the schedule's last authority (its ramp done): the line
        the training launcher waits for before its ``--seconds`` may end the run."""
        if self._schedule_played or self._next_step < len(self._schedule):
            return
        if abs(applied - self._schedule[-1][1]) <= 1e-9:
            self._schedule_played = True
            self.get_logger().info(f"{SCHEDULE_PLAYED}: authority {applied:.3f} in force")

    def _play_schedule(self) -> None:
        if self._epoch_ns is None:
            return
        t = (time.monotonic_ns() - self._epoch_ns) * 1e-9
        while self._next_step < len(self._schedule) and self._schedule[self._next_step][0] <= t:
            _, authority = self._schedule[self._next_step]
            self._next_step += 1
            self.set_parameters([Parameter("authority", value=authority)])

    def _automatic(self, distance_m: float, trainer_force_n: float) -> None:
        auto = self.settings.automatic
        now = time.monotonic()
        if now - self._last_auto < auto.period:
            return
        self._last_auto = now
        wanted = max(
            float(self.get_parameter("authority").value),
            automatic_authority(distance_m, trainer_force_n, auto),
        )
        if abs(wanted - self._sent) > 0.01:
            # The same rate as a full manual ramp: a takeover as fast as the trainer's own.
            self._forward(wanted, self.settings.ramp_time * abs(wanted - self._sent))

    # ---------------------------------------------------------------- topics
    def _on_timer(self) -> None:
        self._play_schedule()
        self._read_mailboxes()
        snapshot = {}
        coupled = []
        for role, latest in self._latest.items():
            with latest.lock:
                if latest.position is None:
                    return
                snapshot[role] = (
                    latest.stamp_ns,
                    latest.position.copy(),
                    latest.coupling_effort.copy(),
                    latest.authority,
                )
                coupled.append(latest.coupled)
        if all(coupled) and self._epoch_ns is None:
            self._epoch_ns = time.monotonic_ns()  # the scenario's t = 0
            self.get_logger().info("both consoles coupled: the scenario's clock starts")
        tips = {role: self._model.tip_position(values[1]) for role, values in snapshot.items()}
        distance = float(np.linalg.norm(tips["trainer"] - tips["trainee"]))
        authority = next((v[3] for v in snapshot.values() if not math.isnan(v[3])), self._sent)
        self._pub_authority.publish(Float64(data=float(authority)))
        self._note_schedule_played(authority)
        self._pub_distance.publish(Float64(data=distance * 1e6))
        forces: dict[str, float] = {}
        for role, (stamp_ns, q, tau, _) in snapshot.items():
            msg = WrenchStamped()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
            msg.header.frame_id = "base"
            # At the hand's grip (hands.grip back from the tip, outside the RCM): at the tip itself
            # J_v is singular whenever the tip is at the RCM (d = 0).
            jv = self._model.jacobian(q - np.array([0.0, 0.0, self._grip]))[:3]
            try:
                force = np.linalg.solve(jv.T, tau)  # J_v^T F = tau
            except np.linalg.LinAlgError:
                continue  # a singular grip Jacobian: no force defined for this one
            msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = (float(v) for v in force)
            self._pub_force[role].publish(msg)
            forces[role] = float(np.linalg.norm(force))
        if self.get_parameter("automatic").value:
            self._automatic(distance, forces.get("trainer", 0.0))

    # ---------------------------------------------------------------- summary
    def peer_age_figures(self) -> dict[str, dict[str, float]]:
        """Per role: p50/p99/max of the peer-state age its core coupled to [ms], and the count."""
        return self.ages.figures()

    def summary(self) -> str:
        return peer_age_summary(self.peer_age_figures())


def peer_age_summary(figures: dict[str, dict[str, float]]) -> str:
    """One line of :meth:`PeerAges.figures`."""
    return (
        "; ".join(
            f"{role}: peer state age p50/p99/max {f['p50_ms']:.2f}/{f['p99_ms']:.2f}/{f['max_ms']:.2f} ms"
            f" over {f['samples']} samples"
            for role, f in figures.items()
        )
        or "no coupled samples"
    )
