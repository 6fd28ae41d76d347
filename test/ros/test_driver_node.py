"""The driver node over real UDP (loopback) and real DDS, against a scripted board.

The board is ``fixtures.scripted_board.Board`` (protocol.py): lock-step or paced 1 kHz, the board
rules of protocol.md that the driver relies on (newest COMMAND, ENABLE, RESET_FAULT+ENABLE,
20-tick watchdog, e-stop latch), no physics. In the first test the counts encode the seq
(``counts = (seq, -seq, 2 seq)``), so every measured_js names the STATE it came from; elsewhere
the console rests inside the workspace.

The driver against the emulator of arash_driver.emulator: test_driver_emulated.py.
"""

from __future__ import annotations

import os
import signal
import socket
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from lifecycle_msgs.msg import Transition
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from arash_driver import protocol
from arash_driver.protocol import State, encode_state
from arash_dynamics.ros_common import make_joint_state, stamp_to_ns
from fixtures.driver import DRIVE, JPC, NS, TEST_LINK_TIMEOUT, driver_cmd
from fixtures.probe import DEEP_QOS, wait_state
from fixtures.ros_node import Spinner
from fixtures.scripted_board import Board, board, enable, rest_counts, seq_counts, seq_of_position
from support import managed, wait_for

pytestmark = [pytest.mark.ros, pytest.mark.slow]  # real processes, real time


# ------------------------------------------------------------------ the driver against the scripted board
def test_measured_js_one_per_valid_state_and_faults_counted(probe, tmp_path):
    """Lock-step driver; the board injects duplicates, reordering, corruption, losses and a
    foreign sender. measured_js: one message per valid new STATE, in order, exact positions."""
    foreign = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = np.random.default_rng(7)
    kinds = ["dup", "late", "corrupt", "lost", "foreign", "short"]
    missing_kinds = {"late", "corrupt", "lost"}  # the STATEs that never become a measurement
    injected = dict.fromkeys(kinds, 0)
    held: list[bytes] = []
    missing: set[int] = set()
    phase = {"inject": False}

    def kind_of(seq: int) -> str | None:
        return kinds[(seq // 10) % len(kinds)] if seq % 10 == 0 else None

    def inject(board: Board, state: State, data: bytes) -> list[bytes]:
        out = [held.pop()] if held else []  # a late STATE goes after the next one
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

    with (
        board(lockstep=True, answer_wait=0.2) as brd,
        managed(driver_cmd(brd.port, "lockstep:=true"), tmp_path / "driver.log") as proc,
    ):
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
        assert wait_for(
            lambda: any(seq_of_position(m.position) >= last for m in probe.measured_snapshot()), 20
        )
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
        assert (
            list(m.name) == ["phi", "psi", "d"]
            and len(m.velocity) == 3
            and list(m.effort) == [0, 0, 0]
        )
    assert probe.echoed > 0  # `ros2 topic echo` (default QoS) can show it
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
    with (
        board(lockstep=True) as brd,
        managed(driver_cmd(brd.port, "lockstep:=true"), tmp_path / "driver.log") as proc,
    ):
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
        assert len(answered) == len(set(answered)) and all(
            b == a + 1 for a, b in zip(answered, answered[1:])
        )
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
        assert wait_state(probe, "DISABLED") and brd.tripped  # acknowledged, still latched
        assert probe.call("enable").success
        assert wait_for(
            lambda: brd.enabled and not brd.tripped, 10
        )  # RESET_FAULT+ENABLE cleared it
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
    clamp, a controller that only sends bad servo_jf gives zero current (they are no answer:
    the kept effort ages out, lock-step stops waiting for it) and a log line, silence gives zero
    current."""
    request = {"effort": [0.1, -0.2, 1.0], "bad": False}

    def respond(msg: JointState) -> JointState | None:
        if request["effort"] is None:
            return None
        reply = make_joint_state(stamp_to_ns(msg.header.stamp), effort=request["effort"])
        if request["bad"]:
            reply.effort = [float("nan"), 0.0, 0.0]
        return reply

    with (
        board(lockstep=True) as brd,
        managed(driver_cmd(brd.port, "lockstep:=true"), tmp_path / "driver.log") as proc,
    ):
        brd.start()
        probe.subscribe_measured()
        enable(probe, brd)
        probe.responder = respond
        mark = len(brd.commands)
        assert wait_for(
            lambda: len([c for _s, c in brd.commands_after(mark) if c.dac != (0, 0, 0)]) > 100, 60
        ), proc.output()
        control = [(s, c) for s, c in brd.commands_after(mark) if c.dac != (0, 0, 0)]
        expected = DRIVE.effort_to_dac([0.1, -0.2, 1.0])
        assert all(c.dac == expected and c.flags == protocol.FLAG_ENABLE for _s, c in control)
        # computed from the STATE the board had just sent (lock-step: freshness 0 at receipt)
        assert all(c.state_seq == s for s, c in control)
        assert len({c.state_seq for _s, c in control}) == len(control)
        # clamp
        request["effort"] = [2.0, -0.2, -9.0]
        mark = len(brd.commands)
        assert wait_for(
            lambda: any(c.dac[0] > expected[0] for _s, c in brd.commands_after(mark)), 20
        )
        clamped = DRIVE.dac_to_effort(brd.commands[-1][1].dac)
        assert clamped[0] == pytest.approx(0.5, abs=DRIVE.effort_per_code[0]) and clamped[0] <= 0.5
        assert (
            clamped[2] == pytest.approx(-5.0, abs=DRIVE.effort_per_code[2]) and clamped[2] >= -5.0
        )
        # only bad servo_jf from now on: zero current within a few STATEs (the kept effort is
        # used while usable), and a log line (commands already in flight may still arrive first)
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


#: A rogue on the domain (a process of its own, so that the test's responder keeps its GIL):
#: servo_jf with wrong joint names as fast as it can, a line on stdout every 500.
SERVO_FLOOD = """
import sys, rclpy
from sensor_msgs.msg import JointState
from arash_dynamics.ros_common import STREAM_QOS
rclpy.init()
node = rclpy.create_node("servo_flood")
pub = node.create_publisher(JointState, sys.argv[1], STREAM_QOS)
msg = JointState(name=["x", "psi", "d"], effort=[0.0, 0.0, 0.0])
count = 0
while True:
    msg.header.stamp = node.get_clock().now().to_msg()
    pub.publish(msg)
    count += 1
    if count % 500 == 0:
        print(f"FLOOD {count}", flush=True)
"""


def _flooded(process) -> int:
    lines = [line for line in process.output().splitlines() if line.startswith("FLOOD ")]
    return int(lines[-1].split()[1]) if lines else 0


def test_a_flood_of_malformed_servo_jf_does_not_zero_the_real_controllers_current(probe, tmp_path):
    """Issue 26 item 6 over real DDS: a controller (the test's responder, answering each
    measured_js it takes) commands; a rogue process floods servo_jf with wrong names. Until
    issue 26 each malformed one dropped the kept effort and zeroed the next answer (86 % of the
    enabled ticks beside the real controller). Lock-step, so the verdicts are counts at the
    board: every COMMAND in the flood carries the controller's effort, except those the
    driver's lock-step wait gave up on (counted, lockstep_timeouts); no zero_rejected; the
    flood is counted (dropped_invalid) and logged a line per log_throttle, not per message."""
    valid = [0.1, -0.2, 1.0]
    probe.responder = lambda msg: make_joint_state(stamp_to_ns(msg.header.stamp), effort=valid)
    expected = DRIVE.effort_to_dac(valid)
    with (
        board(lockstep=True) as brd,
        managed(driver_cmd(brd.port, "lockstep:=true"), tmp_path / "driver.log") as proc,
    ):
        brd.start()
        probe.subscribe_measured()
        enable(probe, brd)
        assert wait_for(lambda: sum(c.dac == expected for _s, c in brd.commands) > 100, 60)
        flood_cmd = [sys.executable, "-c", SERVO_FLOOD, f"{NS}/servo_jf"]
        with managed(flood_cmd, tmp_path / "flood.log") as flood:
            # the window opens once the driver takes the flood: a best-effort publisher's first
            # messages go nowhere until discovery matches it (23 000 of them once, the whole
            # window: the driver counted none)
            assert wait_for(
                lambda: (
                    probe.wait_diagnostics_after_now() and probe.diag_int("dropped_invalid") > 0
                ),
                60,
            ), flood.output()
            timeouts_before = probe.diag_int("lockstep_timeouts")
            mark, flooded = len(brd.commands), _flooded(flood)
            # 300 COMMANDs (was 1000: 15-30 s of the realtime phase, the responder starved by
            # the flood), each flooded over by several malformed messages
            assert wait_for(
                lambda: len(brd.commands_after(mark)) >= 300 and _flooded(flood) >= flooded + 2000,
                120,
            ), flood.output()
            during = brd.commands_after(mark)
            flooded = _flooded(flood) - flooded
        assert probe.wait_diagnostics_after_now()
        timeouts = probe.diag_int("lockstep_timeouts") - timeouts_before
        invalid = probe.diag_int("dropped_invalid")
        zero_rejected = probe.diag("sent_zero_rejected")
        output = proc.output()
    enabled = [c for _s, c in during if c.enable]
    zeros = [c for c in enabled if c.dac == (0, 0, 0)]
    assert len(enabled) == len(during) >= 300
    assert zero_rejected is None, f"{zero_rejected} COMMANDs zeroed by the flood"
    assert len(zeros) <= timeouts, (len(zeros), timeouts)
    assert all(c.dac == expected for c in enabled if c.dac != (0, 0, 0))
    # how often the lock-step wait gives up depends on this (loaded) test process's responder,
    # not on the flood: a count bound only that the controller's effort is the rule
    assert len(enabled) - len(zeros) >= 0.5 * len(enabled), (len(zeros), len(enabled))
    assert invalid >= flooded // 2, (invalid, flooded)  # (BEST_EFFORT: DDS may drop some)
    lines = output.count("rejected servo_jf")
    assert 1 <= lines <= invalid // 100, (lines, invalid)
    assert "stays in use" in output


def test_realtime_keepalive_zero_current_and_command_timeout(probe, tmp_path):
    """Paced 1 kHz board, realtime driver: keepalive at 10 Hz while disabled, a zero-current
    COMMAND answering each STATE it answers while enabled (one per STATE at most), and the
    board's watchdog never trips."""
    with (
        board(lockstep=False) as brd,
        managed(driver_cmd(brd.port), tmp_path / "driver.log") as proc,
    ):
        brd.start()
        assert wait_state(probe, "DISABLED"), proc.output()
        assert wait_for(lambda: brd.seq > 100, 20)
        mark, started = len(brd.commands), time.monotonic()
        assert wait_for(lambda: len(brd.commands_after(mark)) >= 5, 30)
        keepalives, elapsed = brd.commands_after(mark), time.monotonic() - started
        # at most 10 per second while disabled, whatever the load (a late driver only sends
        # fewer): counted against the time that certainly passed; and they keep coming
        assert 5 <= len(keepalives) <= elapsed * 10 + 2, (len(keepalives), elapsed)
        assert all(not c.enable and c.state_seq > 0 for _s, c in keepalives)
        for _attempt in range(3):
            enable(probe, brd)
            mark = len(brd.commands)
            # 300 answers, counted, not 300 ticks' worth of time: how many STATEs a loaded
            # machine's driver answers rather than skips as backlog (a newer one already queued
            # behind this test's Python board) is a benchmark's figure (a CI run: 230 of 301)
            assert wait_for(lambda: len(brd.commands_after(mark)) >= 300 or brd.tripped, 60)
            if not brd.tripped:
                break
            # A real-time Python process on an overloaded machine can miss 20 ms: the board
            # trips, the driver must see it (FAULT); reset and try again.
            assert wait_state(probe, "FAULT")
            assert wait_for(lambda: probe.call("reset_fault").success, 20, poll=0.3)
        answers = brd.commands_after(mark)
        assert not brd.tripped and probe.state() == "ENABLED", "the board tripped in 3 attempts"
        assert all(c.enable and c.dac == (0, 0, 0) for _s, c in answers)
        assert len({c.state_seq for _s, c in answers}) == len(answers)  # at most one per STATE
        assert probe.call("disable").success
        output = proc.output()
    assert "FAULT:" not in output or "FAULT: board watchdog tripped" in output


def test_lifecycle_deactivate_and_sigint_turn_amplifiers_off(probe, tmp_path):
    with (
        board(lockstep=True) as brd,
        managed(driver_cmd(brd.port, "lockstep:=true"), tmp_path / "driver.log") as proc,
    ):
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
        proc.signal(2)  # SIGINT: main's finally sends amplifiers off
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
    with (
        board(lockstep=True) as brd,
        managed(driver_cmd(brd.port, "lockstep:=true"), tmp_path / "driver.log") as proc,
    ):
        brd.start()
        enable(probe, brd)
        mark = len(brd.commands)
        proc.proc.send_signal(signum)  # the driver process itself, not its group
        assert wait_for(lambda: not proc.alive(), 20), proc.output()
        assert wait_for(lambda: not brd.enabled, 5)
        after = brd.commands_after(mark)
        output = proc.output()
    assert after and not after[-1][1].enable and after[-1][1].dac == (0, 0, 0)
    assert (
        not brd.tripped and not brd.watchdog_trip_ticks
    )  # the driver stopped it, not the watchdog
    assert proc.proc.returncode == 0, output


def test_lifecycle_shutdown_ends_the_process(probe, tmp_path):
    """Issue 11: after a lifecycle shutdown the process ends (the launcher sees it gone)."""
    with (
        board(lockstep=True) as brd,
        managed(driver_cmd(brd.port, "lockstep:=true"), tmp_path / "driver.log") as proc,
    ):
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

    with (
        board(lockstep=True) as brd,
        managed(driver_cmd(brd.port, "lockstep:=true"), tmp_path / "driver.log"),
    ):
        brd.start()
        node = probe.node
        clients = {
            name: node.create_client(kind, f"{NS}/driver/{name}")
            for name, kind in (
                ("set_parameters", SetParameters),
                ("describe_parameters", DescribeParameters),
                ("list_parameters", ListParameters),
            )
        }
        for client in clients.values():
            assert client.wait_for_service(timeout_sec=20)

        def call(name, request):
            future = clients[name].call_async(request)
            assert wait_for(future.done, 20)
            return future.result()

        bad = {
            "link_timeout": float("nan"),
            "command_timeout": -1.0,
            "effort_limit": "abc",
            "board_port": 70000,
            "velocity_limit": [10.0, 10.0, 1.0],
        }
        request = SetParameters.Request()
        request.parameters = [
            Parameter(name, value=value).to_parameter_msg() for name, value in bad.items()
        ]
        results = call("set_parameters", request).results
        assert results and all(not r.successful and "read-only" in r.reason for r in results), (
            results
        )
        names = call("list_parameters", ListParameters.Request()).result.names
        request = DescribeParameters.Request()
        request.names = [
            n for n in names if n not in ("use_sim_time", "start_type_description_service")
        ]
        descriptors = call("describe_parameters", request).descriptors
        assert len(descriptors) >= 30 and all(
            d.description and d.read_only for d in descriptors
        ), [d.name for d in descriptors if not d.description]
        # the socket: bound to 127.0.0.1 (local_host), not 0.0.0.0
        port = brd.host[1]
        bound = [
            line.split()[1]
            for line in Path("/proc/net/udp").read_text().splitlines()[1:]
            if line.split()[1].endswith(f":{port:04X}")
        ]
        assert bound == [f"0100007F:{port:04X}"], bound


def test_a_controller_that_dies_leaves_the_amplifiers_off_after_silence_disable(probe, tmp_path):
    """Issue 11: after the controller died the driver sent zero current with ENABLE for ever.
    Now: zero current at once, then DISABLED after silence_disable, logged; enable again only
    through enable."""
    request = {"answer": True}

    def respond(msg: JointState) -> JointState | None:
        return (
            make_joint_state(stamp_to_ns(msg.header.stamp), effort=[0.05, 0.0, 0.2])
            if request["answer"]
            else None
        )

    with (
        board(lockstep=False) as brd,
        managed(driver_cmd(brd.port, "silence_disable:=0.5"), tmp_path / "driver.log") as proc,
    ):
        brd.start()
        probe.subscribe_measured()
        enable(probe, brd)
        probe.responder = respond
        assert wait_for(lambda: any(c.dac != (0, 0, 0) for _s, c in brd.commands[-50:]), 30)
        request["answer"] = False  # the controller dies
        assert wait_state(probe, "DISABLED", 20), proc.output()
        assert wait_for(lambda: not brd.enabled, 5)
        assert wait_for(lambda: "silent for" in proc.output(), 10)
        request["answer"] = True  # a controller again: no torque without enable
        time.sleep(0.5)
        assert not brd.enabled and probe.state() == "DISABLED"
        enable(probe, brd)
        assert wait_for(lambda: any(c.dac != (0, 0, 0) for _s, c in brd.commands[-50:]), 30)


def test_buttons_on_change(probe, tmp_path):
    with (
        board(lockstep=True) as brd,
        managed(driver_cmd(brd.port, "lockstep:=true"), tmp_path / "driver.log"),
    ):
        brd.start()
        assert wait_for(lambda: probe.node.count_publishers(f"{NS}/buttons") > 0, 20)
        for value in (protocol.BUTTON_HANDLE, protocol.BUTTON_HANDLE | protocol.BUTTON_PEDAL, 0):
            with brd.lock:
                brd.buttons = value
            expected = [
                int(bool(value & protocol.BUTTON_HANDLE)),
                int(bool(value & protocol.BUTTON_PEDAL)),
            ]
            assert wait_for(lambda: probe.buttons and probe.buttons[-1] == expected, 20), (
                probe.buttons
            )


@pytest.mark.parametrize(
    "params, words",
    [
        (("effort_limit:=[1.0, 0.5, 5.0]",), ("parameter effort_limit", "exceeds", "rated")),
        # issue 11: a calibration override raised the force (5 N asked, 76 N on the d axis)
        (
            ("torque_constant:=[0.0255, 0.0255, 0.00125]",),
            ("torque_constant", "the calibration is the console's"),
        ),
        # issue 26 item 7: parameters that blind a guard
        (("period:=0.004",), ("parameter period", "protocol.md")),
        (("velocity_filter_frequency:=[0.01, 0.01, 0.01]",), ("velocity_filter_frequency",)),
        (("link_timeout:=1000000000.0",), ("parameter link_timeout",)),
        (("stamp_history:=1048576",), ("parameter stamp_history",)),
        (("local_host:=0.0.0.0",), ("parameter local_host", "unspecified")),
        (("board_host:=255.255.255.255",), ("parameter board_host", "broadcast")),
        (("encoder_scale:=4", "board_host:=192.0.2.1"), ("parameter encoder_scale", "loopback")),
    ],
)
def test_bad_parameter_refuses_to_start(tmp_path, params, words):
    """A real driver process refuses to configure (exit code 1), naming the parameter."""
    with managed(driver_cmd(7701, *params), tmp_path / "driver.log") as proc:
        assert wait_for(lambda: not proc.alive(), 60)
        output = proc.output()
    assert proc.proc.returncode == 1, output
    assert all(word in output for word in words), output


@pytest.mark.parametrize(
    "old, new, key",
    [
        ("effort: [0.5, 0.5, 5.0]", "effort: [5.0, 5.0, 50.0]", "limits.effort"),
        (
            "full_scale_current: [4.0, 4.0, 2.0]",
            "full_scale_current: [0.4, 0.4, 0.2]",
            "calibration.full_scale_current",
        ),
    ],
)
def test_a_console_yaml_past_the_spec_refuses_to_start(tmp_path, old, new, key):
    """issue 26 item 7: console.yaml raised past console.md's rating, or a calibration that
    lets "5 N" become 50 N at the board: the real driver process exits, naming the key."""
    import shutil

    from arash_dynamics.config import config_dir

    folder = tmp_path / "config"
    shutil.copytree(config_dir(), folder)
    text = (folder / "console.yaml").read_text()
    assert text.count(old) == 1, old
    (folder / "console.yaml").write_text(text.replace(old, new))
    env = {"ARASH_CONFIG_DIR": str(folder)}
    with managed(driver_cmd(7701), tmp_path / "driver.log", env=env) as proc:
        assert wait_for(lambda: not proc.alive(), 60)
        output = proc.output()
    assert proc.proc.returncode == 1, output
    assert key in output and "docs/spec/console.md" in output, output


def test_in_core_controller(probe, tmp_path):
    """The combined arrangement's shape in this process: the driver's core runs the native
    controller (gravity mode) for every STATE; the board gets g(q) of the model through the DAC
    for each STATE, computed from that STATE; the driver publishes the controller's servo_jf
    and does not subscribe to servo_jf."""
    from arash_control.control.controller import InCoreController
    from arash_driver.driver_node import DriverNode
    from arash_dynamics.model import ConsoleModel

    context = rclpy.Context()
    rclpy.init(context=context)
    model = ConsoleModel.load("cad")
    with board(lockstep=True) as brd:
        # the link timeout of driver_cmd: a 119 ms pause of this loaded process once FAULTed it
        node = DriverNode(
            context=context,
            namespace=NS,
            parameter_overrides=[
                Parameter("board_port", value=brd.port),
                Parameter("lockstep", value=True),
                Parameter("link_timeout", value=TEST_LINK_TIMEOUT),
            ],
        )
        controller = InCoreController(
            send=lambda request, check: node.control(request, check_only=check),
            follow=lambda q, qd: node.core.submit_follow(q, qd),
            model=model,
            mode="gravity",
            friction_feedforward=False,
        )
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        spinner = Spinner(executor)
        servo: list[JointState] = []
        probe.node.create_subscription(JointState, f"{NS}/servo_jf", servo.append, DEEP_QOS)
        try:
            node.attach_controller(controller.core_arguments)
            assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
            assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
            spinner.start()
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
            try:
                spinner.stop()
            finally:
                node.destroy_node()
                rclpy.try_shutdown(context=context)
    # destroy_node took the lifecycle state machine (its rcl node and services) with it, not the
    # garbage collector later, after the context's shutdown: the node leaves the graph now
    assert wait_for(
        lambda: ("driver", NS) not in probe.node.get_node_names_and_namespaces(), 20
    ), probe.node.get_node_names_and_namespaces()
    # after the 0.2 s fade-in: the model's gravity at the centre of the resting counts
    # (control.yaml position_estimate), on every STATE
    rest = (np.array(rest_counts(0)) + 0.5) * JPC
    expected = DRIVE.effort_to_dac(model.gravity(rest))
    steady = [(s, c) for s, c in commands[250:]]
    assert steady and all(c.dac == expected and c.state_seq == s for s, c in steady)
    assert [c.state_seq for _s, c in commands] == sorted({c.state_seq for _s, c in commands})
    assert stats["commands_sent"]["control"] >= len(commands) - 1 and stats["backlog_skipped"] == 0
    # servo_jf: the effort the controller asked for, stamped like the measured_js of its STATE
    np.testing.assert_allclose(servo[-1].effort, model.gravity(rest), atol=1e-12)
    assert len(sent) > 300


def _threads_named(prefix: str) -> dict[str, list[int]]:
    """This process's threads whose name starts with ``prefix``: name -> thread ids."""
    found: dict[str, list[int]] = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            name = Path(f"/proc/self/task/{tid}/comm").read_text().strip()
        except FileNotFoundError:  # the thread ended
            continue
        if name.startswith(prefix):
            found.setdefault(name, []).append(int(tid))
    return found


@pytest.mark.parametrize("controller", ["external", "in_core"])
def test_dds_priority_raises_the_control_path_never_the_publisher(tmp_path, controller):
    """``dds_priority``: servo_jf in, the control stream and Fast DDS's reception threads run at
    SCHED_FIFO with an external controller; with the in-core controller there is no DDS control
    path and all of them stay normal. The publisher thread (after a stall it works through a
    backlog for every reader, which at real-time priority holds off the CPU's softirq thread:
    design/realtime.md) is never raised."""
    from arash_control.control.controller import InCoreController
    from arash_driver.driver_node import DriverNode
    from arash_dynamics.model import ConsoleModel
    from arash_dynamics.ros_common import DDS_THREAD_PREFIX

    # raise_dds_threads raises every Fast DDS thread of the process: judge the node's own (new)
    # ones, and put all of them back to normal scheduling afterwards (this is pytest's process).
    before = {t for tids in _threads_named(DDS_THREAD_PREFIX).values() for t in tids}
    context = rclpy.Context()
    rclpy.init(context=context)
    with board() as brd:
        node = DriverNode(
            context=context,
            namespace=NS,
            parameter_overrides=[
                Parameter("board_port", value=brd.port),
                Parameter("dds_priority", value=20),
                Parameter("link_timeout", value=TEST_LINK_TIMEOUT),
            ],
        )
        try:
            if controller == "in_core":
                in_core = InCoreController(
                    send=lambda request, check: node.control(request, check_only=check),
                    follow=lambda q, qd: node.core.submit_follow(q, qd),
                    model=ConsoleModel.load("cad"),
                    mode="gravity",
                )
                node.attach_controller(in_core.core_arguments)
                names = {"arash-dds-pub"}
            else:
                names = {"arash-dds-pub", "arash-dds-servo", "arash-dds-ctl"}
            assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
            assert wait_for(lambda: names <= set(_threads_named("arash-dds-")), 10), (
                _threads_named("arash-dds-")
            )
            threads = {**_threads_named("arash-dds-"), **_threads_named(DDS_THREAD_PREFIX)}
            refused = node._dds.thread_setup_refusals()
            policies = {
                name: [
                    (os.sched_getscheduler(t), os.sched_getparam(t).sched_priority)
                    for t in tids
                    if t not in before
                ]
                for name, tids in threads.items()
            }
        finally:
            node.safe_stop()
            node.destroy_node()
            rclpy.try_shutdown(context=context)
            for tids in _threads_named(DDS_THREAD_PREFIX).values():
                for t in tids:
                    try:
                        os.sched_setscheduler(t, os.SCHED_OTHER, os.sched_param(0))
                    except OSError:  # ended meanwhile
                        pass
    fast_dds = [
        p for name, ps in policies.items() if name.startswith(DDS_THREAD_PREFIX) for p in ps
    ]
    assert fast_dds, policies
    assert policies["arash-dds-pub"] == [(os.SCHED_OTHER, 0)], policies
    if controller == "in_core":
        assert set(policies) & {"arash-dds-servo", "arash-dds-ctl"} == set(), policies
        assert set(fast_dds) == {(os.SCHED_OTHER, 0)}, policies
        return
    if refused:
        pytest.skip(f"SCHED_FIFO not permitted here: {refused}")
    for name in ("arash-dds-servo", "arash-dds-ctl"):
        assert policies[name] == [(os.SCHED_FIFO, 20)], policies
    assert set(fast_dds) == {(os.SCHED_FIFO, 20)}, policies


def test_every_rings_drops_are_reported(tmp_path, monkeypatch):
    """Issue 26, item 9: a sample consumer that falls a whole ring behind (a stalled recorder)
    loses samples, and that is counted per ring, by its reader's name, in /diagnostics
    (``samples_dropped_<name>``) and in stats.json (``driver.samples_dropped``); before, only
    ring 0's drops were reported anywhere. The count is exact: what the consumer got plus what
    its ring dropped is every STATE taken. (The rings are made small for the test: 64 samples
    instead of 65 s of them; real time, as lock-step waits for room instead of dropping.)"""
    import json

    from arash_driver import driver_node
    from arash_driver.driver_node import DriverNode, write_stats

    monkeypatch.setattr(driver_node, "SAMPLE_RING_CAPACITY", 64)
    release = threading.Event()
    received: list[int] = []

    def stalled_recorder(batch) -> None:
        release.wait(60.0)
        received.append(len(batch))

    context = rclpy.Context()
    rclpy.init(context=context)
    with board(lockstep=False) as brd:
        node = DriverNode(
            context=context,
            namespace=NS,
            parameter_overrides=[
                Parameter("board_port", value=brd.port),
                Parameter("link_timeout", value=TEST_LINK_TIMEOUT),
            ],
        )
        node.add_sample_consumer("recorder", stalled_recorder)
        try:
            assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
            assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
            brd.start()
            assert wait_for(lambda: node.core.stats()["states"] > 500, 60)
            stalled = node.ring_drops()
            _level, _message, values = node.diagnostics()
            shown = dict(values)
            assert stalled["recorder"] > 0, stalled
            assert int(shown["samples_dropped_recorder"]) >= stalled["recorder"]
            assert {"publisher", "python_publisher", "control_stream", "recorder"} <= set(stalled)
            assert "events_dropped" in shown
            release.set()
        finally:
            release.set()
            node.safe_stop()  # the consumer thread drains its ring before it ends
            node.destroy_node()
            rclpy.try_shutdown(context=context)
    write_stats(str(tmp_path / "stats.json"), node)
    written = json.loads((tmp_path / "stats.json").read_text())["driver"]
    dropped = written["samples_dropped"]["recorder"]
    assert dropped >= stalled["recorder"]
    assert sum(received) + dropped == written["states"], (
        sum(received),
        dropped,
        written["states"],
    )
