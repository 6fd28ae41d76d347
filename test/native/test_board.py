"""The board's rules (docs/spec/protocol.md, "Board behaviour" 1-7), each run against both
boards: arash_driver.reference.board.Board (Python, the oracle) and the native board of the emulator
(native/emulator/board.cpp, through test/fixtures/board_adapter.py), plus a randomized differential test that
compares the two STATE byte for STATE byte and event for event.

No network here: datagrams are bytes built with the project's codec (and the invalid vectors of
docs/spec/protocol_vectors.json), sources are (host, port) tuples.
"""

from __future__ import annotations

import dataclasses
import json
import random

import pytest
from fixtures.board_adapter import NativeBoard
from support import SPEC

from arash_driver import protocol as P
from arash_driver.reference.board import Board, BoardCounters, BoardError

HOST_A = ("127.0.0.1", 40001)
HOST_B = ("127.0.0.1", 40002)  # same machine, another port: a restarted host
HOST_C = ("10.1.2.3", 40001)  # another machine, same port
COUNTS = (10, -20, 30)
ENABLE = P.FLAG_ENABLE
RESET = P.FLAG_RESET_FAULT


def command(seq: int, dac=(0, 0, 0), flags: int = 0, state_seq: int = 0) -> bytes:
    return P.encode_command(P.Command(seq, state_seq, tuple(dac), flags))


BOARDS = {"python": Board, "native": NativeBoard}


@pytest.fixture(params=sorted(BOARDS))
def make_board(request):
    """Builds the board under test: ``make_board(watchdog_ticks=20, on_event=None)``."""
    return BOARDS[request.param]


def tick(board: Board, counts=COUNTS, buttons: int = 0) -> P.State:
    data, destination = board.tick(counts, buttons, 1000 * (board.seq + 1))
    assert data is not None and destination is not None
    return P.decode_state(data)


def names(board: Board) -> list[str]:
    return [name for name, _ in board.events]


def event(board: Board, name: str) -> dict:
    found = [fields for event_name, fields in board.events if event_name == name]
    assert found, f"no {name} event in {names(board)}"
    return found[-1]


def enabled_board(make_board, dac=(1000, -2000, 3000)) -> Board:
    board = make_board()
    board.receive(command(1, dac, ENABLE), HOST_A)
    state = tick(board)
    assert state.enabled and board.applied_dac == tuple(max(code, -32767) for code in dac)
    return board


# ---------------------------------------------------------------------- transport
def test_nothing_is_sent_before_the_first_command(make_board):
    board = make_board()
    for _ in range(5):
        assert board.tick(COUNTS, 0, 0) == (None, None)
    assert board.seq == 0 and board.counters.states_sent == 0
    board.receive(command(7), HOST_A)
    data, destination = board.tick(COUNTS, 0, 6000)
    state = P.decode_state(data)
    assert destination == HOST_A
    assert (state.seq, state.tick_us, state.counts, state.cmd_seq) == (1, 6000, COUNTS, 7)
    assert names(board)[0] == "first_command"


def test_states_go_to_the_source_of_the_latest_valid_non_stale_command(make_board):
    board = make_board()
    board.receive(command(5), HOST_A)
    assert tick(board).cmd_seq == 5 and board.destination == HOST_A
    board.receive(command(1), HOST_B)  # a new source: its seq 1 is accepted (rule 2)
    assert board.destination == HOST_B
    assert tick(board).cmd_seq == 1
    board.receive(command(1), HOST_B)  # stale (same seq, same source): changes nothing
    board.receive(command(2), HOST_A)  # back to A: accepted, A gets the STATEs
    assert board.destination == HOST_A


# ---------------------------------------------------------------------- rule 1
def test_rule1_newest_command_applied_at_the_tick_and_kept_in_force(make_board):
    board = make_board()
    board.receive(command(1, (1, 2, 3), ENABLE), HOST_A)
    board.receive(command(2, (4, 5, 6), ENABLE), HOST_A)
    board.receive(command(3, (7, 8, 9), ENABLE), HOST_A)
    state = tick(board)
    assert state.cmd_seq == 3 and board.applied_dac == (7, 8, 9)
    assert board.counters.commands_applied == 1  # 1 and 2 were never in force
    for _ in range(5):  # no new COMMAND: the set-points in force stay, cmd_seq keeps naming them
        state = tick(board)
        assert state.cmd_seq == 3 and board.applied_dac == (7, 8, 9) and state.enabled
    # A COMMAND that arrives after this tick's latch is applied from the next tick on.
    board.receive(command(4, (10, 11, 12), ENABLE), HOST_A)
    assert board.applied_dac == (7, 8, 9)
    assert tick(board).cmd_seq == 4 and board.applied_dac == (10, 11, 12)


def test_rule1_counts_buttons_and_clock_are_latched_as_given(make_board):
    board = make_board()
    board.receive(command(1), HOST_A)
    data, _ = board.tick((-5, 0, 2**31 - 1), P.BUTTON_HANDLE | P.BUTTON_PEDAL, 123456789)
    state = P.decode_state(data)
    assert state.counts == (-5, 0, 2**31 - 1) and state.buttons == 3 and state.tick_us == 123456789


# ---------------------------------------------------------------------- rule 2
def test_rule2_invalid_datagrams_are_counted_in_rx_errors_by_reason(make_board):
    vectors = json.loads((SPEC / "protocol_vectors.json").read_text())
    board = make_board()
    board.receive(command(1), HOST_A)
    tick(board)
    expected: dict[str, int] = {}
    for vector in vectors["invalid"]:
        data = bytes.fromhex(vector["hex"])
        board.receive(data, HOST_A)
        # The vectors' reasons are those of a receiver of both types; the board knows only
        # COMMAND, so a STATE-typed packet that gets past the version check fails at `type`.
        why = vector["why"]
        if why not in ("short", "magic", "version") and data[3] == P.TYPE_STATE:
            why = "type"
        expected[why] = expected.get(why, 0) + 1
    # A valid STATE is a type error for the board (it accepts only COMMANDs).
    state_bytes = next(bytes.fromhex(v["hex"]) for v in vectors["valid"] if v["kind"] == "state")
    board.receive(state_bytes, HOST_A)
    expected["type"] = expected.get("type", 0) + 1
    state = tick(board)
    assert state.rx_errors == sum(expected.values())
    assert board.counters.rx_error_reasons == expected
    assert tick(board).rx_errors == 0  # counted since the previous STATE only
    assert state.cmd_seq == 1  # invalid datagrams change nothing else


def test_rule2_rx_errors_saturate_at_255(make_board):
    board = make_board()
    board.receive(command(1), HOST_A)
    for _ in range(300):
        board.receive(b"\x00" * 3, HOST_A)
    assert tick(board).rx_errors == 255
    assert board.counters.rx_errors == 300


def test_rule2_stale_commands_are_dropped_not_counted(make_board):
    board = make_board()
    board.receive(command(10, (1, 1, 1), ENABLE), HOST_A)
    tick(board)
    for stale in (10, 9, 1, 10 + 2**31):  # equal, older, much older, exactly half a turn ahead
        board.receive(command(stale, (9, 9, 9), ENABLE), HOST_A)
    state = tick(board)
    assert state.rx_errors == 0 and state.cmd_seq == 10 and board.applied_dac == (1, 1, 1)
    assert board.counters.stale_dropped == 4
    assert names(board).count("stale_command") == 4
    board.receive(command(11, (2, 2, 2), ENABLE), HOST_A)
    assert tick(board).cmd_seq == 11


def test_rule2_seq_wraps_from_2_32_minus_1_to_1(make_board):
    board = make_board()
    board.receive(command(2**32 - 2, (1, 0, 0), ENABLE), HOST_A)
    tick(board)
    board.receive(command(2**32 - 1, (2, 0, 0), ENABLE), HOST_A)
    assert tick(board).cmd_seq == 2**32 - 1
    board.receive(command(1, (3, 0, 0), ENABLE), HOST_A)  # the wrap skips 0
    assert tick(board).cmd_seq == 1 and board.applied_dac == (3, 0, 0)
    board.receive(command(2**32 - 1, (4, 0, 0), ENABLE), HOST_A)  # now stale
    assert tick(board).cmd_seq == 1 and board.counters.stale_dropped == 1


def test_board_state_seq_wraps_from_2_32_minus_1_to_1(make_board):
    board = make_board()
    board.receive(command(1), HOST_A)
    board._seq = 2**32 - 2  # white-box: fast-forward the STATE counter
    assert [tick(board).seq for _ in range(3)] == [2**32 - 1, 1, 2]


def test_rule2_a_restarted_host_on_a_new_port_is_accepted(make_board):
    """A host that restarts (new port, seq from 1) while the board is free is accepted at once."""
    board = make_board()
    board.receive(command(5000, (1, 1, 1)), HOST_A)  # keepalive: nobody holds the board
    tick(board)
    board.receive(command(1, (2, 2, 2), ENABLE), HOST_B)  # fresh seq from a new port
    state = tick(board)
    assert state.cmd_seq == 1 and board.applied_dac == (2, 2, 2) and board.destination == HOST_B
    assert event(board, "new_source")["source"] == "127.0.0.1:40002"
    assert board.counters.stale_dropped == 0


def test_rule2_a_host_restarted_while_holding_gets_the_board_after_the_watchdog(make_board):
    """The holder died with the amplifiers on (rule 7): its successor on a new port is locked out
    until the watchdog releases the board (20 ticks), then needs RESET_FAULT + ENABLE."""
    board = make_board()
    board.receive(command(5000, (1, 1, 1), ENABLE), HOST_A)
    tick(board)
    seq = 0
    for _ in range(19):
        seq += 1
        board.receive(command(seq, (2, 2, 2), ENABLE), HOST_B)
        state = tick(board)
        assert state.enabled and state.cmd_seq == 5000 and board.destination == HOST_A
    seq += 1
    board.receive(command(seq, (2, 2, 2), ENABLE), HOST_B)
    state = tick(board)  # the 20th tick without A: trip
    assert state.watchdog_tripped and not state.enabled and board.holder is None
    board.receive(command(seq + 1, (2, 2, 2), ENABLE | RESET), HOST_B)
    state = tick(board)
    assert (
        state.enabled
        and state.cmd_seq == seq + 1
        and board.holder == HOST_B
        and board.destination == HOST_B
    )
    assert board.counters.foreign_dropped == 20 and board.counters.stale_dropped == 0


def test_rule2_reset_fault_makes_the_board_forget_the_last_seq(make_board):
    board = make_board()
    board.receive(command(5000, (1, 1, 1)), HOST_A)
    tick(board)
    board.receive(command(3, (2, 2, 2), ENABLE), HOST_A)  # stale
    board.receive(command(4, (3, 3, 3), ENABLE | RESET), HOST_A)  # same source, RESET_FAULT
    assert tick(board).cmd_seq == 4 and board.applied_dac == (3, 3, 3)
    assert board.counters.stale_dropped == 1


def test_rule2_reset_fault_does_not_forget_the_seq_while_a_host_holds_the_board(make_board):
    board = make_board()
    board.receive(command(5000, (1, 1, 1), ENABLE), HOST_A)
    tick(board)
    board.receive(command(4, (3, 3, 3), ENABLE | RESET), HOST_A)  # held: still stale
    state = tick(board)
    assert (
        state.cmd_seq == 5000
        and board.applied_dac == (1, 1, 1)
        and board.counters.stale_dropped == 1
    )


# ---------------------------------------------------------------------- rule 3
def test_rule3_enable_clear_means_zero_current_whatever_dac_says(make_board):
    board = enabled_board(make_board)
    board.receive(command(2, (32767, -32768, 5), 0), HOST_A)
    state = tick(board)
    assert not state.enabled and board.applied_dac == (0, 0, 0) and state.cmd_seq == 2
    assert event(board, "disabled")["reason"] == "command"
    board.receive(command(3, (1, 2, 3), ENABLE), HOST_A)
    assert tick(board).enabled and board.applied_dac == (1, 2, 3)


def test_dac_minus_32768_is_applied_as_minus_32767(make_board):
    board = enabled_board(make_board, dac=(-32768, 32767, -32768))
    assert board.applied_dac == (-32767, 32767, -32767)


# ---------------------------------------------------------------------- rule 4
def test_rule4_watchdog_trips_on_the_20th_tick_without_a_command(make_board):
    board = enabled_board(make_board)  # the COMMAND was applied at tick 0 (STATE seq 1)
    for missed in range(1, 20):
        state = tick(board)
        assert state.enabled and not state.watchdog_tripped, missed
        assert board.applied_dac != (0, 0, 0)
    state = tick(board)  # the 20th consecutive tick without a new COMMAND
    assert state.seq == 21 and state.watchdog_tripped and not state.enabled
    assert board.applied_dac == (0, 0, 0) and state.cmd_seq == 0
    trip = event(board, "watchdog_trip")
    assert trip["ticks_since_command"] == 20 and trip["last_cmd_seq"] == 1 and trip["seq"] == 21


def test_rule4_one_command_per_19_ticks_keeps_it_alive(make_board):
    board = enabled_board(make_board)
    seq = 1
    for _ in range(10):
        for _ in range(18):
            assert tick(board).enabled
        seq += 1
        board.receive(command(seq, (5, 5, 5), ENABLE), HOST_A)
        assert tick(board).enabled
    assert board.counters.watchdog_trips == 0


def test_rule4_watchdog_does_not_trip_while_disabled(make_board):
    board = make_board()
    board.receive(command(1), HOST_A)
    for _ in range(100):
        state = tick(board)
    assert not state.watchdog_tripped and board.counters.watchdog_trips == 0


def test_rule4_tripped_board_ignores_commands_until_reset_and_enable(make_board):
    board = enabled_board(make_board)
    for _ in range(20):
        tick(board)
    assert board.watchdog_tripped
    board.receive(command(2, (7, 7, 7), ENABLE), HOST_A)
    state = tick(board)
    assert state.watchdog_tripped and not state.enabled and state.cmd_seq == 0
    board.receive(command(3, (7, 7, 7), RESET), HOST_A)  # RESET_FAULT alone: not enough
    assert tick(board).watchdog_tripped
    board.receive(command(1, (7, 7, 7), ENABLE), HOST_B)  # a new host, ENABLE alone
    state = tick(board)
    assert state.watchdog_tripped and board.destination == HOST_B  # it still gets the STATEs
    assert board.counters.ignored_while_tripped == 3
    board.receive(command(2, (8, 8, 8), ENABLE | RESET), HOST_B)
    state = tick(board)
    assert not state.watchdog_tripped and state.enabled and board.applied_dac == (8, 8, 8)
    assert event(board, "reset_fault")["cleared"] == ["watchdog"]


def test_rule4_stale_commands_do_not_feed_the_watchdog(make_board):
    board = enabled_board(make_board)
    for _ in range(19):
        board.receive(command(1, (1, 1, 1), ENABLE), HOST_A)  # repeats of seq 1: stale
        tick(board)
    board.receive(command(1, (1, 1, 1), ENABLE), HOST_A)
    assert tick(board).watchdog_tripped


# ---------------------------------------------------------------------- rule 5
def test_rule5_estop_latches_until_reset_and_enable_after_release(make_board):
    board = enabled_board(make_board)
    board.press_estop()
    board.receive(command(2, (1, 1, 1), ENABLE), HOST_A)
    state = tick(board)
    assert state.estop and not state.enabled and board.applied_dac == (0, 0, 0)
    assert state.cmd_seq == 2  # commands are applied; only the amplifiers stay off
    board.receive(command(3, (1, 1, 1), ENABLE | RESET), HOST_A)  # reset while pressed: no
    assert not tick(board).enabled
    board.release_estop()
    state = tick(board)
    assert not state.estop and not state.enabled  # bit 2 clears, still off
    board.receive(command(4, (1, 1, 1), ENABLE), HOST_A)
    assert not tick(board).enabled  # ENABLE alone: still off
    for _ in range(40):  # disabled: no watchdog trip while the host only keeps alive
        tick(board)
    assert not board.watchdog_tripped
    board.receive(command(5, (2, 2, 2), ENABLE | RESET), HOST_A)
    state = tick(board)
    assert state.enabled and board.applied_dac == (2, 2, 2)
    assert event(board, "reset_fault")["cleared"] == ["estop"]
    assert names(board).count("estop_pressed") == 1 and names(board).count("estop_released") == 1


def test_rule5_one_reset_clears_watchdog_and_released_estop_together(make_board):
    board = enabled_board(make_board)
    for _ in range(20):
        tick(board)
    board.press_estop()
    board.release_estop()
    board.receive(command(2, (3, 3, 3), ENABLE | RESET), HOST_A)
    state = tick(board)
    assert state.enabled and not state.watchdog_tripped and not state.estop
    assert sorted(event(board, "reset_fault")["cleared"]) == ["estop", "watchdog"]


# ---------------------------------------------------------------------- rule 6 and faults
def test_rule6_counts_are_kept_across_host_reconnects(make_board):
    board = make_board()
    board.receive(command(100), HOST_A)
    assert tick(board, counts=(1, 2, 3)).counts == (1, 2, 3)
    board.receive(command(1), HOST_B)
    assert tick(board, counts=(1, 2, 3)).counts == (1, 2, 3)  # nothing re-zeroed on reconnect


def test_encoder_fault_freezes_the_channel_and_sets_bit_3(make_board):
    board = make_board()
    board.receive(command(1), HOST_A)
    assert not tick(board).encoder_fault
    board.set_encoder_fault("psi")
    state = tick(board, counts=(1, 50, 3))
    assert state.encoder_fault and state.counts == (1, 50, 3)
    state = tick(board, counts=(2, 60, 4))
    assert state.encoder_fault and state.counts == (2, 50, 4)  # psi stuck, the others live
    board.set_encoder_fault(None)
    state = tick(board, counts=(2, 61, 4))
    assert not state.encoder_fault and state.counts == (2, 61, 4)
    assert (
        names(board).count("encoder_fault_start") == 1
        and names(board).count("encoder_fault_end") == 1
    )
    with pytest.raises(BoardError, match="axis"):
        board.set_encoder_fault("theta")


def test_events_carry_seq_and_tick_us_and_go_to_a_callback(make_board):
    seen: list[tuple[str, dict]] = []
    board = make_board(on_event=lambda name, fields: seen.append((name, fields)))
    board.receive(command(1, (1, 1, 1), ENABLE), HOST_A)
    board.tick(COUNTS, 0, 5000)
    assert [name for name, _ in seen] == ["first_command", "enabled", "holder_acquired"]
    assert seen[1][1]["seq"] == 1 and seen[1][1]["tick_us"] == 5000
    assert seen[2][1] == {"seq": 1, "tick_us": 5000, "source": "127.0.0.1:40001", "cmd_seq": 1}
    assert board.events == []
    with pytest.raises(BoardError, match="watchdog_ticks"):
        make_board(watchdog_ticks=0)


# ---------------------------------------------------------------------- rule 7
def test_rule7_the_enabling_host_holds_the_board_and_others_are_dropped_and_counted(make_board):
    board = enabled_board(make_board)  # A's COMMAND 1 enabled: A holds the board
    assert board.holder == HOST_A
    board.receive(command(1, (9, 9, 9), ENABLE), HOST_B)
    board.receive(command(77, (9, 9, 9), ENABLE | RESET), HOST_B)
    board.receive(command(2, (9, 9, 9), 0), HOST_C)  # a disable from another host: no
    board.receive(b"junk", HOST_B)  # invalid: counted by its reason
    state = tick(board)
    assert state.enabled and state.cmd_seq == 1 and board.applied_dac == (1000, -2000, 3000)
    assert state.rx_errors == 4 and board.destination == HOST_A
    counters = board.counters
    assert (
        counters.foreign_dropped == 3 and counters.rx_errors == 4 and counters.stale_dropped == 0
    )
    assert counters.rx_error_reasons == {"foreign": 3, "short": 1}
    foreign = [fields for name, fields in board.events if name == "foreign_command"]
    assert [(f["source"], f["holder"], f["cmd_seq"]) for f in foreign] == [
        ("127.0.0.1:40002", "127.0.0.1:40001", 1),
        ("127.0.0.1:40002", "127.0.0.1:40001", 77),
        ("10.1.2.3:40001", "127.0.0.1:40001", 2),
    ]
    assert "new_source" not in names(board)
    # The holder's last accepted seq did not move: its next COMMAND is taken, an old one is stale.
    board.receive(command(1, (5, 5, 5), ENABLE), HOST_A)
    board.receive(command(2, (6, 6, 6), ENABLE), HOST_A)
    state = tick(board)
    assert state.cmd_seq == 2 and state.rx_errors == 0 and board.counters.stale_dropped == 1


def test_rule7_foreign_commands_do_not_feed_the_watchdog(make_board):
    board = enabled_board(make_board)
    for k in range(19):
        board.receive(command(k + 1, (1, 1, 1), ENABLE), HOST_B)
        assert tick(board).enabled
    board.receive(command(20, (1, 1, 1), ENABLE), HOST_B)
    state = tick(board)
    assert state.watchdog_tripped and state.seq == 21 and board.holder is None
    assert names(board)[-2:] == ["disabled", "holder_released"]
    assert event(board, "holder_released") == {
        "seq": 21,
        "tick_us": 21000,
        "source": "127.0.0.1:40001",
        "reason": "watchdog",
    }


def test_rule7_the_holder_disabling_releases_the_board_for_another_host(make_board):
    board = enabled_board(make_board)
    board.receive(command(2, (0, 0, 0), 0), HOST_A)  # A: amplifiers off
    state = tick(board)
    assert not state.enabled and board.holder is None
    assert event(board, "holder_released")["reason"] == "command"
    board.receive(command(1, (4, 4, 4), ENABLE), HOST_B)  # B takes over
    state = tick(board)
    assert (
        state.enabled
        and state.cmd_seq == 1
        and board.holder == HOST_B
        and board.destination == HOST_B
    )
    assert event(board, "new_source")["previous"] == "127.0.0.1:40001"
    board.receive(command(3, (7, 7, 7), ENABLE), HOST_A)  # now A is the foreign one
    state = tick(board)
    assert state.rx_errors == 1 and state.cmd_seq == 1 and board.applied_dac == (4, 4, 4)
    assert board.counters.holders == 2


def test_rule7_an_estop_press_releases_the_board(make_board):
    board = enabled_board(make_board)
    board.press_estop()
    assert board.holder is None and event(board, "holder_released")["reason"] == "estop"
    board.receive(command(1, (2, 2, 2), ENABLE), HOST_B)  # accepted: nobody holds it
    state = tick(board)
    assert state.cmd_seq == 1 and board.destination == HOST_B and not state.enabled
    board.release_estop()
    board.receive(command(2, (2, 2, 2), ENABLE | RESET), HOST_B)
    state = tick(board)
    assert state.enabled and board.holder == HOST_B


def test_rule7_of_two_enables_in_one_tick_the_applied_one_holds(make_board):
    """No holder yet: B's COMMAND arriving after A's in the same tick replaces it (a new source
    makes the board forget A's seq), so B's is applied and B holds the board."""
    board = make_board()
    board.receive(command(10, (1, 1, 1), ENABLE), HOST_A)
    board.receive(command(1, (2, 2, 2), ENABLE), HOST_B)
    state = tick(board)
    assert state.enabled and state.cmd_seq == 1 and board.holder == HOST_B
    board.receive(command(11, (1, 1, 1), ENABLE), HOST_A)
    assert tick(board).rx_errors == 1 and board.counters.foreign_dropped == 1


# ---------------------------------------------------------------------- freshness at the board
def test_freshness_is_the_age_of_the_command_in_force_per_state(make_board):
    board = make_board()
    board.receive(command(1, (0, 0, 0), ENABLE), HOST_A)  # a hello: state_seq 0
    tick(board)  # STATE 1: none
    seq = 1
    for _ in range(5):  # answers to the previous STATE
        seq += 1
        board.receive(command(seq, (0, 0, 0), ENABLE, state_seq=board.seq), HOST_A)
        tick(board)  # age 1
    tick(board)  # nothing new: the same, age 2
    tick(board)  # age 3
    seq += 1
    board.receive(command(seq, (0, 0, 0), ENABLE, state_seq=board.seq - 1), HOST_A)
    tick(board)  # computed two STATEs back: 2
    seq += 1
    board.receive(command(seq, (0, 0, 0), ENABLE, state_seq=board.seq + 5), HOST_A)
    tick(board)  # names a future STATE
    counters = board.counters
    assert counters.state_age == {1: 5, 2: 2, 3: 1}
    assert (counters.state_age_none, counters.state_age_invalid, counters.states_sent) == (
        1,
        1,
        10,
    )
    assert counters.commands_applied == 8  # ticks with a new COMMAND


# ---------------------------------------------------------------------- differential
def _fold_ages(counters: BoardCounters) -> BoardCounters:
    """The native board's last age bin holds that age or older (63): fold the oracle's too."""
    folded: dict[int, int] = {}
    for age, count in counters.state_age.items():
        folded[min(age, 63)] = folded.get(min(age, 63), 0) + count
    return dataclasses.replace(counters, state_age=folded)


class _ScriptedHost:
    """A host of the random script: its own seq counter, restarts on a new port now and then."""

    def __init__(self, rng: random.Random, address: tuple[str, int]):
        self.rng, self.address, self.seq = rng, address, 0

    def datagram(self, board_seq: int) -> bytes:
        rng = self.rng
        roll = rng.random()
        if roll < 0.06:  # invalid: a random way to fail
            good = bytearray(command(self.seq + 1))
            kind = rng.randrange(5)
            if kind == 0:
                return bytes(good[: rng.randrange(8)])
            if kind == 1:
                good[rng.randrange(len(good))] ^= 1 << rng.randrange(8)
                return bytes(good)
            if kind == 2:
                return bytes(good) + b"\x00"
            if kind == 3:
                return P.encode_state(
                    P.State(
                        seq=7,
                        tick_us=1,
                        counts=(1, 2, 3),
                        cmd_seq=0,
                        status=0,
                        buttons=0,
                        rx_errors=0,
                    )
                )
            return bytes(rng.randrange(256) for _ in range(24))
        if roll < 0.10 and self.seq > 3:  # stale: an old or repeated seq
            seq = self.seq - rng.randrange(0, 3)
        elif roll < 0.12:  # a jump, up to half a turn (mod 2^32)
            seq = P.seq_next((self.seq + rng.choice((5, 1000, 2**31 - 1, 2**31))) % 2**32)
        else:
            self.seq = P.seq_next(self.seq)
            seq = self.seq
        flags = rng.choices(
            (0, P.FLAG_ENABLE, P.FLAG_ENABLE | P.FLAG_RESET_FAULT, P.FLAG_RESET_FAULT, 0xFFFC | 1),
            (3, 10, 2, 1, 1),
        )[0]
        dac = tuple(rng.choice((rng.randrange(-32768, 32768), -32768, 32767, 0)) for _ in range(3))
        state_seq = (
            max(0, board_seq - rng.choice((0, 0, 0, 1, 2, 40, 100)))
            if rng.random() < 0.95
            else board_seq + 3
        )
        return command(seq, dac, flags, state_seq % 2**32)

    def restart(self) -> None:
        self.address = (self.address[0], self.address[1] + 100)
        self.seq = 0


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
@pytest.mark.slow
def test_native_board_equals_the_python_board_on_random_scripts(seed):
    """Two (then restarted) hosts with valid, invalid, stale and foreign COMMANDs, silences that
    trip the watchdog, e-stops and encoder faults: the native board sends the same STATE bytes to
    the same destination and emits the same events with the same fields as board.py, tick by
    tick, and ends with the same counters."""
    rng = random.Random(seed)
    python_board, native_board = Board(watchdog_ticks=20), NativeBoard(watchdog_ticks=20)
    hosts = [
        _ScriptedHost(rng, ("127.0.0.1", 41000)),
        _ScriptedHost(rng, ("127.0.0.1", 42000)),
        _ScriptedHost(rng, ("10.0.0.9", 41000)),
    ]
    seen: set[str] = set()
    mode, mode_left = "busy", 0
    counts = [0, 0, 0]
    for tick_index in range(4000):
        if mode_left == 0:
            mode = rng.choices(("busy", "silent", "one", "contention"), (4, 1, 3, 2))[0]
            mode_left = rng.randrange(10, 80)
        mode_left -= 1
        if rng.random() < 0.004:
            rng.choice(hosts).restart()
        talkers = {"busy": hosts[:2], "silent": [], "one": hosts[:1], "contention": hosts}[mode]
        for host in talkers:
            for _ in range(rng.choices((0, 1, 2, 3), (2, 6, 2, 1))[0]):
                data = host.datagram(python_board.seq)
                python_board.receive(data, host.address)
                native_board.receive(data, host.address)
        if rng.random() < 0.003:
            python_board.release_estop() if python_board.estop_pressed else python_board.press_estop()
            native_board.release_estop() if native_board.estop_pressed else native_board.press_estop()
        if rng.random() < 0.004:
            axis = rng.choice((None, None, "phi", "psi", "d", 2))
            python_board.set_encoder_fault(axis)
            native_board.set_encoder_fault(axis)
        counts = [c + rng.randrange(-40, 41) for c in counts]
        buttons = rng.randrange(4)
        expected = python_board.tick(counts, buttons, 1000 * tick_index)
        got = native_board.tick(counts, buttons, 1000 * tick_index)
        assert got == expected, (seed, tick_index)
        assert native_board.events == python_board.events, (seed, tick_index)
        assert native_board.applied_dac == python_board.applied_dac, (seed, tick_index)
        assert native_board.holder == python_board.holder, (seed, tick_index)
        seen.update(name for name, _ in python_board.events)
        python_board.events.clear()
        native_board.events.clear()
    assert native_board.counters == _fold_ages(python_board.counters)
    # The script reached every rule: every kind of event happened.
    assert seen >= {
        "first_command",
        "new_source",
        "stale_command",
        "rx_error",
        "enabled",
        "disabled",
        "watchdog_trip",
        "reset_fault",
        "estop_pressed",
        "estop_released",
        "encoder_fault_start",
        "encoder_fault_end",
        "foreign_command",
        "holder_acquired",
        "holder_released",
    }, seen
    assert python_board.counters.watchdog_trips > 0 and python_board.counters.foreign_dropped > 0
