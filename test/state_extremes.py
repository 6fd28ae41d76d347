"""Random STATE streams with every field at its extremes, through the real native core: the worker
of test_state_extremes.py, run as its own process (``python -P test/state_extremes.py MODE SEED
COUNT``) so that a hang is a process that stops printing, not a suite that never ends (a native
loop that spins holds the GIL, or the core's thread, for ever).

MODE ``logic``: ``_native.DriverLogic`` directly, each STATE answered as the core answers it,
with requests, external efforts and the timer mixed in. MODE ``core``: ``_native.Core`` over real
UDP on loopback, one datagram at a time (the next is sent once the core has counted the one
before: lock-step, no clock in the verdict), its measurements taken from a sample ring.

It prints one JSON line per ``PROGRESS`` STATEs (``{"done": n}``) and one at the end with the
counters and what it checked; it exits 1 with the reason on the first measurement that breaks a
rule (a non-finite value, a stamp or tick time going back, ``lost`` growing by more than the
sequence window allows for one STATE).
"""

from __future__ import annotations

import json
import math
import random
import socket
import sys
import time

from arash_driver import _native
from arash_driver.protocol import State, encode_state
from arash_driver.settings import DriverSettings, core_config

U32 = (1 << 32) - 1
U64 = (1 << 64) - 1
I32 = ((1 << 31) - 1, -(1 << 31))
#: The native sequence window (filters.hpp): a new STATE may skip at most this many seqs.
SEQ_WINDOW = 1024
PROGRESS = 500
SEQ_EXTREMES = (1, 2, (1 << 31) - 1, 1 << 31, (1 << 31) + 1, U32 - 1, U32)
TICK_EXTREMES = (
    0,
    1,
    999,
    (1 << 32) - 1,
    1 << 32,
    (1 << 53) + 1,
    (1 << 63) - 1,
    1 << 63,
    (1 << 63) + 1,
    U64 - 1,
    U64,
)


class Stream:
    """Draws STATE fields: mostly a well-behaved stream (seq +1, tick_us +1000), with every field
    thrown to an extreme, a random value or a jump either way at random."""

    def __init__(self, rng: random.Random):
        self.rng = rng
        self.seq = rng.choice(SEQ_EXTREMES)
        self.tick = rng.choice(TICK_EXTREMES)
        self.counts = [0, 0, 0]
        self.cmd_seq = 0

    def _seq(self) -> int:
        r = self.rng.random()
        if r < 0.70:
            seq = self.seq + 1
        elif r < 0.78:
            seq = self.rng.choice(SEQ_EXTREMES)
        elif r < 0.84:
            seq = self.seq + self.rng.choice(
                (2, 3, 100, 1023, 1024, 1025, 5000, (1 << 31) - 1, 1 << 31)
            )
        elif r < 0.90:
            seq = self.seq - self.rng.choice((0, 1, 2, 100, 1024, 1025, 1 << 20, (1 << 31) - 1))
        else:
            seq = self.rng.randrange(0, U32 + 1)  # 0 included: never sent, must be refused
        seq %= U32 + 1
        return seq

    def _tick(self) -> int:
        r = self.rng.random()
        if r < 0.70:
            tick = self.tick + 1000
        elif r < 0.80:
            tick = self.rng.choice(TICK_EXTREMES)
        elif r < 0.88:
            tick = self.tick + self.rng.choice((0, 1, 10**6, 10**9, 1 << 40, 1 << 62, 1 << 63))
        elif r < 0.95:
            tick = self.tick - self.rng.choice((1, 1000, 10**6, 1 << 40, 1 << 63))
        else:
            tick = self.rng.randrange(0, U64 + 1)
        return tick % (U64 + 1)

    def _count(self, axis: int) -> int:
        r = self.rng.random()
        if r < 0.75:
            value = self.counts[axis] + self.rng.randrange(-3, 4)
        elif r < 0.85:
            value = self.rng.choice((*I32, 0, -1, 1))
        else:
            value = self.rng.randrange(I32[1], I32[0] + 1)
        return min(max(value, I32[1]), I32[0])

    def next(self, last_cmd_seq: int) -> State:
        seq, tick = self._seq(), self._tick()
        counts = tuple(self._count(axis) for axis in range(3))
        r = self.rng.random()
        cmd_seq = (
            last_cmd_seq
            if r < 0.7
            else self.rng.choice((0, 1, U32, self.rng.randrange(0, U32 + 1)))
        )
        status = self.rng.choice((0, 1, 1, 1, self.rng.randrange(0, 1 << 16), 0xFFFF))
        buttons = self.rng.randrange(0, 256)
        rx_errors = self.rng.choice((0, 0, 0, 1, 255, self.rng.randrange(0, 256)))
        if seq != 0:
            self.seq = seq
        self.tick, self.counts = tick, list(counts)
        return State(seq, tick, counts, cmd_seq, status, buttons, rx_errors)


def check_sample(
    sample: dict, previous: dict | None, lost_before: int, lost_after: int
) -> str | None:
    """The reason the measurement breaks a rule, or None."""
    for field in ("position", "velocity", "effort", "command_effort", "requested_effort"):
        if field in sample and not all(math.isfinite(v) for v in sample[field]):
            return f"non-finite {field}: {sample[field]}"
    if not isinstance(sample["stamp_ns"], int):
        return f"stamp_ns {sample['stamp_ns']!r}"
    if lost_after - lost_before > SEQ_WINDOW - 1:
        return f"lost grew by {lost_after - lost_before} for one STATE (seq {sample['seq']})"
    if previous is not None and sample["tick_time_ns"] < previous["tick_time_ns"]:
        return f"tick_time_ns went back: {previous['tick_time_ns']} -> {sample['tick_time_ns']}"
    return None


def settings_for(port: int = 7701) -> DriverSettings:
    return DriverSettings.from_parameters(
        {"board_port": port, "link_timeout": 5.0, "core_priority": 0, "lock_memory": False}
    )


def fail(reason: str, index: int, state: State | None) -> None:
    print(json.dumps({"failed": reason, "index": index, "state": repr(state)}), flush=True)
    sys.exit(1)


def run_logic(seed: int, count: int) -> dict:
    rng = random.Random(seed)
    logic = _native.DriverLogic(core_config(settings_for()).driver)
    stream = Stream(rng)
    mono, wall = 10**12, 1_700_000_000 * 10**9
    logic.set_active(True, mono)
    last_cmd_seq, previous, samples, answers = 0, None, 0, 0
    for index in range(count):
        mono += 1_000_000
        r = rng.random()
        wall += 1_000_000 if r < 0.95 else rng.choice((-(10**12), 10**12, 0, 10**15))
        state = stream.next(last_cmd_seq)
        lost_before = logic.stats()["lost"]
        sample = logic.on_datagram(encode_state(state), True, wall, mono, "")
        if sample is not None:
            samples += 1
            reason = check_sample(sample, previous, lost_before, logic.stats()["lost"])
            if reason:
                fail(reason, index, state)
            previous = sample
            external = None
            if rng.random() < 0.3:
                effort = tuple(
                    rng.choice((0.0, 0.1, -1e308, 1e308, float("nan"))) for _ in range(3)
                )
                logic.offer_effort(sample["stamp_ns"], effort, "", mono)
            out = logic.answer(sample["seq"], external, rng.random() < 0.05, mono)
            if out is not None:
                answers += 1
                last_cmd_seq = out["seq"]
        r = rng.random()
        if r < 0.01:
            logic.request_enable(mono)
        elif r < 0.015:
            logic.request_disable(mono)
        elif r < 0.02:
            logic.request_reset_fault(mono)
        elif r < 0.03:
            logic.housekeeping(mono)
        logic.drain_logs()
        if (index + 1) % PROGRESS == 0:
            print(json.dumps({"done": index + 1}), flush=True)
    stats = logic.stats()
    return {
        "samples": samples,
        "answers": answers,
        "states": stats["states"],
        "lost": stats["lost"],
    }


def in_core_controller(mode: str) -> tuple:
    """The native controller's construction values (the combined arrangement's), ``mode``."""
    from arash_control.native_controller import InCoreController
    from arash_dynamics.model import ConsoleModel

    controller = InCoreController(
        send=lambda request, check: (False, "not running"),
        follow=lambda q, qd: False,
        model=ConsoleModel.load("cad"),
        mode=mode,
    )
    return controller.core_arguments()


def run_core(seed: int, count: int, controller_mode: str | None = None) -> dict:
    rng = random.Random(seed)
    board = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    board.bind(("127.0.0.1", 0))
    board.settimeout(30.0)
    config = core_config(settings_for(board.getsockname()[1]))
    core = (
        _native.Core(config)
        if controller_mode is None
        else _native.Core(config, *in_core_controller(controller_mode))
    )
    ring = core.add_sample_consumer(1 << 16)
    core.start()
    previous, samples, checked = None, 0, 0
    try:
        ok, message = core.call(_native.RequestKind.ACTIVATE, b"", 10.0)
        if not ok:
            fail(f"activate: {message}", -1, None)
        _hello, host = board.recvfrom(64)
        stream = Stream(rng)
        last_cmd_seq = 0
        for index in range(count):
            state = stream.next(last_cmd_seq)
            datagrams = core.stats()["datagrams"]
            board.sendto(encode_state(state), host)
            # lock-step: the next datagram once the core has counted this one (a hung core
            # never does: the parent sees the progress stop)
            while core.stats()["datagrams"] == datagrams:
                time.sleep(0.0002)
            if rng.random() < 0.01:
                core.call(
                    rng.choice(
                        (
                            _native.RequestKind.ENABLE,
                            _native.RequestKind.DISABLE,
                            _native.RequestKind.RESET_FAULT,
                        )
                    ),
                    b"",
                    10.0,
                )
            board.setblocking(False)
            try:
                while True:
                    data = board.recv(64)
                    last_cmd_seq = int.from_bytes(data[4:8], "little")
            except BlockingIOError:
                pass
            board.settimeout(30.0)
            batch = core.take_samples(ring, 1024, 0.0)
            for i in range(len(batch)):
                sample = {
                    "seq": int(batch.seq[i]),
                    "stamp_ns": int(batch.stamp_ns[i]),
                    "tick_time_ns": int(batch.tick_time_ns[i]),
                    "position": [float(v) for v in batch.position[i]],
                    "velocity": [float(v) for v in batch.velocity[i]],
                    "effort": [float(v) for v in batch.effort[i]],
                    # what the core sent and what its controller asked for: finite too
                    "command_effort": [float(v) for v in batch.command_effort[i]],
                    "requested_effort": [float(v) for v in batch.requested_effort[i]],
                }
                reason = check_sample(sample, previous, 0, 0)
                if reason:
                    fail(reason, index, state)
                previous = sample
                checked += 1
            samples = core.stats()["states"]
            if (index + 1) % PROGRESS == 0:
                print(json.dumps({"done": index + 1}), flush=True)
        ok, message = core.call(_native.RequestKind.DISABLE, b"", 10.0)
        if not ok:
            fail(f"disable: {message}", count, None)
        stats = core.stats()
        if stats["lost"] > stats["states"] * (SEQ_WINDOW - 1):
            fail(f"lost {stats['lost']} for {stats['states']} STATEs", count, None)
    finally:
        core.stop()
        board.close()
    return {
        "samples": samples,
        "checked": checked,
        "datagrams": stats["datagrams"],
        "lost": stats["lost"],
    }


def main() -> None:
    """``MODE SEED COUNT``: MODE ``logic``, ``core``, or ``core:<controller mode>`` (the core
    with its in-core controller in that mode, e.g. ``core:gravity``, ``core:track``)."""
    mode, seed, count = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    if mode == "logic":
        result = run_logic(seed, count)
    else:
        result = run_core(seed, count, mode.split(":", 1)[1] if ":" in mode else None)
    print(json.dumps({"finished": count, **result}), flush=True)


if __name__ == "__main__":
    main()
