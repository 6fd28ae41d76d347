"""The driver node over real UDP (loopback) and real DDS.

Part 1: against a small board written here with protocol.py (``Board``): lock-step or paced
1 kHz, the board rules of protocol.md that the driver relies on (newest COMMAND, ENABLE,
RESET_FAULT+ENABLE, 20-tick watchdog, e-stop latch), no physics. In the first test the
counts encode the seq (``counts = (seq, -seq, 2 seq)``), so every measured_js names the STATE
it came from; elsewhere the console rests inside the workspace.

Part 2 (below): the driver against the emulator of arash_driver.emulator (processes).
Checks are by counts and logs, never by wall-clock timing.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import select
import signal
import socket
import threading
import time
from pathlib import Path
from collections.abc import Mapping
from typing import Callable, Iterator

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState, Joy
from std_msgs.msg import String
from std_srvs.srv import Trigger

from arash_driver import protocol
from arash_driver.calibration import DriveTrain
from arash_driver.driver_node import DEFAULT_EXECUTOR
from arash_driver.protocol import Command, ProtocolError, State, decode_command, encode_state
from arash_dynamics.ros_common import (
    EVENT_QOS,
    LATCHED_QOS,
    STREAM_QOS,
    make_joint_state,
    qos_with_depth,
    stamp_to_ns,
)
from support import echo_qos, managed, python_module_cmd, wait_for

pytestmark = pytest.mark.ros
DEEP_QOS = QoSProfile(depth=100_000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

NS = "/arash"
DRIVE = DriveTrain.load()
JPC = DRIVE.joint_per_count
WATCHDOG_TICKS = 20
TEST_LINK_TIMEOUT = 5.0     # s: see driver_cmd
LOCKSTEP_HISTORY = 50_000   # measured_js the driver keeps in lock-step tests: 10 s at 5 kHz


def seq_counts(seq: int) -> tuple[int, int, int]:
    return (seq % 100_000, -(seq % 100_000), 2 * (seq % 100_000))


def rest_counts(seq: int) -> tuple[int, int, int]:
    return (100, 400, -300)     # inside the workspace, away from the joint-limit guard


def seq_of_position(position) -> int:
    return int(round(position[0] / JPC[0]))


# ------------------------------------------------------------------ a small board
class Board:
    """A board on a real UDP socket: STATEs from a thread, COMMANDs applied as protocol.md says.

    ``lockstep=True``: after each STATE wait (up to ``answer_wait`` s) for the COMMAND answering
    it. Otherwise one STATE every ``period`` s (paced with select, COMMANDs read in between).
    """

    def __init__(self, *, lockstep: bool = True, period: float = 0.001, answer_wait: float = 2.0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.lockstep = lockstep
        self.period = period
        self.answer_wait = answer_wait
        self.lock = threading.Lock()
        self.host: tuple[str, int] | None = None
        self.seq = 0
        self.counts: Callable[[int], tuple[int, int, int]] = rest_counts
        self.buttons = 0
        self.estop = False
        self.estop_latched = False
        self.tripped = False
        self.enabled = False
        self.dac = (0, 0, 0)
        self.in_force = 0            # cmd_seq
        self.last_accepted: int | None = None
        self.ticks_without_command = 0
        self.new_command = False
        self.commands: list[tuple[int, Command]] = []      # (STATE seq when received, COMMAND)
        self.sent: list[State] = []
        self.watchdog_trip_ticks: list[int] = []
        self.inject: Callable[["Board", State, bytes], list[bytes]] | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- COMMANDs
    def _receive(self, timeout: float) -> bool:
        ready, _w, _x = select.select([self.sock], [], [], max(0.0, timeout))
        if not ready:
            return False
        data, source = self.sock.recvfrom(2048)
        try:
            command = decode_command(data)
        except ProtocolError:
            return True
        with self.lock:
            if source != self.host or command.reset_fault:
                self.last_accepted = None
            self.host = source
            self.commands.append((self.seq, command))
            if self.last_accepted is not None and not protocol.seq_newer(command.seq, self.last_accepted):
                return True
            self.last_accepted = command.seq
            if self.tripped or self.estop_latched:
                if command.reset_fault and command.enable and not self.estop:
                    self.tripped = self.estop_latched = False
                else:
                    return True
            self.new_command = True
            self.in_force = command.seq
            self.enabled = command.enable and not self.estop
            self.dac = command.dac
        return True

    def wait_hello(self, timeout: float = 20.0) -> Command:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self._receive(deadline - time.monotonic()) and self.commands:
                return self.commands[-1][1]
        raise AssertionError("no hello COMMAND from the driver")

    # -- STATEs
    def _tick(self) -> None:
        with self.lock:
            if self.estop:
                self.enabled = False
                self.estop_latched = True
            if self.enabled:
                self.ticks_without_command = 0 if self.new_command else self.ticks_without_command + 1
                if self.ticks_without_command >= WATCHDOG_TICKS:
                    self.enabled, self.tripped = False, True
                    self.watchdog_trip_ticks.append(self.seq + 1)
            self.new_command = False
            self.seq = protocol.seq_next(self.seq)
            status = (
                (protocol.STATUS_ENABLED if self.enabled else 0)
                | (protocol.STATUS_WATCHDOG if self.tripped else 0)
                | (protocol.STATUS_ESTOP if self.estop else 0)
            )
            state = State(self.seq, 1000 * self.seq, self.counts(self.seq), self.in_force, status, self.buttons, 0)
            self.sent.append(state)
            host = self.host
        data = encode_state(state)
        datagrams = [data] if self.inject is None else self.inject(self, state, data)
        for datagram in datagrams:
            self.sock.sendto(datagram, host)

    def _run(self) -> None:
        next_tick = time.monotonic()
        while not self._stop.is_set():
            self._tick()
            if self.lockstep:
                seq = self.seq
                deadline = time.monotonic() + self.answer_wait
                while not self._stop.is_set() and time.monotonic() < deadline:
                    self._receive(min(0.05, deadline - time.monotonic()))
                    if any(cmd.state_seq == seq for _s, cmd in self.commands[-5:]):
                        break
            else:
                next_tick += self.period
                while not self._stop.is_set():
                    remaining = next_tick - time.monotonic()
                    if remaining <= 0 or not self._receive(remaining):
                        break
                if next_tick < time.monotonic():
                    # this process stalled: the world pauses with it (as the emulator's does); a
                    # burst of late ticks would starve the host of time to answer
                    next_tick = time.monotonic()

    def start(self) -> "Board":
        self.wait_hello()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def pause(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self._thread = None
        self._stop.clear()

    def resume(self) -> None:
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self.pause()
        self.sock.close()

    def commands_after(self, index: int) -> list[tuple[int, Command]]:
        with self.lock:
            return list(self.commands[index:])


@contextlib.contextmanager
def board(**kwargs) -> Iterator[Board]:
    instance = Board(**kwargs)
    try:
        yield instance
    finally:
        instance.close()


# ------------------------------------------------------------------ the ROS side of the test
class Probe:
    """A node of the test: subscribes to the driver's outputs, calls its services."""

    def __init__(self, context, name: str = "driver_probe"):
        self.node = rclpy.create_node(name, context=context)
        self.lock = threading.Lock()
        self.measured: list[JointState] = []
        self.publication_sequences: list[int] = []     # of each measured, from its MessageInfo
        self.echoed = 0
        self.states: list[str] = []
        self.buttons: list[list[int]] = []
        self.diagnostics: dict[str, str] = {}
        self.diagnostic_name = ""
        self.diagnostics_received = 0
        self.responder: Callable[[JointState], JointState | None] | None = None
        self.servo = self.node.create_publisher(JointState, f"{NS}/servo_jf", STREAM_QOS)
        self.node.create_subscription(String, f"{NS}/operating_state", self._on_state, LATCHED_QOS)
        self.node.create_subscription(Joy, f"{NS}/buttons", self._on_buttons, EVENT_QOS)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10)
        self._measured_sub = None
        self.clients = {name: self.node.create_client(Trigger, f"{NS}/{name}") for name in ("enable", "disable", "reset_fault")}
        self.lifecycle = self.node.create_client(ChangeState, f"{NS}/driver/change_state")

    def subscribe_measured(self, timeout: float = 30.0) -> None:
        """Subscribe measured_js twice once the driver publishes it: reliable with a very deep
        reader queue (this Python process may fall behind the 1 kHz stream; nothing may be
        dropped for the checks) and with the QoS `ros2 topic echo` would choose (its depth 5 may
        drop messages under load: only that it receives them is checked)."""
        topic = f"{NS}/measured_js"
        assert wait_for(lambda: self.node.count_publishers(topic) > 0, timeout), "no measured_js publisher"
        self._measured_sub = self.node.create_subscription(JointState, topic, self._on_measured, DEEP_QOS)
        self._echo_sub = self.node.create_subscription(JointState, topic, self._on_echo, echo_qos(self.node, topic))
        # The responder answers the newest sample, as the controller node does (depth 1): a
        # backlog (lock-step runs at tens of kHz until someone commands) is skipped, not
        # answered sample by sample with efforts the driver must drop as too old.
        self._responder_sub = self.node.create_subscription(JointState, topic, self._on_newest,
                                                            qos_with_depth(STREAM_QOS, 1))

    def _on_echo(self, msg: JointState) -> None:
        with self.lock:
            self.echoed += 1

    def _on_measured(self, msg: JointState, info: dict) -> None:
        with self.lock:
            self.measured.append(msg)
            self.publication_sequences.append(info.get("publication_sequence_number", 0))

    def _on_newest(self, msg: JointState) -> None:
        if self.responder is not None:
            reply = self.responder(msg)
            if reply is not None:
                self.servo.publish(reply)

    def _on_state(self, msg: String) -> None:
        with self.lock:
            self.states.append(msg.data)

    def _on_buttons(self, msg: Joy) -> None:
        with self.lock:
            self.buttons.append(list(msg.buttons))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == f"{NS}/driver":
                with self.lock:
                    self.diagnostic_name = status.name
                    self.diagnostics = {kv.key: kv.value for kv in status.values}
                    self.diagnostics_received += 1

    def state(self) -> str | None:
        with self.lock:
            return self.states[-1] if self.states else None

    def diag(self, key: str) -> str | None:
        with self.lock:
            return self.diagnostics.get(key)

    def wait_diagnostics_after_now(self, timeout: float = 10.0) -> bool:
        """Wait for a /diagnostics status the driver built after this call: the second one
        received from now (the first may have been built before and still be in flight)."""
        with self.lock:
            mark = self.diagnostics_received
        return wait_for(lambda: self.diagnostics_received >= mark + 2, timeout)

    def diag_int(self, key: str) -> int:
        value = self.diag(key)
        return int(value) if value not in (None, "") else -1

    def call(self, name: str, timeout: float = 20.0, attempt: float = 5.0) -> Trigger.Response:
        """Call a Trigger service, again after ``attempt`` s without an answer. rmw_fastrtps
        drops a response when the server has not yet matched this client's response reader
        ("client will not receive response", seen once in a suite run just after the driver
        started): the request was carried out, only its answer is lost. The driver's services
        are idempotent, so asking again is what a user would do."""
        client = self.clients[name]
        assert client.wait_for_service(timeout_sec=timeout), f"service {name} not available"
        deadline = time.monotonic() + timeout
        while True:
            future = client.call_async(Trigger.Request())
            if wait_for(future.done, min(attempt, max(0.0, deadline - time.monotonic()))):
                return future.result()
            client.remove_pending_request(future)
            assert time.monotonic() < deadline, f"service {name} did not answer within {timeout} s"

    def change_state(self, transition: int, timeout: float = 20.0) -> bool:
        assert self.lifecycle.wait_for_service(timeout_sec=timeout)
        future = self.lifecycle.call_async(ChangeState.Request(transition=Transition(id=transition)))
        assert wait_for(future.done, timeout)
        return future.result().success

    def measured_snapshot(self) -> list[JointState]:
        with self.lock:
            return list(self.measured)

    def publication_snapshot(self) -> list[int]:
        """The writer's sequence number of each measured_js received, in arrival order: a gap
        means the driver published a message this reader never got."""
        with self.lock:
            return list(self.publication_sequences)


@pytest.fixture
def probe():
    context = rclpy.Context()
    rclpy.init(context=context)
    instance = Probe(context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(instance.node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    try:
        yield instance
    finally:
        # The spinning thread must be out of the executor before the node goes: a probe that
        # fell behind a lock-step stream still has callbacks to run when the test ends.
        executor.shutdown(timeout_sec=10.0)
        thread.join(10.0)
        instance.node.destroy_node()
        rclpy.try_shutdown(context=context)


def driver_cmd(port: int, *params: str, executor: str = DEFAULT_EXECUTOR) -> list[str]:
    """The driver's command line. ``link_timeout`` is 5 s unless given: a loaded machine may
    pause a board (this test process, the emulator) for more than the default 0.1 s, and these
    tests check link loss only where they stop the board on purpose."""
    args = ["--executor", executor, "--ros-args", "-r", f"__ns:={NS}", "-p", f"board_port:={port}"]
    if not any(param.startswith("link_timeout:=") for param in params):
        params = (f"link_timeout:={TEST_LINK_TIMEOUT}", *params)
    for param in params:
        args += ["-p", param]
    return python_module_cmd("arash_driver.driver_node", *args)


def wait_state(probe: Probe, state: str, timeout: float = 20.0) -> bool:
    return wait_for(lambda: probe.state() == state, timeout)


def enable(probe: Probe, brd: Board, timeout: float = 20.0) -> None:
    """Call enable until the driver accepts (it refuses until STATEs stream) and the board's
    amplifiers are on."""
    assert wait_for(lambda: probe.call("enable").success, timeout, poll=0.2), "enable refused"
    assert wait_for(lambda: brd.enabled, timeout), "the board did not enable"


# ------------------------------------------------------------------ part 1: the scripted board
def test_measured_js_one_per_valid_state_and_faults_counted(probe, tmp_path):
    """Lock-step driver; the board injects duplicates, reordering, corruption, losses and a
    foreign sender. measured_js: one message per valid new STATE, in order, exact positions."""
    foreign = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = np.random.default_rng(7)
    kinds = ["dup", "late", "corrupt", "lost", "foreign", "short"]
    missing_kinds = {"late", "corrupt", "lost"}     # the STATEs that never become a measurement
    injected = dict.fromkeys(kinds, 0)
    held: list[bytes] = []
    missing: set[int] = set()
    phase = {"inject": False}

    def kind_of(seq: int) -> str | None:
        return kinds[(seq // 10) % len(kinds)] if seq % 10 == 0 else None

    def inject(board: Board, state: State, data: bytes) -> list[bytes]:
        out = [held.pop()] if held else []          # a late STATE goes after the next one
        kind = kind_of(state.seq) if phase["inject"] else None
        if kind is None:
            return [data] + out
        injected[kind] += 1
        if kind in missing_kinds:
            missing.add(state.seq)
        if kind == "dup":
            return [data, data] + out
        if kind == "late":
            held.append(data)
            return out
        if kind == "corrupt":
            bad = bytearray(data)
            bad[int(rng.integers(8, 35))] ^= 0x10
            return [bytes(bad)] + out
        if kind == "lost":
            return out
        if kind == "short":
            return [data[:6], data] + out
        foreign.sendto(encode_state(State(state.seq, state.tick_us, (999_999, 0, 0))), board.host)
        return [data] + out

    with board(lockstep=True, answer_wait=0.2) as brd, managed(driver_cmd(brd.port, "lockstep:=true"), tmp_path / "driver.log") as proc:
        brd.counts = seq_counts
        brd.inject = inject
        hello = brd.wait_hello()
        assert hello.state_seq == 0 and not hello.enable and hello.dac == (0, 0, 0)
        brd.resume()
        probe.subscribe_measured()
        assert wait_for(lambda: len(probe.measured_snapshot()) > 20, 30), proc.output()
        first_counted = brd.seq + 1
        phase["inject"] = True
        assert wait_for(lambda: brd.seq > first_counted + 600, 120), proc.output()
        phase["inject"] = False
        last = brd.seq + 5
        assert wait_for(lambda: brd.seq > last + 5, 30)
        brd.pause()
        assert wait_for(lambda: any(seq_of_position(m.position) >= last for m in probe.measured_snapshot()), 20)
        # the driver has handled every STATE (their measured_js arrived): counters are final
        assert probe.wait_diagnostics_after_now()
        messages = probe.measured_snapshot()
        output = proc.output()
        proc.stop()
    foreign.close()
    seqs = [seq_of_position(m.position) for m in messages]
    window = [s for s in seqs if first_counted <= s <= last]
    assert len(missing) > 20
    assert window == [s for s in range(first_counted, last + 1) if s not in missing]
    assert 999_999 not in seqs
    stamps = [stamp_to_ns(m.header.stamp) for m in messages]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    # lock-step: board time is the time base, stamps step exactly by the ticks
    for (sa, ta), (sb, tb) in zip(zip(seqs, stamps), zip(seqs[1:], stamps[1:])):
        assert tb - ta == (sb - sa) * 1_000_000
    for m, s in zip(messages, seqs):
        np.testing.assert_allclose(m.position, np.array(seq_counts(s)) * JPC, rtol=0, atol=1e-12)
        assert list(m.name) == ["phi", "psi", "d"] and len(m.velocity) == 3 and list(m.effort) == [0, 0, 0]
    assert probe.echoed > 0                      # `ros2 topic echo` (default QoS) can show it
    assert probe.diagnostic_name == f"{NS}/driver"
    assert probe.diag_int("duplicated") >= injected["dup"]
    assert probe.diag_int("reordered") >= injected["late"]
    assert probe.diag_int("invalid_crc") >= injected["corrupt"]
    assert probe.diag_int("invalid_short") >= injected["short"]
    assert probe.diag_int("foreign") >= injected["foreign"]
    assert probe.diag_int("lost") >= injected["lost"]
    assert "dropped a duplicated STATE" in output and "dropped a late STATE" in output
    assert "dropped a datagram from 127.0.0.1" in output


def test_services_enable_disable_reset_and_board_latches(probe, tmp_path):
    with board(lockstep=True) as brd, managed(driver_cmd(brd.port, "lockstep:=true"), tmp_path / "driver.log") as proc:
        brd.start()
        assert wait_state(probe, "DISABLED"), proc.output()
        mark = len(brd.commands)
        enable(probe, brd)
        assert wait_state(probe, "ENABLED")
        assert wait_for(lambda: brd.enabled, 10)
        flags = [cmd.flags for _s, cmd in brd.commands_after(mark)]
        first_enable = next(i for i, f in enumerate(flags) if f & protocol.FLAG_ENABLE)
        assert flags[first_enable] == protocol.FLAG_ENABLE | protocol.FLAG_RESET_FAULT
        assert wait_for(lambda: brd.commands[-1][1].flags == protocol.FLAG_ENABLE, 10)
        # every STATE answered exactly once, zero current (no controller), state_seq = that STATE
        mark = len(brd.commands)
        assert wait_for(lambda: len(brd.commands) > mark + 50, 30)
        answered = [cmd.state_seq for _s, cmd in brd.commands_after(mark)]
        assert len(answered) == len(set(answered)) and all(b == a + 1 for a, b in zip(answered, answered[1:]))
        assert all(cmd.dac == (0, 0, 0) for _s, cmd in brd.commands_after(mark))
        assert probe.call("disable").success and wait_state(probe, "DISABLED")
        assert wait_for(lambda: not brd.enabled, 10)
        # a watchdog trip seen in the STATEs: FAULT; enable refused until reset_fault
        assert probe.call("enable").success and wait_for(lambda: brd.enabled, 10)
        with brd.lock:
            brd.enabled, brd.tripped = False, True
        assert wait_state(probe, "FAULT")
        response = probe.call("enable")
        assert not response.success and "reset_fault" in response.message
        response = probe.call("reset_fault")
        assert response.success, response.message
        assert wait_state(probe, "DISABLED") and brd.tripped          # acknowledged, still latched
        assert probe.call("enable").success
        assert wait_for(lambda: brd.enabled and not brd.tripped, 10)  # RESET_FAULT+ENABLE cleared it
        # e-stop: FAULT; reset refused while pressed; after release reset, then enable again
        with brd.lock:
            brd.estop = True
        assert wait_state(probe, "FAULT")
        response = probe.call("reset_fault")
        assert not response.success and "pressed" in response.message
        with brd.lock:
            brd.estop = False
        assert wait_for(lambda: probe.call("reset_fault").success, 10)
        assert wait_state(probe, "DISABLED")
        assert probe.call("enable").success and wait_for(lambda: brd.enabled, 10)
        response = probe.call("reset_fault")
        assert not response.success and "no fault" in response.message
        output = proc.output()
    assert probe.states[0] == "DISABLED"
    assert "FAULT: board watchdog tripped" in output and "FAULT: e-stop pressed" in output


def test_servo_jf_commands_clamp_bad_input_and_timeout(probe, tmp_path):
    """servo_jf -> COMMAND (DAC from console.md, state_seq = the STATE of the stamp), effort
    clamp, a bad servo_jf gives zero current and a log line, silence gives zero current."""
    request = {"effort": [0.1, -0.2, 1.0], "bad": False}

    def respond(msg: JointState) -> JointState | None:
        if request["effort"] is None:
            return None
        reply = make_joint_state(stamp_to_ns(msg.header.stamp), effort=request["effort"])
        if request["bad"]:
            reply.effort = [float("nan"), 0.0, 0.0]
        return reply

    with board(lockstep=True) as brd, managed(driver_cmd(brd.port, "lockstep:=true"), tmp_path / "driver.log") as proc:
        brd.start()
        probe.subscribe_measured()
        enable(probe, brd)
        probe.responder = respond
        mark = len(brd.commands)
        assert wait_for(lambda: len([c for _s, c in brd.commands_after(mark) if c.dac != (0, 0, 0)]) > 100, 60), proc.output()
        control = [(s, c) for s, c in brd.commands_after(mark) if c.dac != (0, 0, 0)]
        expected = DRIVE.effort_to_dac([0.1, -0.2, 1.0])
        assert all(c.dac == expected and c.flags == protocol.FLAG_ENABLE for _s, c in control)
        # computed from the STATE the board had just sent (lock-step: freshness 0 at receipt)
        assert all(c.state_seq == s for s, c in control)
        assert len({c.state_seq for _s, c in control}) == len(control)
        # clamp
        request["effort"] = [2.0, -0.2, -9.0]
        mark = len(brd.commands)
        assert wait_for(lambda: any(c.dac[0] > expected[0] for _s, c in brd.commands_after(mark)), 20)
        clamped = DRIVE.dac_to_effort(brd.commands[-1][1].dac)
        assert clamped[0] == pytest.approx(0.5, abs=DRIVE.effort_per_code[0]) and clamped[0] <= 0.5
        assert clamped[2] == pytest.approx(-5.0, abs=DRIVE.effort_per_code[2]) and clamped[2] >= -5.0
        # a bad servo_jf: zero current at once, and a log line (commands already in flight may
        # still arrive first)
        request["bad"] = True
        mark = len(brd.commands)
        assert wait_for(lambda: len(brd.commands_after(mark)) > 60, 20)
        after = brd.commands_after(mark)
        assert sum(c.dac != (0, 0, 0) for _s, c in after) <= 10
        assert all(c.dac == (0, 0, 0) for _s, c in after[-30:])
        request["bad"] = False
        # silence: zero current (lock-step: after command_timeout ticks, then every STATE)
        request["effort"] = None
        mark = len(brd.commands)
        assert wait_for(lambda: len(brd.commands_after(mark)) > 40, 30)
        tail = brd.commands_after(mark + 15)
        assert tail and all(c.dac == (0, 0, 0) and c.enable for _s, c in tail)
        assert wait_for(lambda: probe.diag_int("command_timeouts") >= 1, 10)
        assert wait_for(lambda: "rejected servo_jf" in proc.output(), 10)
        output = proc.output()
    assert "clamped to the limits" in output
    assert "effort has a non-finite entry" in output
    assert "command timeout" in output
    # the effort in force during each tick is in measured_js (the clamped set-point, in N m / N)
    efforts = [list(m.effort) for m in probe.measured_snapshot()]
    assert any(e[0] == pytest.approx(0.5, abs=1e-3) for e in efforts)


def test_realtime_keepalive_zero_current_and_command_timeout(probe, tmp_path):
    """Paced 1 kHz board, realtime driver: keepalive at 10 Hz while disabled, a zero-current
    COMMAND every STATE while enabled, and the board's watchdog never trips."""
    with board(lockstep=False) as brd, managed(driver_cmd(brd.port), tmp_path / "driver.log") as proc:
        brd.start()
        assert wait_state(probe, "DISABLED"), proc.output()
        assert wait_for(lambda: brd.seq > 100, 20)
        mark, started = len(brd.commands), time.monotonic()
        assert wait_for(lambda: time.monotonic() - started > 2.0 and brd.seq > 1000, 30)
        keepalives, elapsed = brd.commands_after(mark), time.monotonic() - started
        # 10 Hz keepalive while disabled (a rate of the driver's clock: loose bounds)
        assert elapsed * 10 / 3 <= len(keepalives) <= elapsed * 10 + 2, (len(keepalives), elapsed)
        assert all(not c.enable and c.state_seq > 0 for _s, c in keepalives)
        for _attempt in range(3):
            enable(probe, brd)
            mark_seq, mark = brd.seq, len(brd.commands)
            assert wait_for(lambda: brd.seq > mark_seq + 300 or brd.tripped, 30)
            if not brd.tripped:
                break
            # A real-time Python process on an overloaded machine can miss 20 ms: the board
            # trips, the driver must see it (FAULT); reset and try again.
            assert wait_state(probe, "FAULT")
            assert wait_for(lambda: probe.call("reset_fault").success, 20, poll=0.3)
        answers = brd.commands_after(mark)
        assert not brd.tripped and probe.state() == "ENABLED", "the board tripped in 3 attempts"
        assert len(answers) >= 0.9 * (brd.seq - mark_seq)
        assert all(c.enable and c.dac == (0, 0, 0) for _s, c in answers)
        assert len({c.state_seq for _s, c in answers}) == len(answers)       # at most one per STATE
        assert probe.call("disable").success
        output = proc.output()
    assert "FAULT:" not in output or "FAULT: board watchdog tripped" in output


def test_lifecycle_deactivate_and_sigint_turn_amplifiers_off(probe, tmp_path):
    with board(lockstep=True) as brd, managed(driver_cmd(brd.port, "lockstep:=true"), tmp_path / "driver.log") as proc:
        brd.start()
        enable(probe, brd)
        assert probe.change_state(Transition.TRANSITION_DEACTIVATE)
        assert wait_for(lambda: not brd.enabled, 10)
        assert wait_state(probe, "DISABLED")
        response = probe.call("enable")
        assert not response.success and "not active" in response.message
        assert probe.change_state(Transition.TRANSITION_ACTIVATE)
        assert wait_for(lambda: probe.call("enable").success, 20)
        assert wait_for(lambda: brd.enabled, 10)
        brd.pause()
        mark = len(brd.commands)
        brd.resume()
        proc.signal(2)    # SIGINT: main's finally sends amplifiers off
        assert wait_for(lambda: not proc.alive(), 20)
        assert wait_for(lambda: not brd.enabled, 5)
        last = brd.commands_after(mark)[-1][1]
        assert not last.enable and last.dac == (0, 0, 0)
        output = proc.output()
    assert proc.proc.returncode == 0, output
    assert "Traceback" not in output


@pytest.mark.parametrize("signum", [signal.SIGHUP, signal.SIGQUIT, signal.SIGTERM])
def test_hangup_quit_and_term_stop_safely(probe, tmp_path, signum):
    """Issue 11: SIGHUP ended the driver with no safe stop (only the board's watchdog cut the
    current). Every stopping signal now ends with a COMMAND with ENABLE clear, exit code 0."""
    with board(lockstep=True) as brd, managed(driver_cmd(brd.port, "lockstep:=true"), tmp_path / "driver.log") as proc:
        brd.start()
        enable(probe, brd)
        mark = len(brd.commands)
        proc.proc.send_signal(signum)   # the driver process itself, not its group
        assert wait_for(lambda: not proc.alive(), 20), proc.output()
        assert wait_for(lambda: not brd.enabled, 5)
        after = brd.commands_after(mark)
        output = proc.output()
    assert after and not after[-1][1].enable and after[-1][1].dac == (0, 0, 0)
    assert not brd.tripped and not brd.watchdog_trip_ticks      # the driver stopped it, not the watchdog
    assert proc.proc.returncode == 0, output


def test_lifecycle_shutdown_ends_the_process(probe, tmp_path):
    """Issue 11: after a lifecycle shutdown the process ends (the launcher sees it gone)."""
    with board(lockstep=True) as brd, managed(driver_cmd(brd.port, "lockstep:=true"), tmp_path / "driver.log") as proc:
        brd.start()
        enable(probe, brd)
        assert probe.change_state(Transition.TRANSITION_ACTIVE_SHUTDOWN)
        assert wait_for(lambda: not proc.alive(), 20), proc.output()
        assert not brd.enabled and not brd.tripped
        output = proc.output()
    assert proc.proc.returncode == 0, output


def test_parameters_are_read_only_and_described(probe, tmp_path):
    """Issue 11: run-time sets that returned success and were not in force. A parameter is read
    at configure, so each one is read-only (refused with the reason) and described for
    `ros2 param describe`; the socket is bound to local_host, not to every interface."""
    from rcl_interfaces.srv import DescribeParameters, ListParameters, SetParameters

    with board(lockstep=True) as brd, managed(driver_cmd(brd.port, "lockstep:=true"), tmp_path / "driver.log"):
        brd.start()
        node = probe.node
        clients = {name: node.create_client(kind, f"{NS}/driver/{name}") for name, kind in (
            ("set_parameters", SetParameters), ("describe_parameters", DescribeParameters),
            ("list_parameters", ListParameters))}
        for client in clients.values():
            assert client.wait_for_service(timeout_sec=20)

        def call(name, request):
            future = clients[name].call_async(request)
            assert wait_for(future.done, 20)
            return future.result()

        bad = {"link_timeout": float("nan"), "command_timeout": -1.0, "effort_limit": "abc", "board_port": 70000,
               "velocity_limit": [10.0, 10.0, 1.0]}
        request = SetParameters.Request()
        request.parameters = [Parameter(name, value=value).to_parameter_msg() for name, value in bad.items()]
        results = call("set_parameters", request).results
        assert results and all(not r.successful and "read-only" in r.reason for r in results), results
        names = call("list_parameters", ListParameters.Request()).result.names
        request = DescribeParameters.Request()
        request.names = [n for n in names if n not in ("use_sim_time", "start_type_description_service")]
        descriptors = call("describe_parameters", request).descriptors
        assert len(descriptors) >= 30 and all(d.description and d.read_only for d in descriptors), \
            [d.name for d in descriptors if not d.description]
        # the socket: bound to 127.0.0.1 (local_host), not 0.0.0.0
        port = brd.host[1]
        bound = [line.split()[1] for line in Path("/proc/net/udp").read_text().splitlines()[1:]
                 if line.split()[1].endswith(f":{port:04X}")]
        assert bound == [f"0100007F:{port:04X}"], bound


def test_a_controller_that_dies_leaves_the_amplifiers_off_after_silence_disable(probe, tmp_path):
    """Issue 11: after the controller died the driver sent zero current with ENABLE for ever.
    Now: zero current at once, then DISABLED after silence_disable, logged; enable again only
    through enable."""
    request = {"answer": True}

    def respond(msg: JointState) -> JointState | None:
        return make_joint_state(stamp_to_ns(msg.header.stamp), effort=[0.05, 0.0, 0.2]) if request["answer"] else None

    with board(lockstep=False) as brd, managed(driver_cmd(brd.port, "silence_disable:=0.5"),
                                                tmp_path / "driver.log") as proc:
        brd.start()
        probe.subscribe_measured()
        enable(probe, brd)
        probe.responder = respond
        assert wait_for(lambda: any(c.dac != (0, 0, 0) for _s, c in brd.commands[-50:]), 30)
        request["answer"] = False                       # the controller dies
        assert wait_state(probe, "DISABLED", 20), proc.output()
        assert wait_for(lambda: not brd.enabled, 5)
        assert wait_for(lambda: "silent for" in proc.output(), 10)
        request["answer"] = True                        # a controller again: no torque without enable
        time.sleep(0.5)
        assert not brd.enabled and probe.state() == "DISABLED"
        enable(probe, brd)
        assert wait_for(lambda: any(c.dac != (0, 0, 0) for _s, c in brd.commands[-50:]), 30)


def test_buttons_on_change(probe, tmp_path):
    with board(lockstep=True) as brd, managed(driver_cmd(brd.port, "lockstep:=true"), tmp_path / "driver.log"):
        brd.start()
        assert wait_for(lambda: probe.node.count_publishers(f"{NS}/buttons") > 0, 20)
        for value in (protocol.BUTTON_HANDLE, protocol.BUTTON_HANDLE | protocol.BUTTON_PEDAL, 0):
            with brd.lock:
                brd.buttons = value
            expected = [int(bool(value & protocol.BUTTON_HANDLE)), int(bool(value & protocol.BUTTON_PEDAL))]
            assert wait_for(lambda: probe.buttons and probe.buttons[-1] == expected, 20), probe.buttons


@pytest.mark.parametrize("param, words", [
    ("effort_limit:=[1.0, 0.5, 5.0]", ("effort_limit", "exceeds the rated")),
    # issue 11: a calibration override raised the force (5 N asked, 76 N on the d axis)
    ("torque_constant:=[0.0255, 0.0255, 0.00125]", ("torque_constant", "the calibration is the console's")),
])
def test_bad_parameter_refuses_to_start(tmp_path, param, words):
    with managed(driver_cmd(7701, param), tmp_path / "driver.log") as proc:
        assert wait_for(lambda: not proc.alive(), 60)
        output = proc.output()
    assert proc.proc.returncode != 0
    assert all(word in output for word in words), output


def test_in_core_controller(probe, tmp_path):
    """The combined arrangement's shape in this process: the driver's core runs the native
    controller (gravity mode) for every STATE; the board gets g(q) of the model through the DAC
    for each STATE, computed from that STATE; the driver publishes the controller's servo_jf
    and does not subscribe to servo_jf."""
    from arash_control.native_controller import InCoreController
    from arash_driver.driver_node import DriverNode
    from arash_dynamics.model import ConsoleModel

    context = rclpy.Context()
    rclpy.init(context=context)
    model = ConsoleModel.load("cad")
    with board(lockstep=True) as brd:
        # the link timeout of driver_cmd: a 119 ms pause of this loaded process once FAULTed it
        node = DriverNode(context=context, namespace=NS, parameter_overrides=[
            Parameter("board_port", value=brd.port), Parameter("lockstep", value=True),
            Parameter("link_timeout", value=TEST_LINK_TIMEOUT)])
        controller = InCoreController(send=lambda request, check: node.control(request, check_only=check),
                                      follow=lambda q, qd: node.core.submit_follow(q, qd),
                                      model=model, mode="gravity", friction_feedforward=False)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        thread = threading.Thread(target=executor.spin, daemon=True)
        servo: list[JointState] = []
        probe.node.create_subscription(JointState, f"{NS}/servo_jf", servo.append, DEEP_QOS)
        try:
            node.attach_controller(controller.core_arguments)
            assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
            assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
            thread.start()
            brd.start()
            enable(probe, brd)
            mark = len(brd.commands)
            assert wait_for(lambda: len(brd.commands_after(mark)) > 300, 30)
            assert wait_for(lambda: len(servo) > 300, 30)
            assert not [sub for sub in node.subscriptions if sub.topic_name.endswith("/servo_jf")]
            commands = brd.commands_after(mark)
            sent = [s.seq for s in brd.sent]
            stats = node.core.stats()
        finally:
            node.safe_stop()
            executor.shutdown(timeout_sec=10.0)
            thread.join(10.0)
            node.destroy_node()
            rclpy.try_shutdown(context=context)
    # after the 0.2 s fade-in: the model's gravity at the resting counts, on every STATE
    expected = DRIVE.effort_to_dac(model.gravity(np.array(rest_counts(0)) * JPC))
    steady = [(s, c) for s, c in commands[250:]]
    assert steady and all(c.dac == expected and c.state_seq == s for s, c in steady)
    assert [c.state_seq for _s, c in commands] == sorted({c.state_seq for _s, c in commands})
    assert stats["commands_sent"]["control"] >= len(commands) - 1 and stats["backlog_skipped"] == 0
    # servo_jf: the effort the controller asked for, stamped like the measured_js of its STATE
    np.testing.assert_allclose(servo[-1].effort, model.gravity(np.array(rest_counts(0)) * JPC), atol=1e-12)
    assert len(sent) > 300


# ------------------------------------------------------------------ part 2: driver + emulator
READY_LINE = re.compile(r"^EMULATOR READY port=(\d+) mode=(realtime|lockstep)$", re.M)
#: Without friction the emulated console swings for ever with the amplifiers off (psi and d
#: oscillate on gravity and the cables' elasticity), so positions differ from tick to tick.
MOTION = ("--no-friction",)


class TruthRows(Mapping):
    """The truth log up to some row, as ``seq -> row`` (a dict of the columns; ints but for the
    ``t``, ``q_*``, ``qd_*`` and ``effort_*`` floats). Rows are kept as float64 arrays (exact for
    these integers): a lock-step run writes tens of thousands of rows a second, and one dict
    per row took this test process to 23 GB (OOM-killed) under two CPU burners."""

    def __init__(self, columns: list[str], chunks: tuple[np.ndarray, ...]):
        self.columns = columns
        self._rows = np.concatenate(chunks) if chunks else np.empty((0, len(columns)))
        self.seqs = self._rows[:, 0].astype(np.int64) if len(self._rows) else np.empty(0, np.int64)
        self._floats = {i for i, name in enumerate(columns) if name == "t" or name.startswith(("q_", "qd_", "effort_"))}

    def _index(self, seq: int) -> int:
        i = int(np.searchsorted(self.seqs, seq))
        return i if i < len(self.seqs) and self.seqs[i] == seq else -1

    def __contains__(self, seq: object) -> bool:
        return isinstance(seq, (int, np.integer)) and self._index(int(seq)) >= 0

    def __getitem__(self, seq: int) -> dict:
        i = self._index(int(seq))
        if i < 0:
            raise KeyError(seq)
        return {name: float(v) if k in self._floats else int(v) for k, (name, v) in enumerate(zip(self.columns, self._rows[i]))}

    def __iter__(self) -> Iterator[int]:
        return iter(self.seqs.tolist())

    def __len__(self) -> int:
        return len(self.seqs)

    @property
    def last_seq(self) -> int:
        return int(self.seqs[-1]) if len(self.seqs) else 0

    def column(self, name: str) -> np.ndarray:
        return self._rows[:, self.columns.index(name)]


class TruthLog:
    """The emulator's truth CSV, read as it grows: each line is parsed once."""

    def __init__(self, path: Path):
        self.path = path
        self._offset = 0
        self._columns: list[str] = []
        self._chunks: list[np.ndarray] = []

    def rows(self) -> TruthRows:
        if self.path.exists():
            with open(self.path, "rb") as handle:
                handle.seek(self._offset)
                data = handle.read()
            data = data[: data.rfind(b"\n") + 1]   # whole lines only (the writer may be mid-line)
            self._offset += len(data)
            if not self._columns and data:
                header, _, data = data.partition(b"\n")
                self._columns = header.decode().split(",")
            if data:
                chunk = np.loadtxt(io.BytesIO(data), delimiter=",", dtype=np.float64, ndmin=2)
                if self._chunks:
                    assert chunk[0, 0] > self._chunks[-1][-1, 0], "truth seqs must increase"
                assert np.all(np.diff(chunk[:, 0]) > 0), "truth seqs must increase"
                self._chunks.append(chunk)
        return TruthRows(self._columns, tuple(self._chunks))


class EmulatorRun:
    """A running emulator process with its truth and event logs."""

    def __init__(self, process, port: int, truth: Path, events: Path):
        self.process, self.port, self.truth_path, self.events_path = process, port, truth, events
        self._truth = TruthLog(truth)

    def events(self) -> list[dict]:
        if not self.events_path.exists():
            return []
        lines = self.events_path.read_text().splitlines()
        out = []
        for line in lines:
            with contextlib.suppress(json.JSONDecodeError):   # a line being written
                out.append(json.loads(line))
        return out

    def event(self, name: str, after_seq: int = -1) -> dict | None:
        return next((e for e in self.events() if e["event"] == name and e["seq"] > after_seq), None)

    def truth(self) -> TruthRows:
        return self._truth.rows()


@contextlib.contextmanager
def emulator(tmp_path: Path, *args: str, name: str = "emulator") -> Iterator[EmulatorRun]:
    truth, events = tmp_path / f"{name}_truth.csv", tmp_path / f"{name}_events.jsonl"
    cmd = python_module_cmd("arash_driver.emulator", "--port", "0", "--truth-log", str(truth),
                            "--event-log", str(events), *args)
    with managed(cmd, tmp_path / f"{name}.log") as process:
        assert wait_for(lambda: READY_LINE.search(process.output()) is not None or not process.alive(), 60), process.output()
        match = READY_LINE.search(process.output())
        assert match is not None, process.output()
        yield EmulatorRun(process, int(match.group(1)), truth, events)


CLOCK_LINE = re.compile(r"clock: STATE seq (\d+) tick_us (\d+) -> stamp (\d+) ns")


def stamp_of_seq(seq: int, driver_log: str, truth: TruthRows) -> int:
    """The measured_js stamp [ns] of lock-step STATE ``seq`` (the inverse of lockstep_seqs)."""
    anchors = CLOCK_LINE.findall(driver_log)
    assert len(anchors) == 1, anchors
    _seq, tick_us, stamp = (int(v) for v in anchors[0])
    return stamp + (truth[seq]["tick_us"] - tick_us) * 1000


def lockstep_seqs_of_stamps(stamps: list[int], driver_log: str, truth: TruthRows) -> list[int]:
    """Seqs of lock-step measured_js stamps [ns]: the driver logs its clock anchor, and in
    lock-step stamp = tick_us * 1000 + a fixed offset."""
    anchors = CLOCK_LINE.findall(driver_log)
    assert len(anchors) == 1, anchors
    _seq, tick_us, anchor = (int(v) for v in anchors[0])
    ticks = truth.column("tick_us").astype(np.int64)
    seqs = []
    for stamp in stamps:
        delta = stamp - anchor
        assert delta % 1000 == 0
        i = int(np.searchsorted(ticks, tick_us + delta // 1000))
        assert ticks[i] == tick_us + delta // 1000
        seqs.append(int(truth.seqs[i]))
    return seqs


def lockstep_seqs(messages: list[JointState], driver_log: str, truth: TruthRows) -> list[int]:
    """Seqs of lock-step measured_js messages (see lockstep_seqs_of_stamps)."""
    return lockstep_seqs_of_stamps([stamp_to_ns(m.header.stamp) for m in messages], driver_log, truth)


def gap_report(seqs: list[int], publications: list[int]) -> str:
    """Where a stream of seqs (arrival order) departs from one per STATE, and whether the writer's
    sequence numbers have the same gap (published, not delivered) or not (never published)."""
    for index in range(1, len(seqs)):
        if seqs[index] != seqs[index - 1] + 1:
            window = slice(max(0, index - 3), index + 3)
            return (f"at arrival {index}: seqs {seqs[window]}, writer sequence numbers "
                    f"{publications[window]}; arrived later: "
                    f"{sorted(set(range(seqs[index - 1] + 1, seqs[index])) & set(seqs[index:]))}")
    return "no gap"


def truth_counts(row: dict) -> tuple[int, int, int]:
    return (row["counts_phi"], row["counts_psi"], row["counts_d"])


def truth_q(row: dict) -> np.ndarray:
    return np.array([row["q_phi"], row["q_psi"], row["q_d"]])


def message_counts(msg: JointState) -> tuple[int, ...]:
    return tuple(int(round(p / j)) for p, j in zip(msg.position, JPC))


def align(messages: list[JointState], expected: list[int], truth: TruthRows) -> list[int]:
    """The seqs of ``messages``: the offset into ``expected`` (the seqs the driver should have
    measured, in order) at which every message's counts equal the truth's; it must be unique
    once the console moves."""
    counts = [message_counts(m) for m in messages]
    matches = [
        offset for offset in range(len(expected) - len(counts) + 1)
        if all(counts[i] == truth_counts(truth[expected[offset + i]]) for i in range(len(counts)))
    ]
    assert matches, "measured_js does not match the truth log at any alignment"
    assert len(matches) == 1, f"{len(matches)} alignments: the console did not move"
    return expected[matches[0]: matches[0] + len(counts)]


def check_measurements(messages: list[JointState], seqs: list[int], truth: TruthRows) -> None:
    stamps = [stamp_to_ns(m.header.stamp) for m in messages]
    assert all(b > a for a, b in zip(stamps, stamps[1:])), "stamps not strictly increasing"
    for msg, seq in zip(messages, seqs):
        q = truth_q(truth[seq])
        position = np.array(msg.position)
        # floor quantisation: the measurement is at most one count below the truth
        assert np.all(q - position >= -1e-12) and np.all(q - position < JPC + 1e-12), (seq, q, position)


def test_emulator_lockstep_measured_js_equals_truth(probe, tmp_path):
    # Lock-step runs as fast as the driver answers (3-5 kHz here) while this process's DDS reader
    # may go unscheduled for a few hundred ms: the default 1000-message history would be gone
    # before the reader asks for what its socket dropped meanwhile (seen: 2 of 8 runs under load).
    history = f"measured_js_history:={LOCKSTEP_HISTORY}"
    with emulator(tmp_path, "--lockstep", *MOTION) as emu, \
            managed(driver_cmd(emu.port, "lockstep:=true", history), tmp_path / "driver.log") as drv:
        probe.subscribe_measured()
        assert wait_for(lambda: len(probe.measured_snapshot()) > 2500, 180), drv.output()
        emu.process.stop()
        messages = probe.measured_snapshot()
        publications = probe.publication_snapshot()[:len(messages)]
        drv.stop()
        output = drv.output()
    truth = emu.truth()
    # lock-step: stamps are the board's clock plus a fixed offset, so they name the seq exactly
    seqs = lockstep_seqs(messages, output, truth)
    # The writer numbers what the driver published: one per STATE, whatever DDS delivered...
    assert all(publications), "no publication sequence numbers from the rmw"
    assert {p - s for p, s in zip(publications, seqs)} == {publications[0] - seqs[0]}, \
        f"the driver did not publish exactly one measured_js per STATE: {gap_report(seqs, publications)}"
    # ...and with the history above DDS delivered every one of them.
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), \
        f"not one measured_js per STATE at the reader: {gap_report(seqs, publications)}"
    assert align(messages, sorted(truth), truth) == seqs
    assert all(truth[s]["tick_us"] - truth[seqs[0]]["tick_us"] == (s - seqs[0]) * 1000 for s in seqs)
    for msg, seq in zip(messages, seqs):
        assert message_counts(msg) == truth_counts(truth[seq])
    check_measurements(messages, seqs, truth)
    moving = [i for i, s in enumerate(seqs) if abs(truth[s]["qd_psi"]) > 0.2]
    assert len(moving) > 100
    velocity = np.array([messages[i].velocity[1] for i in moving])
    true_velocity = np.array([truth[seqs[i]]["qd_psi"] for i in moving])
    assert np.sqrt(np.mean((velocity - true_velocity) ** 2)) < 0.2 * np.sqrt(np.mean(true_velocity ** 2))


def wire_expectation(truth: TruthRows, events: list[dict]):
    """What the driver must see of the emulator's wire faults: replay the emulator's rule (a
    held STATE goes right after the next one sent) and a plain newest-seq rule, independently
    of the driver."""
    faults: dict[int, set[str]] = {}
    for event in events:
        if event["event"].startswith("state_") and "state_seq" in event:
            faults.setdefault(event["state_seq"], set()).add(event["event"][len("state_"):])
    wire, held = [], None
    for seq in sorted(truth):
        kinds = faults.get(seq, set())
        if "lost" in kinds:
            continue
        datagram = (seq, "corrupted" not in kinds)
        out = [datagram, datagram] if "duplicated" in kinds else [datagram]
        if held is not None:
            out.append(held)
            held = None
        elif "reordered" in kinds:
            held = out.pop(0)
        wire += out
    measured, seen, newest = [], set(), 0
    counts = {"duplicated": 0, "reordered": 0, "invalid": 0}
    for seq, valid in wire:
        if not valid:
            counts["invalid"] += 1
        elif seq in seen:
            counts["duplicated"] += 1
        elif seq < newest:
            counts["reordered"] += 1
            seen.add(seq)
        else:
            measured.append(seq)
            seen.add(seq)
            newest = seq
    counts["lost"] = sum(1 for s in range(min(truth), newest + 1) if s not in seen)
    return measured, counts, faults


@pytest.mark.parametrize("faults", [
    ("--loss", "0.03", "--duplicate", "0.03", "--reorder", "0.03", "--corrupt", "0.03", "--seed", "11"),
    ("--delay-ms", "4"),
], ids=["loss-dup-reorder-corrupt", "delay"])
def test_emulator_wire_faults_counted_and_never_measured(probe, tmp_path, faults):
    """Real-time: every injected fault is counted by the driver and no bad sample reaches
    measured_js (stamps strictly increasing, positions equal to the truth at the right seq). A
    foreign sender is ignored and counted."""
    foreign = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with emulator(tmp_path, *faults, *MOTION) as emu, \
            managed(driver_cmd(emu.port), tmp_path / "driver.log") as drv:
        probe.subscribe_measured()
        assert wait_for(lambda: emu.event("first_command") is not None, 30)
        host, port = emu.event("first_command")["source"].rsplit(":", 1)
        for k in range(20):
            foreign.sendto(encode_state(State(k + 1, 1000 * (k + 1), (777_777, 0, 0))), (host, int(port)))
        assert wait_for(lambda: len(probe.measured_snapshot()) > 3000, 180), drv.output()
        emu.process.stop()                       # the driver then sees no more STATEs
        assert wait_for(lambda: probe.state() == "FAULT", 20)     # link lost
        # a status with the link down was built after the last STATE: its counters are final
        assert wait_for(lambda: probe.diag("link_up") == "False", 10)
        diag = dict(probe.diagnostics)
        messages = probe.measured_snapshot()
        output = drv.output()
        drv.stop()
    foreign.close()
    truth, events = emu.truth(), emu.events()
    measured, expected, injected = wire_expectation(truth, events)
    assert all(message_counts(m)[0] != 777_777 for m in messages)
    assert int(diag["foreign"]) == 20
    seqs = align(messages, measured, truth)
    check_measurements(messages, seqs, truth)
    if "--loss" in faults:
        assert {k for kinds in injected.values() for k in kinds} == {"lost", "duplicated", "reordered", "corrupted"}
        for key in ("duplicated", "reordered", "lost"):
            assert int(diag[key]) == expected[key], (key, diag[key], expected[key])
        assert int(diag["invalid"]) == expected["invalid"] == int(diag.get("invalid_crc", 0))
        assert expected["lost"] > 20 and expected["invalid"] > 20
        assert "STATE(s) lost before seq" in output and "dropped an invalid STATE" in output
    else:
        assert not injected
        assert sum(int(diag[k]) for k in ("lost", "duplicated", "reordered", "invalid")) == 0
        assert seqs == measured[-len(seqs):] and len(measured) == len(truth)
    assert int(diag["states"]) == len(measured)


def enable_emulated(probe: Probe, emu: EmulatorRun, after_seq: int = -1, timeout: float = 30.0) -> dict:
    assert wait_for(lambda: probe.call("enable").success, timeout, poll=0.3), "enable refused"
    assert wait_for(lambda: emu.event("enabled", after_seq) is not None, timeout), "the board did not enable"
    return emu.event("enabled", after_seq)


def assert_trip_on_20th_tick(emu: EmulatorRun, after_seq: int) -> dict:
    assert wait_for(lambda: emu.event("watchdog_trip", after_seq) is not None, 30), "no watchdog trip"
    trip = emu.event("watchdog_trip", after_seq)
    assert trip["ticks_since_command"] == WATCHDOG_TICKS
    assert wait_for(lambda: trip["seq"] in emu.truth(), 10)
    truth = emu.truth()
    # (a restarted driver numbers its COMMANDs from 1 again: look after after_seq only)
    applied = int(truth.seqs[(truth.seqs > after_seq) & (truth.column("cmd_seq") == trip["last_cmd_seq"])].min())
    assert trip["seq"] - applied == WATCHDOG_TICKS         # the 20th tick after the last COMMAND
    assert truth[trip["seq"]]["status"] & protocol.STATUS_WATCHDOG
    return trip


#: Lock-step emulator that gives up waiting for an answer after 50 ms (of wall time): a dead or
#: stopped driver then trips the watchdog after 20 such ticks, while a live one (which answers
#: every STATE) cannot miss 20 in a row on a loaded machine as a real-time one can.
LOCKSTEP_FAST = ("--lockstep", "--lockstep-timeout", "0.05")


def test_emulator_watchdog_on_sigkill_and_sigstop_and_restart(probe, tmp_path):
    with emulator(tmp_path, *LOCKSTEP_FAST) as emu:
        with managed(driver_cmd(emu.port, "lockstep:=true"), tmp_path / "driver_a.log") as drv:
            enabled = enable_emulated(probe, emu)
            assert wait_for(lambda: emu.truth().last_seq > enabled["seq"] + 100, 30)
            drv.signal(9)                                    # SIGKILL: no goodbye COMMAND
            trip = assert_trip_on_20th_tick(emu, enabled["seq"])
        first_source = emu.event("first_command")["source"]
        with managed(driver_cmd(emu.port, "lockstep:=true"), tmp_path / "driver_b.log") as drv:
            assert wait_for(lambda: emu.event("new_source", trip["seq"]) is not None, 60)
            assert emu.event("new_source", trip["seq"])["source"] != first_source
            assert wait_state(probe, "FAULT", 30), drv.output()        # the board shows the trip
            response = probe.call("reset_fault")
            assert response.success, response.message
            assert wait_state(probe, "DISABLED")
            enabled = enable_emulated(probe, emu, trip["seq"])
            reset = emu.event("reset_fault", trip["seq"])
            assert reset is not None and "watchdog" in reset["cleared"]
            assert wait_for(lambda: emu.truth().last_seq > enabled["seq"] + 100, 30)
            drv.signal(19)                                   # SIGSTOP: the driver stalls
            trip = assert_trip_on_20th_tick(emu, enabled["seq"])
            drv.signal(18)                                   # SIGCONT
            assert wait_state(probe, "FAULT", 30)
            assert wait_for(lambda: probe.call("reset_fault").success, 20, poll=0.3)
            enable_emulated(probe, emu, trip["seq"])
            assert probe.call("disable").success
            assert wait_for(lambda: emu.event("disabled", trip["seq"] + 1) is not None, 20)
            output = drv.output()
    assert "FAULT: board watchdog tripped" in output


def test_emulator_estop_and_encoder_fault(probe, tmp_path):
    # Emulated time: lock-step with the native core runs at tens of kHz, so the encoder fault
    # comes long after the e-stop (the test enables the console in between: ~1 s of wall time).
    with emulator(tmp_path, *LOCKSTEP_FAST, "--estop", "6:200", "--encoder-fault", "psi:600:601") as emu, \
            managed(driver_cmd(emu.port, "lockstep:=true"), tmp_path / "driver.log") as drv:
        assert wait_for(lambda: emu.event("estop_pressed") is not None, 60)
        assert wait_state(probe, "FAULT", 30), drv.output()
        if emu.event("estop_released") is None:
            response = probe.call("reset_fault")
            assert not response.success and "pressed" in response.message
        assert wait_for(lambda: emu.event("estop_released") is not None, 180)
        released = emu.event("estop_released")
        assert wait_for(lambda: probe.call("reset_fault").success, 20, poll=0.3)
        enabled = enable_emulated(probe, emu, released["seq"])
        reset = emu.event("reset_fault", released["seq"])
        assert reset is not None and "estop" in reset["cleared"] and reset["seq"] <= enabled["seq"]
        assert emu.event("encoder_fault_start") is None, "the encoder fault came before the console was enabled"
        assert wait_for(lambda: emu.event("encoder_fault_start") is not None, 180)
        assert wait_state(probe, "FAULT", 30)
        # the driver turned the amplifiers off (the board does not on an encoder fault)
        assert wait_for(lambda: emu.event("disabled", emu.event("encoder_fault_start")["seq"]) is not None, 20)
        assert wait_for(lambda: emu.event("encoder_fault_end") is not None, 120)
        assert wait_for(lambda: probe.call("reset_fault").success, 20, poll=0.3)
        output = drv.output()
    assert "FAULT: e-stop pressed" in output and "FAULT: encoder fault" in output


def test_emulator_servo_jf_clamp_guard_bad_input_timeout(probe, tmp_path):
    """Lock-step: the truth log's effort shows the requested effort (DAC-quantised), the clamp,
    the joint-limit guard on d, zero current for a bad servo_jf and after the controller stops."""
    phase = {"name": "", "effort": None, "bad": False, "last": 0}
    first_stamp: dict[str, int] = {}    # phase -> stamp of the first STATE the responder answered in it

    def respond(msg: JointState) -> JointState | None:
        stamp = stamp_to_ns(msg.header.stamp)
        phase["last"] = stamp
        first_stamp.setdefault(phase["name"], stamp)
        if phase["effort"] is None:
            return None
        reply = make_joint_state(stamp, effort=phase["effort"])
        if phase["bad"]:
            reply.name = ["phi", "psi", "x"]
        return reply

    def run_phase(name: str, effort, ticks: int, bad: bool = False) -> None:
        phase.update(name=name, effort=effort, bad=bad)
        assert wait_for(lambda: name in first_stamp, 60), name
        start = len(probe.measured_snapshot())
        assert wait_for(lambda: len(probe.measured_snapshot()) > start + ticks, 120), name

    # Lowered effort limits keep every joint below its speed limit: d settles where the cables
    # hold 1.2 N (23 mm, past the guard at 15 mm); phi gets 0.05 N m for 0.1 s only.
    limits = "effort_limit:=[0.05, 0.1, 1.2]"
    with emulator(tmp_path, "--lockstep") as emu, \
            managed(driver_cmd(emu.port, "lockstep:=true", limits), tmp_path / "driver.log") as drv:
        probe.subscribe_measured()
        # answer from the start (zero effort while disabled): lock-step then paces the emulator to
        # this test's controller, so no backlog of old samples builds up in this process
        phase.update(name="pre", effort=[0.0, 0.0, 0.0])
        probe.responder = respond
        enabled = enable_emulated(probe, emu)
        # Samples published before the answers began pile up in the deep reader queue, and a
        # loaded machine may take longer to drain them than a phase lasts: start the phases
        # once this process answers STATEs from after the enable.
        assert wait_for(lambda: enabled["seq"] in emu.truth(), 30)
        enabled_stamp = stamp_of_seq(enabled["seq"], drv.output(), emu.truth())
        assert wait_for(lambda: phase["last"] >= enabled_stamp, 120), "the backlog was not drained"
        run_phase("hold", [0.0, -0.05, 0.5], 300)
        run_phase("clamp", [0.3, -0.05, 3.0], 100)
        run_phase("guard", [0.0, -0.05, 3.0], 1200)
        run_phase("bad", [0.0, 0.0, 0.0], 200, bad=True)
        run_phase("silent", None, 200)
        phase.update(name="end")
        assert wait_for(lambda: "end" in first_stamp, 60)
        emu.process.stop()
        output = drv.output()
        drv.stop()
    truth = emu.truth()
    # (from the stamps the responder answered: the deep reader of this process may not have
    # received the last of them yet)
    seq_of = dict(zip(first_stamp.values(), lockstep_seqs_of_stamps(list(first_stamp.values()), output, truth)))

    order = ["hold", "clamp", "guard", "bad", "silent", "end"]

    def rows(name: str, skip: int = 2) -> list[dict]:
        # the COMMAND answering STATE k is in force from tick k + 1
        lo, hi = first_stamp[name], first_stamp[order[order.index(name) + 1]]
        start = max(seq_of[lo], enabled["seq"])     # a backlog of old samples may be answered first
        return [truth[s] for s in range(start + skip, seq_of[hi] + 1) if s in truth]

    def effort(row: dict) -> np.ndarray:
        return np.array([row["effort_phi"], row["effort_psi"], row["effort_d"]])

    hold = rows("hold")
    assert all(row["status"] & protocol.STATUS_ENABLED for row in hold)
    np.testing.assert_allclose(effort(hold[-1]), DRIVE.dac_to_effort(DRIVE.effort_to_dac([0.0, -0.05, 0.5])))
    clamp = [effort(r) for r in rows("clamp")]
    assert all(abs(e[0]) <= 0.05 + 1e-12 and abs(e[2]) <= 1.2 + 1e-12 for e in clamp)
    assert clamp[-1][0] == pytest.approx(0.05, abs=DRIVE.effort_per_code[0])
    assert clamp[-1][2] == pytest.approx(1.2, abs=DRIVE.effort_per_code[2])
    guard = rows("guard")
    upper, margin = 0.016, 0.001
    engaged = 0
    for previous, row in zip(guard, guard[1:]):
        # the COMMAND answering STATE k is in force from tick k+1
        if previous["counts_d"] * JPC[2] >= upper - margin:
            assert row["effort_d"] <= 0.0
            engaged += 1
    assert engaged > 10, "the joint-limit guard never engaged"
    assert max(r["q_d"] for r in guard) < upper       # held inside the travel, short of the end stop
    assert "FAULT:" not in output
    assert all(np.all(effort(r) == 0) for r in rows("bad"))
    assert all(np.all(effort(r) == 0) for r in rows("silent", skip=WATCHDOG_TICKS // 2 + 2))
    # The watchdog stays fed. A rejected effort is no usable command either, so silence_disable
    # (1000 ticks) counts from the bad phase; lock-step may run past it before this process has
    # seen its 200 samples, and then the driver disables (tested in test_driver_logic).
    assert all(r["status"] & protocol.STATUS_ENABLED for r in (rows("bad") + rows("silent"))[:900])
    assert "rejected servo_jf: names must be" in output
    assert "joint-limit guard" in output and "clamped to the limits" in output
    assert "command timeout" in output or "lock-step: no controller answer" in output


def test_a_second_driver_on_the_same_board_is_refused_and_disturbs_nothing(probe, tmp_path):
    """Issue 11, board rule 7: while the first driver holds the board, a second one started by
    mistake gets no STATEs (the board drops its COMMANDs, naming the holder in its events), its
    enable is refused with the reason, and the first keeps commanding."""
    second_ns = "/arash_second"
    second_cmd = python_module_cmd(
        "arash_driver.driver_node", "--ros-args", "-r", f"__ns:={second_ns}", "-p", "board_port:=0",
        "-p", f"link_timeout:={TEST_LINK_TIMEOUT}")
    with emulator(tmp_path, "--quiet") as emu, managed(driver_cmd(emu.port), tmp_path / "driver.log") as first:
        enabled = enable_emulated(probe, emu)
        holder = next(e for e in emu.events() if e["event"] == "holder_acquired")["source"]
        second_cmd[second_cmd.index("board_port:=0")] = f"board_port:={emu.port}"
        with managed(second_cmd, tmp_path / "second.log") as second:
            client = probe.node.create_client(Trigger, f"{second_ns}/enable")
            assert client.wait_for_service(timeout_sec=30)
            assert wait_for(lambda: emu.event("foreign_command", enabled["seq"]) is not None, 30), second.output()
            future = client.call_async(Trigger.Request())
            assert wait_for(future.done, 20)
            response = future.result()
            foreign = emu.event("foreign_command", enabled["seq"])
            disturbed = [e["event"] for e in emu.events() if e["seq"] > enabled["seq"]
                         and e["event"] in ("holder_released", "watchdog_trip", "disabled", "new_source")]
            second_output = second.output()
        assert probe.state() == "ENABLED"
        first_output = first.output()
    assert not response.success and "another host holds it" in response.message, response.message
    assert foreign["holder"] == holder and foreign["source"] != holder
    assert disturbed == [], disturbed
    assert "FAULT:" not in first_output and "Traceback" not in second_output
