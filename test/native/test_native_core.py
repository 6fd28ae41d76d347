"""The native real-time core (arash_driver._native.Core) through its binding, over real UDP.

No ROS here except rclpy's serializer as the oracle of the pre-serialised JointState: the core is
driven by a raw board written in the test (one STATE at a time, or bursts), and by Python calls
that stand in for the node's faces (requests, external efforts, sample consumers).
"""

from __future__ import annotations

import contextlib
import ctypes
import socket
import time
from typing import Iterator

import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

from arash_driver import _native
from arash_driver import protocol as P
from arash_driver.calibration import DriveTrain
from arash_driver.settings import DriverSettings, core_config
from arash_dynamics.ros_common import make_joint_state
from support import wait_for

DRIVE = DriveTrain.load()
REST = (100, 400, -300)  # counts inside the workspace
Kind = _native.RequestKind


class RawBoard:
    """A board socket the test steps by hand: STATEs out, COMMANDs in (decoded)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.host: tuple[str, int] | None = None
        self.seq = 0
        self.status = 0
        self.in_force = 0

    def wait_hello(self, timeout: float = 5.0) -> P.Command:
        self.sock.settimeout(timeout)
        data, self.host = self.sock.recvfrom(2048)
        return P.decode_command(data)

    def state_bytes(self, counts=REST, status: int | None = None) -> bytes:
        self.seq = P.seq_next(self.seq)
        return P.encode_state(
            P.State(
                self.seq,
                1000 * self.seq,
                tuple(counts),
                self.in_force,
                self.status if status is None else status,
                0,
                0,
            )
        )

    def send(self, *datagrams: bytes) -> None:
        assert self.host is not None
        for data in datagrams:
            self.sock.sendto(data, self.host)

    def commands(self, timeout: float = 0.2, limit: float = 10.0) -> list[P.Command]:
        """Every COMMAND that arrives within ``timeout`` s of the last one.

        Raises:
            AssertionError: they kept coming for ``limit`` s (a core sending its 10 Hz hellos
                would otherwise keep this loop going for ever when ``timeout`` >= 0.1 s).
        """
        out = []
        self.sock.settimeout(timeout)
        deadline = time.monotonic() + limit
        while time.monotonic() < deadline:
            try:
                data, _ = self.sock.recvfrom(2048)
            except socket.timeout:
                return out
            command = P.decode_command(data)
            out.append(command)
            self.in_force = command.seq
            self.status = P.STATUS_ENABLED if command.enable else 0
        raise AssertionError(f"COMMANDs kept coming for {limit} s; the last {out[-3:]}")

    def stream(self, count: int, gap: float) -> list[P.Command]:
        """``count`` STATEs, one at a time, each followed by the COMMANDs that arrive within
        ``gap`` s; returns those COMMANDs."""
        out = []
        for _ in range(count):
            self.send(self.state_bytes())
            out += self.commands(gap)
        return out

    def close(self) -> None:
        self.sock.close()


@contextlib.contextmanager
def running_core(
    board: RawBoard,
    *,
    consumers: int = 1,
    before_command: bool = False,
    slow_answer_capacity: int | None = None,
    **params,
) -> Iterator[tuple]:
    settings = DriverSettings.from_parameters(
        {
            "board_port": board.port,
            "link_timeout": 5.0,
            "core_priority": 0,
            "lock_memory": False,
            **params,
        }
    )
    config = core_config(settings)
    if slow_answer_capacity is not None:
        config.slow_answer_capacity = slow_answer_capacity
    core = _native.Core(config)
    rings = [
        core.add_sample_consumer(1 << 14, before_command=before_command) for _ in range(consumers)
    ]
    core.start()
    try:
        yield core, rings
    finally:
        core.stop()


def take_all(core, ring: int, count: int, timeout: float = 5.0) -> list:
    batches, total = [], 0
    deadline = time.monotonic() + timeout
    while total < count and time.monotonic() < deadline:
        batch = core.take_samples(ring, 1024, 0.05)
        if len(batch):
            batches.append(batch)
            total += len(batch)
    return batches


# ------------------------------------------------------------------ CDR
def test_pre_serialised_joint_state_deserialises_to_the_message():
    rng = np.random.default_rng(3)
    for _ in range(200):
        stamp = int(
            rng.integers(0, (2**31 - 1) * 10**9)
        )  # builtin_interfaces/Time.sec is an int32
        fields = [
            None if rng.random() < 0.3 else tuple(rng.normal(size=3) * 10.0 ** rng.integers(-6, 6))
            for _ in range(3)
        ]
        frame = "" if rng.random() < 0.5 else "frame_" + "x" * int(rng.integers(0, 7))
        data = _native.joint_state_cdr(stamp, frame, *fields)
        message = deserialize_message(data, JointState)
        assert message == make_joint_state(stamp, *fields, frame_id=frame)


# ------------------------------------------------------------------ batches
def test_a_burst_is_recorded_whole_and_only_its_newest_state_answered():
    """Three STATEs and a junk datagram queued at once: all three are measurements, in order;
    one COMMAND answers the newest STATE (not the last datagram, which is junk)."""
    board = RawBoard()
    with running_core(board) as (core, (ring,)):
        assert core.call(Kind.ACTIVATE, b"", 2.0)[0]
        board.wait_hello()
        board.send(board.state_bytes())
        assert wait_for(lambda: core.stats()["states"] == 1, 5.0)
        board.commands()
        core.take_samples(ring, 1024, 0.5)
        burst = [board.state_bytes() for _ in range(3)]
        newest = board.seq
        board.send(*burst, b"\x41\x52\x01junk")
        commands = board.commands(0.3)
        assert wait_for(lambda: core.stats()["states"] == 4, 5.0)
        batches = take_all(core, ring, 3)
        seqs = [int(s) for batch in batches for s in batch.seq]
        assert seqs == [newest - 2, newest - 1, newest]
        # Disabled and idle: a keepalive at most, and never for an older STATE of what one wake-up
        # took. (The board's three sendto calls are not atomic: on a loaded machine the core may
        # wake for the first STATE alone, and then that one is the newest it has.)
        wakes = [int(w) for batch in batches for w in batch.wake_ns]
        newest_of_wake = {
            wake: seq for seq, wake in zip(seqs, wakes)
        }  # the last seq of each wake-up
        answerable = {0, *newest_of_wake.values()}
        assert all(c.state_seq in answerable for c in commands), (
            [c.state_seq for c in commands],
            seqs,
            wakes,
        )
        stats = core.stats()
        skipped = len(seqs) - len(set(wakes))  # the older STATEs of each wake-up
        assert (
            stats["backlog_skipped"] >= skipped
            and stats["invalid"].get("length", 0) + stats["invalid"].get("short", 0) == 1
        )


def test_every_sample_reaches_every_consumer_in_order():
    board = RawBoard()
    with running_core(board, consumers=2) as (core, rings):
        assert core.call(Kind.ACTIVATE, b"", 2.0)[0]
        board.wait_hello()
        board.stream(500, 0.0005)
        assert wait_for(lambda: core.stats()["states"] == 500, 10.0)
        for ring in rings:
            seqs = np.concatenate([b.seq for b in take_all(core, ring, 500)])
            np.testing.assert_array_equal(seqs, np.arange(1, 501))
            assert core.samples_dropped(ring) == 0


@pytest.mark.parametrize("capacity", [4096, 16])
def test_slow_answers_are_traced_with_their_phases_in_order(capacity):
    """With a threshold of 1 ns every answer is "slow": each is traced once, for the STATE it
    answered, with its phases in the order the loop runs them; past the capacity the rest are
    counted as dropped, not lost silently."""
    board = RawBoard()
    with running_core(board, slow_answer_threshold=1e-9, slow_answer_capacity=capacity) as (
        core,
        _rings,
    ):
        assert core.call(Kind.ACTIVATE, b"", 2.0)[0]
        board.wait_hello()
        board.send(board.state_bytes())
        assert wait_for(lambda: core.call(Kind.ENABLE, b"", 2.0)[0], 5.0)
        # enabled: every STATE is answered (zero current, no controller)
        commands = board.stream(100, 0.003) + board.commands(0.2)
        answered = {c.state_seq for c in commands}
    latency, _wake = core.latency_histograms()
    traced = core.take_slow_answers()
    answers = sum(latency)
    assert answers >= 95
    assert len(traced) == min(capacity, answers)
    assert core.slow_answers_dropped == answers - len(traced)
    seqs = [a["seq"] for a in traced]
    assert seqs == sorted(set(seqs)) and set(seqs) <= answered
    for answer in traced:
        phases = [answer[k] for k in ("wake_us", "decoded_us", "computed_us", "sent_us")]
        assert 0.0 <= phases[0] <= phases[1] <= phases[2] <= phases[3] < 1e6, answer
        assert answer["batch"] >= 1 and answer["waited_us"] == 0.0
        # The CPU clock starts at poll's return (before the STATE when the loop was awake
        # already) and is read a few microseconds after the sent stamp: CPU time within wall
        # time plus that slack (a unit or a thread mix-up would be off by far more).
        assert answer["poll_return_us"] <= phases[0], answer
        assert 0.0 <= answer["thread_cpu_us"] <= phases[3] - answer["poll_return_us"] + 20.0, (
            answer
        )
        assert answer["involuntary_switches"] >= 0
    assert traced[0]["previous_sent_us"] is None
    # the answer before was sent before this one (not before this STATE arrived: on a loaded
    # machine the next STATE is in while the core still works on the one before)
    assert all(a["previous_sent_us"] < a["sent_us"] for a in traced[1:]), [
        (a["previous_sent_us"], a["sent_us"]) for a in traced[1:6]
    ]


def test_the_default_threshold_traces_what_the_histogram_counts_over_500_us():
    """The default threshold (500 us, config/driver.yaml) traces exactly the answers the core's
    latency histogram puts above 500 us (bin 500 holds 500.0-500.999 us). Usually none, on an
    idle core; the count is compared, not assumed."""
    board = RawBoard()
    with running_core(board) as (core, _rings):
        assert core.call(Kind.ACTIVATE, b"", 2.0)[0]
        board.wait_hello()
        board.stream(100, 0.002)
        assert wait_for(lambda: core.stats()["states"] == 100, 5.0)
    latency, _wake = core.latency_histograms()
    traced = core.take_slow_answers()
    assert sum(latency[501:]) <= len(traced) + core.slow_answers_dropped <= sum(latency[500:])


# ------------------------------------------------------------------ answering while Python stalls
GIL_HOLDS = 10
ANSWERS_PER_HOLD = 50  # a hold ends once the board got this many COMMANDs during it
HOLD_GIVE_UP = 30.0  # s: a hold that did not see them ends here (the test fails)


@pytest.mark.slow
def test_core_answers_every_state_while_python_holds_the_gil():
    """A structural property, judged by counts: while this thread holds the GIL (ctypes.PyDLL's
    usleep keeps it; the counters are read from shared memory without releasing it), the core
    answers STATEs from its own thread. Each hold ends only once the board, a child process
    with its own GIL, has received ANSWERS_PER_HOLD COMMANDs during it: a core that needed the
    GIL would answer none, and the hold would reach HOLD_GIVE_UP. No bound on latency or
    rate: a loaded machine only makes a hold longer."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    done = ctx.Event()
    port_queue = ctx.Queue()
    commands = ctx.RawValue("q", 0)  # COMMANDs the board received (shared memory, no lock)
    states = ctx.RawValue("q", 0)
    proc = ctx.Process(target=_paced_board, args=(port_queue, done, commands, states), daemon=True)
    proc.start()
    libc = ctypes.PyDLL(None)
    holds = []
    try:
        port = port_queue.get(timeout=30)
        settings = DriverSettings.from_parameters(
            {"board_port": port, "link_timeout": 5.0, "core_priority": 0, "lock_memory": False}
        )
        core = _native.Core(core_config(settings))
        core.start()
        try:
            assert wait_for(lambda: core.call(Kind.ACTIVATE, b"", 2.0)[0], 10.0)
            assert wait_for(lambda: core.call(Kind.ENABLE, b"", 2.0)[0], 10.0, poll=0.05)
            started = core.stats()["commands_sent"].get("zero", 0)
            for _ in range(GIL_HOLDS):
                before, sent_before = commands.value, states.value
                give_up = time.monotonic() + HOLD_GIVE_UP
                while commands.value - before < ANSWERS_PER_HOLD and time.monotonic() < give_up:
                    libc.usleep(1000)  # keeps the GIL
                holds.append((commands.value - before, states.value - sent_before))
                time.sleep(0.05)
            stats = core.stats()
        finally:
            core.stop()
    finally:
        done.set()
        proc.join(10)
        if proc.is_alive():
            proc.kill()
    print(f"(COMMANDs, STATEs) at the board during each GIL hold: {holds}")
    assert all(answers >= ANSWERS_PER_HOLD for answers, _states in holds), holds
    # they were the core's answers to STATEs while enabled (zero current: no controller)
    answered = stats["commands_sent"].get("zero", 0) - started
    assert answered >= GIL_HOLDS * ANSWERS_PER_HOLD, (answered, holds)


def _paced_board(port_queue, done, commands, states) -> None:
    """A 1 kHz board (a separate process: its own GIL) that counts the COMMANDs it receives and
    the STATEs it sends into shared memory."""
    import select as _select

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    port_queue.put(sock.getsockname()[1])
    _data, host = sock.recvfrom(2048)
    seq, in_force, status = 0, 0, 0
    period = 0.001
    deadline = time.monotonic()
    while not done.is_set():
        deadline += period
        while True:
            timeout = deadline - time.monotonic()
            ready_list = _select.select([sock], [], [], max(0.0, timeout))[0]
            if ready_list:
                data, host = sock.recvfrom(2048)
                try:
                    command = P.decode_command(data)
                except P.ProtocolError:
                    continue
                commands.value += 1
                in_force = command.seq
                status = P.STATUS_ENABLED if command.enable else 0
            if time.monotonic() >= deadline:
                break
        if time.monotonic() - deadline > 0.01:
            deadline = time.monotonic()  # this process was not scheduled: no burst
        seq += 1
        sock.sendto(P.encode_state(P.State(seq, 1000 * seq, REST, in_force, status, 0, 0)), host)
        states.value += 1
    sock.close()


# ------------------------------------------------------------------ an external controller
def test_external_controller_that_pauses_or_starts_late_takes_over_again():
    """servo_jf stand-in: efforts submitted for recent stamps. Silent past command_timeout ->
    zero current (one timeout episode); a fresh effort -> control again (no lock-out).

    Stepped one STATE at a time, each followed by its one answer (the core answers every STATE
    while enabled), so that an answer is never taken for the next STATE's. command_timeout is
    wall time: a fresh effort is within it unless this process was descheduled for 20 ms between
    submitting it and sending the next STATE, so the verdicts ask for control at least once in
    40 steps and exactly the expected code whenever it is there, not on a given step."""
    board = RawBoard()
    with running_core(board, command_timeout=0.02) as (core, (ring,)):
        assert core.call(Kind.ACTIVATE, b"", 2.0)[0]
        board.wait_hello()
        board.send(board.state_bytes())
        assert wait_for(lambda: core.call(Kind.ENABLE, b"", 2.0)[0], 5.0)
        board.commands(0.05)  # the answers of the enable handshake

        def step(effort=None) -> tuple[int, P.Command]:
            """(the seq of the STATE sent, its answer)."""
            board.send(board.state_bytes())
            sent = board.seq
            batch = take_all(core, ring, 1, 5.0)
            if effort is not None and batch:
                core.submit_effort(int(batch[-1].stamp_ns[-1]), effort, "")
            # its answer: the first COMMAND that names this STATE or the one before, within 5 s
            # in all (a core back to its 10 Hz hellos answers every recv: this hung a fresh
            # clone's realtime phase beside two burners for 16 minutes)
            deadline = time.monotonic() + 5.0
            seen = []
            while time.monotonic() < deadline:
                board.sock.settimeout(max(deadline - time.monotonic(), 0.001))
                try:
                    command = P.decode_command(board.sock.recvfrom(2048)[0])
                except TimeoutError:
                    break
                board.in_force = command.seq
                board.status = P.STATUS_ENABLED if command.enable else 0
                if command.state_seq >= sent - 1:
                    return sent, command
                seen.append(command)
            raise AssertionError(
                f"no answer to STATE {sent} in 5 s; {len(seen)} other COMMANDs, the last "
                f"{seen[-3:]}; core stats {core.stats()}"
            )

        expected = DRIVE.effort_to_dac([0.1, -0.1, 1.0])
        late = [step() for _ in range(40)]  # the controller starts late: zero current first
        assert all(c.dac == (0, 0, 0) and c.enable for _s, c in late)

        def takes_over() -> None:
            answers = [step((0.1, -0.1, 1.0)) for _ in range(40)]
            controlled = [(sent, c) for sent, c in answers if c.dac != (0, 0, 0)]
            assert controlled, "the controller's efforts never reached the board"
            assert all(c.dac == expected for _s, c in controlled)
            # its effort goes out with the STATE after the one it was computed from
            assert all(c.state_seq == sent - 1 for sent, c in controlled)

        takes_over()
        time.sleep(0.05)  # the controller pauses (> command_timeout: load only makes it longer)
        paused = [step() for _ in range(20)]
        assert all(c.dac == (0, 0, 0) for _s, c in paused)
        takes_over()  # takes over again
        stats = core.stats()
        assert stats["command_timeouts"] >= 1 and stats["commands_dropped"].get("too_old", 0) == 0


@pytest.mark.parametrize("external_wait", [0.0, 0.0008])
def test_external_wait_lets_the_controller_answer_the_state_it_computed_from(external_wait):
    """Real time, separate arrangement: with external_wait the publisher's ring gets the sample
    before the COMMAND goes out, and the core waits for the effort computed from it, so the
    COMMAND can name the very STATE it answers. Without it the sample reaches the controller only
    after the COMMAND went out, so no COMMAND can (that half is exact)."""
    board = RawBoard()
    with running_core(
        board, before_command=True, command_timeout=0.01, external_wait=external_wait
    ) as (core, (ring,)):
        assert core.call(Kind.ACTIVATE, b"", 2.0)[0]
        board.wait_hello()
        board.send(board.state_bytes())
        assert wait_for(lambda: core.call(Kind.ENABLE, b"", 2.0)[0], 5.0)
        core.take_samples(ring, 1024, 0.1)
        fresh = answered = 0
        for _ in range(300):
            board.send(board.state_bytes())
            sent = board.seq
            batch = take_all(core, ring, 1, 2.0)
            if batch:
                core.submit_effort(int(batch[-1].stamp_ns[-1]), (0.1, -0.1, 1.0), "")
            for command in board.commands(0.003):
                if command.dac != (0, 0, 0):
                    answered += 1
                    fresh += command.state_seq == sent
        stats = core.stats()
    assert answered > 250
    if external_wait == 0.0:
        assert fresh == 0 and stats["external_waits"] == 0
    else:
        # the controller is a Python thread: most answers come within 0.8 ms, not every one
        assert fresh > 0 and stats["external_waits"] >= fresh
        assert stats["external_waits"] - stats["external_wait_timeouts"] >= fresh


def test_a_wall_clock_step_never_stretches_the_external_wait():
    """The STATE's age comes from the wall clock (its kernel receive stamp): a clock stepped
    back (age < 0) must not let the core wait longer than external_wait, nor a step forward
    make the budget negative."""
    wait = 500_000
    assert _native.external_wait_budget_ns(wait, 100_000) == 400_000
    assert _native.external_wait_budget_ns(wait, 0) == wait
    assert _native.external_wait_budget_ns(wait, -25_000_000) == wait  # clock stepped back 25 ms
    assert _native.external_wait_budget_ns(wait, 3_000_000) == 0  # older than the wait
    assert _native.external_wait_budget_ns(0, -1) == 0


def test_latency_histogram_figures_known_answer():
    """The figures the benchmarks print from a core's 1 us histogram (last bin: >= 2 ms)."""
    from arash_dynamics.percentiles import histogram_percentiles_us

    histogram = [0] * 2001
    histogram[30], histogram[600], histogram[2000] = 90, 9, 1
    figures = histogram_percentiles_us(histogram)
    assert figures == {
        "p50": 30.0,
        "p99": 600.0,
        "max": 2000.0,
        "n": 100,
        "over_500us": 10,
        "over_2ms": 1,
    }
    assert histogram_percentiles_us([0] * 2001) is None


def test_slow_answer_summary_known_answer():
    """What the benchmark prints of the traced slow answers: wake-up against own work, and
    which of them fell next to a stall of the emulated board (within 3 ticks)."""
    from arash_control.tools.realtime_benchmark import slow_answer_summary

    def answer(seq, wake, sent, switches=0, cpu=None):
        return {
            "seq": seq,
            "wake_us": wake,
            "sent_us": sent,
            "waited_us": 0.0,
            "involuntary_switches": switches,
            "thread_cpu_us": sent - wake if cpu is None else cpu,
        }

    slow = {
        "threshold_us": 500.0,
        "dropped": 2,
        "answers": [
            answer(100, 900.0, 950.0),
            answer(200, 100.0, 700.0, 1),
            answer(300, 600.0, 640.0),
            answer(400, 10.0, 590.0, cpu=30.0),  # 550 us off the CPU, no switch: paused
        ],
    }
    summary = slow_answer_summary(slow, stall_seqs=[103, 296, 50])
    assert summary == {
        "threshold_us": 500.0,
        "count": 4,
        "dropped": 2,
        "wake_us_median": 350.0,
        "wake_us_max": 900.0,
        "work_us_median": 315.0,
        "work_us_max": 600.0,
        "at_board_stall": 1,  # 100 (stall at 103); 296 is 4 ticks from 300
        "preempted": 1,
        "paused_in_work": 1,
    }
    assert slow_answer_summary(None, []) is None


def test_wakeup_probe_counts_every_datagram_it_stamps():
    """The machine's floor under the core (ros_ws/benchmark_wakeup.sh): every datagram sent is
    received and stamped once; a datagram per 1 ms for 0.3 s is about 300 (normal scheduling, no
    pinning here: the figures are not judged, the accounting is)."""
    result = _native.wakeup_probe(0.3, 0.001, -1, 0, -1, 0)
    assert 250 <= result["sent"] <= 301
    assert result["received"] == result["sent"]
    assert sum(result["wakeup_us"]) == result["received"] and len(result["wakeup_us"]) == 2001
    assert isinstance(result["refusals"], str)
    with pytest.raises(ValueError, match="seconds and period must be > 0"):
        _native.wakeup_probe(0.0, 0.001, -1, 0, -1, 0)
