"""The native driver logic from effort to COMMAND (``_native.DriverLogic``): the DAC against
console.md's formula, clamps and guards, stamp -> seq, freshness, keepalive, lock-step, and
issue 10's answering rule (every STATE answered when it arrives; the newest external effort
re-sent while at most max_command_age old; no lock-out of a late controller; the rated DAC cap;
silence_disable; lock-step waiting for the external controller).

Answering rule, old and new. The old Python driver sent a COMMAND for a servo_jf the moment it
arrived, for the STATE it named, and sent nothing on its own while a controller was active. The
native logic answers every STATE when it arrives (at most one COMMAND per STATE received): with
the in-core controller's effort, else the newest valid external effort kept (its state_seq names
the STATE it was computed from, so an effort may be sent again for later STATEs), else zero
current while enabled, else a keepalive. An external effort therefore goes out with the NEXT
STATE's answer. Where the old test asserted the old rule, the assertion is rewritten to the new
one and a comment says so.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from arash_driver.protocol import (
    FLAG_ENABLE,
    FLAG_RESET_FAULT,
    Command,
    decode_command,
)
from arash_driver.settings import (
    DriverCoreError,
    DriverSettings,
    core_config,
)

from fixtures.driver_logic import (
    MS,
    ZERO,
    CPR,
    JOINT_PER_REV,
    RATED_EFFORT,
    Feed,
    console_md_dac,
    console_md_effort_per_code,
    kinds_of,
)


# ------------------------------------------------------------------ effort -> COMMAND
def test_effort_to_dac_follows_console_md():
    feed = Feed()
    computed_from = feed.enable()
    effort = np.array([0.2, -0.35, 1.7])
    feed.offer(effort, computed_from)
    # New rule: the servo_jf sends nothing by itself; the next STATE's answer carries it, with
    # state_seq naming the STATE the effort was computed from.
    _sample, out = feed.step()
    assert out["kind"] == "control" and out["flags"] == FLAG_ENABLE
    assert out["state_seq"] == computed_from["seq"]
    expected = console_md_dac(effort)
    assert list(out["dac"]) == expected.tolist()
    assert decode_command(out["data"]) == Command(
        out["seq"], out["state_seq"], tuple(expected.tolist()), FLAG_ENABLE
    )
    np.testing.assert_allclose(out["effort"], expected * console_md_effort_per_code(), rtol=1e-12)
    # the effort in force reported with the next STATE is that set-point, DAC-quantised
    sample = feed.state()
    np.testing.assert_allclose(
        sample["effort"], expected * console_md_effort_per_code(), rtol=1e-12
    )
    np.testing.assert_allclose(sample["effort"], effort, atol=2e-4)
    assert feed.logic.effort_to_dac(2, 1.7) == expected[2]
    # the in-core controller's effort goes out with the answer to its own STATE
    sample = feed.state()
    out = feed.answer(sample, in_core=effort)
    assert (
        out["kind"] == "control"
        and out["state_seq"] == sample["seq"]
        and list(out["dac"]) == expected.tolist()
    )


def test_effort_in_force_is_zero_when_the_board_is_off_or_the_command_unknown():
    feed = Feed()
    feed.enable()
    feed.step(in_core=(0.2, 0, 0))
    assert feed.state()["effort"][0] > 0.19
    assert feed.state(status=0)["effort"] == [0.0, 0.0, 0.0]  # amplifiers off: zero
    feed = Feed()
    feed.enable()
    feed.step(in_core=(0.2, 0, 0))
    sample = feed.state(cmd_seq=feed.last_cmd_seq + 100)  # not one of ours
    assert sample["effort"] == [0.0, 0.0, 0.0] and sample["freshness"] == -1
    assert any("not one of this driver's" in text for text in feed.texts())


def test_effort_clamp_and_joint_limit_guard():
    feed = Feed(guard_margin=[0.02, 0.02, 0.001])
    feed.enable()
    _sample, out = feed.step(in_core=[1.0, -0.7, 6.0])
    np.testing.assert_allclose(out["effort"], [0.5, -0.5, 5.0], atol=3e-3)
    assert np.all(np.abs(out["effort"]) <= [0.5, 0.5, 5.0])  # DAC rounding never exceeds a limit
    assert feed.stats()["effort_clamped"] == [1, 1, 1]
    # an external effort is clamped each time it is sent (re-sent for later STATEs: counted
    # per COMMAND, a change from the old one-COMMAND-per-servo_jf rule)
    feed.offer([0.7, 0.0, 0.0])
    outs = [feed.step()[1] for _ in range(3)]
    assert kinds_of(outs) == ["control"] * 3 and all(o["effort"][0] <= 0.5 for o in outs)
    assert feed.stats()["effort_clamped"] == [4, 1, 1]
    # near the upper limit of phi and the lower limit of d: pushing out is zeroed, pulling in is not
    feed = Feed(guard_margin=[0.02, 0.02, 0.001])
    jpc = JOINT_PER_REV / CPR
    near = (int((math.radians(45) - 0.01) / jpc[0]), 0, int((-0.027 + 0.0005) / jpc[2]))
    feed.state(counts=near)
    feed.enable()
    half_code = console_md_effort_per_code() / 2 + 1e-12
    _sample, out = feed.step(in_core=[0.3, 0.3, -2.0])
    assert np.all(np.abs(np.array(out["effort"]) - [0.0, 0.3, 0.0]) <= half_code)
    _sample, out = feed.step(in_core=[-0.3, 0.3, 2.0])
    assert np.all(np.abs(np.array(out["effort"]) - [-0.3, 0.3, 2.0]) <= half_code)
    assert feed.stats()["joint_guard"] == [1, 0, 1]
    assert any("joint-limit guard" in text for text in feed.texts())
    # the guard uses the newest position, also for a kept external effort (re-checked each
    # time it is sent): once phi is back out of the margin, the same kind of effort passes
    feed.offer([0.3, 0.0, 0.0])
    _sample, out = feed.step()
    assert abs(out["effort"][0]) <= half_code[0]
    for k in range(1, 9):  # 3 counts per tick back inside (below the speed guard)
        feed.offer([0.3, 0.0, 0.0])
        _sample, out = feed.step(counts=(near[0] - 3 * k, near[1], near[2]))
    assert feed.logic.operating_state == "ENABLED"
    assert out["effort"][0] == pytest.approx(0.3, abs=half_code[0])


def test_speed_guard_faults_while_enabled():
    feed = Feed()
    feed.enable()
    step = 8  # counts per tick on phi: 5.0 rad/s > 3.49
    for k in range(1, 40):
        feed.step(counts=(step * k, 0, 0))
        if feed.logic.operating_state == "FAULT":
            break
    assert feed.logic.operating_state == "FAULT"
    assert "speed guard" in feed.logic.fault_reason and "qd_phi" in feed.logic.fault_reason
    assert feed.stats()["speed_guard_trips"] == 1 and feed.stats()["faults"] == {"speed": 1}
    _sample, out = feed.step()
    assert out is None or (out["flags"] & FLAG_ENABLE) == 0


def test_speed_guard_is_off_while_disabled():
    feed = Feed()
    for k in range(1, 40):
        feed.step(counts=(8 * k, 0, 0))
    assert feed.logic.operating_state == "DISABLED" and feed.stats()["speed_guard_trips"] == 0


def test_stamp_to_seq_and_command_drops():
    """servo_jf drops, rewritten to the new rule: 'duplicate' and 'superseded' now compare with
    the external effort KEPT (not with the STATEs answered), and 'too_old' counts from the next
    STATE the effort could still answer."""
    feed = Feed(max_command_age=2)
    feed.enable()
    samples = [feed.step()[0] for _ in range(5)]
    feed.offer([0.1, 0, 0], samples[0])  # 4 samples old
    assert feed.stats()["commands_dropped"] == {"too_old": 1} and feed.logic.external_seq == 0
    feed.logic.offer_effort(123, (0.1, 0, 0), "", feed.mono)
    assert feed.stats()["commands_dropped"]["unknown_stamp"] == 1
    feed.offer([0.1, 0, 0], samples[3])  # stamp -> seq: kept
    assert feed.logic.external_seq == samples[3]["seq"]
    feed.offer([0.2, 0, 0], samples[3])  # a second one for that STATE
    assert feed.stats()["commands_dropped"]["duplicate"] == 1
    feed.offer([0.1, 0, 0], samples[4])  # newer: replaces it
    assert feed.logic.external_seq == samples[4]["seq"]
    feed.offer([0.1, 0, 0], samples[3])  # older than the one kept
    assert feed.stats()["commands_dropped"]["superseded"] == 1
    # samples[2]: 2 behind the newest, which is answered: 3 old at the next STATE > 2
    feed.offer([0.1, 0, 0], samples[2])
    assert feed.stats()["commands_dropped"] == {
        "too_old": 2,
        "unknown_stamp": 1,
        "duplicate": 1,
        "superseded": 1,
    }
    _sample, out = feed.step()
    assert (
        out["state_seq"] == samples[4]["seq"] and out["dac"][0] == console_md_dac([0.1, 0, 0])[0]
    )


def test_an_invalid_servo_jf_never_replaces_or_invalidates_the_kept_effort():
    """Issue 26 item 6: a rejected servo_jf (error, non-finite) is counted and logged and
    changes nothing else: the valid effort kept stays in use while usable (max_command_age,
    command_timeout), a flood of them beside a real controller does not zero its current, and
    without a valid effort the answer is zero current as before. (Until issue 26 each one
    dropped the kept effort and zeroed the next answer: 86 % of the ticks under a flood.)"""
    feed = Feed()
    feed.enable()
    feed.offer([0.3, 0.0, 0.0])
    _sample, out = feed.step()
    assert out["kind"] == "control"
    kept = feed.logic.external_seq
    for k in range(50):  # a flood between two STATEs
        feed.offer(ZERO, error="names must be ['phi', 'psi', 'd'], got ['x', 'psi', 'd']")
        feed.offer([float("nan") if k % 2 else float("inf"), 0.0, 0.0])
    assert feed.logic.external_seq == kept
    sample, out = feed.step()
    assert out["kind"] == "control" and out["state_seq"] == kept
    assert out["dac"][0] == console_md_dac([0.3, 0, 0])[0]
    assert feed.stats()["commands_dropped"] == {"invalid": 100}
    texts = [t for t in feed.texts() if "rejected servo_jf" in t]
    # one line per log_throttle (the flood's count in it), not one per message
    assert 1 <= len(texts) <= 2, texts
    assert "stays in use" in texts[0]
    # the valid controller goes on commanding through the flood, STATE after STATE
    for _ in range(20):
        feed.offer([0.2, 0.0, 0.0])
        feed.offer(ZERO, error="names must be ['phi', 'psi', 'd'], got ['x', 'psi', 'd']")
        _sample, out = feed.step()
        assert out["kind"] == "control" and out["dac"][0] == console_md_dac([0.2, 0, 0])[0]
    # without a valid effort (the controller stopped; only the flood) it times out as usual
    for _ in range(feed.settings.max_command_age + 1):
        feed.offer([float("nan"), 0, 0])
        _sample, out = feed.step()
    assert out["kind"] == "zero" and out["dac"] == ZERO
    # three entries is the binding's type: a wrong length never reaches the logic (the node
    # turns it into an error string)
    with pytest.raises(TypeError):
        feed.logic.offer_effort(feed.latest["stamp_ns"], (0.1, 0.2), "", feed.mono)
    # a valid effort takes over again at once
    feed.offer([0.1, 0, 0])
    assert feed.step()[1]["kind"] == "control"


def test_in_core_controller_results():
    """The in-core controller's effort (answer(in_core_effort)): control, a non-finite one is
    rejected (zero current for this STATE), None = not commanding. ('ignored_attached', a
    servo_jf while an in-process controller was attached, was the Python node's; the core
    simply prefers the in-core effort.)"""
    feed = Feed()
    feed.enable()
    assert feed.step(in_core=[0.1, 0.0, 0.0])[1]["kind"] == "control"
    assert feed.step(in_core=[1.0, float("nan"), 0.0])[1]["kind"] == "zero_rejected"
    assert feed.step()[1]["kind"] == "zero"
    feed.offer([0.2, 0, 0])
    _sample, out = feed.step(in_core=[0.1, 0.0, 0.0])  # in-core first
    assert out["dac"][0] == console_md_dac([0.1, 0, 0])[0]
    assert feed.stats()["commands_dropped"] == {"invalid": 1}


def test_freshness_from_cmd_seq():
    """Freshness = STATE.seq - state_seq of the COMMAND in force (named by cmd_seq). New rule:
    in-core efforts answer their own STATE (in force next tick: 1); an external controller
    answering each STATE within the tick is sent with the next STATE (in force 2 later)."""
    feed = Feed()
    feed.enable()
    before = Counter(feed.stats()["freshness"])
    for _ in range(10):
        feed.step(in_core=[0.05, 0, 0])
    for _ in range(3):
        feed.state()  # no new command: the same one stays in force
    fresh = Counter(feed.stats()["freshness"]) - before
    # the first STATE of the loop has enable()'s zero COMMAND in force (answering the STATE
    # before: 1 old); the last command stays in force for the three STATEs after the loop
    assert fresh == {1: 11, 2: 1, 3: 1}
    feed = Feed()
    feed.enable()
    before = Counter(feed.stats()["freshness"])
    for _ in range(10):
        sample, _out = feed.step()
        feed.offer([0.05, 0, 0], sample)  # the external answer, within the tick
    fresh = Counter(feed.stats()["freshness"]) - before
    assert fresh == {1: 2, 2: 8}  # two zero commands in force, then external
    assert feed.latest["freshness"] == 2


def test_keepalive_zero_and_command_timeout_cadence():
    """New rule: the kept external effort is sent with every STATE while it is <= max_command_age
    samples old and within command_timeout, then zero current (the old driver sent nothing for
    command_timeout, waiting for the controller)."""
    feed = Feed(keepalive_period=0.1, command_timeout=0.01, max_command_age=3)
    kinds = kinds_of(feed.step()[1] for _ in range(250))
    # 10 Hz while disabled and idle: the first STATE, then each 100 ms (100 STATEs) after a send
    assert [i for i, kind in enumerate(kinds) if kind] == [0, 100, 200] and set(kinds) == {
        None,
        "keepalive",
    }
    feed.enable()
    assert feed.step()[1]["kind"] == "zero"  # enabled, nobody commands: every STATE
    feed.offer([0.1, 0, 0])
    answers = kinds_of(feed.step()[1] for _ in range(20))
    # max_command_age 3 ends it before command_timeout: 3 STATEs with the effort, then zero
    assert answers == ["control"] * 3 + ["zero"] * 17
    assert feed.stats()["command_timeouts"] == 1 and feed.stats()["timeout_ticks"] == 17
    assert any("command timeout" in text for text in feed.texts())
    # with a larger max_command_age the time limit ends it: 10 ms = 10 STATEs
    feed = Feed(command_timeout=0.01, max_command_age=20)  # at most the watchdog's 20
    feed.enable()
    feed.offer([0.1, 0, 0])
    answers = kinds_of(feed.step()[1] for _ in range(20))
    assert answers == ["control"] * 10 + ["zero"] * 10
    assert feed.stats()["command_timeouts"] == 1


def test_lockstep_counts_ticks_and_answers_every_state():
    feed = Feed(lockstep=True, command_timeout=0.005)
    for _ in range(5):
        assert feed.step()[1]["kind"] == "keepalive"  # lock-step: every STATE while disabled
    feed.enable()
    sample, _out = feed.step()
    feed.offer([0.1, 0, 0], sample)
    waited = []
    for _ in range(8):
        sample = feed.state(advance=False)  # wall time does not matter in lock-step
        waited.append(feed.logic.awaiting_external(sample["seq"], feed.mono))
        if waited[-1]:
            # the loop waits (lockstep_wait) and then answers with lockstep_timeout
            assert feed.answer(sample, lockstep_timeout=True)["kind"] == "zero_lockstep"
        else:
            assert feed.answer(sample)["kind"] == "zero"
    assert waited == [True] * 5 + [False] * 3
    assert feed.stats()["lockstep_timeouts"] == 5 and feed.stats()["command_timeouts"] == 1


def test_hello_before_the_first_state_and_link_loss():
    feed = Feed(link_timeout=0.1)
    hellos = []
    for _ in range(25):
        feed.mono += 20 * MS
        out = feed.logic.housekeeping(feed.mono)
        if out is not None:
            hellos.append(out)
    assert len(hellos) == 5  # 10 Hz for 0.5 s
    assert all(
        h["state_seq"] == 0 and h["flags"] == FLAG_RESET_FAULT and h["kind"] == "hello"
        for h in hellos
    )
    assert [h["seq"] for h in hellos] == [1, 2, 3, 4, 5]
    feed.state()
    assert feed.logic.housekeeping(feed.mono) is None and feed.logic.link_up(feed.mono)
    feed.mono += 150 * MS
    assert not feed.logic.link_up(feed.mono)
    assert feed.logic.housekeeping(feed.mono)["kind"] == "hello"
    assert feed.logic.operating_state == "FAULT" and "link lost" in feed.logic.fault_reason
    ok, message = feed.logic.request_reset_fault(feed.mono)
    assert not ok and "link" in message
    feed.state()
    assert any("link restored" in text for text in feed.texts())
    assert feed.logic.request_reset_fault(feed.mono)[0]
    assert feed.stats()["faults"] == {"link": 1}


# ------------------------------------------------------------------ issue 10's answering rule
def test_newest_external_effort_is_resent_while_at_most_max_command_age_old():
    feed = Feed(max_command_age=3, command_timeout=0.02)
    feed.enable()
    a = feed.latest
    feed.offer([0.1, 0, 0], a)
    outs = [feed.step()[1] for _ in range(4)]
    # ages 1, 2, 3: the same COMMAND content, state_seq that of the STATE it was computed from
    assert kinds_of(outs) == ["control"] * 3 + ["zero"]
    assert [o["state_seq"] for o in outs[:3]] == [a["seq"]] * 3 and outs[3][
        "state_seq"
    ] == feed.latest["seq"]
    assert (
        len({o["dac"] for o in outs[:3]}) == 1
        and outs[0]["dac"][0] == console_md_dac([0.1, 0, 0])[0]
    )
    assert len({o["seq"] for o in outs}) == 4  # one COMMAND per STATE, each its own seq
    assert feed.stats()["external_reused"] == 2
    # the newest effort wins; an older one offered after it is superseded
    b, _ = feed.step()
    c, _ = feed.step()
    feed.offer([0.2, 0, 0], b)
    feed.offer([0.3, 0, 0], c)
    feed.offer([0.4, 0, 0], b)
    _s, out = feed.step()
    assert out["state_seq"] == c["seq"] and out["dac"][0] == console_md_dac([0.3, 0, 0])[0]
    assert feed.stats()["commands_dropped"] == {"superseded": 1}
    assert feed.logic.external_seq == c["seq"]
    # the effort in force follows: the STATE after it names it, with freshness = its age + 1
    sample = feed.state()
    assert sample["freshness"] == 2 and sample["effort"][0] == pytest.approx(0.3, abs=1e-4)


def test_too_old_external_effort_gives_zero_and_one_timeout_per_episode():
    feed = Feed(max_command_age=2, command_timeout=0.02)  # 20 STATEs: the age ends it first
    feed.enable()
    for episode in range(1, 4):
        feed.offer([0.1, 0, 0])
        outs = kinds_of(feed.step()[1] for _ in range(12))
        assert outs == ["control"] * 2 + ["zero"] * 10
        assert feed.stats()["command_timeouts"] == episode
        assert feed.stats()["timeout_ticks"] == 10 * episode
    assert feed.logic.operating_state == "ENABLED"  # 1 s silence_disable not reached


def test_controller_exactly_max_command_age_behind_is_too_old_not_a_timeout_per_state():
    """Regression (native/driver/driver.cpp): an effort for a STATE max_command_age behind the newest,
    which was already answered, can never be sent (the next STATE makes it one older). It was
    kept anyway and re-armed the command timeout at every offer: command_timeouts counted every
    STATE and silence_disable never came, for a controller whose efforts were never used."""
    feed = Feed(max_command_age=3, silence_disable=0.05)
    feed.enable()
    samples = [feed.step()[0] for _ in range(3)]
    kinds = []
    for _ in range(100):
        sample, out = feed.step()
        kinds.append(out["kind"])
        samples.append(sample)
        feed.offer([0.1, 0, 0], samples[-4])  # 3 behind the answered newest
    stats = feed.stats()
    assert "control" not in kinds
    assert stats["command_timeouts"] <= 1
    assert stats["commands_dropped"]["too_old"] >= 90
    # one behind less is used: 2 behind the answered newest is 3 old at the next STATE
    feed = Feed(max_command_age=3)
    feed.enable()
    samples = [feed.step()[0] for _ in range(3)]
    for _ in range(20):
        sample, out = feed.step()
        samples.append(sample)
        feed.offer([0.1, 0, 0], samples[-3])
    assert out["kind"] == "control" and out["state_seq"] == samples[-4]["seq"]
    assert (
        feed.stats()["command_timeouts"] == 0 and "too_old" not in feed.stats()["commands_dropped"]
    )


def test_late_or_pausing_controller_takes_over_at_once():
    """No lock-out: a controller that starts late, or pauses past the command timeout, is
    used again from its first fresh effort."""
    feed = Feed(max_command_age=3)
    feed.enable()
    assert set(kinds_of(feed.step()[1] for _ in range(100))) == {"zero"}
    assert feed.stats()["command_timeouts"] == 0  # nobody had commanded: no timeout
    for round_ in range(1, 4):
        sample, _out = feed.step()
        feed.offer([0.1 * round_, 0, 0], sample)
        _s, out = feed.step()
        assert out["kind"] == "control" and out["state_seq"] == sample["seq"]
        assert out["dac"][0] == console_md_dac([0.1 * round_, 0, 0])[0]
        # then it pauses for 50 STATEs (past command_timeout): zero current, one timeout
        assert kinds_of(feed.step()[1] for _ in range(50)).count("zero") == 48
        assert feed.stats()["command_timeouts"] == round_
    assert feed.logic.operating_state == "ENABLED"


def test_rated_dac_cap_holds_whatever_the_calibration_parameters_say():
    """rated_dac_limit comes from console.yaml's calibration, not from the parameters: a
    torque_constant override that makes 5 N (phi: 0.5 N m) need more than the rated code is
    capped at it, and counted."""
    low_kt = [0.0255 / 3, 0.0255, 0.0190 / 2]
    feed = Feed(torque_constant=low_kt)
    cap = np.floor(RATED_EFFORT / console_md_effort_per_code() + 1e-9).astype(int)
    assert tuple(feed.config.rated_dac_limit) == tuple(cap.tolist())
    feed.enable()
    wanted = console_md_dac([0.5, -0.3, -5.0], low_kt)
    assert abs(wanted[0]) > cap[0] and abs(wanted[2]) > cap[2] and abs(wanted[1]) <= cap[1]
    _s, out = feed.step(in_core=[0.5, -0.3, -5.0])
    assert list(out["dac"]) == [cap[0], wanted[1], -cap[2]]
    assert feed.stats()["rated_cap"] == [1, 0, 1] and feed.stats()["effort_clamped"] == [0, 0, 0]
    # at the boundary: the rated code itself passes, one more is capped
    epc_param = console_md_effort_per_code(low_kt)
    _s, out = feed.step(in_core=[cap[0] * epc_param[0], 0, cap[2] * epc_param[2]])
    assert list(out["dac"]) == [cap[0], 0, cap[2]] and feed.stats()["rated_cap"] == [1, 0, 1]
    _s, out = feed.step(in_core=[(cap[0] + 1) * epc_param[0], 0, -(cap[2] + 1) * epc_param[2]])
    assert list(out["dac"]) == [cap[0], 0, -cap[2]] and feed.stats()["rated_cap"] == [2, 0, 2]
    # the real console (console.yaml's k_t) gets at most its rated effort
    assert np.all(np.abs(np.array(out["dac"])) * console_md_effort_per_code() <= RATED_EFFORT)
    # what the driver reports in force is that code in the driver's (overridden) calibration
    sample = feed.state()
    np.testing.assert_allclose(
        sample["effort"], np.array(out["dac"]) * console_md_effort_per_code(low_kt), rtol=1e-12
    )
    # an external effort is capped too, each time it is sent
    feed.offer([0.45, 0, 4.9])
    outs = [feed.step()[1] for _ in range(2)]
    assert all(o["dac"][0] == cap[0] and o["dac"][2] == cap[2] for o in outs)
    assert feed.stats()["rated_cap"] == [4, 0, 4]
    # at console.yaml's own calibration the effort limit is the tighter one: the cap never acts
    feed = Feed()
    feed.enable()
    _s, out = feed.step(in_core=[0.5, -0.5, 5.0])
    assert list(out["dac"]) == [cap[0], -cap[1], cap[2]] and feed.stats()["rated_cap"] == [0, 0, 0]
    # a lowered full-scale current (more codes per ampere) is capped the same way
    feed = Feed(full_scale_current=[2.0, 2.0, 1.0])
    feed.enable()
    _s, out = feed.step(in_core=[0.5, 0.5, 5.0])
    assert list(out["dac"]) == cap.tolist() and feed.stats()["rated_cap"] == [1, 1, 1]


def test_silence_disable_after_the_configured_time_and_enable_works_again():
    feed = Feed(silence_disable=0.05, command_timeout=0.01, max_command_age=3)
    feed.enable()
    feed.take = feed.logic.take_state_change()
    feed.offer([0.1, 0, 0])
    kinds = []
    while feed.logic.operating_state == "ENABLED" and len(kinds) < 200:
        kinds.append(feed.step()[1]["kind"])
    # 3 STATEs with the effort, then zero current; DISABLED 50 ms after the command timeout
    assert kinds == ["control"] * 3 + ["zero"] * 50 + ["keepalive"]
    assert (
        feed.logic.operating_state == "DISABLED" and feed.logic.take_state_change() == "DISABLED"
    )
    stats = feed.stats()
    assert (stats["silence_disables"], stats["command_timeouts"]) == (1, 1)
    assert feed.logic.fault_reason == ""
    texts = feed.texts()
    assert any(
        "DISABLED: the controller has been silent for 0.050 s (silence_disable)" in t
        for t in texts
    )
    # the last COMMAND turned the amplifiers off: ENABLE clear, zero codes
    feed.status = 0
    sample, out = feed.step()
    assert out is None or (out["flags"] & FLAG_ENABLE) == 0
    assert feed.logic.operating_state == "DISABLED"  # the board going off is not a FAULT
    # enable works again, and the controller takes over again
    feed.enable()
    assert feed.logic.operating_state == "ENABLED"
    feed.offer([0.1, 0, 0])
    assert feed.step()[1]["kind"] == "control"


def test_lockstep_counts_silence_disable_in_ticks_not_wall_time():
    """Lock-step: however long the wall time between STATEs (a loaded machine), the amplifiers
    go off after silence_disable worth of ticks of silence, not before."""
    feed = Feed(lockstep=True, silence_disable=0.05, command_timeout=0.01, max_command_age=3)
    feed.enable()
    sample = feed.state(advance=False)
    feed.offer([0.1, 0, 0], sample)
    feed.answer(sample)
    for tick in range(200):
        feed.mono += 10**9  # a second of wall time between STATEs
        out = feed.step()[1]
        if feed.logic.operating_state != "ENABLED":
            break
    # the effort is too old after max_command_age (3) ticks, then 50 ticks of silence
    assert feed.logic.operating_state == "DISABLED" and tick == 3 + 50, tick
    assert out["kind"] == "keepalive" and feed.stats()["silence_disables"] == 1


def test_silence_disable_needs_a_controller_that_went_silent():
    # never commanded: zero current for ever, no DISABLED
    feed = Feed(silence_disable=0.05)
    feed.enable()
    assert set(kinds_of(feed.step()[1] for _ in range(200))) == {"zero"}
    assert feed.logic.operating_state == "ENABLED"
    # a controller that comes back before the time: no DISABLED, the silence restarts later
    feed = Feed(silence_disable=0.05, command_timeout=0.01)
    feed.enable()
    for _ in range(5):
        feed.offer([0.1, 0, 0])
        for _ in range(40):  # 3 control + 37 zero: 37 ms < 50 ms
            feed.step()
    assert feed.logic.operating_state == "ENABLED" and feed.stats()["silence_disables"] == 0
    assert feed.stats()["command_timeouts"] == 5
    # silent since before a disable/enable: not "going silent" after the new enable
    feed.logic.request_disable(feed.mono)
    feed.step()
    feed.status = 0  # the board turned them off
    feed.enable()
    for _ in range(100):
        feed.step()
    assert feed.logic.operating_state == "ENABLED" and feed.stats()["silence_disables"] == 0


def test_lockstep_awaits_the_external_controller():
    feed = Feed(lockstep=True, command_timeout=0.005)
    feed.enable()
    sample = feed.state(advance=False)
    assert not feed.logic.awaiting_external(sample["seq"], feed.mono)  # nobody has commanded
    feed.offer([0.1, 0, 0], sample)  # the controller starts
    assert feed.answer(sample)["kind"] == "control"
    for _ in range(3):
        # the controller answers each STATE while the loop waits for it
        sample = feed.state(advance=False)
        assert feed.logic.awaiting_external(sample["seq"], feed.mono)
        feed.offer([0.1, 0, 0], sample)
        assert not feed.logic.awaiting_external(sample["seq"], feed.mono)
        out = feed.answer(sample)
        assert out["kind"] == "control" and out["state_seq"] == sample["seq"]
    sample = feed.state(advance=False)
    assert feed.logic.awaiting_external(sample["seq"], feed.mono)
    out = feed.answer(sample, lockstep_timeout=True)  # it did not answer in time
    assert (
        out["kind"] == "zero_lockstep" and out["dac"] == ZERO and out["state_seq"] == sample["seq"]
    )
    assert feed.stats()["lockstep_timeouts"] == 1
    assert any("lock-step: no controller answer" in t for t in feed.texts())
    # answered STATEs are not awaited
    assert not feed.logic.awaiting_external(sample["seq"], feed.mono)
    # in lock-step any well-formed effort counts as commanding, even one dropped as too old
    for _ in range(10):
        feed.answer(feed.state(advance=False), lockstep_timeout=True)
    old = feed.latest
    for _ in range(5):
        feed.answer(feed.state(advance=False))
    feed.offer([0.1, 0, 0], old)
    assert feed.stats()["commands_dropped"] == {"too_old": 1}
    assert feed.logic.awaiting_external(feed.state(advance=False)["seq"], feed.mono)


def test_real_time_awaits_a_commanding_external_controller_only_with_external_wait():
    """Real time (issue 10, separate arrangement): with external_wait the loop waits for the
    effort computed from this STATE, but only while a controller commands the amplifiers now;
    without it (0) it never waits."""
    for wait in (0.0, 0.0005):
        feed = Feed(external_wait=wait, command_timeout=0.005)
        sample = feed.state(advance=False)
        feed.offer([0.1, 0, 0], sample)
        feed.answer(sample)
        # disabled: nothing to wait for, whatever the controller sends
        assert not feed.logic.awaiting_external(feed.state(advance=False)["seq"], feed.mono)
        feed.enable()
        for _ in range(10):
            sample = feed.state()
        assert not feed.logic.awaiting_external(sample["seq"], feed.mono)  # silent for 10 ms
        feed.offer([0.1, 0, 0], sample)
        assert feed.answer(sample)["kind"] == "control"
        sample = feed.state()  # 1 ms later
        assert feed.logic.awaiting_external(sample["seq"], feed.mono) == (wait > 0)
        feed.offer([0.1, 0, 0], sample)  # its answer is here
        assert not feed.logic.awaiting_external(sample["seq"], feed.mono)
        out = feed.answer(sample)
        assert out["kind"] == "control" and out["state_seq"] == sample["seq"]
        # a controller silent for longer than command_timeout is not waited for
        for _ in range(6):
            sample = feed.state()
        assert not feed.logic.awaiting_external(sample["seq"], feed.mono)


def test_external_wait_must_leave_time_before_the_next_tick():
    with pytest.raises(DriverCoreError, match="external_wait"):
        Feed(external_wait=0.0009)


def test_lockstep_judges_the_link_by_lockstep_link_timeout():
    """Lock-step: the board waits for the host, so a pause of a loaded machine must not read as
    a link loss: the core's link timeout is lockstep_link_timeout there, link_timeout otherwise."""
    params = {"link_timeout": 0.1, "lockstep_link_timeout": 5.0}
    assert core_config(DriverSettings.from_parameters(params)).driver.link_timeout == 0.1
    assert (
        core_config(
            DriverSettings.from_parameters({**params, "lockstep": True})
        ).driver.link_timeout
        == 5.0
    )
    feed = Feed(lockstep=True, **params)
    feed.step()
    assert feed.logic.link_up(feed.mono + 4_000_000_000)
    assert not feed.logic.link_up(feed.mono + 5_100_000_000)


def test_a_servo_jf_stamped_in_the_future_names_no_state():
    """Issue 26 item 5, the stamp-matched servo_jf path: a stamp must equal one of the last
    stamp_history measured_js stamps, so one from the future names no STATE: dropped
    (unknown_stamp), the effort kept and the newest stamps unchanged (nothing in the driver is
    aged by a servo_jf's stamp)."""
    feed = Feed()
    feed.enable()
    feed.offer([0.3, 0.0, 0.0])
    kept = feed.logic.external_seq
    for ahead_s in (0.001, 60.0, 3600.0):
        stamp = feed.latest["stamp_ns"] + round(ahead_s * 1e9)
        feed.logic.offer_effort(stamp, (0.1, 0.0, 0.0), "", feed.mono)
    assert feed.logic.external_seq == kept
    assert feed.stats()["commands_dropped"] == {"unknown_stamp": 3}
    _sample, out = feed.step()
    assert out["kind"] == "control" and out["dac"][0] == console_md_dac([0.3, 0, 0])[0]
    feed.offer([0.2, 0.0, 0.0])  # the next true one is taken as usual
    assert feed.step()[1]["dac"][0] == console_md_dac([0.2, 0, 0])[0]


def test_lockstep_an_invalid_effort_is_no_answer():
    """Issue 26 item 6, in lock-step: an invalid servo_jf names no STATE and may come from
    anyone, so it does not end the wait for the commanding controller's answer (until issue 26
    it did, with zero current: a flood zeroed the current beside the real controller). A
    controller that only sends invalid efforts is no longer awaited after command_timeout
    ticks (it commands nothing), so it costs at most that many waits."""
    feed = Feed(lockstep=True)
    feed.enable()
    sample = feed.state(advance=False)
    feed.offer([0.1, 0, 0], sample)
    feed.answer(sample)
    sample = feed.state(advance=False)
    assert feed.logic.awaiting_external(sample["seq"], feed.mono)
    feed.offer([float("nan"), 0, 0], sample)
    feed.offer(ZERO, sample, error="names must be ['phi', 'psi', 'd'], got ['x', 'psi', 'd']")
    assert feed.logic.awaiting_external(sample["seq"], feed.mono)
    feed.offer([0.2, 0, 0], sample)  # the real answer
    assert not feed.logic.awaiting_external(sample["seq"], feed.mono)
    out = feed.answer(sample)
    assert out["kind"] == "control" and out["state_seq"] == sample["seq"]
    assert out["dac"][0] == console_md_dac([0.2, 0, 0])[0]
    # only invalid efforts from now on: awaited for command_timeout ticks, then not
    waited = 0
    for _ in range(3 * feed.settings.command_timeout_ticks):
        sample = feed.state(advance=False)
        feed.offer([float("nan"), 0, 0], sample)
        awaiting = feed.logic.awaiting_external(sample["seq"], feed.mono)
        waited += awaiting
        feed.answer(sample, lockstep_timeout=awaiting)
    assert waited == feed.settings.command_timeout_ticks


def test_reactivation_answers_a_restarted_board():
    """Regression (native/driver/driver.cpp): activation starts a new stream, but the newest answered
    seq of the old one was kept; a board (or emulator) restarted meanwhile, whose seqs start
    again at 1, was never answered: no keepalive, and enable timed out."""
    feed = Feed()
    feed.enable()
    for _ in range(500):
        feed.step()
    feed.logic.set_active(False, feed.mono)
    feed.logic.set_active(True, feed.mono)
    feed.seq = 0
    feed.status = 0
    sample, out = feed.step()
    assert sample["seq"] == 1 and out is not None and out["state_seq"] == 1
    feed.enable()
    assert feed.logic.operating_state == "ENABLED"
    assert feed.step()[1]["kind"] == "zero"


def test_stamp_of_a_resynced_stream_is_unknown():
    """Regression (native/driver/driver.cpp): a resync cleared the stamps but kept their seqs, so a
    servo_jf with stamp 0 (an unset header stamp) matched a seq of the old stream and was kept
    as the external effort."""
    feed = Feed()
    for seq in range(5000, 5300):
        feed.state(seq=seq)
    for seq in range(1, 12):
        feed.state(seq=seq)
    assert feed.stats()["resyncs"] == 1
    feed.logic.offer_effort(0, (0.1, 0, 0), "", feed.mono)
    assert (
        feed.stats()["commands_dropped"] == {"unknown_stamp": 1} and feed.logic.external_seq == 0
    )
