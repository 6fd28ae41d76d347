"""A seeded randomized differential test: the native driver logic (``_native.DriverLogic``)
against the Python oracle (test/oracles/driver_oracle.py's DriverCore with issue 10's
answering rule, its ``NewRuleOracle``) on the same random streams of a board as
protocol.md describes it, with invalid, stale and foreign datagrams, reboots and faults.
"""

from __future__ import annotations

import random
import zlib

import numpy as np
import pytest

from arash_driver import _native
from arash_driver.calibration import DriveTrain
from arash_driver.protocol import (
    FLAG_ENABLE,
    FLAG_RESET_FAULT,
    STATUS_ENABLED,
    STATUS_ENCODER_FAULT,
    STATUS_ESTOP,
    STATUS_WATCHDOG,
    Command,
    State,
    decode_command,
    encode_state,
    seq_newer,
    seq_next,
)

from oracles import driver_oracle  # test/oracles/driver_oracle.py
from fixtures.driver_logic import U32, MS, BOARD, FOREIGN, driver_config


# ------------------------------------------------------------------ differential: native vs oracle
class RandomBoard:
    """A board as protocol.md describes it (watchdog, e-stop latch, amplifier enable, cmd_seq),
    driven by the commands the driver sends, with random events: e-stop presses, encoder faults,
    reserved status bits, buttons, rx_errors, emulator stalls (tick_us jumps), reboots (seq and
    tick_us start again), motion that reaches the joint guards and, rarely, the speed guard."""

    def __init__(self, rng: random.Random, jpc: np.ndarray, lower: np.ndarray, upper: np.ndarray):
        self.rng = rng
        self.seq = U32 - rng.randint(300, 1500)  # wraps 2^32-1 -> 1 early in the run
        self.tick_us = rng.randint(10**6, 10**9)
        # (plain ints: the board steps every tick, where numpy's per-call cost on three numbers
        # was most of its time)
        self.lower = [int(v) for v in np.floor(lower / jpc)]
        self.upper = [int(v) for v in np.ceil(upper / jpc)]
        self.counts = [0, 0, 0]
        self.target = [0, 0, 0]
        self.max_step = (3, 3, 40)  # counts per tick, below the speed limit
        self.cmd_seq = 0
        self.last_accepted = 0
        self.enabled = False
        self.tripped = False
        self.estop = 0  # ticks left pressed
        self.estop_latched = False
        self.encoder_fault = 0
        self.quiet = 0
        self.wrapped = False
        self.reboots = 0
        self.inbox: list[Command] = []

    def receive(self, command: Command) -> None:
        self.inbox.append(command)

    def tick(self, reboot: bool = False) -> bytes:
        rng = self.rng
        fresh = False
        for command in self.inbox:
            if (
                self.last_accepted
                and not seq_newer(command.seq, self.last_accepted)
                and not command.flags & FLAG_RESET_FAULT
            ):
                continue  # stale
            reset_enable = command.flags & FLAG_RESET_FAULT and command.flags & FLAG_ENABLE
            if self.tripped and not reset_enable:
                continue
            self.last_accepted = command.seq
            self.cmd_seq = command.seq
            fresh = True
            if reset_enable:
                self.tripped = False
                if not self.estop:
                    self.estop_latched = False
            self.enabled = (
                bool(command.flags & FLAG_ENABLE) and not self.estop and not self.estop_latched
            )
        self.inbox.clear()
        if fresh:
            self.quiet = 0
        else:
            self.quiet += 1
            if self.enabled and self.quiet >= 20:
                self.enabled = False
                self.tripped = True
        if self.estop == 0 and rng.random() < 0.001:
            self.estop = rng.randint(5, 100)
        if self.estop:
            self.estop -= 1
            self.enabled = False
            self.estop_latched = True
        if self.encoder_fault == 0 and rng.random() < 0.0007:
            self.encoder_fault = rng.randint(5, 60)
        self.encoder_fault = max(0, self.encoder_fault - 1)
        # motion: toward a random target (sometimes past the joint guards), rarely a jump
        if rng.random() < 0.004:
            self.target = [
                rng.choice(
                    (rng.randint(lo, hi), lo + rng.randint(-20, 30), hi + rng.randint(-30, 20))
                )
                for lo, hi in zip(self.lower, self.upper)
            ]
        self.counts = [
            c + min(step, max(-step, t - c))
            for c, t, step in zip(self.counts, self.target, self.max_step)
        ]
        if rng.random() < 0.0015:
            self.counts[rng.randrange(3)] += rng.choice((-1, 1)) * 400  # speed guard
        # the board's clock and seq
        if self.wrapped and (reboot or rng.random() < 0.0002):
            # a rebooted board: seq starts again, far behind the newest (out of the tracker's
            # window: a resync after 8 STATEs), and so does tick_us
            self.reboots += 1
            self.seq = (self.seq - rng.randint(3000, 1 << 30)) % U32 or 1
            self.tick_us = rng.randint(1000, 10**5)
            self.last_accepted = self.cmd_seq = 0
            self.enabled = self.tripped = self.estop_latched = False
        else:
            nxt = seq_next(self.seq)
            self.wrapped |= nxt < self.seq
            self.seq = nxt
            self.tick_us += 1000 + (
                rng.randint(5_000, 80_000) if rng.random() < 0.002 else 0
            )  # a stall
        status = (STATUS_ENABLED if self.enabled else 0) | (STATUS_WATCHDOG if self.tripped else 0)
        status |= (STATUS_ESTOP if self.estop else 0) | (
            STATUS_ENCODER_FAULT if self.encoder_fault else 0
        )
        if rng.random() < 0.01:
            status |= rng.randrange(16, 1 << 16) & ~0xF  # reserved bits: ignored
        rx_errors = rng.choice((0, 0, 0, 1, 3, 255)) if rng.random() < 0.02 else 0
        return encode_state(
            State(
                self.seq,
                self.tick_us,
                tuple(self.counts),
                self.cmd_seq,
                status,
                rng.randrange(4),
                rx_errors,
            )
        )


def corrupt(rng: random.Random, data: bytes) -> bytes:
    """One of the protocol's rejection reasons, or a valid STATE with seq 0."""
    kind = rng.randrange(7)
    if kind == 0:
        return data[: rng.randrange(8)]  # short
    if kind == 1:
        return bytes([data[0] ^ 0x01]) + data[1:]  # magic
    if kind == 2:
        return data[:2] + bytes([rng.choice((0, 2, 9))]) + data[3:]  # version
    if kind == 3:
        return data[:3] + bytes([rng.choice((0, 2, 7))]) + data[4:]  # type
    if kind == 4:
        return (
            data + bytes(rng.randrange(1, 4))
            if rng.random() < 0.5
            else data[: rng.randrange(8, 40)]
        )  # length
    if kind == 5:
        i = rng.randrange(8, 36)
        return data[:i] + bytes([data[i] ^ (1 << rng.randrange(8))]) + data[i + 1 :]  # crc
    body = data[:4] + (0).to_bytes(4, "little") + data[8:36]  # seq 0
    return body + zlib.crc32(body).to_bytes(4, "little")


def assert_same_sample(native: dict | None, oracle, where: str) -> None:
    if oracle is None:
        assert native is None, where
        return
    assert native is not None, where
    assert (native["seq"], native["stamp_ns"], native["tick_us"], native["tick_time_ns"]) == (
        oracle.seq,
        oracle.stamp_ns,
        oracle.tick_us,
        oracle.tick_time_ns,
    ), where
    # counts x joint_per_count (the same IEEE product) and code x effort_per_code: exact
    assert native["position"] == oracle.position.tolist(), where
    assert native["effort"] == oracle.effort.tolist(), where
    # the velocity filter: the same arithmetic, but its gains for a step of k ticks come from
    # glibc's exp/cos in C++ and numpy's (AVX-512 here) in the oracle, which differ in the last
    # bit for some k (alpha for 2 ticks at the default damping, 1 ulp). The observer is stable,
    # so the difference stays at rounding level: over these streams 85 % of the samples are
    # bit-identical, the largest difference is 7e-14 (rad/s or m/s), 4e-12 relative where
    # |v| > 1e-3. The tolerance (1e-9 relative + 1e-12) is far below one count per tick
    # (0.63 rad/s, 1.5 mm/s) and below anything a guard decision could hinge on.
    # (assert_allclose's own test, in plain floats first: numpy's is most of a sample's cost)
    if len(native["velocity"]) != 3 or not all(
        abs(n - o) <= 1e-12 + 1e-9 * abs(o)
        for n, o in zip(native["velocity"], oracle.velocity.tolist())
    ):
        np.testing.assert_allclose(
            native["velocity"], oracle.velocity, rtol=1e-9, atol=1e-12, err_msg=where
        )
    assert (native["operating_state"], native["status"], native["buttons"]) == (
        oracle.operating_state,
        oracle.status,
        oracle.buttons,
    ), where


def assert_same_command(native: dict | None, oracle, where: str) -> None:
    if oracle is None:
        assert native is None, where
        return
    assert native is not None, f"{where}: oracle sent {oracle.kind}"
    got = (
        native["kind"],
        native["seq"],
        native["state_seq"],
        tuple(native["dac"]),
        native["flags"],
    )
    assert got == (
        oracle.kind,
        oracle.command.seq,
        oracle.command.state_seq,
        tuple(oracle.command.dac),
        oracle.command.flags,
    ), where
    assert native["data"] == oracle.data and native["effort"] == oracle.effort.tolist(), where


def run_differential(seed: int, ticks: int, params: dict) -> tuple[dict, RandomBoard]:
    """Drive the native logic and the oracle with the same random stream; compare after every
    call. Returns the native counters and the board (for coverage checks)."""
    rng = random.Random(seed)
    settings, config = driver_config(params)
    native = _native.DriverLogic(config)
    oracle = driver_oracle.NewRuleOracle(
        settings, tuple(config.rated_dac_limit), board_address=BOARD, foreign_address=FOREIGN
    )
    jpc = DriveTrain(settings.calibration).joint_per_count
    board = RandomBoard(rng, jpc, settings.joint_lower, settings.joint_upper)
    lockstep = settings.lockstep
    mono = 10**12
    wall = 1_700_000_000 * 10**9
    in_flight: list[tuple[int, bytes, bool]] = []  # (tick due, datagram, from the board)
    recent = []  # the last accepted samples (oracle's)
    mode, mode_left, lag = "idle", 0, 0
    active = True
    native.set_active(True, mono)
    oracle.set_active(True, mono)
    rejected_or_broken = 0

    def send_to_board(out_native, out_oracle, where):
        assert_same_command(out_native, out_oracle, where)
        if out_native is not None and rng.random() > 0.005:  # a COMMAND lost on the way
            board.receive(decode_command(out_native["data"]))

    def check(where):
        assert native.operating_state == oracle.operating_state, where
        assert native.fault_reason == oracle.fault_reason, where
        assert native.board_status == oracle._status, where
        assert native.link_up(mono) == oracle.link_up(mono), where
        assert native.take_state_change() == oracle.take_state_change(), where
        assert native.stats() == oracle.stats_dict(), where

    for tick in range(ticks):
        where = f"seed {seed} tick {tick}"
        # ---- time: 1 ms per tick with jitter; now and then the host stalls (link timeout)
        step = MS + rng.randint(-200_000, 200_000)
        if rng.random() < 0.0015:
            step += rng.randint(100, 400) * MS
        mono += step
        wall += step
        # ---- the board's tick and the network
        if 700 <= tick % 1500 < 725:  # no COMMAND reaches the board: watchdog
            board.inbox.clear()
        data = board.tick(reboot=tick == ticks // 2)
        # no STATE reaches the host: link lost (long enough for the hellos that follow); every
        # other cycle a second, short one soon after: a young stream lost (rule 7's contention)
        outage = 1200 <= tick % 2500 < 1200 + 400 + (seed % 100) or (
            (tick // 2500) % 2 == 1 and 1950 <= tick % 2500 < 2100
        )
        if not outage and rng.random() >= 0.03:  # lost
            due = tick + (rng.randint(1, 6) if rng.random() < 0.03 else 0)  # reordered
            in_flight.append((due, corrupt(rng, data) if rng.random() < 0.02 else data, True))
        if rng.random() < 0.02:
            in_flight.append((tick + rng.randint(0, 3), data, True))  # duplicated
        if rng.random() < 0.01:
            in_flight.append((tick, data, False))  # foreign
        batch = [item for item in in_flight if item[0] <= tick]
        in_flight = [item for item in in_flight if item[0] > tick]
        newest_native = newest_oracle = None
        for _due, datagram, from_board in batch:
            receive_ns = (
                wall
                + int(rng.expovariate(1 / 60_000))
                + (rng.randint(1, 3) * MS if rng.random() < 0.01 else 0)
            )
            sample_native = native.on_datagram(datagram, from_board, receive_ns, mono)
            sample_oracle = oracle.on_datagram(datagram, from_board, receive_ns, mono)
            assert_same_sample(sample_native, sample_oracle, where)
            if sample_oracle is not None:
                newest_native, newest_oracle = sample_native, sample_oracle
                recent = (recent + [sample_oracle])[-12:]
        # ---- the controller's mode: idle, in-core, external (some lag), external that breaks
        if mode_left <= 0:
            modes = ("idle", "incore", "external", "external", "lagging", "broken")
            mode = "incore" if tick == 0 else rng.choice(modes)  # every stream has each source
            mode_left, lag = rng.randint(30, 600), rng.randint(0, 5)
        mode_left -= 1
        # ---- answer the newest STATE of the batch (the core loop's rule)
        if newest_oracle is not None:
            seq = newest_oracle.seq
            timed_out = False
            awaiting = native.awaiting_external(seq, mono)
            assert awaiting == oracle.awaiting_external(seq, mono), where
            if awaiting:
                # the loop waits for the controller: it answers this STATE, or times out
                if mode in ("external", "broken") and rng.random() < 0.8:
                    effort = tuple(
                        rng.uniform(-1.3, 1.3) * limit for limit in settings.effort_limit
                    )
                    native.offer_effort(newest_oracle.stamp_ns, effort, "", mono)
                    oracle.offer_effort(newest_oracle.stamp_ns, effort, "", mono)
                    awaiting = native.awaiting_external(seq, mono)
                    assert awaiting == oracle.awaiting_external(seq, mono), where
                timed_out = awaiting and lockstep  # real time: the newest effort as usual
            in_core = None
            if mode == "incore" and rng.random() < 0.95:
                in_core = tuple(rng.uniform(-1.3, 1.3) * limit for limit in settings.effort_limit)
                if rng.random() < 0.06:  # (since issue 26 the only source of zero_rejected)
                    in_core = (float("nan"), 0.0, 0.0)
                    rejected_or_broken += 1
            out_native = native.answer(newest_native["seq"], in_core, timed_out, mono)
            out_oracle = oracle.answer(newest_oracle, in_core, timed_out, mono)
            send_to_board(out_native, out_oracle, where)
        # ---- external controller: efforts for recent samples, after the answer (within the tick)
        if mode in ("external", "lagging", "broken") and recent and rng.random() < 0.9:
            index = max(
                0, len(recent) - 1 - (lag if mode == "lagging" else rng.choice((0, 0, 0, 1)))
            )
            target = recent[index]
            stamp = (
                target.stamp_ns if rng.random() > 0.01 else target.stamp_ns + 1
            )  # unknown stamp
            effort = tuple(rng.uniform(-1.3, 1.3) * limit for limit in settings.effort_limit)
            error = ""
            if mode == "broken" and rng.random() < 0.1:
                rejected_or_broken += 1
                if rng.random() < 0.5:
                    error = "effort has 2 entries, expected 3 [phi, psi, d]"
                else:
                    effort = (0.0, float(rng.choice(("nan", "inf", "-inf"))), 0.0)
            repeats = 2 if rng.random() < 0.03 else 1  # duplicate
            for _ in range(repeats):
                native.offer_effort(stamp, effort, error, mono)
                oracle.offer_effort(stamp, effort, error, mono)
            if rng.random() < 0.02 and len(recent) > 2:  # superseded
                native.offer_effort(recent[-3].stamp_ns, effort, "", mono)
                oracle.offer_effort(recent[-3].stamp_ns, effort, "", mono)
        # ---- requests, housekeeping, lifecycle
        request = None
        phase = tick % 2500
        if (tick // 2500) % 2 == 1 and (1150 <= phase < 1300 or 1900 <= phase < 2100):
            # disabled (and left so) when an established stream pauses (rule 7's reclaim) and
            # when the young one after it is lost (rule 7's contention)
            request = "request_disable" if phase in (1150, 1900) else None
        elif rng.random() < 0.03:
            request = {"FAULT": "request_reset_fault", "DISABLED": "request_enable"}.get(
                oracle.operating_state
            )
        elif rng.random() < 0.004:
            request = rng.choice(("request_enable", "request_reset_fault", "request_disable"))
        if request is not None:
            assert getattr(native, request)(mono) == getattr(oracle, request)(mono), where
        if tick % 10 == 0:
            send_to_board(native.housekeeping(mono), oracle.housekeeping(mono), where)
        if rng.random() < 0.0008:
            send_to_board(native.stop_command(mono), oracle.stop_command(mono), where)
        if rng.random() < 0.0005 or (not active and rng.random() < 0.05):
            active = not active
            native.set_active(active, mono)
            oracle.set_active(active, mono)
        check(where)
    return native.stats(), board


def settings_age(params: dict) -> int:
    return driver_config(params)[0].max_command_age


DIFFERENTIAL_CASES = {
    # name: (params, ticks); the seeds are fixed: a failure is reproducible by its seed and tick
    "realtime": ({"silence_disable": 0.15}, 12_000),
    "realtime_no_wait": ({"silence_disable": 0.15, "external_wait": 0.0}, 12_000),
    "realtime_age1_short_timeout": (
        {
            "max_command_age": 1,
            "command_timeout": 0.004,
            "silence_disable": 0.05,
            "keepalive_period": 0.03,
            "enable_timeout": 0.01,
        },
        8_000,
    ),
    # (the link judged as in real time, so that the random stream loses it: the oracle knows no
    # lockstep_link_timeout)
    "lockstep": (
        {
            "lockstep": True,
            "lockstep_link_timeout": 0.1,
            "command_timeout": 0.006,
            "silence_disable": 0.1,
        },
        10_000,
    ),
    # a calibration override the rated cap must correct (5 N needs twice the rated code)
    "rated_cap": ({"torque_constant": [0.0085, 0.0255, 0.0095], "silence_disable": 0.3}, 10_000),
}


@pytest.mark.parametrize("case", sorted(DIFFERENTIAL_CASES))
@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.slow
def test_native_logic_matches_the_oracle_on_random_streams(case, seed):
    params, ticks = DIFFERENTIAL_CASES[case]
    stats, board = run_differential(
        seed * 1000 + sorted(DIFFERENTIAL_CASES).index(case), ticks, params
    )
    # coverage: the stream exercised what it is meant to (else the comparison proves little)
    assert board.wrapped and board.reboots >= 1
    for key in (
        "lost",
        "duplicated",
        "reordered",
        "resyncs",
        "foreign",
        "board_rx_errors",
        "watchdog_trips",
        "estop_presses",
        "encoder_faults",
        "command_timeouts",
        "timeout_ticks",
    ):
        assert stats[key] > 0, key
    assert set(stats["invalid"]) == {"short", "magic", "version", "type", "length", "crc", "seq0"}
    assert {"control", "zero", "zero_rejected", "keepalive", "hello"} <= set(
        stats["commands_sent"]
    )
    assert {"invalid", "unknown_stamp", "too_old", "duplicate"} <= set(stats["commands_dropped"])
    if not params.get("lockstep"):  # two hosts on one board: both sides of rule 7's inference
        assert stats["reclaims"] > 0
        assert stats["contention_backoffs"] > 0 or case != "realtime"
    assert {"estop", "encoder_fault", "link", "speed", "watchdog"} <= set(stats["faults"])
    assert sum(stats["effort_clamped"]) > 0 and sum(stats["joint_guard"]) > 0
    assert len(stats["freshness"]) >= 3
    if params.get("lockstep"):
        # the loop waits for the answer to each STATE, so a kept effort is never re-sent
        assert stats["lockstep_timeouts"] > 0 and "zero_lockstep" in stats["commands_sent"]
    elif settings_age(params) >= 2:
        # an effort answering the next STATE is 1 old there: with max_command_age 1 it is never
        # re-sent, and one older than the kept effort is already too old
        assert stats["external_reused"] > 0 and "superseded" in stats["commands_dropped"]
    if case == "rated_cap":
        assert stats["rated_cap"][0] > 0 and stats["rated_cap"][2] > 0
