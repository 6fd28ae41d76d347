"""The native driver logic's link and operating states (``_native.DriverLogic``): two hosts on
one board (rule 7: reclaim, contention back-off), the state machine (enable, disable,
watchdog, reset), e-stop, encoder fault, amplifiers off, the stop command, throttled logs.
"""

from __future__ import annotations


from arash_driver.protocol import (
    FLAG_ENABLE,
    FLAG_RESET_FAULT,
    STATUS_ENABLED,
    STATUS_ENCODER_FAULT,
    STATUS_ESTOP,
    STATUS_WATCHDOG,
)

from fixtures.driver_logic import MS, ZERO, FOREIGN_SOURCE, Feed


# ------------------------------------------------------------------ two hosts on one board (rule 7)
def _pause(feed: Feed, ms: int, step_ms: int = 20) -> list[dict]:
    """No STATE for ``ms`` ms; the loop's housekeeping every ``step_ms`` (core.cpp: 20 ms)."""
    sent = []
    for _ in range(ms // step_ms):
        feed.mono += step_ms * MS
        feed.wall += step_ms * MS
        out = feed.logic.housekeeping(feed.mono)
        if out is not None:
            sent.append(out)
            feed.last_cmd_seq = out["seq"]
    return sent


def test_an_established_stream_that_pauses_while_disabled_is_reclaimed():
    """Issue 26 item 8, the first driver's side: while no host holds the board (rule 7), another
    host's hello takes the STATE destination (protocol.md, transport). A stream of this
    driver's that has flowed for contention_window and pauses for reclaim_after while it is
    not enabled is taken back with a keepalive (ENABLE clear), one per reclaim_after, before
    link_timeout: no FAULT, the STATEs come back. While enabled (the holder) nothing is sent:
    no other host's COMMAND is taken then."""
    feed = Feed()
    for _ in range(1100):  # > contention_window of STATEs
        feed.step()
    sent = _pause(feed, 80)
    assert [out["kind"] for out in sent] == ["keepalive"] * 4  # at 20, 40, 60, 80 ms
    assert all(out["flags"] == 0 and out["dac"] == ZERO for out in sent)
    # at most one COMMAND per STATE: the first names the newest STATE if it was unanswered
    assert [out["state_seq"] for out in sent[1:]] == [0, 0, 0]
    assert sent[0]["state_seq"] in (0, feed.latest["seq"])
    assert feed.stats()["reclaims"] == 4 and feed.logic.operating_state == "DISABLED"
    assert any("take it back" in text for text in feed.texts())
    feed.step(seq=feed.seq + 80)  # the STATEs are back (80 went to the other host)
    assert feed.logic.operating_state == "DISABLED" and feed.stats()["faults"] == {}
    # the holder reclaims nothing: while enabled no other host's COMMAND takes the board
    feed.enable()
    assert _pause(feed, 60) == []
    # a pause beyond link_timeout while disabled still FAULTs, naming the likely cause
    feed.logic.request_disable(feed.mono)
    feed.step()
    _pause(feed, 200)
    assert feed.logic.operating_state == "FAULT"
    assert "another host may have taken the board" in feed.logic.fault_reason


def test_a_young_stream_another_host_takes_back_backs_off_without_a_fault():
    """Issue 26 item 8, the second driver's side: its hello took the STATEs of a board another
    host was using (the stream does not begin at seq 1), and they stopped again within
    contention_window while it was not enabled: that host has the board. No FAULT (nothing was
    commanded), one log line, a hello every contention_backoff instead of every
    keepalive_period, and enable refused with the reason until a stream has flowed for
    contention_window."""
    feed = Feed()
    feed.seq = 54_321  # the board has been streaming to another host
    for _ in range(30):
        feed.step()
    hellos = _pause(feed, 140)
    assert feed.logic.operating_state == "DISABLED" and feed.stats()["faults"] == {}
    assert feed.logic.contended and feed.stats()["contention_backoffs"] == 1
    assert any("another host is using it" in text for text in feed.texts())
    hellos += _pause(feed, 5000)
    assert [h["kind"] for h in hellos] == ["hello"] * 2  # every 2 s, not 10 Hz (50)
    # the board counted on for the other host: 5000 ahead is outside the seq window, and the
    # stream restarts on the 8th such STATE (a resync)
    feed.seq += 5000
    assert [feed.state() is None for _ in range(8)] == [True] * 7 + [False]
    assert feed.stats()["resyncs"] == 1
    ok, message = feed.logic.request_enable(feed.mono)
    assert not ok and "another host is using the board" in message, message
    for _ in range(1000):  # a stream of contention_window: the board is this driver's again
        feed.step()
    assert not feed.logic.contended
    assert feed.logic.request_enable(feed.mono)[0]


def test_a_fresh_boards_first_stream_lost_is_a_link_fault():
    """The same loss on a board's very first STATEs (seq 1: no host before this one) is no
    contention: FAULT (link lost), hellos at keepalive_period, as ever."""
    feed = Feed()
    for _ in range(30):
        feed.step()
    hellos = _pause(feed, 400)
    assert feed.logic.operating_state == "FAULT" and "link lost" in feed.logic.fault_reason
    assert not feed.logic.contended and feed.stats()["contention_backoffs"] == 0
    assert len(hellos) == 3


def test_lockstep_knows_no_contention():
    """Lock-step is one host on a board that waits for it: no reclaim, no back-off."""
    feed = Feed(lockstep=True, lockstep_link_timeout=0.1)
    feed.seq = 1000
    for _ in range(1100):
        feed.step()
    assert all(out["kind"] == "hello" for out in _pause(feed, 300))
    assert feed.logic.operating_state == "FAULT" and feed.stats()["reclaims"] == 0


def test_lockstep_link_counts_from_the_last_answer():
    """Lock-step: the board waits for the answer, so the link's silence counts from the later of
    the last STATE and the last answer to one."""
    feed = Feed(lockstep=True, link_timeout=0.1)
    sample = feed.state()
    feed.mono += 90 * MS  # the host took 90 ms to answer
    feed.answer(sample)
    feed.mono += 90 * MS
    assert feed.logic.link_up(feed.mono)  # 180 ms after the STATE, 90 after the answer
    assert feed.logic.housekeeping(feed.mono) is None


def test_state_machine_enable_disable_watchdog_reset():
    feed = Feed(enable_timeout=0.005)
    assert feed.logic.take_state_change() == "DISABLED"
    assert feed.logic.take_state_change() is None
    ok, message = feed.logic.request_enable(feed.mono)
    assert not ok and "board" in message  # no STATE yet
    feed.state()
    sample = feed.enable()
    assert feed.logic.operating_state == "ENABLED" == sample["operating_state"]
    assert feed.logic.take_state_change() == "ENABLED"
    assert feed.step()[1]["flags"] == FLAG_ENABLE  # confirmed: no RESET_FAULT any more
    assert feed.logic.request_enable(feed.mono) == (True, "already enabled")
    # the board's watchdog trips
    feed.state(status=STATUS_WATCHDOG)
    assert feed.logic.operating_state == "FAULT" and "watchdog" in feed.logic.fault_reason
    assert feed.stats()["watchdog_trips"] == 1 and feed.logic.board_status == STATUS_WATCHDOG
    out = feed.step()[1]
    assert out["flags"] == 0 and out["dac"] == ZERO
    ok, message = feed.logic.request_enable(feed.mono)
    assert not ok and "reset_fault" in message
    ok, message = feed.logic.request_reset_fault(feed.mono)
    assert ok and feed.logic.operating_state == "DISABLED"
    out = feed.step()[1]  # RESET_FAULT goes out once, ENABLE clear
    assert out["flags"] == FLAG_RESET_FAULT
    for _ in range(5):
        feed.step()  # the latched bit stays: acknowledged, no new FAULT
    assert feed.logic.operating_state == "DISABLED"
    assert feed.logic.request_enable(feed.mono)[0]
    out = feed.step()[1]
    assert out["flags"] == FLAG_RESET_FAULT | FLAG_ENABLE  # clears the board's trip
    feed.state(status=STATUS_ENABLED)
    assert feed.logic.request_disable(feed.mono)[0] and feed.logic.operating_state == "DISABLED"
    assert feed.logic.request_reset_fault(feed.mono)[0] is False
    # a latch that cleared and trips again is a new FAULT
    feed.state(status=0)
    feed.state(status=STATUS_WATCHDOG)
    assert feed.logic.operating_state == "FAULT" and feed.stats()["watchdog_trips"] == 2
    assert feed.logic.request_reset_fault(feed.mono)[0]
    # enabling without the board confirming: FAULT on the STATE after enable_timeout (5) ticks
    feed.status = 0
    feed.logic.request_enable(feed.mono)
    states = []
    for _ in range(7):
        states.append(feed.step()[0]["operating_state"])
    assert states == ["ENABLED"] * 5 + ["FAULT"] * 2
    assert "did not enable the amplifiers within 5 ticks" in feed.logic.fault_reason
    assert feed.stats()["faults"] == {"watchdog": 2, "enable_timeout": 1}


def test_estop_and_encoder_fault_and_amplifiers_off():
    feed = Feed()
    feed.enable()
    feed.state(status=STATUS_ESTOP)
    assert feed.logic.operating_state == "FAULT" and "e-stop" in feed.logic.fault_reason
    ok, message = feed.logic.request_reset_fault(feed.mono)
    assert not ok and "still pressed" in message
    assert not feed.logic.request_enable(feed.mono)[0]
    feed.state(status=0)
    assert feed.logic.request_reset_fault(feed.mono)[0]
    feed.state(status=STATUS_ENCODER_FAULT)
    assert feed.logic.operating_state == "FAULT" and "encoder" in feed.logic.fault_reason
    assert not feed.logic.request_reset_fault(feed.mono)[0]
    feed.state(status=0)
    assert feed.logic.request_reset_fault(feed.mono)[0]
    feed.enable()
    feed.state(status=0)  # amplifiers off without a reason bit
    assert (
        feed.logic.operating_state == "FAULT"
        and "turned the amplifiers off" in feed.logic.fault_reason
    )
    stats = feed.stats()
    assert stats["faults"] == {"estop": 1, "encoder_fault": 1, "amplifiers_off": 1}
    assert (stats["estop_presses"], stats["encoder_faults"]) == (1, 1)
    # e-stop pressed while disabled: FAULT too (the amplifiers are off on the board), enable refused
    feed = Feed()
    feed.state(status=STATUS_ESTOP)
    assert feed.logic.operating_state == "FAULT"
    feed.state(status=0)
    assert feed.logic.request_enable(feed.mono) == (
        False,
        "in FAULT (e-stop pressed (board status bit 2)): call reset_fault first",
    )


def test_stop_command():
    feed = Feed()
    assert feed.logic.stop_command(feed.mono) is None  # nothing sent yet: nothing to stop
    feed.enable()
    feed.offer([0.2, 0, 0])
    sample = feed.state()  # not answered yet
    out = feed.logic.stop_command(feed.mono)
    assert out["kind"] == "stop" and out["flags"] == 0 and out["dac"] == ZERO
    assert out["state_seq"] == sample["seq"]  # the newest STATE, unanswered
    assert feed.logic.operating_state == "DISABLED"
    assert feed.logic.answer(sample["seq"], None, False, feed.mono) is None  # answered by the stop
    out = feed.logic.stop_command(feed.mono)
    assert out["state_seq"] == 0  # nothing left to answer
    # FAULT stays FAULT
    feed = Feed()
    feed.enable()
    feed.state(status=STATUS_ESTOP)
    assert (
        feed.logic.stop_command(feed.mono)["flags"] == 0 and feed.logic.operating_state == "FAULT"
    )
    # the counters the node's diagnostics read are all there
    for key in (
        "lost",
        "duplicated",
        "reordered",
        "invalid",
        "foreign",
        "board_rx_errors",
        "watchdog_trips",
        "estop_presses",
        "freshness",
        "commands_sent",
        "commands_dropped",
        "rated_cap",
        "silence_disables",
        "external_reused",
        "command_timeouts",
        "timeout_ticks",
    ):
        assert key in feed.stats()


def test_logs_are_throttled_per_key():
    """The native per-key log throttle (the old ThrottledLog): one line per key per
    log_throttle seconds, the next one says how many were left out. (The old RollingWindow,
    the node's latency percentiles, has no native counterpart here: the core keeps
    histograms.)"""
    feed = Feed(log_throttle=1.0)
    feed.state(seq=10)
    for k in range(5):
        feed.mono += 100 * MS
        feed.state(seq=10, advance=False)  # duplicates
    feed.state(seq=10, advance=False, from_board=False)  # another key
    feed.mono += 1200 * MS
    feed.state(seq=10, advance=False)
    logs = [
        (key, text)
        for _level, key, text in feed.logic.drain_logs()
        if key in ("duplicate", "foreign")
    ]
    assert logs == [
        ("duplicate", "dropped a duplicated STATE seq 10"),
        ("foreign", f"dropped a datagram from {FOREIGN_SOURCE}: the board is 127.0.0.1:7701"),
        ("duplicate", "dropped a duplicated STATE seq 10 (4 more since the last report)"),
    ]
    assert feed.logic.drain_logs() == []
    assert feed.stats()["duplicated"] == 6  # counting is never throttled
