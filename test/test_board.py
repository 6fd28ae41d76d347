"""The board's rules (shared/spec/protocol.md, "Board behaviour" 1-6) on arash_driver.board.Board.

No network here: datagrams are bytes built with the project's codec (and the invalid vectors of
test/data/protocol_vectors.json), sources are (host, port) tuples.
"""

from __future__ import annotations

import json

import pytest
from support import DATA

from arash_driver import protocol as P
from arash_driver.board import Board, BoardError

HOST_A = ("127.0.0.1", 40001)
HOST_B = ("127.0.0.1", 40002)   # same machine, another port: a restarted host
COUNTS = (10, -20, 30)
ENABLE = P.FLAG_ENABLE
RESET = P.FLAG_RESET_FAULT


def command(seq: int, dac=(0, 0, 0), flags: int = 0, state_seq: int = 0) -> bytes:
    return P.encode_command(P.Command(seq, state_seq, tuple(dac), flags))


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


def enabled_board(dac=(1000, -2000, 3000)) -> Board:
    board = Board()
    board.receive(command(1, dac, ENABLE), HOST_A)
    state = tick(board)
    assert state.enabled and board.applied_dac == tuple(max(code, -32767) for code in dac)
    return board


# ---------------------------------------------------------------------- transport
def test_nothing_is_sent_before_the_first_command():
    board = Board()
    for _ in range(5):
        assert board.tick(COUNTS, 0, 0) == (None, None)
    assert board.seq == 0 and board.counters.states_sent == 0
    board.receive(command(7), HOST_A)
    data, destination = board.tick(COUNTS, 0, 6000)
    state = P.decode_state(data)
    assert destination == HOST_A
    assert (state.seq, state.tick_us, state.counts, state.cmd_seq) == (1, 6000, COUNTS, 7)
    assert names(board)[0] == "first_command"


def test_states_go_to_the_source_of_the_latest_valid_non_stale_command():
    board = Board()
    board.receive(command(5), HOST_A)
    assert tick(board).cmd_seq == 5 and board.destination == HOST_A
    board.receive(command(1), HOST_B)      # a new source: its seq 1 is accepted (rule 2)
    assert board.destination == HOST_B
    assert tick(board).cmd_seq == 1
    board.receive(command(1), HOST_B)      # stale (same seq, same source): changes nothing
    board.receive(command(2), HOST_A)      # back to A: accepted, A gets the STATEs
    assert board.destination == HOST_A


# ---------------------------------------------------------------------- rule 1
def test_rule1_newest_command_applied_at_the_tick_and_kept_in_force():
    board = Board()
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


def test_rule1_counts_buttons_and_clock_are_latched_as_given():
    board = Board()
    board.receive(command(1), HOST_A)
    data, _ = board.tick((-5, 0, 2**31 - 1), P.BUTTON_HANDLE | P.BUTTON_PEDAL, 123456789)
    state = P.decode_state(data)
    assert state.counts == (-5, 0, 2**31 - 1) and state.buttons == 3 and state.tick_us == 123456789


# ---------------------------------------------------------------------- rule 2
def test_rule2_invalid_datagrams_are_counted_in_rx_errors_by_reason():
    vectors = json.loads((DATA / "protocol_vectors.json").read_text())
    board = Board()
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
    assert state.cmd_seq == 1          # invalid datagrams change nothing else


def test_rule2_rx_errors_saturate_at_255():
    board = Board()
    board.receive(command(1), HOST_A)
    for _ in range(300):
        board.receive(b"\x00" * 3, HOST_A)
    assert tick(board).rx_errors == 255
    assert board.counters.rx_errors == 300


def test_rule2_stale_commands_are_dropped_not_counted():
    board = Board()
    board.receive(command(10, (1, 1, 1), ENABLE), HOST_A)
    tick(board)
    for stale in (10, 9, 1, 10 + 2**31):   # equal, older, much older, exactly half a turn ahead
        board.receive(command(stale, (9, 9, 9), ENABLE), HOST_A)
    state = tick(board)
    assert state.rx_errors == 0 and state.cmd_seq == 10 and board.applied_dac == (1, 1, 1)
    assert board.counters.stale_dropped == 4
    assert names(board).count("stale_command") == 4
    board.receive(command(11, (2, 2, 2), ENABLE), HOST_A)
    assert tick(board).cmd_seq == 11


def test_rule2_seq_wraps_from_2_32_minus_1_to_1():
    board = Board()
    board.receive(command(2**32 - 2, (1, 0, 0), ENABLE), HOST_A)
    tick(board)
    board.receive(command(2**32 - 1, (2, 0, 0), ENABLE), HOST_A)
    assert tick(board).cmd_seq == 2**32 - 1
    board.receive(command(1, (3, 0, 0), ENABLE), HOST_A)   # the wrap skips 0
    assert tick(board).cmd_seq == 1 and board.applied_dac == (3, 0, 0)
    board.receive(command(2**32 - 1, (4, 0, 0), ENABLE), HOST_A)  # now stale
    assert tick(board).cmd_seq == 1 and board.counters.stale_dropped == 1


def test_board_state_seq_wraps_from_2_32_minus_1_to_1():
    board = Board()
    board.receive(command(1), HOST_A)
    board._seq = 2**32 - 2   # white-box: fast-forward the STATE counter
    assert [tick(board).seq for _ in range(3)] == [2**32 - 1, 1, 2]


def test_rule2_a_restarted_host_on_a_new_port_is_accepted():
    board = Board()
    board.receive(command(5000, (1, 1, 1), ENABLE), HOST_A)
    tick(board)
    board.receive(command(1, (2, 2, 2), ENABLE), HOST_B)   # fresh seq from a new port
    state = tick(board)
    assert state.cmd_seq == 1 and board.applied_dac == (2, 2, 2) and board.destination == HOST_B
    assert event(board, "new_source")["source"] == "127.0.0.1:40002"
    assert board.counters.stale_dropped == 0


def test_rule2_reset_fault_makes_the_board_forget_the_last_seq():
    board = Board()
    board.receive(command(5000, (1, 1, 1), ENABLE), HOST_A)
    tick(board)
    board.receive(command(3, (2, 2, 2), ENABLE), HOST_A)            # stale
    board.receive(command(4, (3, 3, 3), ENABLE | RESET), HOST_A)    # same source, RESET_FAULT
    assert tick(board).cmd_seq == 4 and board.applied_dac == (3, 3, 3)
    assert board.counters.stale_dropped == 1


# ---------------------------------------------------------------------- rule 3
def test_rule3_enable_clear_means_zero_current_whatever_dac_says():
    board = enabled_board()
    board.receive(command(2, (32767, -32768, 5), 0), HOST_A)
    state = tick(board)
    assert not state.enabled and board.applied_dac == (0, 0, 0) and state.cmd_seq == 2
    assert event(board, "disabled")["reason"] == "command"
    board.receive(command(3, (1, 2, 3), ENABLE), HOST_A)
    assert tick(board).enabled and board.applied_dac == (1, 2, 3)


def test_dac_minus_32768_is_applied_as_minus_32767():
    board = enabled_board(dac=(-32768, 32767, -32768))
    assert board.applied_dac == (-32767, 32767, -32767)


# ---------------------------------------------------------------------- rule 4
def test_rule4_watchdog_trips_on_the_20th_tick_without_a_command():
    board = enabled_board()     # the COMMAND was applied at tick 0 (STATE seq 1)
    for missed in range(1, 20):
        state = tick(board)
        assert state.enabled and not state.watchdog_tripped, missed
        assert board.applied_dac != (0, 0, 0)
    state = tick(board)          # the 20th consecutive tick without a new COMMAND
    assert state.seq == 21 and state.watchdog_tripped and not state.enabled
    assert board.applied_dac == (0, 0, 0) and state.cmd_seq == 0
    trip = event(board, "watchdog_trip")
    assert trip["ticks_since_command"] == 20 and trip["last_cmd_seq"] == 1 and trip["seq"] == 21


def test_rule4_one_command_per_19_ticks_keeps_it_alive():
    board = enabled_board()
    seq = 1
    for _ in range(10):
        for _ in range(18):
            assert tick(board).enabled
        seq += 1
        board.receive(command(seq, (5, 5, 5), ENABLE), HOST_A)
        assert tick(board).enabled
    assert board.counters.watchdog_trips == 0


def test_rule4_watchdog_does_not_trip_while_disabled():
    board = Board()
    board.receive(command(1), HOST_A)
    for _ in range(100):
        state = tick(board)
    assert not state.watchdog_tripped and board.counters.watchdog_trips == 0


def test_rule4_tripped_board_ignores_commands_until_reset_and_enable():
    board = enabled_board()
    for _ in range(20):
        tick(board)
    assert board.watchdog_tripped
    board.receive(command(2, (7, 7, 7), ENABLE), HOST_A)
    state = tick(board)
    assert state.watchdog_tripped and not state.enabled and state.cmd_seq == 0
    board.receive(command(3, (7, 7, 7), RESET), HOST_A)            # RESET_FAULT alone: not enough
    assert tick(board).watchdog_tripped
    board.receive(command(1, (7, 7, 7), ENABLE), HOST_B)           # a new host, ENABLE alone
    state = tick(board)
    assert state.watchdog_tripped and board.destination == HOST_B  # it still gets the STATEs
    assert board.counters.ignored_while_tripped == 3
    board.receive(command(2, (8, 8, 8), ENABLE | RESET), HOST_B)
    state = tick(board)
    assert not state.watchdog_tripped and state.enabled and board.applied_dac == (8, 8, 8)
    assert event(board, "reset_fault")["cleared"] == ["watchdog"]


def test_rule4_stale_commands_do_not_feed_the_watchdog():
    board = enabled_board()
    for _ in range(19):
        board.receive(command(1, (1, 1, 1), ENABLE), HOST_A)       # repeats of seq 1: stale
        tick(board)
    board.receive(command(1, (1, 1, 1), ENABLE), HOST_A)
    assert tick(board).watchdog_tripped


# ---------------------------------------------------------------------- rule 5
def test_rule5_estop_latches_until_reset_and_enable_after_release():
    board = enabled_board()
    board.press_estop()
    board.receive(command(2, (1, 1, 1), ENABLE), HOST_A)
    state = tick(board)
    assert state.estop and not state.enabled and board.applied_dac == (0, 0, 0)
    assert state.cmd_seq == 2   # commands are applied; only the amplifiers stay off
    board.receive(command(3, (1, 1, 1), ENABLE | RESET), HOST_A)   # reset while pressed: no
    assert not tick(board).enabled
    board.release_estop()
    state = tick(board)
    assert not state.estop and not state.enabled                     # bit 2 clears, still off
    board.receive(command(4, (1, 1, 1), ENABLE), HOST_A)
    assert not tick(board).enabled                                   # ENABLE alone: still off
    for _ in range(40):   # disabled: no watchdog trip while the host only keeps alive
        tick(board)
    assert not board.watchdog_tripped
    board.receive(command(5, (2, 2, 2), ENABLE | RESET), HOST_A)
    state = tick(board)
    assert state.enabled and board.applied_dac == (2, 2, 2)
    assert event(board, "reset_fault")["cleared"] == ["estop"]
    assert names(board).count("estop_pressed") == 1 and names(board).count("estop_released") == 1


def test_rule5_one_reset_clears_watchdog_and_released_estop_together():
    board = enabled_board()
    for _ in range(20):
        tick(board)
    board.press_estop()
    board.release_estop()
    board.receive(command(2, (3, 3, 3), ENABLE | RESET), HOST_A)
    state = tick(board)
    assert state.enabled and not state.watchdog_tripped and not state.estop
    assert sorted(event(board, "reset_fault")["cleared"]) == ["estop", "watchdog"]


# ---------------------------------------------------------------------- rule 6 and faults
def test_rule6_counts_are_kept_across_host_reconnects():
    board = Board()
    board.receive(command(100), HOST_A)
    assert tick(board, counts=(1, 2, 3)).counts == (1, 2, 3)
    board.receive(command(1), HOST_B)
    assert tick(board, counts=(1, 2, 3)).counts == (1, 2, 3)   # nothing re-zeroed on reconnect


def test_encoder_fault_freezes_the_channel_and_sets_bit_3():
    board = Board()
    board.receive(command(1), HOST_A)
    assert not tick(board).encoder_fault
    board.set_encoder_fault("psi")
    state = tick(board, counts=(1, 50, 3))
    assert state.encoder_fault and state.counts == (1, 50, 3)
    state = tick(board, counts=(2, 60, 4))
    assert state.encoder_fault and state.counts == (2, 50, 4)    # psi stuck, the others live
    board.set_encoder_fault(None)
    state = tick(board, counts=(2, 61, 4))
    assert not state.encoder_fault and state.counts == (2, 61, 4)
    assert names(board).count("encoder_fault_start") == 1 and names(board).count("encoder_fault_end") == 1
    with pytest.raises(BoardError, match="axis"):
        board.set_encoder_fault("theta")


def test_events_carry_seq_and_tick_us_and_go_to_a_callback():
    seen: list[tuple[str, dict]] = []
    board = Board(on_event=lambda name, fields: seen.append((name, fields)))
    board.receive(command(1, (1, 1, 1), ENABLE), HOST_A)
    board.tick(COUNTS, 0, 5000)
    assert [name for name, _ in seen] == ["first_command", "enabled"]
    assert seen[1][1]["seq"] == 1 and seen[1][1]["tick_us"] == 5000
    assert board.events == []
    with pytest.raises(BoardError, match="watchdog_ticks"):
        Board(watchdog_ticks=0)
