"""The controller node over real DDS (the run's own ROS_DOMAIN_ID, localhost): topics, modes
switched with a real rcl_interfaces/srv/SetParameters client (what `ros2 param set` uses),
refusals with reasons, operating state, malformed input, the in-process path.

Waiting is by counts and logs (a sample is sent after the previous one's answer arrived; the
node logs each operating-state change), never by wall-clock timing; timeouts are generous upper
bounds for a loaded machine.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from rcl_interfaces.srv import GetParameters, SetParameters  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter, parameter_value_to_python  # noqa: E402
from rclpy.qos import ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from crtk_msgs.msg import OperatingState  # noqa: E402

from arash_control.control.controller_config import Sample  # noqa: E402
from arash_dynamics import ConsoleModel  # noqa: E402
from arash_dynamics.config import ConsoleConfig  # noqa: E402
from arash_dynamics.ros_common import LATCHED_QOS, STREAM_QOS, make_joint_state, stamp_to_ns  # noqa: E402
from support import REPO, echo_qos, managed, wait_for  # noqa: E402

pytestmark = [
    pytest.mark.ros,
    pytest.mark.skipif(
        "ROS_DOMAIN_ID" not in os.environ,
        reason="DDS tests run through ros_ws/test.sh (own ROS_DOMAIN_ID)",
    ),
]

STARTUP_TIMEOUT = 60.0
MESSAGE_TIMEOUT = 20.0
NS = "/arash"
REST = np.array([0.0, math.radians(15.0), 0.0])
#: The controller takes a joint at the centre of its encoder count (control.yaml position_estimate).
COUNT_CENTRE = 0.5 * ConsoleConfig.load().calibration.joint_per_count
MS = 1_000_000


def node_cmd(*ros_args: str) -> list[str]:
    # -P: the repository root (the tests' cwd) must not shadow the installed packages.
    return [
        sys.executable,
        "-P",
        "-m",
        "arash_control.controller_node",
        "--ros-args",
        "-r",
        f"__ns:={NS}",
        *ros_args,
    ]


@dataclass
class Probe:
    node: object
    executor: SingleThreadedExecutor
    servo_jf: list = field(default_factory=list)
    setpoint_js: list = field(default_factory=list)

    def spin(self) -> None:
        self.executor.spin_once(timeout_sec=0.02)

    def wait(self, predicate, timeout: float = MESSAGE_TIMEOUT) -> bool:
        return wait_for(predicate, timeout, spin=self.spin)

    def connect(self, subscribe_measured: bool = True) -> None:
        node = self.node
        expected_subs = 1 if subscribe_measured else 0
        # every endpoint is discovered on its own: wait for all of them, measured_js included
        # (asserting it right after the others failed once with 0 subscribers)
        assert self.wait(
            lambda: (
                node.count_publishers(f"{NS}/servo_jf") == 1
                and node.count_publishers(f"{NS}/setpoint_js") == 1
                and node.count_subscribers(f"{NS}/operating_state") == 1
                and node.count_subscribers(f"{NS}/servo_jp") == 1
                and node.count_subscribers(f"{NS}/measured_js") == expected_subs
            ),
            STARTUP_TIMEOUT,
        ), (
            f"the controller node did not come up (measured_js subscribers: "
            f"{node.count_subscribers(f'{NS}/measured_js')}, expected {expected_subs})"
        )
        for topic in ("servo_jf", "setpoint_js"):  # `ros2 topic echo` gets them reliably
            assert echo_qos(node, f"{NS}/{topic}").reliability == ReliabilityPolicy.RELIABLE
        node.create_subscription(JointState, f"{NS}/servo_jf", self.servo_jf.append, STREAM_QOS)
        node.create_subscription(
            JointState, f"{NS}/setpoint_js", self.setpoint_js.append, STREAM_QOS
        )
        self.measured = node.create_publisher(JointState, f"{NS}/measured_js", STREAM_QOS)
        self.state = node.create_publisher(OperatingState, f"{NS}/operating_state", LATCHED_QOS)
        self.servo_jp = node.create_publisher(JointState, f"{NS}/servo_jp", STREAM_QOS)
        self.set_client = node.create_client(SetParameters, f"{NS}/controller/set_parameters")
        self.get_client = node.create_client(GetParameters, f"{NS}/controller/get_parameters")
        assert self.wait(
            lambda: self.set_client.service_is_ready() and self.get_client.service_is_ready()
        )
        # each publisher of this probe is matched on its own, the node's graph entry seen or not
        # (a servo_jp published before it matched is lost: follow then never moved, in the
        # parallel phase of the suite)
        assert self.wait(lambda: self.servo_jp.get_subscription_count() == 1)
        if subscribe_measured:
            assert self.wait(lambda: self.measured.get_subscription_count() == 1)

    def stamps(self, messages) -> list[int]:
        return [stamp_to_ns(m.header.stamp) for m in messages]

    def exchange(self, k: int, q=REST, qd=(0.0, 0.0, 0.0)) -> JointState:
        """Publish sample k and wait for the servo_jf computed from it."""
        self.measured.publish(make_joint_state(k * MS, position=q, velocity=qd))
        assert self.wait(
            lambda: self.servo_jf and stamp_to_ns(self.servo_jf[-1].header.stamp) == k * MS
        ), f"no servo_jf for sample {k}"
        return self.servo_jf[-1]

    def wait_setpoint(self, k: int) -> JointState:
        """Wait for the setpoint_js of sample k (another topic: it may come after servo_jf)."""
        assert self.wait(
            lambda: self.setpoint_js and stamp_to_ns(self.setpoint_js[-1].header.stamp) == k * MS
        ), f"no setpoint_js for sample {k}"
        return self.setpoint_js[-1]

    def call(self, client, request):
        future = client.call_async(request)
        assert self.wait(future.done), "no answer from the parameter service"
        return future.result()

    def set_params(self, **values):
        request = SetParameters.Request()
        request.parameters = [
            Parameter(name, value=value).to_parameter_msg() for name, value in values.items()
        ]
        return self.call(self.set_client, request).results

    def get_param(self, name: str):
        request = GetParameters.Request()
        request.names = [name]
        return parameter_value_to_python(self.call(self.get_client, request).values[0])


@pytest.fixture
def probe():
    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node("controller_probe", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield Probe(node, executor)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def wait_log(probe, process, text: str) -> None:
    assert probe.wait(lambda: text in process.output(), STARTUP_TIMEOUT), (
        f"the node never logged {text!r}:\n{process.output()}"
    )


@pytest.mark.slow
def test_node_commands_every_sample_switches_modes_and_refuses_with_reasons(probe, tmp_path):
    model = ConsoleModel.load("cad")
    with managed(node_cmd("-p", "mode:=gravity"), tmp_path / "controller.log") as process:
        probe.connect()
        probe.state.publish(OperatingState(state="ENABLED"))
        wait_log(probe, process, "console ENABLED")

        # gravity: one servo_jf per sample, same stamp; after the 0.2 s fade the model's g(q)
        for k in range(1, 301):
            reply = probe.exchange(k)
        assert probe.stamps(probe.servo_jf) == [k * MS for k in range(1, 301)]
        assert list(reply.name) == ["phi", "psi", "d"] and not reply.position
        np.testing.assert_allclose(reply.effort, model.gravity(REST + COUNT_CENTRE), atol=1e-12)
        assert probe.setpoint_js == [], "gravity mode has no setpoint"

        # invalid requests: rejected with a reason, nothing changes
        (bad_mode,) = probe.set_params(mode="fly")
        assert not bad_mode.successful and "unknown mode 'fly'" in bad_mode.reason
        (refused,) = probe.set_params(trajectory="validation")
        assert (
            not refused.successful
            and "refused" in refused.reason
            and "speed of phi" in refused.reason
        )
        (bad_gains,) = probe.set_params(gain_set="zippy")
        assert not bad_gains.successful and "unknown gain set 'zippy'" in bad_gains.reason
        (read_only,) = probe.set_params(model_params="identified")
        assert not read_only.successful
        assert probe.get_param("mode") == "gravity" and probe.get_param("trajectory") == "tracking"

        # track: a move from where the console is; setpoint_js stamped with the sample's time
        (ok,) = probe.set_params(mode="track")
        assert ok.successful, ok.reason
        probe.exchange(301)
        probe.wait_setpoint(301)
        assert probe.stamps(probe.setpoint_js) == [301 * MS]
        np.testing.assert_allclose(probe.setpoint_js[0].position, REST + COUNT_CENTRE, atol=1e-12)
        np.testing.assert_allclose(probe.setpoint_js[0].velocity, 0.0, atol=1e-12)
        for k in range(302, 321):
            probe.exchange(k)
        probe.wait_setpoint(320)
        assert probe.stamps(probe.setpoint_js) == [k * MS for k in range(301, 321)]
        assert probe.get_param("mode") == "track"

        ok_law, ok_gains = probe.set_params(control_law="slotine_li", gain_set="tuned")
        assert ok_law.successful and ok_gains.successful
        probe.exchange(321)

        # a NaN measurement: no servo_jf for it, logged; the next good one is answered. (The
        # node takes the newest sample only: the next one is sent after the log line, or it
        # could replace the bad one in the node's depth-1 queue.)
        bad = make_joint_state(322 * MS, position=[0.0, math.nan, 0.0], velocity=[0.0, 0.0, 0.0])
        probe.measured.publish(bad)
        wait_log(probe, process, "malformed measured_js")
        probe.exchange(323)
        assert 322 * MS not in probe.stamps(probe.servo_jf)

        # follow: servo_jp drives the setpoint
        (ok,) = probe.set_params(mode="follow")
        assert ok.successful
        target = REST + [0.02, 0.0, 0.001]
        for k in range(324, 700):
            probe.servo_jp.publish(make_joint_state(k * MS, position=target))
            probe.exchange(k)
        np.testing.assert_allclose(probe.wait_setpoint(699).position, target, atol=1e-4)

        # not enabled: nothing is commanded
        probe.state.publish(OperatingState(state="DISABLED"))
        wait_log(probe, process, "console DISABLED")
        probe.measured.publish(make_joint_state(700 * MS, position=REST, velocity=[0, 0, 0]))
        wait_log(
            probe, process, "console DISABLED: not commanding"
        )  # sample 700 seen, not commanded
        probe.state.publish(OperatingState(state="ENABLED"))
        wait_log(probe, process, "console ENABLED (was DISABLED)")
        probe.exchange(701)
        assert 700 * MS not in probe.stamps(probe.servo_jf)

        process.signal(signal.SIGINT)
        assert probe.wait(lambda: not process.alive(), MESSAGE_TIMEOUT)
        code = process.stop()
    output = process.log_path.read_text()  # (ManagedProcess.output() needs the log still open)
    assert code == 0, output
    assert (
        "controller_node: 700 samples, 699 commands, 1 malformed measured_js" in output
        and "on_sample median" in output
    )
    print([line for line in output.splitlines() if "controller_node:" in line])


@pytest.mark.slow
@pytest.mark.parametrize("native_loop", [True, False], ids=["native_loop", "executor"])
def test_a_sample_stamped_in_the_future_is_dropped_and_never_the_newest(
    probe, tmp_path, native_loop
):
    """Issue 26 item 5: one measured_js stamped an hour after this host's clock made the native
    loop drop every later sample, silently (no log, no counter): the driver then zeroed the
    current and disabled after silence_disable. Now it is dropped, counted and logged, and the
    samples after it are answered, each with its own servo_jf (by counts: a sample is sent once
    the previous one's answer is in)."""
    args = ["-p", "mode:=gravity", "-p", f"native_loop:={str(native_loop).lower()}"]
    with managed(node_cmd(*args), tmp_path / "controller.log") as process:
        probe.connect()
        probe.state.publish(OperatingState(state="ENABLED"))
        wait_log(probe, process, "console ENABLED")
        base = time.time_ns() // MS - 60_000  # stamps [ms] of a minute ago: the past
        for k in range(base, base + 50):
            probe.exchange(k)
        future = time.time_ns() + 3600 * 10**9
        probe.measured.publish(make_joint_state(future, position=REST, velocity=[0.0, 0.0, 0.0]))
        wait_log(probe, process, "after this host's clock")
        for k in range(base + 50, base + 100):  # before issue 26: no servo_jf for any of these
            probe.exchange(k)
        assert future not in probe.stamps(probe.servo_jf)
        process.signal(signal.SIGINT)
        assert probe.wait(lambda: not process.alive(), MESSAGE_TIMEOUT)
        code = process.stop()
    output = process.log_path.read_text()
    assert code == 0, output
    assert (
        "100 samples, 100 commands, 0 malformed measured_js, 1 stamped from the future" in output
    )
    assert output.count("after this host's clock") == 1


@pytest.mark.slow
def test_launcher_refused_trajectory_at_start_up_stays_in_hold(probe, tmp_path):
    cmd = [
        str(REPO / "ros_ws" / "controller_node.sh"),
        "--mode",
        "track",
        "--trajectory",
        "validation",
    ]
    with managed(cmd, tmp_path / "launcher.log") as process:
        probe.connect()
        wait_log(probe, process, "trajectory 'validation' refused")
        assert probe.get_param("mode") == "hold"
        assert "staying in hold mode instead of track" in process.output()
        (refused,) = probe.set_params(mode="track")
        assert not refused.successful and "validation" in refused.reason


@pytest.mark.parametrize(
    "ros_args, message",
    [
        (("-p", "mode:=fly"), "unknown mode 'fly'"),
        (("-p", "control_law:=pid"), "unknown control_law 'pid'"),
        (("-p", "trajectory:=circle"), "unknown trajectory 'circle'"),
        (("-p", "model_params:=cda"), "unknown parameter set 'cda'"),
    ],
)
@pytest.mark.slow
def test_bad_parameters_end_the_node_with_a_clear_error(tmp_path, ros_args, message):
    with managed(node_cmd(*ros_args), tmp_path / "bad.log") as process:
        assert wait_for(lambda: not process.alive(), STARTUP_TIMEOUT)
        code = process.stop()
    output = process.log_path.read_text()
    assert code == 2 and message in output, output


@pytest.mark.slow
@pytest.mark.parametrize(
    "file, old, new, ros_args, message",
    [
        # issue 26 item 7: training force_limit x100, a viscous feed-forward of 500
        (
            "training.yaml",
            "force_limit: [0.3, 0.2, 2.5]",
            "force_limit: [30.0, 20.0, 250.0]",
            ("-p", "coupling_role:=trainer"),
            "field 'force_limit' [30.0, 20.0, 250.0] exceeds",
        ),
        (
            "training.yaml",
            "viscous: 0.5 ",
            "viscous: 500.0 ",
            ("-p", "coupling_role:=trainee"),
            "field 'viscous' must be at most 1",
        ),
        (
            "control.yaml",
            "  viscous: 1.0\n",
            "  viscous: 500.0\n",
            (),
            "feed-forward factor viscous must be at most 1",
        ),
    ],
)
def test_a_config_past_the_rating_ends_the_node_naming_the_key(
    tmp_path, file, old, new, ros_args, message
):
    """A real controller process refuses to start with such a file (ARASH_CONFIG_DIR)."""
    import shutil

    from arash_dynamics.config import config_dir

    folder = tmp_path / "config"
    shutil.copytree(config_dir(), folder)
    text = (folder / file).read_text()
    assert text.count(old) == 1, old
    (folder / file).write_text(text.replace(old, new))
    env = {"ARASH_CONFIG_DIR": str(folder)}
    with managed(node_cmd(*ros_args), tmp_path / "bad.log", env=env) as process:
        assert wait_for(lambda: not process.alive(), STARTUP_TIMEOUT)
        code = process.stop()
    output = process.log_path.read_text()
    assert code == 2 and message in output, output


@pytest.mark.slow
def test_in_process_on_sample_publishes_and_returns_the_effort(probe):
    from arash_control.controller_node import ControllerNode

    context = probe.node.context
    node = ControllerNode(
        subscribe_measured=False,
        context=context,
        namespace=NS,
        parameter_overrides=[Parameter("mode", value="hold")],
    )
    probe.executor.add_node(node)
    try:
        probe.connect(subscribe_measured=False)
        assert node.get_parameter("subscribe_measured").value is False
        efforts = []
        for chunk in range(20):  # 50 at a time: the probe's queues hold 100
            efforts += [
                node.on_sample(Sample(k * MS, REST.copy(), np.zeros(3), "ENABLED"))
                for k in range(1 + 50 * chunk, 51 + 50 * chunk)
            ]
            assert probe.wait(
                lambda: len(probe.servo_jf) == len(probe.setpoint_js) == len(efforts)
            )
        assert all(e is not None for e in efforts)
        np.testing.assert_allclose(probe.servo_jf[-1].effort, efforts[-1], atol=0)
        assert probe.stamps(probe.servo_jf) == [k * MS for k in range(1, 1001)]
        assert node.on_sample(Sample(1001 * MS, REST.copy(), np.zeros(3), "DISABLED")) is None
        median, p99 = node.timing()
        print(
            f"on_sample (in-process, with publishing): median {median * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us"
        )
    finally:
        probe.executor.remove_node(node)
        node.destroy_node()
