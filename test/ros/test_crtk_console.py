"""The CRTK face over real DDS, against the emulated console (real UDP, real processes): the
calls a CRTK client makes, from an rclpy client written here and, when it is there, from the
CRTK Python client itself (collaborative-robotics/crtk_python_client, unchanged).

The CRTK client is not part of this repository (no code of another project is committed): set
``CRTK_PYTHON_CLIENT`` to a clone of it (the folder holding ``src/crtk`` and ``scripts/``), e.g.
``git clone https://github.com/collaborative-robotics/crtk_python_client /tmp/crtk_python_client``
and ``CRTK_PYTHON_CLIENT=/tmp/crtk_python_client ros_ws/test.sh test/ros/test_crtk_console.py``.
Without it that test is skipped and the rclpy client's tests make the same calls. The client
imports PyKDL (orocos KDL's Python binding), which has no wheel for CPython 3.12 and is not
available here: where ``import PyKDL`` fails, ``test/fixtures/pykdl_standin/PyKDL.py`` stands in for it
(the members the client uses: Frame, Vector, Rotation.Quaternion and GetQuaternion, indexing).

The virtual box of the CRTK haptic example (``scripts/crtk_haptic_example.py``, ``run_box``:
2 cm cube about the tip's pose when it starts, p_gain -500 N/m, a wrench through ``servo_cf`` at
200 Hz from ``measured_cp``) against an emulated hand (``--hand-table``: a spring of 300 N/m
and 10 N s/m at the tip, pulling it 20 mm down, base X, 1 s after the amplifiers came on): at
rest the force the hand feels (the emulator's truth log) is p_gain x the tip's distance outside
the box within 5 %. The emulator runs the CAD model without Coulomb friction and cable
elasticity (a static force of their own would stand beside the box's); servo_cf compensates
the CAD model's gravity. The box runs in lock-step, where the board is paced to the CRTK client
(one STATE per CRTK effort): the wall of 500 N/m, rendered in real time through a Python loop
that a loaded machine pauses for tens of milliseconds, limit-cycles and trips the speed guard
(seen here under a load of 12-18 on 2 cores); paced, the test judges the rendering, not the
machine's load.
"""

from __future__ import annotations

import bisect
import contextlib
import importlib.util
import math
import os
import sys
import threading
import time
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest

from arash_driver.emulator_faults import write_hand_table
from arash_dynamics.crtk import quaternion_to_rotation
from arash_dynamics.model import ConsoleModel
from fixtures.driver import NS, driver_cmd
from support import managed, wait_for
from test_driver_emulated import emulator

pytestmark = [pytest.mark.ros, pytest.mark.slow]

# the hand pulls the tip down (base X) from d = -4 mm to about -18 mm: |d| grows, away from the RCM
# (near it the hand's lever about the RCM is |d| and the tip settles slowly)
INITIAL_POSE = (0.0, math.radians(15.0), -0.004)
HAND_WAIT = 1.0  # s after the first enable: the hand holds still (the box starts meanwhile)
HAND_RAMP = 1.0  # s: then its target goes 20 mm down along base X
SETTLE, WINDOW = 1000, 2000  # ticks after the ramp: settling, then the mean over the window
HAND_OFFSET = np.array([-0.020, 0.0, 0.0])
HAND_STIFFNESS, HAND_DAMPING = 300.0, 10.0
BOX_P_GAIN, BOX_DIM = -500.0, 0.01  # the haptic example's run_box
BOX_RATE = 200.0  # Hz, the haptic example's
CRTK_CLIENT = os.environ.get("CRTK_PYTHON_CLIENT", "")
TIMEOUT = 30.0


@pytest.fixture(scope="module")
def model() -> ConsoleModel:
    return ConsoleModel.load("cad")


def write_box_hand(path: Path, model: ConsoleModel, wait: float) -> Path:
    period = 0.01
    t = np.arange(0.0, wait + HAND_RAMP + 60.0, period)
    s = np.clip((t - wait) / HAND_RAMP, 0.0, 1.0)
    s = s * s * (3.0 - 2.0 * s)
    targets = model.tip_position(INITIAL_POSE) + s[:, None] * HAND_OFFSET
    write_hand_table(
        path,
        targets,
        period=period,
        stiffness=HAND_STIFFNESS,
        damping=HAND_DAMPING,
        grip=0.0,
        role="crtk_box",
    )
    return path


@contextlib.contextmanager
def console(
    tmp_path: Path, model: ConsoleModel, hand_wait: float = HAND_WAIT, lockstep: bool = False
) -> Iterator[tuple]:
    """The emulated console and a driver with the CRTK face. The hand holds the tip at its
    initial pose for ``hand_wait`` s after the first enable, then pulls it down (the box's).
    ``lockstep``: the board paced to the CRTK client (one STATE per CRTK effort while it
    commands), so a loaded machine's pauses do not enter the haptic loop."""
    hand = write_box_hand(tmp_path / "hand.npy", model, hand_wait)
    args = ["--params", "cad", "--no-coulomb", "--no-elasticity", "--hold-until-enabled"]
    args += ["--initial-pose", *(str(v) for v in INITIAL_POSE), "--hand-table", str(hand)]
    # The commanding client is this test process's Python thread, which a busy machine pauses:
    # a fresh-clone run beside two CPU burners went 1 s without a CRTK effort and the driver
    # disabled (silence_disable, tested in test_driver_node.py). The CRTK calls are what is
    # judged here: the longest silence the driver allows.
    params = ["model_params:=cad", "silence_disable:=10.0"]
    if lockstep:
        args.append("--lockstep")
        params.append("lockstep:=true")
    with emulator(tmp_path, *args) as emu:
        with managed(driver_cmd(emu.port, *params), tmp_path / "driver.log") as driver:
            yield emu, driver


class RclpyCrtkClient:
    """What a CRTK client does, written with rclpy: operating_state and state_command,
    measured_js/cp/cv/cf, servo_jf (no names, this clock's stamp), servo_cf."""

    def __init__(self, namespace: str, *, measured_js: bool = True):
        import rclpy
        from crtk_msgs.msg import OperatingState, StringStamped
        from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile
        from sensor_msgs.msg import JointState

        self._rclpy = rclpy
        rclpy.init()
        self.node = rclpy.create_node("crtk_test_client")
        self.lock = threading.RLock()  # wait() predicates call the getters
        self.states: list = []
        self.state_times: list[float] = []
        self.js: dict[int, JointState] = {}
        self.cp: list = []
        self.cv: list = []
        self.cf: list = []
        latched = QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        node, ns = self.node, namespace
        node.create_subscription(OperatingState, f"{ns}/operating_state", self._on_state, latched)
        if measured_js:  # 1 kHz: it would starve the 250 Hz measured_cp in a loaded process
            node.create_subscription(JointState, f"{ns}/measured_js", self._on_js, 2000)
        node.create_subscription(PoseStamped, f"{ns}/measured_cp", self._keep(self.cp), 100)
        node.create_subscription(TwistStamped, f"{ns}/measured_cv", self._keep(self.cv), 100)
        node.create_subscription(WrenchStamped, f"{ns}/measured_cf", self._keep(self.cf), 100)
        from diagnostic_msgs.msg import DiagnosticStatus

        self.period: list = []
        self.diagnostics: dict[str, str] = {}
        from diagnostic_msgs.msg import DiagnosticArray

        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)
        node.create_subscription(
            DiagnosticStatus, f"{ns}/period_statistics", self._keep(self.period), 10
        )
        # CRTK clients latch state_command (the driver reads it VOLATILE: no replay)
        self._command = node.create_publisher(StringStamped, f"{ns}/state_command", latched)
        self._servo_jf = node.create_publisher(JointState, f"{ns}/servo_jf", 10)
        self._servo_cf = node.create_publisher(WrenchStamped, f"{ns}/servo_cf", 10)
        self._move_jp = node.create_publisher(JointState, f"{ns}/move_jp", 10)
        self._move_cp = node.create_publisher(PoseStamped, f"{ns}/move_cp", 10)
        self._servo_cp = node.create_publisher(PoseStamped, f"{ns}/servo_cp", 10)
        self._types = (StringStamped, JointState, WrenchStamped, PoseStamped)
        self._executor = SingleThreadedExecutor()
        self._executor.add_node(node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        with contextlib.suppress(Exception):
            self._executor.spin()

    def close(self) -> None:
        self._executor.shutdown()
        self._thread.join(5)
        self.node.destroy_node()
        self._rclpy.try_shutdown()

    def _keep(self, into: list):
        def callback(msg) -> None:
            with self.lock:
                into.append(msg)
                del into[:-500]

        return callback

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            if status.name.endswith("/driver"):
                with self.lock:
                    self.diagnostics = {kv.key: kv.value for kv in status.values}

    def _on_state(self, msg) -> None:
        with self.lock:
            self.states.append(msg)
            self.state_times.append(time.monotonic())

    def states_after(self, since: float) -> int:
        """Index of the first operating_state received after ``since`` (time.monotonic())."""
        return next((i for i, t in enumerate(self.state_times) if t > since), len(self.states))

    def _on_js(self, msg) -> None:
        with self.lock:
            self.js[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = msg
            if len(self.js) > 5000:
                for key in sorted(self.js)[:1000]:
                    del self.js[key]

    def now_stamp(self):
        return self.node.get_clock().now().to_msg()

    def state(self):
        with self.lock:
            return self.states[-1] if self.states else None

    def wait(self, predicate, timeout: float = TIMEOUT) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if predicate():
                    return True
            time.sleep(0.01)
        with self.lock:
            return predicate()

    def state_command(self, command: str) -> None:
        msg = self._types[0](string=command)
        msg.header.stamp = self.now_stamp()
        self._command.publish(msg)

    def servo_jf(self, effort) -> None:
        msg = self._types[1](effort=[float(v) for v in effort])  # no names: CRTK
        msg.header.stamp = self.now_stamp()
        self._servo_jf.publish(msg)

    def servo_cf(self, wrench) -> None:
        msg = self._types[2]()
        msg.header.stamp = self.now_stamp()
        w = msg.wrench
        w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z = (
            float(v) for v in wrench
        )
        self._servo_cf.publish(msg)

    def move_jp(self, goal) -> float:
        """Returns the time.monotonic() of the command (a move is busy after it)."""
        msg = self._types[1](position=[float(v) for v in goal])  # no names: CRTK
        msg.header.stamp = self.now_stamp()
        sent = time.monotonic()
        self._move_jp.publish(msg)
        return sent

    def _pose(self, position):
        msg = self._types[3]()
        msg.header.stamp = self.now_stamp()
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (
            float(v) for v in position
        )
        return msg

    def move_cp(self, position) -> None:
        self._move_cp.publish(self._pose(position))

    def servo_cp(self, position) -> None:
        self._servo_cp.publish(self._pose(position))

    def measured_jp(self) -> np.ndarray:
        with self.lock:
            return np.asarray(self.js[max(self.js)].position)

    def measured_cp(self) -> np.ndarray:
        with self.lock:
            p = self.cp[-1].pose.position
        return np.array([p.x, p.y, p.z])


@pytest.fixture
def rclpy_client() -> Iterator[RclpyCrtkClient]:
    client = RclpyCrtkClient(NS)
    try:
        yield client
    finally:
        client.close()


class BoxDone(Exception):
    """The truth log holds the window check_box_force reads: the box may stop."""


def window_covered(emu) -> bool:
    """The truth log reaches 5 s past the end of the hand's ramp (emulated time: a loaded machine
    stalls the emulator, so the box runs until then, not for a wall-clock time)."""
    truth = emu.truth()
    if len(truth) == 0:
        return False
    target_x = truth.column("hand_target_x")
    moved = np.abs(target_x - target_x[0])
    if moved.max() < abs(HAND_OFFSET[0]) - 1e-9:
        return False
    return len(target_x) >= int(np.argmax(moved >= abs(HAND_OFFSET[0]) - 1e-9)) + SETTLE + WINDOW


def stop_when_covered(emu, servo_cf):
    """``servo_cf`` that ends the box (raises BoxDone) once the window is covered."""
    calls = [0]

    def send(wrench) -> None:
        calls[0] += 1
        if calls[0] % 200 == 0 and window_covered(emu):
            print(f"box: {calls[0]} wrenches, {len(emu.truth())} truth rows")
            raise BoxDone
        servo_cf(wrench)

    return send


def run_box(measured_cp, servo_cf, rate: float = BOX_RATE) -> np.ndarray:
    """The haptic example's run_box, written out (until ``servo_cf`` raises BoxDone): the box
    about the tip's pose at the start. Returns the centre."""
    center = measured_cp()
    period = 1.0 / rate
    next_time = time.monotonic()
    while True:
        position = measured_cp()
        wrench = [0.0] * 6
        for d in range(3):
            distance = position[d] - center[d]
            if distance > BOX_DIM:
                wrench[d] = BOX_P_GAIN * (distance - BOX_DIM)
            elif distance < -BOX_DIM:
                wrench[d] = BOX_P_GAIN * (distance + BOX_DIM)
        try:
            servo_cf(wrench)
        except BoxDone:
            return center
        next_time += period
        time.sleep(max(0.0, next_time - time.monotonic()))


def check_box_force(emu, model: ConsoleModel, center: np.ndarray) -> dict:
    """From the truth log: once the hand's target has stopped moving and SETTLE ticks passed,
    the mean hand force against the box's force, p_gain x the tip's mean distance outside the
    box (base X), over WINDOW ticks: at rest they balance."""
    truth = emu.truth()
    target_x = truth.column("hand_target_x")
    final = target_x[np.argmax(np.abs(target_x - target_x[0]))]
    reached = int(np.argmax(np.abs(target_x - final) <= 1e-9))
    window = slice(reached + SETTLE, reached + SETTLE + WINDOW)
    assert len(target_x[window]) == WINDOW, "the truth log does not reach the window"
    q = np.column_stack([truth.column(f"q_{j}")[window] for j in ("phi", "psi", "d")])
    tip = np.array([model.tip_position(row) for row in q])
    distance = tip[:, 0].mean() - center[0]
    outside = abs(distance) - BOX_DIM
    box_force = BOX_P_GAIN * (distance - math.copysign(BOX_DIM, distance))  # run_box's
    felt = np.column_stack([truth.column(f"hand_f{a}")[window] for a in "xyz"]).mean(axis=0)
    figures = {"outside_mm": outside * 1e3, "felt_N": felt.tolist(), "box_force_N": box_force}
    assert outside > 0.002, figures  # the hand did push the tip out of the box
    assert -felt[0] == pytest.approx(box_force, rel=0.05), figures  # equilibrium: F_hand = -F_box
    assert np.all(np.abs(felt[1:]) < 0.05 * abs(felt[0])), figures
    return figures


class Commander:
    """Sends ``command()`` at 100 Hz from a thread of its own until stopped (a CRTK client
    commanding without pause: a silent one is zeroed after crtk_command_timeout and disabled
    after silence_disable). Starts with a zero servo_cf: the console weightless."""

    def __init__(self, client: RclpyCrtkClient):
        self.command = lambda: client.servo_cf([0.0] * 6)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.01):
            self.command()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


@contextlib.contextmanager
def commanding_zero_wrench(client: RclpyCrtkClient) -> Iterator[Commander]:
    commander = Commander(client)
    try:
        yield commander
    finally:
        commander.stop()


def test_crtk_calls_from_an_rclpy_client(tmp_path, model, rclpy_client):
    client = rclpy_client
    # the hand only holds the tip where it starts (a spring of 300 N/m)
    with console(tmp_path, model, hand_wait=1e4) as (emu, driver):
        assert client.wait(lambda: client.states and client.states[-1].is_homed), driver.output()
        state = client.state()
        assert (state.state, state.is_busy) == ("DISABLED", False)
        client.state_command("enable")
        assert client.wait(lambda: client.states[-1].state == "ENABLED"), driver.output()
        with commanding_zero_wrench(client) as commander:
            # servo_cf's gravity compensation is in force
            assert client.wait(
                lambda: client.js and np.any(np.asarray(client.js[max(client.js)].effort) != 0)
            ), driver.output()
            # measured_cp/cv: the forward kinematics and J qd of the measured_js with its stamp
            assert client.wait(lambda: len(client.cp) >= 50 and len(client.cv) >= 50)
            with client.lock:
                twists = {
                    cv.header.stamp.sec * 10**9 + cv.header.stamp.nanosec: cv for cv in client.cv
                }
                recent = [
                    (cp, twists[key])
                    for cp in client.cp[-50:]
                    if (key := cp.header.stamp.sec * 10**9 + cp.header.stamp.nanosec) in twists
                ]
            newest = max(cp.header.stamp.sec * 10**9 + cp.header.stamp.nanosec for cp, _ in recent)
            # this process's 1 kHz measured_js reader may lag behind
            assert client.wait(lambda: client.js and max(client.js) >= newest)
            with client.lock:
                pairs = [
                    (cp, cv, client.js.get(cp.header.stamp.sec * 10**9 + cp.header.stamp.nanosec))
                    for cp, cv in recent
                ]
            pairs = [(cp, cv, js) for cp, cv, js in pairs if js is not None]
            # this (loaded) test process takes only part of the 1 kHz stream: some of them
            assert len(pairs) >= 3, len(pairs)
            for cp, cv, js in pairs:
                assert cp.header.stamp == cv.header.stamp and cp.header.frame_id == "arash_base"
                position, rotation = model.forward_kinematics(js.position)
                p, o = cp.pose.position, cp.pose.orientation
                np.testing.assert_allclose([p.x, p.y, p.z], position, atol=1e-12)
                np.testing.assert_allclose(
                    quaternion_to_rotation(o.x, o.y, o.z, o.w), rotation, atol=1e-12
                )
                twist = model.jacobian(js.position) @ np.asarray(js.velocity)
                v = cv.twist.linear
                np.testing.assert_allclose([v.x, v.y, v.z], twist[:3], atol=1e-12)
            force = np.array([0.0, 0.0, 1.5])  # 5 mm against the hand's spring
            resolution = np.array([1e-3, 1e-3, 3e-3])  # d's DAC code is 2.3 mN

            def commanding(send, seconds: float) -> list:
                """Command ``send`` for ``seconds``; the measured_js of the second half with an
                effort in force (this loaded process may pause: zero current meanwhile)."""
                commander.command = send
                start_ns = client.node.get_clock().now().nanoseconds
                time.sleep(seconds)
                end_ns = client.node.get_clock().now().nanoseconds
                assert client.wait(lambda: max(client.js) >= end_ns)
                with client.lock:
                    window = [
                        client.js[k]
                        for k in sorted(client.js)
                        if (start_ns + end_ns) // 2 <= k <= end_ns
                    ]
                taken = [js for js in window if np.any(np.asarray(js.effort) != 0.0)]
                assert taken, (len(window), client.state().state)
                return taken

            # servo_cf: the effort in force is g(q) + Jv(q)^T f, q the newest sample the driver's
            # CRTK thread had seen (at 250 Hz; later on a loaded machine, where it was more than
            # 300 ms behind beside the parallel phase and two burners): one of the last 2 s
            taken = commanding(lambda: client.servo_cf([*force, 0.0, 0.0, 0.0]), 1.0)
            with client.lock:
                history = dict(client.js)
            window_ns = 2 * 10**9
            stamps = [js.header.stamp.sec * 10**9 + js.header.stamp.nanosec for js in taken]
            # the effort each sample of the window would have given, once per sample (a model
            # call per pair of samples took 60 s of this test's CPU once the driver lagged)
            keys = sorted(k for k in history if min(stamps) - window_ns <= k <= max(stamps))
            predicted = np.array(
                [
                    model.gravity(history[k].position)
                    + model.jacobian(history[k].position)[:3].T @ force
                    for k in keys
                ]
            ).reshape(-1, 3)
            matched = 0
            for js, stamp in zip(taken, stamps):
                lo = bisect.bisect_left(keys, stamp - window_ns)
                hi = bisect.bisect_right(keys, stamp)
                close = np.abs(np.asarray(js.effort) - predicted[lo:hi]) <= resolution
                matched += bool(np.any(np.all(close, axis=1)))
            assert matched >= 1, (matched, len(taken))
            # servo_jf without names, stamped with this client's clock: taken by arrival
            effort = model.gravity(client.measured_jp()) + np.array([0.0, 0.0, 0.2])
            taken = commanding(lambda: client.servo_jf(effort), 1.0)
            assert any(
                np.all(np.abs(np.asarray(js.effort) - effort) <= resolution) for js in taken
            )
            commander.command = lambda: client.servo_cf([0.0] * 6)
            # period_statistics: the core's 1 kHz period and its compute time, from its samples
            assert client.wait(lambda: client.period)
            with client.lock:
                figures = {kv.key: float(kv.value) for kv in client.period[-1].values}
            assert figures["number_of_samples"] > 500, figures
            # the 1 kHz STATE period (not the crtk_rate's 4 ms, nor a diagnostics period); how
            # close to 1 ms depends on this machine's load (a benchmark's figure, not a verdict)
            assert 0.0005 < figures["period_avg"] < 0.002, figures
            assert figures["period_min"] <= figures["period_avg"] <= figures["period_max"], figures
            # two routes to the interval covered: the sum of the periods and mean x count
            assert figures["period_avg"] * figures["number_of_samples"] == pytest.approx(
                figures["statistics_interval"], rel=1e-6
            ), figures
            assert 0 < figures["compute_time_avg"] < figures["period_avg"], figures
            # pause: amplifiers off, PAUSED; resume: ENABLED again; unhome refused
            client.state_command("pause")
            assert client.wait(lambda: client.states[-1].state == "PAUSED"), driver.output()
            client.state_command("resume")
            assert client.wait(lambda: client.states[-1].state == "ENABLED"), driver.output()
            count = len(client.states)
            client.state_command("unhome")
            assert client.wait(lambda: len(client.states) > count)
            assert (client.state().state, client.state().is_homed) == ("ENABLED", True)
            assert wait_for(lambda: "unhome refused" in driver.output(), TIMEOUT)
        client.state_command("disable")
        assert client.wait(lambda: client.states[-1].state == "DISABLED"), driver.output()


def test_virtual_box_through_servo_cf_from_an_rclpy_client(tmp_path, model):
    client = RclpyCrtkClient(NS, measured_js=False)
    with console(tmp_path, model, lockstep=True) as (emu, driver):
        assert client.wait(lambda: client.states and client.states[-1].is_homed), driver.output()
        client.state_command("enable")
        assert client.wait(lambda: client.states[-1].state == "ENABLED"), driver.output()
        assert client.wait(lambda: len(client.cp) > 0)
        with commanding_zero_wrench(client):
            time.sleep(0.2)
        try:
            center = run_box(client.measured_cp, stop_when_covered(emu, client.servo_cf))
            figures = check_box_force(emu, model, center)
            print(f"virtual box, rclpy client: {figures}")
            assert "ENABLED" == client.state().state, driver.output()
        finally:
            client.close()


# ------------------------------------------------------------------ the CRTK Python client
def crtk_module():
    """The CRTK client's package ``crtk`` from CRTK_PYTHON_CLIENT, with PyKDL or its stand-in."""
    root = Path(CRTK_CLIENT)
    if not (root / "src" / "crtk" / "__init__.py").is_file():
        pytest.skip(
            "CRTK_PYTHON_CLIENT is not a clone of crtk_python_client (src/crtk): "
            "see this module's docstring"
        )
    try:
        import PyKDL  # noqa: F401
    except ImportError:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "fixtures" / "pykdl_standin"))
    sys.path.insert(0, str(root / "src"))
    os.environ.setdefault("ROS_VERSION", "2")
    import crtk

    return crtk


def test_crtk_python_client_drives_the_console(tmp_path, model):
    crtk = crtk_module()
    spec = importlib.util.spec_from_file_location(
        "crtk_haptic_example", Path(CRTK_CLIENT) / "scripts" / "crtk_haptic_example.py"
    )
    haptic = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(haptic)

    class Device:
        """A CRTK device as the client's examples build one."""

        def __init__(self, ral):
            self.utils = crtk.utils(self, ral, 1.0)
            self.utils.add_operating_state()
            self.utils.add_measured_js()
            self.utils.add_measured_cp()
            self.utils.add_measured_cv()
            self.utils.add_servo_cf()

    with console(tmp_path, model, lockstep=True) as (emu, driver):
        ral = crtk.ral("crtk_test", NS)
        try:
            device = Device(ral)
            example = haptic.crtk_haptic_example(ral, False)
            # the example's loop, its own code, until the truth log covers the window (its
            # servo_cf then raises BoxDone; the example's duration is wall time, the window
            # emulated time)
            example.samples = 10**9
            # the weightless holder below commands until the box's first wrench: in lock-step a
            # client that stops commanding lets the board run free (thousands of ticks a second),
            # and the hand, which starts 1 s of board time after the enable, moved the tip before
            # the box took its centre (the box then rendered nothing)
            stop = threading.Event()
            box_servo_cf = stop_when_covered(emu, example.servo_cf)

            def first_box_wrench_stops_the_holder(wrench) -> None:
                stop.set()
                box_servo_cf(wrench)

            example.servo_cf = first_box_wrench_stops_the_holder
            ral.spin()
            ral.check_connections(TIMEOUT)
            # home first: it waits for the board's stream (an enable before it is refused, and a
            # CRTK client does not ask again)
            assert device.home(TIMEOUT), driver.output()
            assert device.enable(TIMEOUT), driver.output()

            # weightless until the box starts (servo_cf compensates gravity)
            def weightless() -> None:
                while not stop.wait(0.01):
                    device.servo_cf(np.zeros(6))

            holder = threading.Thread(target=weightless, daemon=True)
            holder.start()
            assert device.home(TIMEOUT), driver.output()
            assert device.is_enabled() and device.is_homed()
            # measured_cp equals the forward kinematics of the measured_js of the same sample
            # (the client's timestamps: the header stamps). Matched by stamp against the
            # measured_js read before: in lock-step paced to this client, a sample's measured_cp
            # leaves with its COMMAND, after the client's next effort, so the newest measured_cp
            # is one sample behind the newest measured_js whenever the client reads both.
            seen_js: dict[float, np.ndarray] = {}
            checked: set[float] = set()
            deadline = time.monotonic() + TIMEOUT
            while len(checked) < 3 and time.monotonic() < deadline:
                jp, t_js = device.measured_jp(wait_timeout=TIMEOUT)
                seen_js[t_js] = np.asarray(jp)
                frame, t_cp = device.measured_cp(wait_timeout=TIMEOUT)
                if t_cp in seen_js and t_cp not in checked:
                    checked.add(t_cp)
                    np.testing.assert_allclose(
                        [frame.p[0], frame.p[1], frame.p[2]],
                        model.tip_position(seen_js[t_cp]),
                        atol=1e-12,
                    )
                time.sleep(0.01)
            assert len(checked) == 3, (len(checked), len(seen_js))
            # the virtual box, the example's own code; its centre is measured_cp at its start
            # (the holder still commanding, so the board has not moved on since)
            center_frame, _ = device.measured_cp()
            center = np.array([center_frame.p[0], center_frame.p[1], center_frame.p[2]])
            try:
                with contextlib.suppress(BoxDone):
                    example.run_box()
            finally:
                stop.set()
                holder.join()
            figures = check_box_force(emu, model, center)
            print(f"virtual box, CRTK client: {figures}")
            assert device.disable(TIMEOUT), driver.output()
        finally:
            ral.shutdown()


# ------------------------------------------------------------------ moves (the follow mode)
LAUNCHER = Path(__file__).resolve().parents[2] / "ros_ws" / "launch_console.py"
MOVE_NS = "/arash_move"


@contextlib.contextmanager
def follow_console(tmp_path: Path) -> Iterator:
    """The whole console (combined arrangement) with the controller in follow mode, its model
    the emulated console's (identified)."""
    cmd = [
        sys.executable,
        "-P",
        str(LAUNCHER),
        "--ns",
        MOVE_NS,
        "--run-dir",
        str(tmp_path / "run"),
    ]
    cmd += ["--emulator-port", "0", "--mode", "follow", "--no-dynamics", "--emulator-arg=--quiet"]
    # the controller's model and friction feed-forward are the emulated console's (identified):
    # IDC's acceleration-level gains on the 70 g carriage are a few tens of N/m, below what the
    # insertion's Coulomb friction (0.28 N) lets through on a move of millimetres
    cmd += ["--model-params", "identified", "--controller-param", "friction_feedforward:=true"]
    # A loaded machine pauses the driver's CRTK thread past the follow stream's 50 ms timeout,
    # and the follow mode holds until the stream resumes: the move gets there, later.
    cmd += ["--driver-param", "crtk_move_timeout:=60.0"]
    with managed(cmd, tmp_path / "launch.log") as launcher:
        yield launcher


def busy_then_idle(client: RclpyCrtkClient, since: float, timeout: float = 90.0) -> bool:
    """An operating_state with is_busy after ``since`` (client receive order), then one without."""

    def done() -> bool:
        states = client.states[client.states_after(since) :]
        busy = [i for i, s in enumerate(states) if s.is_busy]
        return bool(busy) and any(not s.is_busy for s in states[busy[0] :])

    return client.wait(done, timeout)


def test_move_jp_move_cp_servo_cp_from_an_rclpy_client(tmp_path, model):
    client = RclpyCrtkClient(MOVE_NS)
    try:
        with follow_console(tmp_path) as launcher:
            assert client.wait(lambda: client.states and client.states[-1].is_homed, 90), (
                launcher.output()
            )
            client.state_command("enable")
            assert client.wait(lambda: client.states[-1].state == "ENABLED"), launcher.output()
            assert client.wait(lambda: len(client.js) > 0)
            start = client.measured_jp()
            tolerance = np.array([0.002, 0.002, 0.0002])  # config/driver.yaml's
            # move_jp: busy, then idle at the goal
            goal = start + np.array([0.15, 0.1, 0.006])
            sent = client.move_jp(goal)
            assert busy_then_idle(client, sent), launcher.output()
            # (this process's measured_js reader may lag behind the driver's)
            assert client.wait(lambda: np.all(np.abs(client.measured_jp() - goal) <= tolerance)), (
                client.measured_jp(),
                goal,
                max(client.js),
            )
            # move_cp: the inverse kinematics of a tip position, then the same
            target_q = start + np.array([-0.1, 0.05, -0.004])
            sent = time.monotonic()
            client.move_cp(model.tip_position(target_q))
            assert busy_then_idle(client, sent), launcher.output()
            assert client.wait(
                lambda: np.all(np.abs(client.measured_jp() - target_q) <= tolerance)
            ), (client.measured_jp(), target_q)
            # servo_cp: the follow stream's target from the inverse kinematics
            target_q = start
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline:
                client.servo_cp(model.tip_position(target_q))
                time.sleep(0.01)
            assert client.wait(
                lambda: np.all(
                    np.abs(np.asarray(client.js[max(client.js)].position) - target_q) <= tolerance
                ),
                10,
            ), launcher.output()
            # a goal outside the workspace is refused: no busy
            count = len(client.states)
            client.move_jp(start + np.array([0.0, 0.0, 0.2]))
            assert client.wait(lambda: len(client.states) > count)
            assert not client.state().is_busy
            client.state_command("disable")
            assert client.wait(lambda: client.states[-1].state == "DISABLED")
    finally:
        client.close()


def test_crtk_python_client_moves(tmp_path, model):
    """The CRTK client's move_jp and move_cp: busy, then idle at the goal (its wait handle)."""
    crtk = crtk_module()
    import PyKDL

    class Device:
        def __init__(self, ral):
            self.utils = crtk.utils(self, ral, 1.0)
            self.utils.add_operating_state()
            self.utils.add_measured_js()
            self.utils.add_move_jp()
            self.utils.add_move_cp()

    with follow_console(tmp_path) as launcher:
        ral = crtk.ral("crtk_move_test", MOVE_NS)
        try:
            device = Device(ral)
            ral.spin()
            ral.check_connections(90)
            assert device.home(TIMEOUT), launcher.output()
            assert device.enable(TIMEOUT), launcher.output()
            start, _ = device.measured_jp(wait_timeout=TIMEOUT)
            tolerance = np.array([0.002, 0.002, 0.0002])
            goal = start + np.array([0.12, -0.08, 0.005])
            assert device.move_jp(goal).wait(timeout=90.0), launcher.output()
            reached, _ = device.measured_jp()
            assert np.all(np.abs(reached - goal) <= tolerance), (reached, goal)
            target_q = start + np.array([-0.05, 0.1, -0.003])
            p = model.tip_position(target_q)
            frame = PyKDL.Frame(PyKDL.Rotation(), PyKDL.Vector(*p))
            assert device.move_cp(frame).wait(timeout=90.0), launcher.output()
            reached, _ = device.measured_jp()
            assert np.all(np.abs(reached - target_q) <= tolerance), (reached, target_q)
            assert device.disable(TIMEOUT)
        finally:
            ral.shutdown()
