"""The emulator process (the native board, plant and tick thread behind arash_driver.emulator) over
real UDP on loopback, driven by a small raw host written here.

Every check is by counts, seqs and logs (the truth CSV, the event JSONL), never by wall-clock
timing; the only wall-clock figure used is a lower bound (a delay is at least what was asked).
"""

from __future__ import annotations

import contextlib
import csv
import json
import re
import signal
import socket
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest
from support import ManagedProcess, managed, python_module_cmd, wait_for

from arash_driver import protocol as P
from arash_driver.emulator import (
    EmulatorSettings,
    build_parser,
    cpu_times,
    plant_options,
    steal_fraction,
)
from arash_driver.emulator_faults import EmulatorError, Interval, build_scenario
from arash_driver.emulator_logs import TRUTH_LOG_COLUMNS
from arash_driver.reference.plant import ConsolePlant
from arash_driver.plant import PlantOptions, native_plant
from arash_dynamics.config import ConsoleConfig

READY = re.compile(r"^EMULATOR READY port=(\d+) mode=(realtime|lockstep)$", re.M)
PER_COUNT = ConsoleConfig.load().calibration.joint_per_count
ENABLE, RESET = P.FLAG_ENABLE, P.FLAG_RESET_FAULT


# ---------------------------------------------------------------------- the raw host
@dataclass
class RawHost:
    """A UDP host that speaks protocol v1 with the codec, and keeps everything it received."""

    port: int
    sock: socket.socket = field(init=False)
    seq: int = 0
    states: list[P.State] = field(default_factory=list)
    invalid: list[tuple[str, int]] = field(default_factory=list)  # (reason, seq in the header)
    arrivals: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))

    def send(self, dac=(0, 0, 0), flags: int = 0, state_seq: int = 0) -> int:
        self.seq = P.seq_next(self.seq)
        self.sock.sendto(
            P.encode_command(P.Command(self.seq, state_seq, tuple(dac), flags)),
            ("127.0.0.1", self.port),
        )
        return self.seq

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, ("127.0.0.1", self.port))

    def receive(self, timeout: float = 5.0) -> P.State | None:
        """The next valid STATE (invalid datagrams are recorded and skipped), None on timeout."""
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            self.sock.settimeout(remaining)
            try:
                data = self.sock.recv(2048)
            except socket.timeout:
                return None
            self.arrivals.append(time.monotonic())
            try:
                state = P.decode_state(data)
            except P.ProtocolError as exc:
                header_seq = struct.unpack_from("<I", data, 4)[0] if len(data) >= 8 else -1
                self.invalid.append((exc.reason, header_seq))
                continue
            self.states.append(state)
            return state

    def receive_n(self, count: int, timeout: float = 10.0) -> list[P.State]:
        got = []
        for _ in range(count):
            state = self.receive(timeout)
            assert state is not None, f"no STATE after {len(got)} of {count}"
            got.append(state)
        return got

    def close(self) -> None:
        self.sock.close()


@dataclass
class Run:
    process: ManagedProcess
    port: int
    mode: str
    truth_path: Path
    events_path: Path

    def stop(self) -> int | None:
        return self.process.stop()

    def events(self) -> list[dict]:
        return [
            json.loads(line) for line in self.events_path.read_text().splitlines() if line.strip()
        ]

    def truth(self) -> list[dict]:
        with open(self.truth_path, newline="") as handle:
            return list(csv.DictReader(handle))


@contextlib.contextmanager
def emulator(tmp_path: Path, *args: str, name: str = "emulator") -> Iterator[Run]:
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
            lambda: READY.search(process.output()) is not None or not process.alive(), 60
        ), process.output()
        match = READY.search(process.output())
        assert match is not None, process.output()
        yield Run(process, int(match.group(1)), match.group(2), truth, events)


@pytest.fixture
def host_factory():
    hosts: list[RawHost] = []

    def make(port: int) -> RawHost:
        host = RawHost(port)
        hosts.append(host)
        return host

    yield make
    for host in hosts:
        host.close()


def by_seq(rows: list[dict]) -> dict[int, dict]:
    return {int(row["seq"]): row for row in rows}


def row_q(row: dict) -> np.ndarray:
    return np.array([float(row["q_phi"]), float(row["q_psi"]), float(row["q_d"])])


def row_counts(row: dict) -> tuple[int, int, int]:
    return (int(row["counts_phi"]), int(row["counts_psi"]), int(row["counts_d"]))


def assert_truth_matches_states(truth: list[dict], states: list[P.State], scale: int = 1) -> None:
    rows = by_seq(truth)
    for state in states:
        row = rows[state.seq]
        assert row_counts(row) == state.counts
        assert (
            int(row["tick_us"]),
            int(row["cmd_seq"]),
            int(row["status"]),
            int(row["buttons"]),
            int(row["rx_errors"]),
        ) == (state.tick_us, state.cmd_seq, state.status, state.buttons, state.rx_errors)
        if not state.encoder_fault:
            expected = tuple(int(c) for c in np.floor(scale * row_q(row) / PER_COUNT))
            assert state.counts == expected


def answer_lockstep(
    host: RawHost, count: int, flags_of=lambda state: 0, dac_of=lambda state: (0, 0, 0)
) -> list[P.State]:
    """Answer every STATE (state_seq = its seq) ``count`` times."""
    states = []
    for _ in range(count):
        state = host.receive(10.0)
        assert state is not None, f"lock-step: no STATE after {len(states)}"
        states.append(state)
        host.send(dac_of(state), flags_of(state), state.seq)
    return states


# ---------------------------------------------------------------------- real-time mode
@pytest.mark.slow
def test_ready_nothing_before_the_first_command_then_one_state_per_tick(tmp_path, host_factory):
    with emulator(tmp_path, "--quiet") as run:
        assert run.mode == "realtime" and run.port > 0
        host = host_factory(run.port)
        assert host.receive(0.3) is None  # nobody has commanded: the board is silent
        hello = host.send()
        states = host.receive_n(600)
        # The truth log is flushed while the emulator runs (every 0.1 s), not only at exit.
        assert wait_for(lambda: run.truth_path.read_text().count("\n") > 600, 10)
        assert run.stop() == 0
    assert [s.seq for s in states] == list(range(1, 601))
    assert states[0].cmd_seq == hello and all(s.cmd_seq == hello for s in states)
    assert all(s.status == 0 for s in states)
    events = run.events()
    assert [e["event"] for e in events if e["event"] != "stall"][0] == "first_command"
    stall_after = {e["seq"]: e for e in events if e["event"] == "stall"}
    for before, after in zip(states, states[1:]):
        delta = after.tick_us - before.tick_us
        # one tick per STATE; a longer gap only where a stall was logged after that STATE
        assert delta == 1000 or (before.seq in stall_after and delta >= 1000), (before, after)
    truth = run.truth()
    assert truth[0]["seq"] == "1" and float(truth[0]["t"]) > 0.0  # the world ran before
    assert list(truth[0].keys()) == TRUTH_LOG_COLUMNS
    exit_event = events[-1]
    assert exit_event["event"] == "exit" and exit_event["reason"] == "signal"
    assert exit_event["states_sent"] == len(truth) >= 600
    assert_truth_matches_states(truth, states)


@pytest.mark.slow
def test_watchdog_trips_on_the_20th_tick_after_the_last_command_realtime(tmp_path, host_factory):
    with emulator(tmp_path, "--quiet") as run:
        host = host_factory(run.port)
        host.send()
        for _ in range(150):  # enable and answer each STATE
            state = host.receive()
            host.send((0, 0, 0), ENABLE | (RESET if state.watchdog_tripped else 0), state.seq)
        host.receive_n(100)  # then go silent and watch
        assert run.stop() == 0
    states = host.states
    trips = [
        b for a, b in zip(states, states[1:]) if b.watchdog_tripped and not a.watchdog_tripped
    ]
    assert trips, "the watchdog never tripped"
    index = {s.seq: s for s in states}
    for trip in trips:
        before = [index[trip.seq - k] for k in range(1, 21)]
        applied = before[-1]  # the STATE whose tick applied the last COMMAND
        assert all(s.cmd_seq == applied.cmd_seq and s.enabled for s in before)
        assert index[applied.seq - 1].cmd_seq != applied.cmd_seq
        assert not trip.enabled and trip.cmd_seq == 0
    logged = [e for e in run.events() if e["event"] == "watchdog_trip"]
    assert len(logged) == len(trips)
    assert all(e["ticks_since_command"] == 20 for e in logged)
    assert [e["seq"] for e in logged] == [t.seq for t in trips]


@pytest.mark.slow
def test_wire_faults_are_what_the_host_sees(tmp_path, host_factory):
    args = (
        "--quiet",
        "--seed",
        "7",
        "--loss",
        "0.03",
        "--duplicate",
        "0.03",
        "--reorder",
        "0.03",
        "--corrupt",
        "0.03",
    )
    with emulator(tmp_path, *args) as run:
        host = host_factory(run.port)
        host.send()
        while len(host.states) < 1500:
            assert host.receive(5.0) is not None
        assert run.stop() == 0
    horizon = max(s.seq for s in host.states) - 10  # the tail may still hold a reordered STATE
    seen: dict[int, int] = {}
    order = []
    for state in host.states:
        seen[state.seq] = seen.get(state.seq, 0) + 1
        order.append(state.seq)
    corrupted_seen = {seq for reason, seq in host.invalid}
    assert {reason for reason, _ in host.invalid} == {"crc"}
    for seq in corrupted_seen:
        seen[seq] = seen.get(seq, 0) + sum(1 for _, s in host.invalid if s == seq)
    events = run.events()

    def logged(name: str) -> set[int]:
        return {e["state_seq"] for e in events if e["event"] == name and e["state_seq"] < horizon}

    lost = {seq for seq in range(1, horizon) if seq not in seen}
    duplicated = {seq for seq, n in seen.items() if n > 1 and seq < horizon}
    reordered = {b for a, b in zip(order, order[1:]) if b < a and b < horizon}
    assert lost == logged("state_lost") and lost
    assert duplicated == logged("state_duplicated") and duplicated
    assert {s for s in corrupted_seen if s < horizon} == logged(
        "state_corrupted"
    ) and corrupted_seen
    # a reordered STATE arrives right after a later one (unless that one was itself corrupted)
    assert reordered <= logged("state_reordered") and reordered
    assert len(logged("state_reordered") - reordered) <= len(corrupted_seen)


@pytest.mark.slow
def test_delay_holds_every_state_back(tmp_path, host_factory):
    with emulator(tmp_path, "--quiet", "--delay-ms", "150") as run:
        host = host_factory(run.port)
        sent_at = time.monotonic()
        host.send()
        states = host.receive_n(300)
        assert run.stop() == 0
    assert host.arrivals[0] - sent_at >= 0.15  # a lower bound: load only makes it later
    assert [s.seq for s in states] == list(range(1, 301))


@pytest.mark.slow
def test_a_stall_pauses_the_world_without_a_burst(tmp_path, host_factory):
    with emulator(tmp_path, "--quiet") as run:
        host = host_factory(run.port)
        host.send()
        host.receive_n(300)
        run.process.signal(signal.SIGSTOP)
        time.sleep(0.2)
        run.process.signal(signal.SIGCONT)
        host.receive_n(300)
        assert run.stop() == 0
    states = host.states
    assert [s.seq for s in states] == list(range(1, 601))  # seq: +1 per STATE sent
    gaps = [(a, b) for a, b in zip(states, states[1:]) if b.tick_us - a.tick_us >= 190_000]
    assert len(gaps) == 1, "the 200 ms stop must show as exactly one jump of tick_us"
    before, after = gaps[0]
    stalls = [e for e in run.events() if e["event"] == "stall"]
    big = [e for e in stalls if e["missed_ms"] >= 190]
    assert len(big) == 1 and big[0]["seq"] == before.seq
    rows = by_seq(run.truth())
    # The world paused: one tick (1 ms) of emulated time between the two STATEs.
    assert float(rows[after.seq]["t"]) - float(rows[before.seq]["t"]) == pytest.approx(
        0.001, abs=1e-9
    )
    # No burst of the missed ticks: the tick after the jump is 1000 us before the next one.
    following = next(s for s in states if s.seq == after.seq + 1)
    assert following.tick_us - after.tick_us == 1000 or any(e["seq"] == after.seq for e in stalls)


@pytest.mark.slow
def test_rx_errors_and_a_restarted_host_on_a_new_port(tmp_path, host_factory):
    with emulator(tmp_path, "--quiet") as run:
        first = host_factory(run.port)
        first.send()
        first.receive_n(20)
        for junk in (
            b"",
            b"AR",
            bytes(24),
            P.encode_command(P.Command(9, 0, (0, 0, 0), 0))[:-1] + b"\x00",
        ):
            first.send_raw(junk)
        reported = 0
        for _ in range(100):
            reported += first.receive().rx_errors
        assert reported == 4
        second = host_factory(run.port)  # a restarted host: new port, seq from 1 again
        hello = second.send()
        state = second.receive()
        assert state is not None and state.cmd_seq == hello == 1
        second.receive_n(50)
        assert run.stop() == 0
    assert [e for e in run.events() if e["event"] == "new_source"]
    exit_event = run.events()[-1]
    assert exit_event["rx_errors"] == 4 and exit_event["stale_dropped"] == 0


@pytest.mark.parametrize(
    "stop_signal", [signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT], ids=lambda s: s.name
)
@pytest.mark.slow
def test_sigterm_sighup_sigquit_also_exit_cleanly_with_flushed_logs(
    tmp_path, host_factory, stop_signal
):
    with emulator(tmp_path, "--quiet") as run:
        host = host_factory(run.port)
        host.send()
        host.receive_n(200)
        run.process.signal(stop_signal)
        assert wait_for(lambda: not run.process.alive(), 20)
        assert run.process.proc.returncode == 0
    events = run.events()
    assert events[-1]["event"] == "exit"
    truth = run.truth()
    assert len(truth) == events[-1]["states_sent"]
    assert all(len(row) == len(TRUTH_LOG_COLUMNS) and None not in row.values() for row in truth)


# ---------------------------------------------------------------------- lock-step mode
def dac_pattern(seq: int) -> tuple[int, int, int]:
    """The set-points a lock-step test host answers STATE ``seq`` with."""
    return (200 * (seq % 7), -150 * (seq % 5), 30 * (seq % 11))


def lockstep_session(tmp_path: Path, host_factory, name: str, count: int = 300):
    with emulator(tmp_path, "--quiet", "--lockstep", name=name) as run:
        assert run.mode == "lockstep"
        host = host_factory(run.port)
        host.send()
        states = answer_lockstep(
            host, count, lambda state: ENABLE, lambda state: dac_pattern(state.seq)
        )
        assert run.stop() == 0
    return run, states


@pytest.mark.slow
def test_lockstep_answers_exactly_and_is_deterministic(tmp_path, host_factory):
    run, states = lockstep_session(tmp_path, host_factory, "first")
    assert [s.seq for s in states] == list(range(1, 301))
    assert [s.tick_us for s in states] == [1000 * k for k in range(300)]
    # STATE k+1 is the first tick with the answer to STATE k in force (cmd_seq = host seq k+1).
    assert [s.cmd_seq for s in states] == list(range(1, 301))
    rows = by_seq(run.truth())
    for state in states[1:]:
        row = rows[state.seq]
        assert int(row["cmd_state_seq"]) == state.seq - 1
        assert (int(row["dac_phi"]), int(row["dac_psi"]), int(row["dac_d"])) == dac_pattern(
            state.seq - 1
        )
        assert state.enabled
    assert not [e for e in run.events() if e["event"] == "lockstep_timeout"]
    assert_truth_matches_states(run.truth(), states)
    again, states_again = lockstep_session(tmp_path, host_factory, "second")
    first_rows, second_rows = run.truth(), again.truth()
    assert [row_q(r).tolist() for r in first_rows[:300]] == [
        row_q(r).tolist() for r in second_rows[:300]
    ]
    assert [s.counts for s in states] == [s.counts for s in states_again]


@pytest.mark.slow
def test_lockstep_watchdog_trips_after_20_timeouts(tmp_path, host_factory):
    with emulator(tmp_path, "--quiet", "--lockstep", "--lockstep-timeout", "0.05") as run:
        host = host_factory(run.port)
        host.send()
        answer_lockstep(host, 50, flags_of=lambda s: ENABLE)
        silent = host.receive_n(40, timeout=5.0)  # no answers: each tick waits 0.05 s
        assert run.stop() == 0
    trip = next(s for s in silent if s.watchdog_tripped)
    applied = 51  # the answer to STATE 50 is in force at 51
    assert trip.seq == applied + 20
    assert all(s.enabled and s.cmd_seq == host.seq for s in silent if s.seq < trip.seq)
    assert [s.tick_us for s in host.states] == [1000 * (s.seq - 1) for s in host.states]
    events = run.events()
    tripped = [e for e in events if e["event"] == "watchdog_trip"]
    assert (
        len(tripped) == 1
        and tripped[0]["ticks_since_command"] == 20
        and tripped[0]["seq"] == trip.seq
    )
    timeouts = [e["seq"] for e in events if e["event"] == "lockstep_timeout"]
    assert [s for s in timeouts if s < trip.seq] == list(range(applied, trip.seq))


@pytest.mark.slow
def test_estop_press_release_needs_reset_and_enable(tmp_path, host_factory):
    reset_sent_for = []

    def flags_of(state: P.State) -> int:
        tick = state.tick_us // 1000
        if tick == 240 and not state.enabled:
            reset_sent_for.append(state.seq)
            return ENABLE | RESET
        return ENABLE

    with emulator(tmp_path, "--quiet", "--lockstep", "--estop", "0.1:0.2") as run:
        host = host_factory(run.port)
        host.send()
        states = answer_lockstep(host, 300, flags_of, dac_of=lambda s: (1000, 1000, 1000))
        assert run.stop() == 0
    for state in states:
        tick = state.tick_us // 1000
        if tick == 0:  # the hello (flags 0) is in force
            assert not state.enabled and not state.estop, state
        elif tick < 100:
            assert state.enabled and not state.estop, state
        elif tick < 200:
            assert state.estop and not state.enabled, state
        elif tick <= 240:  # released; ENABLE alone does not re-enable; RESET+ENABLE answers 240
            assert not state.estop and not state.enabled, state
        else:
            assert state.enabled and not state.estop, state
    assert reset_sent_for == [241]
    names = [e["event"] for e in run.events()]
    assert (
        names.count("estop_pressed") == 1
        and names.count("estop_released") == 1
        and "reset_fault" in names
    )
    rows = by_seq(run.truth())
    assert all(float(rows[s.seq]["effort_phi"]) == 0.0 for s in states if not s.enabled)
    assert all(float(rows[s.seq]["effort_phi"]) > 0.0 for s in states if s.enabled and s.seq > 1)


@pytest.mark.slow
def test_scenario_matches_the_plant_library_tick_for_tick(tmp_path, host_factory):
    """Encoder fault, buttons, hand force, encoder scale; amplifiers off. The truth log equals an
    in-process run of the native plant with the same hand force to the last bit, and plant.py's
    ConsolePlant within test_plant's tolerance (1e-11)."""
    force = (-3.0, 1.0, 0.5)
    pose = (0.2, 0.5, 0.004)
    args = (
        "--lockstep",
        "--duration",
        "0.3",
        "--encoder-scale",
        "4",
        "--encoder-fault",
        "psi:0.05:0.15",
        "--initial-pose",
        *map(str, pose),
        "--button-schedule",
        "handle:0.02:0.04,pedal:0.03:0.06",
        "--hand-force",
        *map(str, force),
        "--hand-force-window",
        "0.1:0.25",
    )
    with emulator(tmp_path, "--quiet", *args) as run:
        host = host_factory(run.port)
        host.send()
        states = answer_lockstep(host, 300)
        assert wait_for(lambda: not run.process.alive(), 20), "--duration must end the run"
        assert run.process.proc.returncode == 0
    assert run.events()[-1]["reason"] == "duration" and run.events()[-1]["ticks"] == 300
    frozen = None
    for state in states:
        tick = state.tick_us // 1000
        assert state.encoder_fault == (50 <= tick < 150)
        assert state.buttons == (P.BUTTON_HANDLE if 20 <= tick < 40 else 0) | (
            P.BUTTON_PEDAL if 30 <= tick < 60 else 0
        )
        if tick == 50:
            frozen = state.counts[1]
        if 50 <= tick < 150:
            assert state.counts[1] == frozen
    truth = run.truth()
    assert_truth_matches_states(truth, states, scale=4)
    assert len({row_counts(r)[1] for r in truth[50:150]}) == 1
    assert (
        len({int(np.floor(4 * row_q(r)[1] / PER_COUNT[1])) for r in truth[50:150]}) > 1
    )  # psi moved
    native, python = (
        native_plant(PlantOptions(encoder_scale=4), initial_pose=pose),
        ConsolePlant(PlantOptions(encoder_scale=4), initial_pose=pose),
    )
    for tick, row in enumerate(truth):
        assert float(row["t"]) == pytest.approx(tick * 1e-3)
        assert row_q(row).tolist() == native.q.tolist(), tick
        assert np.abs(row_q(row) - python.q).max() <= 1e-11, tick
        for plant in (native, python):
            external = plant.tip_force_torque(force) if 100 <= tick < 250 else None
            plant.step(np.zeros(3), external=external)


@pytest.mark.slow
def test_relative_scenario_windows_count_from_the_first_enable_tick(tmp_path, host_factory):
    """'+' windows (--estop, --encoder-fault, --button-schedule, --hand-force-window) count from
    the first tick on which the amplifiers were enabled. The host enables only from tick 120 on,
    so the windows' times from the start of the run pass with nothing; the encoder fault starts
    exactly 50 ticks after the enable tick in the event log and in the STATEs; the e-stop at
    +0.15 s disables and a re-enable does not move the origin (a window at +0.25 s still counts
    from the first); STATEs, events and the plant (the hand force, replayed in an in-process
    native plant to the last bit) are the Python Scenario's prediction tick for tick, and an
    absolute window of the same run keeps its ticks."""
    period = 1e-3
    args = (
        "--lockstep",
        "--encoder-fault",
        "psi:+0.05:+0.1",
        "--encoder-fault",
        "d:+0.25:+0.26",
        "--estop",
        "+0.15:+0.16",
        "--button-schedule",
        "handle:+0.01:+0.02,pedal:0.03:0.06",
        "--hand-force",
        "-3",
        "1",
        "0.5",
        "--hand-force-window",
        "+0.02:+0.08",
    )
    settings = EmulatorSettings.from_config(ConsoleConfig.load())
    assert settings.period == period
    scenario = build_scenario(build_parser(settings).parse_args(list(args)), period)
    first_enabled: list[int] = []

    def flags_of(state: P.State) -> int:
        tick = state.tick_us // 1000
        if state.enabled and not first_enabled:
            first_enabled.append(tick)
        if tick < 119:
            return 0
        if first_enabled and tick == first_enabled[0] + 200:
            return ENABLE | RESET  # after the e-stop's release
        return ENABLE

    with emulator(tmp_path, "--quiet", *args) as run:
        host = host_factory(run.port)
        host.send()
        states = answer_lockstep(host, 450, flags_of)
        assert run.stop() == 0
    events = run.events()

    def ticks_of(name: str) -> list[int]:
        return [round(e["t"] / period) for e in events if e["event"] == name]

    enabled = ticks_of("enabled")
    assert len(enabled) == 2, enabled  # the first enable, the re-enable after the e-stop
    origin = enabled[0]
    assert origin == 120 and first_enabled == [origin]  # the answer to STATE 119 applies at 120
    assert ticks_of("encoder_fault_start") == [origin + 50, origin + 250]
    assert ticks_of("encoder_fault_end") == [origin + 100, origin + 260]
    assert ticks_of("estop_pressed") == [origin + 150]
    assert ticks_of("estop_released") == [origin + 160]
    assert origin + 160 < enabled[1] < origin + 250
    for state in states:
        tick = state.tick_us // 1000
        axis = scenario.encoder_fault_axis(tick, origin)
        assert state.encoder_fault == (axis is not None), tick
        assert state.buttons == scenario.button_bits(tick, origin), tick
        assert state.estop == scenario.estop_pressed(tick, origin), tick
        # before the enable the oracle is the same without it: no relative window is active
        if tick <= origin:
            assert scenario.button_bits(tick, None) == scenario.button_bits(tick, origin)
    assert sum(1 for s in states if s.buttons & P.BUTTON_PEDAL) == 30  # absolute: ticks 30..59
    assert [s.tick_us // 1000 for s in states if s.buttons & P.BUTTON_HANDLE] == list(
        range(origin + 10, origin + 20)
    )
    plant = native_plant(PlantOptions())
    force = np.array([-3.0, 1.0, 0.5])
    pushed = 0
    for tick, row in enumerate(run.truth()):
        assert row_q(row).tolist() == plant.q.tolist(), tick
        effort = np.array([float(row[f"effort_{j}"]) for j in ("phi", "psi", "d")])
        on = scenario.force_at(tick, origin) is not None
        pushed += on
        plant.step(effort, external=plant.tip_force_torque(force) if on else None)
    assert pushed == 60


def test_a_perturbed_console_is_seeded_logged_written_and_is_the_plants_truth(
    tmp_path, host_factory
):
    """--perturb SEED: the truth is emulator.perturbation's draw for that seed around --params
    (identification's truth files: masses within 8 %, losses within 20 %), logged as the
    'perturbation' event (the factors drawn, each inside its range), written by --truth-output
    (the same file for the same seed), and the plant the board runs: the truth log equals an
    in-process native plant on that truth to the last bit, and differs from the unperturbed one.
    The host drives an effort pattern with the amplifiers on (lock-step, 300 ticks)."""
    from arash_driver.plant import Perturbation
    from arash_dynamics.truths import perturbation_factors
    from arash_dynamics.model import ConsoleModel

    def dac(state):
        return (2000, -3000 if state.seq % 200 < 100 else 3000, 1500)

    runs = []
    for name in ("first", "again"):
        written = tmp_path / f"{name}_truth.yaml"
        args = ("--quiet", "--lockstep", "--duration", "0.3", "--perturb", "8")
        with emulator(tmp_path, *args, "--truth-output", str(written), name=name) as run:
            host = host_factory(run.port)
            host.send()
            answer_lockstep(host, 300, flags_of=lambda s: P.FLAG_ENABLE, dac_of=dac)
            assert wait_for(lambda: not run.process.alive(), 20), "--duration must end the run"
        runs.append((run, written))
    (first, first_file), (again, again_file) = runs
    assert first_file.read_text() == again_file.read_text()
    (event,) = [e for e in first.events() if e["event"] == "perturbation"]
    base = ConsoleModel.load("identified")
    masses, losses = perturbation_factors(
        len(base.params.bodies), 8, mass_fraction=0.08, loss_fraction=0.20
    )
    assert (event["seed"], event["mass_fraction"], event["loss_fraction"]) == (8, 0.08, 0.20)
    assert list(event["mass_factors"].values()) == masses.tolist()
    assert event["loss_factors"]["coulomb"] == losses[1].tolist()
    assert np.all(np.abs(masses - 1) <= 0.08) and np.all(np.abs(losses - 1) <= 0.20)
    truth, record = Perturbation.from_config().truth(8, base)
    assert record == {k: v for k, v in event.items() if k != "event"}
    loaded = ConsoleModel.load(str(first_file))
    np.testing.assert_array_equal(loaded.params.masses(), truth.params.masses())
    assert loaded.joint_losses.coulomb.tolist() == truth.joint_losses.coulomb.tolist()
    perturbed, nominal = native_plant(PlantOptions(), model=truth), native_plant(PlantOptions())
    moved_apart = 0.0
    truth_rows = first.truth()
    for tick, row in enumerate(truth_rows):
        assert row_q(row).tolist() == perturbed.q.tolist(), tick
        moved_apart = max(moved_apart, float(np.abs(perturbed.q - nominal.q).max()))
        effort = np.array([float(row[f"effort_{j}"]) for j in ("phi", "psi", "d")])
        for plant in (perturbed, nominal):
            plant.step(effort)
    assert any(float(row["effort_d"]) != 0.0 for row in truth_rows), "the host must drive it"
    assert moved_apart > 1e-5, "the perturbed console must move differently"


@pytest.mark.parametrize(
    "args, message",
    [
        (("--loss", "1.5"), "--loss"),
        (("--initial-pose", "0", "2", "0"), "end stops"),
        (("--estop", "soon"), "--estop"),
        (("--encoder-fault", "theta:1"), "--encoder-fault"),
        (("--encoder-fault", "psi:1:+2"), "--encoder-fault"),
        (("--params", "no_such_set"), "no_such_set"),
        (("--button-schedule", "knee:1:2"), "--button-schedule"),
    ],
)
@pytest.mark.slow
def test_bad_options_are_refused_naming_them(tmp_path, args, message):
    with managed(
        python_module_cmd("arash_driver.emulator", "--port", "0", *args), tmp_path / "bad.log"
    ) as process:
        assert wait_for(lambda: not process.alive(), 60)
        assert process.proc.returncode == 2
        assert message in process.output() and "EMULATOR READY" not in process.output()


@pytest.mark.slow
def test_emulator_sh_passes_arguments_through(tmp_path):
    script = Path(__file__).resolve().parents[2] / "ros_ws" / "emulator.sh"
    with managed(
        [str(script), "--port", "0", "--lockstep", "--quiet"], tmp_path / "sh.log"
    ) as process:
        assert wait_for(lambda: READY.search(process.output()) is not None, 60), process.output()
        assert READY.search(process.output()).group(2) == "lockstep"
        assert process.stop() == 0


@pytest.mark.parametrize(
    "key, value",
    [("period", 0.004), ("watchdog_ticks", 200)],  # the board's tick and watchdog: protocol.md
)
def test_an_emulator_off_the_boards_tick_or_watchdog_is_refused(key, value):
    import dataclasses

    from arash_dynamics.config import ConfigError

    console = ConsoleConfig.load()
    emulator = dict(console.emulator, **{key: value})
    with pytest.raises(ConfigError, match=f"'{key}'.*protocol.md"):
        EmulatorSettings.from_config(dataclasses.replace(console, emulator=emulator))


def test_command_line_maps_to_plant_options_and_scenario_ticks():
    """No process: the flags' meaning (--no-friction, --no-losses, ...) and time -> tick."""
    settings = EmulatorSettings.from_config(ConsoleConfig.load())
    parser = build_parser(settings)

    def options(*args: str) -> PlantOptions:
        return plant_options(parser.parse_args(list(args)), settings)

    assert options() == PlantOptions(
        substeps=settings.substeps, truth_params=settings.truth_params
    )
    friction = options("--no-friction")
    assert (friction.viscous, friction.coulomb, friction.elasticity) == (False, False, True)
    losses = options("--no-losses")
    assert (losses.viscous, losses.coulomb, losses.elasticity) == (False, False, False)
    single = options(
        "--no-elasticity", "--no-end-stops", "--no-dac-quantisation", "--encoder-scale", "8"
    )
    assert (
        single.viscous,
        single.elasticity,
        single.end_stops,
        single.dac_quantisation,
        single.encoder_scale,
    ) == (True, False, False, False, 8)
    scenario = build_scenario(
        parser.parse_args(
            [
                "--estop",
                "1.0:2.5",
                "--estop",
                "3",
                "--encoder-fault",
                "d:0.0005:0.002",
                "--hand-force",
                "1",
                "2",
                "3",
            ]
        ),
        settings.period,
    )
    assert scenario.estops == (Interval(1000, 2500), Interval(3000, None))
    assert scenario.encoder_faults == ((2, Interval(1, 2)),)
    assert (
        scenario.estop_pressed(2499)
        and not scenario.estop_pressed(2500)
        and scenario.estop_pressed(10**9)
    )
    assert scenario.force_at(0).tolist() == [1.0, 2.0, 3.0]


def test_relative_scenario_times_parse_from_the_enable_tick():
    """No process: a '+' time counts from the enable tick (both ends of a window, or the start
    of an open one); the Python Scenario (the native one's oracle) holds a relative window
    inactive before any enable and on the enable tick itself, and an absolute one regardless."""
    settings = EmulatorSettings.from_config(ConsoleConfig.load())
    parser = build_parser(settings)
    scenario = build_scenario(
        parser.parse_args(
            [
                "--estop",
                "+2",
                "--estop",
                "0.5:1",
                "--encoder-fault",
                "psi:+1:+1.5",
                "--button-schedule",
                "handle:+0.01:+0.02,pedal:0.03:0.04",
                "--hand-force",
                "1",
                "2",
                "3",
                "--hand-force-window",
                "+0:+0.5",
            ]
        ),
        settings.period,
    )
    assert scenario.estops == (Interval(2000, None, True), Interval(500, 1000))
    assert scenario.encoder_faults == ((1, Interval(1000, 1500, True)),)
    assert scenario.buttons == (
        (P.BUTTON_HANDLE, Interval(10, 20, True)),
        (P.BUTTON_PEDAL, Interval(30, 40)),
    )
    assert scenario.hand_force_window == Interval(0, 500, True)
    assert all(scenario.encoder_fault_axis(t) is None for t in (0, 1000, 1200, 10**9))
    assert scenario.button_bits(35) == P.BUTTON_PEDAL and scenario.button_bits(15) == 0
    enabled = 7000
    assert [
        scenario.encoder_fault_axis(enabled + n, enabled) for n in (999, 1000, 1499, 1500)
    ] == [
        None,
        1,
        1,
        None,
    ]
    assert scenario.estop_pressed(700) and scenario.estop_pressed(700, 5)  # absolute
    assert not scenario.estop_pressed(enabled + 1999, enabled)
    assert scenario.estop_pressed(enabled + 2000, enabled) and scenario.estop_pressed(
        10**9, enabled
    )
    # +0: the scenario acts before the board applies the enabling COMMAND, so from the next tick
    assert scenario.force_at(enabled, enabled) is None
    assert scenario.force_at(enabled + 1, enabled) is not None
    assert scenario.force_at(enabled + 500, enabled) is None


@pytest.mark.parametrize(
    "args, message",
    [
        (("--encoder-fault", "psi:1:+2"), "--encoder-fault: only the end of '1:+2'"),
        (("--estop", "+1:2"), "--estop: only the start of '+1:2'"),
        (("--button-schedule", "handle:1:+2"), "--button-schedule: only the end"),
        (("--hand-force", "1", "2", "3", "--hand-force-window", "0.5:+1"), "--hand-force-window"),
        (("--estop", "++1"), "--estop: '++1' is not a time"),
        (("--estop", "+"), "--estop: '+' is not a time"),
        (("--encoder-fault", "psi:+-1"), "--encoder-fault: time '+-1' must be finite and >= 0"),
        (("--encoder-fault", "d:+2:+1"), "--encoder-fault: end 1.0 s must be after start 2.0 s"),
    ],
)
def test_bad_relative_scenario_times_are_refused_naming_the_option(args, message):
    settings = EmulatorSettings.from_config(ConsoleConfig.load())
    with pytest.raises(EmulatorError) as info:
        build_scenario(build_parser(settings).parse_args(list(args)), settings.period)
    assert message in str(info.value)


@pytest.mark.slow
def test_priority_and_cpu_are_checked_and_a_used_port_exits_1(tmp_path):
    for args, message in (
        (("--cpu", "4096"), "--cpu"),
        (("--cpu", "999"), "--cpu"),
        (("--priority", "150"), "--priority"),
    ):
        with managed(
            python_module_cmd("arash_driver.emulator", "--port", "0", *args), tmp_path / "bad.log"
        ) as process:
            assert wait_for(lambda: not process.alive(), 60)
            assert process.proc.returncode == 2 and message in process.output(), process.output()
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    try:
        cmd = python_module_cmd("arash_driver.emulator", "--port", str(taken.getsockname()[1]))
        with managed(cmd, tmp_path / "taken.log") as process:
            assert wait_for(lambda: not process.alive(), 60)
            assert process.proc.returncode == 1 and "cannot bind" in process.output()
            assert "EMULATOR READY" not in process.output()
    finally:
        taken.close()


# ---------------------------------------------------------------------- rule 7 over UDP
@pytest.mark.slow
def test_rule7_a_second_host_cannot_drive_the_motors_until_the_holder_disables(
    tmp_path, host_factory
):
    """Lock-step, so that every count is exact. A enables and holds the board; B's ENABLE COMMANDs
    (one per STATE, full-scale current) are dropped and counted in the next STATE's rx_errors;
    nothing of B's is ever in force and B receives no STATE. After A disables, B takes over; then
    A's COMMANDs are the foreign ones."""
    # One lock-step timeout is expected (B's hello does not answer a STATE); long enough that a
    # loaded machine never adds one.
    with emulator(tmp_path, "--quiet", "--lockstep", "--lockstep-timeout", "1.0") as run:
        a, b = host_factory(run.port), host_factory(run.port)
        a.send()
        first = a.receive(10.0)
        a.send((100, 100, 100), ENABLE, first.seq)  # applied at STATE 2: A holds the board
        b_sent = 0
        states = [first]
        for _ in range(99):
            state = a.receive(10.0)
            assert state is not None and state.enabled
            states.append(state)
            b.send((32767, 32767, 32767), ENABLE, state.seq)  # B first: it must not win the race
            b_sent += 1
            a.send((100, 100, 100), ENABLE, state.seq)
        # A's answer to the 100th STATE disables; its next STATE shows it, then A goes silent.
        state = a.receive(10.0)
        a.send((0, 0, 0), 0, state.seq)
        released = a.receive(10.0)
        assert not released.enabled and released.rx_errors == 0
        assert b.receive(0.1) is None  # B never got a STATE so far
        b.send()  # hello: accepted, STATEs go to B now
        taken = answer_lockstep(b, 50, flags_of=lambda s: ENABLE, dac_of=lambda s: (200, 200, 200))
        b_last_answer = b.seq
        a_after = 0
        for _ in range(30):  # A tries again: now A is foreign
            state = b.receive(10.0)
            a.send((32767, 32767, 32767), ENABLE, state.seq)
            a_after += 1
            b.send((200, 200, 200), ENABLE, state.seq)
        last = b.receive(10.0)
        assert run.stop() == 0
    assert [s.cmd_seq for s in states] == list(range(1, 101))  # A's COMMANDs, one per STATE
    assert all(s.rx_errors == 1 for s in states[2:]) and states[1].rx_errors == 0
    assert all(s.enabled for s in taken[2:]) and taken[-1].cmd_seq == b_last_answer - 1
    assert last.rx_errors == 1 and last.enabled
    events = run.events()
    foreign = [e for e in events if e["event"] == "foreign_command"]
    assert len(foreign) == b_sent + a_after
    b_address, a_address = (f"127.0.0.1:{host.sock.getsockname()[1]}" for host in (b, a))
    assert {(e["source"], e["holder"]) for e in foreign} == {
        (b_address, a_address),
        (a_address, b_address),
    }
    holders = [(e["event"], e["source"]) for e in events if e["event"].startswith("holder_")]
    assert holders == [
        ("holder_acquired", a_address),
        ("holder_released", a_address),
        ("holder_acquired", b_address),
    ]
    exit_event = events[-1]
    assert (
        exit_event["foreign_dropped"]
        == b_sent + a_after
        == exit_event["rx_error_reasons"]["foreign"]
    )
    assert exit_event["holders"] == 2
    rows = run.truth()
    assert all(int(r["dac_phi"]) in (0, 100, 200) for r in rows)  # B's 32767 was never applied


# ---------------------------------------------------------------------- freshness at the board
@pytest.mark.slow
def test_freshness_counted_at_the_board_is_what_the_host_sent(tmp_path, host_factory):
    """Lock-step: the host answers every STATE with state_seq = its seq, except that it skips a
    few (the tick runs after the lock-step timeout with the older COMMAND still in force). The
    exit event's histogram of seq - state_seq of the COMMAND in force per STATE equals the one
    computed here from what the host sent and the cmd_seq of each STATE."""
    skips = {40, 41, 90, 150, 151, 152, 200}
    # A timeout long enough that a loaded machine never adds a skip of its own.
    with emulator(tmp_path, "--quiet", "--lockstep", "--lockstep-timeout", "0.5") as run:
        host = host_factory(run.port)
        sent_for: dict[int, int] = {host.send(): 0}  # COMMAND seq -> its state_seq
        states = []
        for _ in range(260):
            state = host.receive(10.0)
            assert state is not None
            states.append(state)
            if state.seq not in skips:
                sent_for[host.send((0, 0, 0), ENABLE, state.seq)] = state.seq
        assert run.stop() == 0
    expected: dict[str, int] = {}
    none = 0
    for state in states:
        state_seq = sent_for[state.cmd_seq]
        if state_seq == 0:
            none += 1
        else:
            key = str(state.seq - state_seq)
            expected[key] = expected.get(key, 0) + 1
    # The skips as the board must see them: one skip gives age 2 on the next STATE, a run of k
    # skips ages 2..k+1; STATE 1 carries the hello (state_seq 0).
    assert none == 1 and expected == {"1": 252, "2": 4, "3": 2, "4": 1}
    exit_event = run.events()[-1]
    sent = exit_event["states_sent"]
    # The answer to the last STATE received may have been applied in one more STATE before the
    # stop (age 1): the board counted it, the host never saw it.
    extra = sent - len(states)
    assert extra in (0, 1)
    board = dict(exit_event["state_age"])
    board["1"] -= extra
    assert (
        board == expected
        and exit_event["state_age_none"] == none
        and exit_event["state_age_invalid"] == 0
    )
    assert exit_event["ticks_with_new_command"] == len(sent_for) - 1 + extra
    assert exit_event["fresh_fraction"] == pytest.approx(exit_event["state_age"]["1"] / sent)


# ---------------------------------------------------------------------- stall accounting
@pytest.mark.slow
def test_stalls_are_counted_and_a_run_above_the_threshold_is_flagged(tmp_path, host_factory):
    """A 0.2 s SIGSTOP in a short run: the exit event's stall totals equal the stall events, the
    stalled fraction is stalls / ticks, and the exit line on stderr flags the run (at least one
    stall in at most ~1000 ticks is above 0.1 %)."""
    with emulator(tmp_path) as run:
        host = host_factory(run.port)
        host.send()
        host.receive_n(300)
        run.process.signal(signal.SIGSTOP)
        time.sleep(0.2)
        run.process.signal(signal.SIGCONT)
        host.receive_n(100)
        assert run.stop() == 0
    events = run.events()
    stalls = [e for e in events if e["event"] == "stall"]
    exit_event = events[-1]
    assert exit_event["stalls"] == len(stalls) >= 1
    assert exit_event["missed_ticks"] == sum(e["missed_ticks"] for e in stalls) >= 190
    assert exit_event["stalled_fraction"] == pytest.approx(len(stalls) / exit_event["ticks"])
    assert exit_event["tick_compute_us"]["n"] == exit_event["ticks"]
    assert exit_event["wake_late_us"]["max"] >= 190_000
    summary = [line for line in run.process.output().splitlines() if "emulator: summary:" in line]
    assert len(summary) == 1 and f"{exit_event['stalls']} stalls" in summary[0]
    assert "STALLS ABOVE 0.1 %: real-time figures of this run are not valid" in summary[0]
    # the hypervisor's share of the board's CPU, beside the stalls (this machine is a VM)
    if exit_event["board_cpu"] >= 0 and cpu_times(exit_event["board_cpu"]) is not None:
        assert 0.0 <= exit_event["board_cpu_steal_fraction"] <= 1.0, exit_event
        assert "steal on the board's CPU" in summary[0]


def test_steal_is_read_from_proc_stat_for_one_cpu(tmp_path):
    """cpu_times reads the named CPU's line (user .. steal), steal_fraction the share of the
    steal column in the time between two readings."""
    stat = tmp_path / "stat"
    stat.write_text(
        "cpu  10 0 10 100 0 0 0 5 0 0\ncpu0 1 2 3 4 5 6 7 8 9 10\ncpu1 100 0 50 800 0 0 0 50 0 0\n"
    )
    assert cpu_times(0, str(stat)) == (8, 36) and cpu_times(1, str(stat)) == (50, 1000)
    assert cpu_times(2, str(stat)) is None and cpu_times(0, str(tmp_path / "none")) is None
    assert steal_fraction((50, 1000), (80, 1100)) == pytest.approx(0.3)
    assert steal_fraction((50, 1000), (50, 1000)) is None and steal_fraction(None, (1, 2)) is None


@pytest.mark.slow
def test_lockstep_exit_line_says_there_are_no_real_time_figures(tmp_path, host_factory):
    run, _states = lockstep_session(tmp_path, host_factory, "summary", count=50)
    summary = [line for line in run.process.output().splitlines() if "emulator: summary:" in line]
    assert (
        len(summary) == 1
        and "lock-step: no real-time figures" in summary[0]
        and "0 stalls" in summary[0]
    )
    exit_event = run.events()[-1]
    assert exit_event["mode"] == "lockstep" and exit_event["stalls"] == 0
    assert exit_event["state_age"]["1"] >= 49 and exit_event["fresh_fraction"] > 0.9
