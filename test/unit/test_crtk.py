"""The CRTK face without DDS: the rules of ``arash_dynamics.crtk`` and the driver core's taking
of CRTK efforts (``servo_jf`` without names, ``servo_cf``) by arrival.

Oracles: the virtual work of a small joint displacement (``tau . dq = f . dp`` with ``dp`` from
the forward kinematics by finite differences, never the Jacobian) for ``servo_cf``'s
``tau = Jv^T f``; the forward kinematics for the inverse kinematics; the tool axis through the
RCM (mechanism.md: the tip lies on it, ``p = rcm + d u``) for the orientation of
``measured_cp``; Pinocchio's own quaternion for the rotation-to-quaternion conversion; and the
driver's DAC codes from console.md's formula (fixtures/driver_logic.py) for the safety path.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from arash_dynamics.crtk import (
    INTERVAL_STATISTICS_FIELDS,
    STATE_PAUSED,
    CrtkCommandError,
    crtk_operating_state,
    estimated_tip_force,
    interval_statistics,
    inverse_kinematics_checked,
    quaternion_to_rotation,
    rotation_to_quaternion,
    state_command_request,
    tip_state,
    wrench_to_effort,
)
from arash_dynamics.model import ConsoleModel, WorkspaceError

from fixtures.driver_logic import Feed, console_md_dac, kinds_of

MS = 1_000_000


@pytest.fixture(scope="module")
def model() -> ConsoleModel:
    return ConsoleModel.load("cad")


def random_joints(model: ConsoleModel, rng: np.random.Generator, count: int) -> np.ndarray:
    """Joint vectors inside the workspace, away from the RCM (|d| >= 2 mm)."""
    lower, upper = model.workspace_lower, model.workspace_upper
    q = rng.uniform(lower, upper, size=(count, 3))
    q[:, 2] = np.where(np.abs(q[:, 2]) < 0.002, 0.005, q[:, 2])
    return q


# ------------------------------------------------------------------ servo_cf: J^T F
def test_servo_cf_effort_does_the_virtual_work_of_the_force(model):
    """tau . dq = f . (p(q + dq) - p(q - dq)) / 2 for small dq: the effort of a tip force is
    the one whose work on any joint motion is the force's work on the tip's motion."""
    rng = np.random.default_rng(20261221)
    for q in random_joints(model, rng, 40):
        force = rng.normal(scale=3.0, size=3)
        mapped = wrench_to_effort(model, q, force)
        assert not mapped.moment_dropped
        for axis in range(3):
            step = np.zeros(3)
            step[axis] = 1e-6 if axis < 2 else 1e-7
            dp = (model.tip_position(q + step) - model.tip_position(q - step)) / 2
            assert mapped.effort[axis] * step[axis] == pytest.approx(
                force @ dp, rel=1e-6, abs=1e-12
            )


def test_servo_cf_compensates_gravity_when_asked(model):
    q = np.array([0.2, 0.3, -0.01])
    force = np.array([0.5, -1.0, 2.0])
    plain = wrench_to_effort(model, q, force).effort
    compensated = wrench_to_effort(model, q, force, compensate_gravity=True).effort
    np.testing.assert_allclose(compensated - plain, model.gravity(q), atol=1e-15)
    assert np.linalg.norm(model.gravity(q)) > 0.01


def test_servo_cf_drops_moments(model):
    q = np.array([0.1, 0.2, 0.01])
    with_moment = wrench_to_effort(model, q, (1.0, 0.0, 0.0), (0.0, 0.05, 0.0))
    without = wrench_to_effort(model, q, (1.0, 0.0, 0.0))
    assert with_moment.moment_dropped and not without.moment_dropped
    np.testing.assert_array_equal(with_moment.effort, without.effort)


def test_measured_cf_recovers_the_tip_force_beyond_gravity_and_losses(model):
    """measured_cf inverts servo_cf: efforts = g(q) + losses(q, qd) + Jv^T f read back as f."""
    rng = np.random.default_rng(7)
    losses = model.joint_losses
    for q in random_joints(model, rng, 30):
        qd = rng.normal(scale=0.1, size=3)
        force = rng.normal(scale=2.0, size=3)
        tau_loss = losses.viscous * qd + losses.coulomb * np.sign(qd) + losses.elasticity * q
        effort = model.gravity(q) + tau_loss + wrench_to_effort(model, q, force).effort
        np.testing.assert_allclose(estimated_tip_force(model, q, qd, effort), force, atol=1e-9)


# ------------------------------------------------------------------ measured_cp, servo_cp
def test_measured_cp_orientation_is_the_tool_axis_through_the_rcm(model):
    rng = np.random.default_rng(3)
    rcm = model.rcm_position()
    for q in random_joints(model, rng, 30):
        tip = tip_state(model, q, np.zeros(3))
        rotation = quaternion_to_rotation(*tip.quaternion)
        axis = (tip.position - rcm) / q[2]  # p = rcm + d u
        np.testing.assert_allclose(rotation[:, 2], axis, atol=1e-12)
        np.testing.assert_allclose(tip.position, model.tip_position(q), atol=1e-15)
        # the quaternion agrees with Pinocchio's (up to sign)
        x, y, z, w = pin.Quaternion(model.forward_kinematics(q)[1]).coeffs()
        reference = np.array([x, y, z, w]) * (1 if w >= 0 else -1)
        np.testing.assert_allclose(tip.quaternion, reference, atol=1e-12)


def test_rotation_quaternion_round_trip_on_every_branch():
    rng = np.random.default_rng(11)
    rotations = [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1, 1])]
    rotations += [pin.Quaternion(*rng.normal(size=4)).normalized().matrix() for _ in range(50)]
    for rotation in rotations:
        q = rotation_to_quaternion(rotation)
        assert q[3] >= 0 and math.isclose(np.linalg.norm(q), 1.0)
        np.testing.assert_allclose(quaternion_to_rotation(*q), rotation, atol=1e-12)
    with pytest.raises(CrtkCommandError):
        quaternion_to_rotation(0, 0, 0, 0)


def test_servo_cp_inverse_kinematics_is_checked_against_forward_kinematics(model):
    rng = np.random.default_rng(5)
    for q in random_joints(model, rng, 60):
        p = model.tip_position(q)
        solved = inverse_kinematics_checked(model, p)
        np.testing.assert_allclose(solved, q, atol=1e-9)
        assert np.linalg.norm(model.tip_position(solved) - p) < 1e-12
    outside = model.tip_position([0.0, 0.0, 0.0]) + np.array([0.0, 0.0, 0.2])
    with pytest.raises(WorkspaceError):
        inverse_kinematics_checked(model, outside)


def test_inverse_kinematics_check_refuses_a_miss(model, monkeypatch):
    """The FK check is a real check: an IK that returns a wrong q is refused."""
    p = model.tip_position([0.1, 0.2, 0.01])
    monkeypatch.setattr(
        ConsoleModel, "inverse_kinematics", lambda self, p, reference=None: np.zeros(3)
    )
    with pytest.raises(CrtkCommandError, match="um away"):
        inverse_kinematics_checked(model, p)


# ------------------------------------------------------------------ operating state
def test_state_commands_map_onto_the_driver_requests():
    assert [state_command_request(c) for c in ("enable", "resume", "disable", "pause")] == [
        "enable",
        "enable",
        "disable",
        "disable",
    ]
    assert state_command_request("home") == "home"
    for bad in ("unhome", "ENABLE", "power_on", ""):
        with pytest.raises(CrtkCommandError):
            state_command_request(bad)


def test_crtk_operating_state():
    state = crtk_operating_state("DISABLED", paused=True, homed=True, busy=True)
    assert (state.state, state.is_homed, state.is_busy) == (STATE_PAUSED, True, False)
    state = crtk_operating_state("FAULT", paused=True, homed=False, busy=False)
    assert (state.state, state.is_homed) == ("FAULT", False)
    state = crtk_operating_state("ENABLED", paused=False, homed=True, busy=True)
    assert (state.state, state.is_busy) == ("ENABLED", True)


def test_period_statistics_figures():
    periods = [0.001, 0.0011, 0.0009, 0.002]
    compute = [20e-6, 30e-6, 700e-6, 10e-6]
    figures = interval_statistics(periods, compute, 0.001)
    assert tuple(figures) == INTERVAL_STATISTICS_FIELDS
    assert figures["period_avg"] == pytest.approx(np.mean(periods))
    assert figures["period_std_dev"] == pytest.approx(np.std(periods))
    assert (figures["period_min"], figures["period_max"]) == (0.0009, 0.002)
    assert figures["compute_time_max"] == 700e-6 and figures["number_of_overruns"] == 1
    assert figures["number_of_samples"] == 4
    assert figures["statistics_interval"] == pytest.approx(sum(periods))
    assert interval_statistics([], [], 0.001)["period_avg"] == 0.0


# ------------------------------------------------------------------ the core: by arrival
def offer_by_arrival(feed: Feed, effort, stamp_ns: int, error: str = "") -> None:
    feed.logic.offer_effort(
        stamp_ns, tuple(float(e) for e in effort), error, feed.mono, by_arrival=True
    )


def test_crtk_effort_is_taken_by_arrival_and_used_for_crtk_command_timeout():
    """A CRTK client's servo_jf: no names, its own clock's stamp (no measured_js has it). The
    stamp-matched path drops it as an unknown stamp; by arrival it commands from the next STATE
    for crtk_command_timeout (here 20 ms), then zero current."""
    feed = Feed(crtk_command_timeout=0.02)
    feed.enable()
    client_stamp = feed.latest["stamp_ns"] + 3 * MS  # the client's now(), no sample's stamp
    feed.logic.offer_effort(client_stamp, (0.1, 0.0, 0.0), "", feed.mono)
    assert feed.stats()["commands_dropped"] == {"unknown_stamp": 1}
    arrival = feed.latest
    offer_by_arrival(feed, (0.1, 0.0, 0.0), client_stamp)
    outs = [feed.step()[1] for _ in range(25)]
    assert kinds_of(outs) == ["control"] * 20 + ["zero"] * 5
    assert {o["state_seq"] for o in outs[:20]} == {arrival["seq"]}
    assert {o["dac"][0] for o in outs[:20]} == {console_md_dac([0.1, 0, 0])[0]}
    assert feed.stats()["crtk_efforts"] == 1 and feed.stats()["command_timeouts"] == 1
    # a client at 200 Hz (every 5 ms) commands every STATE
    outs = []
    for k in range(40):
        if k % 5 == 0:
            offer_by_arrival(feed, (0.2, 0.0, 0.0), feed.latest["stamp_ns"] + MS)
        outs.append(feed.step()[1])
    assert kinds_of(outs) == ["control"] * 40


def test_crtk_newest_wins_whatever_its_stamp():
    feed = Feed()
    feed.enable()
    now = feed.latest["stamp_ns"]
    offer_by_arrival(feed, (0.1, 0.0, 0.0), now + 2 * MS)
    offer_by_arrival(feed, (0.3, 0.0, 0.0), now - 5 * MS)  # arrives later, stamped earlier
    _sample, out = feed.step()
    assert out["dac"][0] == console_md_dac([0.3, 0, 0])[0]
    assert feed.stats()["commands_dropped"] == {}


def test_crtk_effort_with_a_stamp_outside_the_window_is_dropped():
    feed = Feed(crtk_stamp_window=0.5)
    feed.enable()
    for skew in (-0.6, 0.6):
        offer_by_arrival(feed, (0.1, 0.0, 0.0), feed.latest["stamp_ns"] + int(skew * 1e9))
    assert kinds_of([feed.step()[1]]) == ["zero"]
    assert feed.stats()["commands_dropped"] == {"crtk_stamp": 2}
    assert any("crtk_stamp_window" in text for text in feed.texts())


def test_crtk_effort_goes_through_the_safety_path():
    feed = Feed()
    feed.enable()
    offer_by_arrival(feed, (0.9, -0.9, 9.0), feed.latest["stamp_ns"])  # over effort_limit
    _sample, out = feed.step()
    np.testing.assert_allclose(out["effort"], [0.5, -0.5, 5.0], atol=3e-3)
    assert np.all(np.abs(out["effort"]) <= [0.5, 0.5, 5.0])
    assert feed.stats()["effort_clamped"] == [1, 1, 1]
    # an invalid one is counted and changes nothing (issue 26 item 6): the clamped effort stays
    offer_by_arrival(feed, (math.nan, 0.0, 0.0), feed.latest["stamp_ns"])
    _sample, out = feed.step()
    np.testing.assert_allclose(out["effort"], [0.5, -0.5, 5.0], atol=3e-3)
    assert feed.stats()["commands_dropped"] == {"invalid": 1}
    ok, _ = feed.logic.request_disable(feed.mono)
    assert ok
    offer_by_arrival(feed, (0.1, 0.0, 0.0), feed.latest["stamp_ns"])
    outs = [feed.step()[1] for _ in range(3)]
    assert all(o is None or o["effort"] == [0.0, 0.0, 0.0] for o in outs)


def test_crtk_effort_is_not_awaited_per_state():
    """external_wait waits for the effort computed from this very STATE: a CRTK client computes
    none in particular, so its efforts are never waited for."""
    feed = Feed(external_wait=0.0005)
    feed.enable()
    feed.offer([0.1, 0.0, 0.0])  # the project's own controller: awaited
    feed.step()
    assert feed.logic.awaiting_external(feed.seq + 1, feed.mono)
    offer_by_arrival(feed, (0.1, 0.0, 0.0), feed.latest["stamp_ns"])
    assert not feed.logic.awaiting_external(feed.seq + 1, feed.mono)


def test_crtk_effort_in_lockstep_ages_in_ticks():
    feed = Feed(lockstep=True, crtk_command_timeout=0.01)
    feed.enable()
    offer_by_arrival(feed, (0.1, 0.0, 0.0), feed.latest["stamp_ns"])
    outs = []
    for _ in range(14):
        feed.mono += 50 * MS  # wall time runs ahead of the ticks: not counted in lock-step
        outs.append(feed.step()[1])
    assert kinds_of(outs) == ["control"] * 10 + ["zero"] * 4


def test_lockstep_paces_the_board_to_a_commanding_crtk_client():
    """Lock-step: each STATE waits for a new CRTK effort while the client commands (its last
    effort within crtk_command_timeout of wall time); one effort answers one STATE; a client
    that went quiet is no longer waited for. Real time never waits for one."""
    feed = Feed(lockstep=True, crtk_command_timeout=0.1)
    feed.enable()
    offer_by_arrival(feed, (0.1, 0.0, 0.0), feed.latest["stamp_ns"])
    assert not feed.logic.awaiting_external(feed.latest["seq"], feed.mono)  # its answer is here
    _sample, out = feed.step()
    sample = feed.state()  # the next STATE: no new effort yet
    assert feed.logic.awaiting_external(sample["seq"], feed.mono)
    offer_by_arrival(feed, (0.2, 0.0, 0.0), sample["stamp_ns"] - 10**9)  # any stamp in lock-step
    assert not feed.logic.awaiting_external(sample["seq"], feed.mono)
    out = feed.answer(sample)
    assert out["dac"][0] == console_md_dac([0.2, 0, 0])[0]
    # an effort that came before its STATE answers it, named by it: the lock-step board waits
    # for the answer to this very STATE
    offer_by_arrival(feed, (0.3, 0.0, 0.0), sample["stamp_ns"])
    sample = feed.state()
    assert not feed.logic.awaiting_external(sample["seq"], feed.mono)
    out = feed.answer(sample)
    assert (out["state_seq"], out["dac"][0]) == (sample["seq"], console_md_dac([0.3, 0, 0])[0])
    sample = feed.state()
    feed.mono += 200 * MS  # the client went quiet (wall time)
    assert not feed.logic.awaiting_external(sample["seq"], feed.mono)
    realtime = Feed(external_wait=0.0005)
    realtime.enable()
    offer_by_arrival(realtime, (0.1, 0.0, 0.0), realtime.latest["stamp_ns"])
    realtime.step()
    assert not realtime.logic.awaiting_external(realtime.seq + 1, realtime.mono)
