"""The driver node against the emulator of arash_driver.emulator (processes), over real UDP
(loopback) and real DDS: lock-step measured_js equal to the truth log, wire faults counted
exactly, the watchdog after SIGKILL/SIGSTOP, e-stop and encoder fault, servo_jf in the truth
log, board rule 7. Checks are by counts and logs, never by wall-clock timing.

The driver against a scripted board: test_driver_node.py.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import signal
import socket
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from arash_driver import protocol
from arash_driver.protocol import State, encode_state
from arash_dynamics.ros_common import make_joint_state, stamp_to_ns
from fixtures.driver import DRIVE, JPC, TEST_LINK_TIMEOUT, WATCHDOG_TICKS, driver_cmd
from fixtures.probe import Probe, wait_state
from support import managed, python_module_cmd, wait_for, wait_while_progressing

pytestmark = [pytest.mark.ros, pytest.mark.slow]  # real processes, real time
LOCKSTEP_HISTORY = 50_000  # measured_js the driver keeps in lock-step tests: 10 s at 5 kHz


# ------------------------------------------------------------------ the driver against the emulator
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
        self._floats = {
            i
            for i, name in enumerate(columns)
            if name == "t" or name.startswith(("q_", "qd_", "effort_"))
        }

    def _index(self, seq: int) -> int:
        i = int(np.searchsorted(self.seqs, seq))
        return i if i < len(self.seqs) and self.seqs[i] == seq else -1

    def __contains__(self, seq: object) -> bool:
        return isinstance(seq, (int, np.integer)) and self._index(int(seq)) >= 0

    def __getitem__(self, seq: int) -> dict:
        i = self._index(int(seq))
        if i < 0:
            raise KeyError(seq)
        return {
            name: float(v) if k in self._floats else int(v)
            for k, (name, v) in enumerate(zip(self.columns, self._rows[i]))
        }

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
            data = data[: data.rfind(b"\n") + 1]  # whole lines only (the writer may be mid-line)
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
            with contextlib.suppress(json.JSONDecodeError):  # a line being written
                out.append(json.loads(line))
        return out

    def event(self, name: str, after_seq: int = -1) -> dict | None:
        return next(
            (e for e in self.events() if e["event"] == name and e["seq"] > after_seq), None
        )

    def truth(self) -> TruthRows:
        return self._truth.rows()


@contextlib.contextmanager
def emulator(tmp_path: Path, *args: str, name: str = "emulator") -> Iterator[EmulatorRun]:
    truth, events = tmp_path / f"{name}_truth.csv", tmp_path / f"{name}_events.jsonl"
    cmd = python_module_cmd(
        "arash_driver.emulator",
        "--port",
        "0",
        "--truth-log",
        str(truth),
        "--event-log",
        str(events),
        *args,
    )
    with managed(cmd, tmp_path / f"{name}.log") as process:
        assert wait_for(
            lambda: READY_LINE.search(process.output()) is not None or not process.alive(), 60
        ), process.output()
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
    return lockstep_seqs_of_stamps(
        [stamp_to_ns(m.header.stamp) for m in messages], driver_log, truth
    )


def gap_report(seqs: list[int], publications: list[int]) -> str:
    """Where a stream of seqs (arrival order) departs from one per STATE, and whether the writer's
    sequence numbers have the same gap (published, not delivered) or not (never published)."""
    for index in range(1, len(seqs)):
        if seqs[index] != seqs[index - 1] + 1:
            window = slice(max(0, index - 3), index + 3)
            return (
                f"at arrival {index}: seqs {seqs[window]}, writer sequence numbers "
                f"{publications[window]}; arrived later: "
                f"{sorted(set(range(seqs[index - 1] + 1, seqs[index])) & set(seqs[index:]))}"
            )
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
        offset
        for offset in range(len(expected) - len(counts) + 1)
        if all(counts[i] == truth_counts(truth[expected[offset + i]]) for i in range(len(counts)))
    ]
    assert matches, "measured_js does not match the truth log at any alignment"
    assert len(matches) == 1, f"{len(matches)} alignments: the console did not move"
    return expected[matches[0] : matches[0] + len(counts)]


def check_measurements(messages: list[JointState], seqs: list[int], truth: TruthRows) -> None:
    stamps = [stamp_to_ns(m.header.stamp) for m in messages]
    assert all(b > a for a, b in zip(stamps, stamps[1:])), "stamps not strictly increasing"
    for msg, seq in zip(messages, seqs):
        q = truth_q(truth[seq])
        position = np.array(msg.position)
        # floor quantisation: the measurement is at most one count below the truth
        assert np.all(q - position >= -1e-12) and np.all(q - position < JPC + 1e-12), (
            seq,
            q,
            position,
        )


def test_emulator_lockstep_measured_js_equals_truth(probe, tmp_path):
    # Lock-step runs as fast as the driver answers (3-5 kHz here) while this process's DDS reader
    # may go unscheduled for a few hundred ms: the default 1000-message history would be gone
    # before the reader asks for what its socket dropped meanwhile (seen: 2 of 8 runs under load).
    history = f"measured_js_history:={LOCKSTEP_HISTORY}"
    with (
        emulator(tmp_path, "--lockstep", *MOTION) as emu,
        managed(driver_cmd(emu.port, "lockstep:=true", history), tmp_path / "driver.log") as drv,
    ):
        probe.subscribe_measured()
        assert wait_for(lambda: len(probe.measured_snapshot()) > 2500, 180), drv.output()
        emu.process.stop()
        messages = probe.measured_snapshot()
        publications = probe.publication_snapshot()[: len(messages)]
        drv.stop()
        output = drv.output()
    truth = emu.truth()
    # lock-step: stamps are the board's clock plus a fixed offset, so they name the seq exactly
    seqs = lockstep_seqs(messages, output, truth)
    # The writer numbers what the driver published: one per STATE, whatever DDS delivered...
    assert all(publications), "no publication sequence numbers from the rmw"
    assert {p - s for p, s in zip(publications, seqs)} == {publications[0] - seqs[0]}, (
        f"the driver did not publish exactly one measured_js per STATE: {gap_report(seqs, publications)}"
    )
    # ...and with the history above DDS delivered every one of them.
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), (
        f"not one measured_js per STATE at the reader: {gap_report(seqs, publications)}"
    )
    assert align(messages, sorted(truth), truth) == seqs
    assert all(
        truth[s]["tick_us"] - truth[seqs[0]]["tick_us"] == (s - seqs[0]) * 1000 for s in seqs
    )
    for msg, seq in zip(messages, seqs):
        assert message_counts(msg) == truth_counts(truth[seq])
    check_measurements(messages, seqs, truth)
    moving = [i for i, s in enumerate(seqs) if abs(truth[s]["qd_psi"]) > 0.2]
    assert len(moving) > 100
    velocity = np.array([messages[i].velocity[1] for i in moving])
    true_velocity = np.array([truth[seqs[i]]["qd_psi"] for i in moving])
    assert np.sqrt(np.mean((velocity - true_velocity) ** 2)) < 0.2 * np.sqrt(
        np.mean(true_velocity**2)
    )


def wire_expectation(truth: TruthRows, events: list[dict]):
    """What the driver must see of the emulator's wire faults: replay the emulator's rule (a
    held STATE goes right after the next one sent) and a plain newest-seq rule, independently
    of the driver."""
    faults: dict[int, set[str]] = {}
    for event in events:
        if event["event"].startswith("state_") and "state_seq" in event:
            faults.setdefault(event["state_seq"], set()).add(event["event"][len("state_") :])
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


@pytest.mark.parametrize(
    "faults",
    [
        (
            "--loss",
            "0.03",
            "--duplicate",
            "0.03",
            "--reorder",
            "0.03",
            "--corrupt",
            "0.03",
            "--seed",
            "11",
        ),
        ("--delay-ms", "4"),
    ],
    ids=["loss-dup-reorder-corrupt", "delay"],
)
def test_emulator_wire_faults_counted_and_never_measured(probe, tmp_path, faults):
    """Real-time: every injected fault is counted by the driver and no bad sample reaches
    measured_js (stamps strictly increasing, positions equal to the truth at the right seq). A
    foreign sender is ignored and counted."""
    foreign = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    # every measured sample must reach this Python reader, which a loaded machine (load 11 with
    # three compilers beside it) left more than the default history's 1 s behind: keep more
    history = f"measured_js_history:={LOCKSTEP_HISTORY}"
    with (
        emulator(tmp_path, *faults, *MOTION) as emu,
        managed(driver_cmd(emu.port, history), tmp_path / "driver.log") as drv,
    ):
        probe.subscribe_measured()
        assert wait_for(lambda: emu.event("first_command") is not None, 30)
        host, port = emu.event("first_command")["source"].rsplit(":", 1)
        for k in range(20):
            foreign.sendto(
                encode_state(State(k + 1, 1000 * (k + 1), (777_777, 0, 0))), (host, int(port))
            )
        assert wait_for(lambda: len(probe.measured_snapshot()) > 3000, 180), drv.output()
        emu.process.stop()  # the driver then sees no more STATEs
        # link lost; the probe takes it beside its backlog of measured_js (thousands on a loaded
        # machine): judged by its progress through them, not by a clock
        taken = lambda: len(probe.measured_snapshot())  # noqa: E731
        assert wait_while_progressing(lambda: probe.state() == "FAULT", taken, 20), (
            probe.states,
            taken(),
        )
        # a status with the link down was built after the last STATE: its counters are final
        assert wait_while_progressing(lambda: probe.diag("link_up") == "False", taken, 10)
        diag = dict(probe.diagnostics)
        # measured_js's publisher (normal scheduling) may still be working through its backlog
        # on a loaded machine: wait for the last measured STATE's message, by its counts
        truth_now = emu.truth()
        last_seq = wire_expectation(truth_now, emu.events())[0][-1]
        last_counts = truth_counts(truth_now[last_seq])
        assert wait_while_progressing(
            lambda: (m := probe.measured_snapshot()) and message_counts(m[-1]) == last_counts,
            taken,
            30,
        ), (len(probe.measured_snapshot()), last_seq)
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
        assert {k for kinds in injected.values() for k in kinds} == {
            "lost",
            "duplicated",
            "reordered",
            "corrupted",
        }
        for key in ("duplicated", "reordered", "lost"):
            assert int(diag[key]) == expected[key], (key, diag[key], expected[key])
        assert int(diag["invalid"]) == expected["invalid"] == int(diag.get("invalid_crc", 0))
        assert expected["lost"] > 20 and expected["invalid"] > 20
        assert "STATE(s) lost before seq" in output and "dropped an invalid STATE" in output
    else:
        assert not injected
        assert sum(int(diag[k]) for k in ("lost", "duplicated", "reordered", "invalid")) == 0
        assert seqs == measured[-len(seqs) :] and len(measured) == len(truth)
    assert int(diag["states"]) == len(measured)


def enable_emulated(
    probe: Probe, emu: EmulatorRun, after_seq: int = -1, timeout: float = 30.0
) -> dict:
    assert wait_for(lambda: probe.call("enable").success, timeout, poll=0.3), "enable refused"
    assert wait_for(lambda: emu.event("enabled", after_seq) is not None, timeout), (
        "the board did not enable"
    )
    return emu.event("enabled", after_seq)


def assert_trip_on_20th_tick(emu: EmulatorRun, after_seq: int) -> dict:
    assert wait_for(lambda: emu.event("watchdog_trip", after_seq) is not None, 30), (
        "no watchdog trip"
    )
    trip = emu.event("watchdog_trip", after_seq)
    assert trip["ticks_since_command"] == WATCHDOG_TICKS
    assert wait_for(lambda: trip["seq"] in emu.truth(), 10)
    truth = emu.truth()
    # (a restarted driver numbers its COMMANDs from 1 again: look after after_seq only)
    applied = int(
        truth.seqs[
            (truth.seqs > after_seq) & (truth.column("cmd_seq") == trip["last_cmd_seq"])
        ].min()
    )
    assert trip["seq"] - applied == WATCHDOG_TICKS  # the 20th tick after the last COMMAND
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
            drv.signal(9)  # SIGKILL: no goodbye COMMAND
            trip = assert_trip_on_20th_tick(emu, enabled["seq"])
        first_source = emu.event("first_command")["source"]
        with managed(driver_cmd(emu.port, "lockstep:=true"), tmp_path / "driver_b.log") as drv:
            assert wait_for(lambda: emu.event("new_source", trip["seq"]) is not None, 60)
            assert emu.event("new_source", trip["seq"])["source"] != first_source
            assert wait_state(probe, "FAULT", 30), drv.output()  # the board shows the trip
            response = probe.call("reset_fault")
            assert response.success, response.message
            assert wait_state(probe, "DISABLED")
            enabled = enable_emulated(probe, emu, trip["seq"])
            reset = emu.event("reset_fault", trip["seq"])
            assert reset is not None and "watchdog" in reset["cleared"]
            assert wait_for(lambda: emu.truth().last_seq > enabled["seq"] + 100, 30)
            drv.signal(19)  # SIGSTOP: the driver stalls
            trip = assert_trip_on_20th_tick(emu, enabled["seq"])
            drv.signal(18)  # SIGCONT
            assert wait_state(probe, "FAULT", 30)
            assert wait_for(lambda: probe.call("reset_fault").success, 20, poll=0.3)
            enable_emulated(probe, emu, trip["seq"])
            assert probe.call("disable").success
            assert wait_for(lambda: emu.event("disabled", trip["seq"] + 1) is not None, 20)
            output = drv.output()
    assert "FAULT: board watchdog tripped" in output


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@contextlib.contextmanager
def _probes(*namespaces: str) -> Iterator[list[Probe]]:
    """One Probe per driver namespace, in one context spun in a thread."""
    context = rclpy.Context()
    rclpy.init(context=context)
    probes = [Probe(context, f"probe_{k}", ns=ns) for k, ns in enumerate(namespaces)]
    executor = SingleThreadedExecutor(context=context)
    for instance in probes:
        executor.add_node(instance.node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    try:
        yield probes
    finally:
        executor.shutdown(timeout_sec=10.0)
        thread.join(10.0)
        for instance in probes:
            instance.node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_a_second_driver_waits_while_the_first_keeps_the_board(tmp_path):
    """Issue 26 item 8: two real drivers on one real (emulated, real-time) board. While A holds
    the board (rule 7) B's hellos are dropped and its enable refused. When A disables, no rule
    of the spec prefers A: B's next hello takes the STATE destination. Before issue 26 both
    then FAULTed on link loss and pulled the destination back and forth every 100 ms, and
    neither could enable again. Now A (its stream is established) takes its STATEs back with a
    keepalive and stays connected, DISABLED, no FAULT, and enables again; B (a young stream
    lost) backs off with a log line, no FAULT, its enable refused. Once A exits, B's next
    back-off hello keeps the board and B enables. Verdicts from the board's event log (who
    held it, in order) and the drivers' states, not from timing.

    One thing here is the machine's, not the console's: a pause of A's CPU of 20 ms or more
    (this machine is a VM; CI's runner lost A for that long once, B's first STATE then read
    "watchdog tripped") trips the board's watchdog, which releases A as rule 7 says. The board's
    event log shows it; then A must have FAULTed for it, is reset, enables again, and the count
    of B's dropped hellos starts over; at most twice (a rare pause, not a pattern)."""
    port_a, port_b = _free_port(), _free_port()
    source_a, source_b = f"127.0.0.1:{port_a}", f"127.0.0.1:{port_b}"
    watchdog_fault = "FAULT: board watchdog tripped"

    def holders() -> list[str]:
        return [e["source"] for e in emu.events() if e["event"] == "holder_acquired"]

    def trips() -> int:
        return sum(1 for e in emu.events() if e["event"] == "watchdog_trip")

    def dropped_from_b(since: int) -> int:
        return sum(
            1
            for e in emu.events()[since:]
            if e["event"] == "foreign_command" and e["source"] == source_b
        )

    def reset_if_faulted(probe: Probe) -> bool:
        return probe.state() != "FAULT" or probe.call("reset_fault").success

    with (
        emulator(tmp_path, "--quiet") as emu,
        _probes("/drv_a", "/drv_b") as (probe_a, probe_b),
        contextlib.ExitStack() as stack,
    ):
        a = stack.enter_context(
            managed(driver_cmd(emu.port, f"local_port:={port_a}", ns="/drv_a"), tmp_path / "a.log")
        )
        assert wait_for(lambda: probe_a.call("enable").success, 60, poll=0.3), a.output()
        assert wait_for(lambda: holders() == [source_a], 30), emu.events()[-5:]
        since, pauses = len(emu.events()), trips()
        b = managed(driver_cmd(emu.port, f"local_port:={port_b}", ns="/drv_b"), tmp_path / "b.log")
        b = stack.enter_context(b)
        # 1. A holds the board: B's hellos are dropped (rule 7), its enable refused
        while True:
            held = wait_for(lambda: dropped_from_b(since) >= 3 or trips() > pauses, 60)
            if trips() == pauses:
                break
            pauses = trips()
            assert pauses <= 2, f"{pauses} watchdog trips while A held the board: " + a.output()
            assert wait_for(lambda: watchdog_fault in a.output(), 10), a.output()
            assert wait_for(lambda: probe_a.call("reset_fault").success, 20, poll=0.3)
            assert wait_for(lambda: probe_a.call("enable").success, 20, poll=0.3), a.output()
            assert wait_for(lambda: holders()[-1:] == [source_a], 30), emu.events()[-5:]
            since = len(emu.events())
        assert held, "\n".join([a.output()[-3000:], str(emu.events()[-10:]), b.output()[-3000:]])
        refused = probe_b.call("enable")
        assert not refused.success and "another host holds it" in refused.message
        # 2. A disables: B's hello takes the STATEs, A takes them back, B backs off
        mark_b, reclaims = len(b.output()), probe_a.diag_int("reclaims")
        assert probe_a.call("disable").success
        assert wait_for(lambda: "another host is using it" in b.output()[mark_b:], 60), b.output()
        assert wait_for(lambda: probe_a.diag_int("reclaims") > reclaims, 30)
        # (B saw the tripped board of a pause: its FAULT is the board's, reset once it is heard)
        assert probe_a.state() == "DISABLED"
        assert probe_b.state() == "DISABLED" or (pauses and probe_b.state() == "FAULT")
        refused = probe_b.call("enable")
        assert not refused.success and "another host" in refused.message, refused.message
        # ... and A, the first, enables again at once and holds the board
        held_before = len(holders())
        assert wait_for(lambda: probe_a.call("enable").success, 20, poll=0.3), a.output()
        assert wait_for(lambda: holders()[held_before:] == [source_a], 30), holders()
        assert trips() == pauses, "the board tripped while A enabled again: " + a.output()
        assert probe_a.call("disable").success
        # 3. A exits: B's next back-off hello gets STATEs that stay; B enables
        a.signal(signal.SIGINT)
        assert wait_for(lambda: not a.alive(), 30)
        held_before = len(holders())
        assert wait_for(
            lambda: reset_if_faulted(probe_b) and probe_b.call("enable").success, 60, poll=0.5
        ), b.output()
        assert wait_for(lambda: holders()[held_before:] == [source_b], 30), holders()
        assert probe_b.call("disable").success
        output_a, output_b = a.output(), b.output()
    for output in (output_a, output_b):
        faults = [line for line in output.splitlines() if "FAULT:" in line]
        assert all(pauses and watchdog_fault in line for line in faults), output[-3000:]
    assert "a keepalive to take it back" in output_a


def test_emulator_estop_and_encoder_fault(probe, tmp_path):
    """Lock-step: the e-stop (pressed from 1 s to 8 s of emulated time) puts the driver in FAULT
    and is not reset while pressed, then is after the release; the console enables; the encoder
    fault comes 1 s of board time after the first enable (a relative window: whatever the ratio
    of wall to emulated time, never before the enable), the driver goes FAULT and turns the
    amplifiers off, and resets once the fault ends (+1.5 s). The driver starts first, so that
    the probe has discovered it (seconds of wall time) before the board's time begins."""
    port = _free_port()
    with managed(driver_cmd(port, "lockstep:=true"), tmp_path / "driver.log") as drv:
        assert wait_for(lambda: probe.state() is not None, 60), drv.output()
        assert probe.clients["reset_fault"].wait_for_service(timeout_sec=60)
        with emulator(
            tmp_path,
            *LOCKSTEP_FAST,
            "--port",
            str(port),
            "--estop",
            "1:8",
            "--encoder-fault",
            "psi:+1:+1.5",
        ) as emu:
            assert wait_for(lambda: emu.event("estop_pressed") is not None, 60), drv.output()
            assert wait_for(
                lambda: probe.state() == "FAULT" and "e-stop pressed" in drv.output(), 30
            ), drv.output()
            # (lock-step runs at 1-5 kHz: the 7 s of the press are 1.5-7 s of wall time, so
            # the release may still come first on a loaded machine; then this is skipped)
            if emu.event("estop_released") is None:
                response = probe.call("reset_fault")
                assert not response.success and "pressed" in response.message
            assert wait_for(lambda: emu.event("estop_released") is not None, 60)
            released = emu.event("estop_released")
            assert emu.event("encoder_fault_start") is None, "a relative fault before any enable"
            assert wait_for(lambda: probe.call("reset_fault").success, 20, poll=0.3)
            enabled = enable_emulated(probe, emu, released["seq"])
            reset = emu.event("reset_fault", released["seq"])
            assert reset is not None and "estop" in reset["cleared"]
            assert reset["seq"] <= enabled["seq"]
            assert wait_for(lambda: emu.event("encoder_fault_start") is not None, 60)
            fault = emu.event("encoder_fault_start")
            # exactly 1 s (1000 ticks) of board time after the enable tick, the first enable
            assert emu.event("enabled") == enabled
            assert round((fault["t"] - enabled["t"]) * 1000) == 1000
            assert fault["seq"] > enabled["seq"]
            assert wait_state(probe, "FAULT", 30)
            # the driver turned the amplifiers off (the board does not on an encoder fault)
            assert wait_for(lambda: emu.event("disabled", fault["seq"]) is not None, 20)
            assert wait_for(lambda: emu.event("encoder_fault_end") is not None, 60)
            assert round((emu.event("encoder_fault_end")["t"] - enabled["t"]) * 1000) == 1500
            assert wait_for(lambda: probe.call("reset_fault").success, 20, poll=0.3)
        output = drv.output()
    assert "FAULT: e-stop pressed" in output and "FAULT: encoder fault" in output


def test_emulator_servo_jf_clamp_guard_bad_input_timeout(probe, tmp_path):
    """Lock-step: the truth log's effort shows the requested effort (DAC-quantised), the clamp,
    the joint-limit guard on d, zero current for a bad servo_jf and after the controller stops."""
    phase = {"name": "", "effort": None, "bad": False, "last": 0}
    first_stamp: dict[
        str, int
    ] = {}  # phase -> stamp of the first STATE the responder answered in it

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
    with (
        emulator(tmp_path, "--lockstep") as emu,
        managed(driver_cmd(emu.port, "lockstep:=true", limits), tmp_path / "driver.log") as drv,
    ):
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
        # The end of the silent phase: the newest STATE the responder saw in it. (Waiting for
        # one more answer failed beside two burners: once silence_disable has disabled, the
        # lock-step stream runs at the machine's speed, some 6 kHz, and this process's depth-1
        # responder was not called again in 60 s under that flood.)
        first_stamp["end"] = phase["last"]
        phase.update(name="end")
        emu.process.stop()
        output = drv.output()
        drv.stop()
    truth = emu.truth()
    # (from the stamps the responder answered: the deep reader of this process may not have
    # received the last of them yet)
    seq_of = dict(
        zip(
            first_stamp.values(),
            lockstep_seqs_of_stamps(list(first_stamp.values()), output, truth),
        )
    )

    order = ["hold", "clamp", "guard", "bad", "silent", "end"]

    def rows(name: str, skip: int = 2) -> list[dict]:
        # the COMMAND answering STATE k is in force from tick k + 1
        lo, hi = first_stamp[name], first_stamp[order[order.index(name) + 1]]
        start = max(seq_of[lo], enabled["seq"])  # a backlog of old samples may be answered first
        return [truth[s] for s in range(start + skip, seq_of[hi] + 1) if s in truth]

    def effort(row: dict) -> np.ndarray:
        return np.array([row["effort_phi"], row["effort_psi"], row["effort_d"]])

    hold = rows("hold")
    assert all(row["status"] & protocol.STATUS_ENABLED for row in hold)
    np.testing.assert_allclose(
        effort(hold[-1]), DRIVE.dac_to_effort(DRIVE.effort_to_dac([0.0, -0.05, 0.5]))
    )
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
    assert max(r["q_d"] for r in guard) < upper  # held inside the travel, short of the end stop
    assert "FAULT:" not in output
    assert all(np.all(effort(r) == 0) for r in rows("bad"))
    assert all(np.all(effort(r) == 0) for r in rows("silent", skip=WATCHDOG_TICKS // 2 + 2))
    # The watchdog stays fed. A rejected effort is no usable command either, so silence_disable
    # (1000 ticks) counts from the bad phase; lock-step may run past it before this process has
    # seen its 200 samples, and then the driver disables (tested in test/native/test_driver_commands.py).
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
        "arash_driver.driver_node",
        "--ros-args",
        "-r",
        f"__ns:={second_ns}",
        "-p",
        "board_port:=0",
        "-p",
        f"link_timeout:={TEST_LINK_TIMEOUT}",
    )
    with (
        emulator(tmp_path, "--quiet") as emu,
        managed(driver_cmd(emu.port), tmp_path / "driver.log") as first,
    ):
        enabled = enable_emulated(probe, emu)
        holder = next(e for e in emu.events() if e["event"] == "holder_acquired")["source"]
        second_cmd[second_cmd.index("board_port:=0")] = f"board_port:={emu.port}"
        with managed(second_cmd, tmp_path / "second.log") as second:
            client = probe.node.create_client(Trigger, f"{second_ns}/enable")
            assert client.wait_for_service(timeout_sec=30)
            assert wait_for(
                lambda: emu.event("foreign_command", enabled["seq"]) is not None, 30
            ), second.output()
            future = client.call_async(Trigger.Request())
            assert wait_for(future.done, 20)
            response = future.result()
            foreign = emu.event("foreign_command", enabled["seq"])
            disturbed = [
                e["event"]
                for e in emu.events()
                if e["seq"] > enabled["seq"]
                and e["event"] in ("holder_released", "watchdog_trip", "disabled", "new_source")
            ]
            second_output = second.output()
        assert probe.state() == "ENABLED"
        first_output = first.output()
    assert not response.success and "another host holds it" in response.message, response.message
    assert foreign["holder"] == holder and foreign["source"] != holder
    assert disturbed == [], disturbed
    assert "FAULT:" not in first_output and "Traceback" not in second_output
