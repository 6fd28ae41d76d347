"""The native couple mode (dual-user training) on its own: the law, the authority ramp, the
limits, and two emulated consoles coupled through it in closed loop.

The expected values are derived here from config/training.yaml's law (docs/training.md), not
read back from the implementation; the closed loop uses the emulator's native physics and the
driver's velocity filter, with the peer state one tick late as in one process.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from arash_control.control.controller import NativeController
from arash_control.tools.simulate import driver_velocity_filter
from arash_control.training.coupling import CouplingConfig
from arash_driver import _native
from arash_driver.plant import PlantOptions, native_plant
from arash_dynamics.config import ConsoleConfig
from arash_dynamics.model import ConsoleModel
from support import wait_for

ENABLED = _native.control.OperatingState.ENABLED
PERIOD_NS = 1_000_000
HOME = np.array([0.0, 0.2617993877991494, 0.0])
ZERO = np.zeros(3)


@pytest.fixture(scope="module")
def model() -> ConsoleModel:
    return ConsoleModel.load("identified")


@pytest.fixture(scope="module")
def coupling() -> CouplingConfig:
    return CouplingConfig.load()


def make(model, role: str, *, feedforward: bool = False) -> NativeController:
    return NativeController(
        model=model, mode="couple", coupling_role=role, friction_feedforward=feedforward
    )


def step(controller: NativeController, k: int, q, qd, peer_q=None, peer_qd=None, peer_k=None):
    stamp = (k + 1) * PERIOD_NS
    if peer_q is not None:
        controller.set_peer(
            peer_q, peer_qd, (peer_k if peer_k is not None else k) * PERIOD_NS + PERIOD_NS
        )
    return controller.native.step_values(
        stamp, stamp, np.asarray(q, float), np.asarray(qd, float), ENABLED
    )


def settle(controller, q, qd, peer_q, peer_qd, ticks=400):
    """Run long enough for the fade-in and the anchor to reach the peer."""
    result = None
    for k in range(ticks):
        result = step(controller, k, q, qd, peer_q, peer_qd)
    return result


# ----------------------------------------------------------------------------- the law
@pytest.mark.parametrize("authority", [0.0, 0.25, 0.5, 1.0])
def test_weights_and_virtual_instrument(model, coupling, authority):
    """w_trainer = 1 - a, w_trainee = a; both setpoints are the same x_v = a x_r + (1 - a) x_e."""
    q_r = HOME + np.array([0.004, -0.003, 0.0002])
    q_e = HOME
    qd_r = np.array([0.01, 0.0, 0.001])
    qd_e = np.array([0.0, 0.02, 0.0])
    results = {}
    for role, (q, qd, qp, qdp) in {
        "trainer": (q_r, qd_r, q_e, qd_e),
        "trainee": (q_e, qd_e, q_r, qd_r),
    }.items():
        controller = make(model, role)
        controller.set_authority(authority, 0.0)
        results[role] = settle(controller, q, qd, qp, qdp)
    spring = coupling.stiffness * (q_e - q_r) + coupling.damping * (qd_e - qd_r)
    expected_trainer = (1 - authority) * np.clip(
        spring, -coupling.force_limit, coupling.force_limit
    )
    expected_trainee = authority * np.clip(-spring, -coupling.force_limit, coupling.force_limit)
    np.testing.assert_allclose(results["trainer"].coupling_effort, expected_trainer, atol=1e-12)
    np.testing.assert_allclose(results["trainee"].coupling_effort, expected_trainee, atol=1e-12)
    # both positions are taken at the centre of their count (position_estimate)
    offset = make(model, "trainer").position_offset
    x_v = authority * q_r + (1 - authority) * q_e + offset
    for role in ("trainer", "trainee"):
        np.testing.assert_allclose(results[role].setpoint_q, x_v, atol=1e-15)
        # no feed-forward: the effort is gravity plus the coupling term
        q = (q_r if role == "trainer" else q_e) + offset
        np.testing.assert_allclose(
            results[role].effort, model.gravity(q) + results[role].coupling_effort, atol=1e-9
        )


def test_the_term_is_clipped_per_joint_then_weighted(model, coupling):
    controller = make(model, "trainee")
    controller.set_authority(0.5, 0.0)
    far = HOME + np.array([0.2, -0.2, 0.01])  # far beyond every joint's force limit
    # the anchor must catch up first: let it run long enough
    ticks = int(np.max(np.abs(far - HOME) / coupling.catch_up_speed) * 1000) + 50
    result = settle(controller, HOME, ZERO, far, ZERO, ticks=ticks)
    np.testing.assert_allclose(
        result.coupling_effort, 0.5 * coupling.force_limit * np.sign(far - HOME), atol=1e-12
    )


def test_the_anchor_closes_a_disagreement_at_catch_up_speed(model, coupling):
    """Engaging with the peer far away exerts no force at first, then at most K * v * t."""
    controller = make(model, "trainee")
    far = HOME + np.array([0.05, 0.0, 0.005])
    efforts = np.array(
        [step(controller, k, HOME, ZERO, far, ZERO).coupling_effort for k in range(200)]
    )
    assert np.allclose(efforts[0], 0.0)
    t = (np.arange(200))[:, None] * 1e-3
    bound = (
        coupling.stiffness * coupling.catch_up_speed * t
        + coupling.damping * coupling.catch_up_speed
    )
    assert np.all(np.abs(efforts) <= bound + 1e-12)
    assert np.all(np.diff(np.abs(efforts[:, 0])) >= -1e-12)  # grows, never jumps back


# ----------------------------------------------------------------------------- authority
def test_authority_ramps_linearly_and_retargets_mid_ramp(model):
    controller = make(model, "trainer")
    values = []
    controller.set_authority(0.0, 0.5)
    for k in range(600):
        if k == 250:  # half-way (a = 0.5): back up to 0.8 over 0.3 s
            controller.set_authority(0.8, 0.3)
        values.append(step(controller, k, HOME, ZERO, HOME, ZERO).authority)
    values = np.array(values)
    np.testing.assert_allclose(values[100], 1.0 - 100 * 1e-3 / 0.5, atol=1e-9)
    # no step in force: per tick at most the ramp's rate
    assert np.max(np.abs(np.diff(values[:250]))) <= 1e-3 / 0.5 + 1e-12
    rate_after = abs(0.8 - values[249]) / 0.3
    assert np.max(np.abs(np.diff(values[251:]))) <= rate_after * 1e-3 + 1e-12
    assert values[-1] == pytest.approx(0.8)


@pytest.mark.parametrize(
    "target, ramp", [(1.5, 1.0), (-0.1, 1.0), (float("nan"), 1.0), (0.5, 601.0)]
)
def test_bad_authority_is_refused_with_its_value(model, target, ramp):
    controller = make(model, "trainee")
    with pytest.raises(Exception, match="authority"):
        controller.set_authority(target, ramp)
    assert controller.native.authority_target == pytest.approx(
        CouplingConfig.load().authority_initial
    )


def test_couple_mode_needs_a_role(model):
    controller = NativeController(model=model, mode="gravity")
    with pytest.raises(Exception, match="coupling role"):
        controller.set_mode("couple")
    assert controller.mode == "gravity"


# ----------------------------------------------------------------------------- the peer
def test_a_stale_peer_drops_the_coupling_and_resumes_without_a_yank(model, coupling):
    controller = make(model, "trainee")
    peer = HOME + np.array([0.002, 0.0, 0.0])
    settle(controller, HOME, ZERO, peer, ZERO)
    last_peer_tick = 399
    timeout_ticks = int(coupling.peer_timeout * 1000)
    result = None
    for k in range(400, 400 + timeout_ticks + 5):  # no new peer state
        result = step(controller, k, HOME, ZERO)
    assert np.allclose(result.coupling_effort, 0.0)
    assert result.peer_age > coupling.peer_timeout
    reports = [key for _, key, _ in controller.native.pop_reports()]
    assert "peer_stale" in reports
    # back, far away now: the anchor restarts from this console's own state
    moved = HOME + np.array([0.05, 0.0, 0.0])
    k = 400 + timeout_ticks + 5
    result = step(controller, k, HOME, ZERO, moved, ZERO)
    assert np.all(
        np.abs(result.coupling_effort)
        <= coupling.stiffness * coupling.catch_up_speed * 1e-3
        + coupling.damping * coupling.catch_up_speed
        + 1e-12
    )
    assert "peer_resumed" in [key for _, key, _ in controller.native.pop_reports()]
    assert last_peer_tick < k


# ----------------------------------------------------------------------------- closed loop
def joint_target(t: float) -> tuple[np.ndarray, np.ndarray]:
    """The leading hand's target: a slow sinusoid inside the workspace (the paper's tracking
    trajectory's shape, smaller)."""
    amplitude = np.array([0.2, 0.2, 0.005])
    omega = 1.0
    return HOME + amplitude * np.sin(omega * t), amplitude * omega * np.cos(omega * t)


def coupled_run(
    model, *, seconds: float, authority, leader: str, hand_stiffness=None, delay_ticks=1
):
    """Two emulated consoles (native physics, the driver's velocity filter) coupled in couple
    mode; the leader's hand is a joint-space spring-damper to :func:`joint_target` (stopping
    at 70 % of the run), the other hand a light damper. ``authority(t)`` may change in motion."""
    hand_k = np.array([2.0, 2.0, 200.0]) if hand_stiffness is None else hand_stiffness
    hand_b = np.array([0.05, 0.05, 5.0])
    passive_b = np.array([0.05, 0.05, 5.0])  # a hand resting on the instrument
    plants = {role: native_plant(PlantOptions()) for role in ("trainer", "trainee")}
    filters = {role: driver_velocity_filter() for role in plants}
    controllers = {role: make(model, role, feedforward=True) for role in plants}
    history = {role: [] for role in plants}
    log = {
        "q": {r: [] for r in plants},
        "qd": {r: [] for r in plants},
        "effort": {r: [] for r in plants},
    }
    current = None
    ticks = int(seconds * 1000)
    for k in range(ticks):
        t = k * 1e-3
        a = authority(t)
        if a != current:
            for controller in controllers.values():
                controller.set_authority(a, 0.5 if current is not None else 0.0)
            current = a
        measured = {}
        for role, plant in plants.items():
            q = np.asarray(plant.measured_position())
            qd = filters[role].update(q, 1e-3)
            measured[role] = (q, qd)
            history[role].append((k, q, qd))
        for role, controller in controllers.items():
            peer = "trainee" if role == "trainer" else "trainer"
            peer_k, peer_q, peer_qd = history[peer][max(0, k - delay_ticks)]
            result = step(controller, k, *measured[role], peer_q, peer_qd, peer_k)
            effort = np.asarray(result.effort) if result.commanding else ZERO
            q, qd = np.asarray(plants[role].q), np.asarray(plants[role].qd)
            if role == leader and t < 0.7 * seconds:
                target, target_velocity = joint_target(t)
                hand = hand_k * (target - q) + hand_b * (target_velocity - qd)
            elif role == leader:
                target, _ = joint_target(0.7 * seconds)
                hand = hand_k * (target - q) - hand_b * qd
            else:
                hand = -passive_b * qd
            plants[role].step(effort.tolist(), 1e-3, hand.tolist())
            log["q"][role].append(q)
            log["qd"][role].append(qd)
            log["effort"][role].append(effort)
    return {key: {r: np.array(v) for r, v in value.items()} for key, value in log.items()}


def tip_distance(model, log, start: int, stop: int | None = None) -> np.ndarray:
    q_r, q_e = log["q"]["trainer"][start:stop:10], log["q"]["trainee"][start:stop:10]
    return np.array(
        [np.linalg.norm(model.tip_position(a) - model.tip_position(b)) for a, b in zip(q_r, q_e)]
    )


@pytest.mark.parametrize(
    "name, authority, leader",
    [
        ("trainer leads (a = 1)", lambda t: 1.0, "trainer"),
        ("trainee leads (a = 0)", lambda t: 0.0, "trainee"),
        ("shared (a = 0.5)", lambda t: 0.5, "trainer"),
        ("hand-over in motion (1 -> 0)", lambda t: 1.0 if t < 2.0 else 0.0, "trainer"),
    ],
)
@pytest.mark.slow
def test_two_coupled_consoles_follow_and_settle(model, name, authority, leader):
    seconds = 6.0
    log = coupled_run(model, seconds=seconds, authority=authority, leader=leader)
    console = ConsoleConfig.load()
    for role in ("trainer", "trainee"):
        efforts = log["effort"][role]
        assert np.all(np.abs(efforts) <= console.effort_limit + 1e-9), name
        # the driver's speed guard would have tripped on more than the rated speed
        assert np.all(np.abs(log["qd"][role]) < console.velocity_limit), name
    moving = tip_distance(model, log, 500, int(0.7 * seconds * 1000))
    if name.startswith(("trainer leads", "trainee leads")):
        # the follower's tip stays on the leader's within the figure (this loop is deterministic)
        assert np.sqrt(np.mean(moving**2)) < 100e-6, name
    # No limit cycle: once the hand holds still, both consoles come to rest (the encoder's
    # quantisation leaves a hunting of a count or two) and their disagreement stays small.
    counts = console.calibration.joint_per_motor_rev / console.calibration.counts_per_motor_rev
    relative = log["q"]["trainer"] - log["q"]["trainee"]
    assert np.all(np.ptp(relative[-1000:], axis=0) <= 3 * counts), name
    for role in ("trainer", "trainee"):
        late_speed = np.sqrt(np.mean(log["qd"][role][-1000:] ** 2, axis=0))
        assert np.all(late_speed < 0.01 * console.velocity_limit), (name, role, late_speed)


# ----------------------------------------------------------------------------- the oracle
@pytest.mark.parametrize("role", ["trainer", "trainee"])
@pytest.mark.slow
def test_native_couple_mode_agrees_with_the_oracle(model, coupling, role):
    """Seeded states, a peer that jumps now and then (the anchor catches up) and an authority
    ramp: the native effort equals arash_control.training.coupling's, sample by sample."""
    from arash_control.reference.coupling import Anchor, AuthorityRamp, coupling_effort

    rng = np.random.default_rng(7)
    controller = make(model, role, feedforward=True)
    offset = controller.position_offset  # the core centres both positions in their count
    ramp = AuthorityRamp.from_config(coupling)
    q = HOME + rng.normal(0, 0.01, 3) * [1, 1, 0.1]
    anchor = Anchor(q + offset, coupling.catch_up_speed)
    peer = q.copy()
    compared = 0
    for k in range(600):
        if k == 100:
            controller.set_authority(0.3, 0.25)
            ramp.set_target(0.3, 0.25)
        q = q + rng.normal(0, 2e-4, 3) * [1, 1, 0.05]
        qd = rng.normal(0, 0.02, 3) * [1, 1, 0.05]
        peer = peer + (
            rng.normal(0, 0.01, 3) * [1, 1, 0.05]
            if k % 150 == 75
            else rng.normal(0, 2e-4, 3) * [1, 1, 0.05]
        )
        peer_qd = rng.normal(0, 0.02, 3) * [1, 1, 0.05]
        result = step(controller, k, q, qd, peer, peer_qd)
        dt = 0.0 if k == 0 else 1e-3
        authority = ramp.advance(dt)
        r, rd = anchor.advance(peer + offset, peer_qd, dt)
        expected = coupling_effort(
            coupling,
            role,
            authority,
            model,
            q + offset,
            qd,
            peer + offset,
            peer_qd,
            True,
            anchor=(r, rd),
        )
        assert result.authority == pytest.approx(authority, abs=1e-12)
        if k * 1e-3 > controller.native_config.enable_fade_time + 1e-3:  # after the fade-in
            np.testing.assert_allclose(result.effort, expected, atol=1e-9, err_msg=f"sample {k}")
            compared += 1
    assert compared > 500


# ----------------------------------------------------------------------------- the mailbox
def test_peer_mailbox_never_waits_for_its_writer():
    """A write in progress (its writer preempted in the middle) makes a read return None at
    once: a SCHED_FIFO core that waited would hold its CPU until the kernel's throttling let the
    writer finish (a 0.95 s stall seen over DDS). A finished write reads back whole."""
    box = _native.PeerMailbox()
    assert box.read() is None
    box.write(5, [1.0, 2.0, 3.0], [4.0, 5.0, 6.0])
    version, stamp, position, velocity = box.read()
    assert (stamp, position, velocity) == (5, [1.0, 2.0, 3.0], [4.0, 5.0, 6.0])
    box._write_open(6, [7.0, 8.0, 9.0], [0.0, 0.0, 0.0])
    assert box.read() is None  # returns, without waiting
    box.write(7, [1.5, 2.5, 3.5], [0.0, 0.0, 0.0])
    newer, stamp, position, _ = box.read()
    assert newer > version and stamp == 7 and position == [1.5, 2.5, 3.5]


# ----------------------------------------------------------------------------- rogue peers
def _rogue_stream(rng: np.random.Generator, limit: np.ndarray):
    """What the peer says at each tick k: ``(kind, offset of q from this console's, qd, stamp
    offset in ticks)``. Plausible ones (small offsets, slow; far off at the rated speed) and
    ones no console can be in (beyond the rated speed, non-finite, stamped in the future), the
    invalid ones on isolated ticks so that the last valid peer stays fresh."""
    for k in range(900):
        if k % 7 == 3:
            kind = ("speed", "nan", "future", "far_future")[(k // 7) % 4]
            qd = rng.normal(0, 0.02, 3) * [1, 1, 0.05]
            if kind == "speed":
                qd = qd.copy()
                qd[k % 3] = 100.0 * limit[k % 3]
            if kind == "nan":
                qd = np.array([0.0, math.nan, 0.0])
            ahead = {"future": 12, "far_future": 60_000}.get(kind, 0)  # ticks (12 ms > 5 ms)
            yield kind, np.zeros(3), qd, ahead
        elif 300 <= k < 600:  # plausible but rogue: far off, at the rated speed
            sign = rng.choice([-1.0, 1.0], 3)
            yield "rogue", sign * np.array([0.3, 0.3, 0.02]), sign * limit, 0
        else:
            yield "plain", rng.normal(0, 2e-4, 3) * [1, 1, 0.05], rng.normal(0, 0.02, 3), 0


@pytest.mark.parametrize("role", ["trainer", "trainee"])
def test_rogue_peers_agree_with_the_oracle_and_never_pass_w_force_limit(model, coupling, role):
    """Issue 26 items 4 and 5 on the native law, sample by sample against the oracle: every
    peer state the oracle's peer_problem refuses (beyond the rated speed, NaN, stamped more
    than peer_future_tolerance after the sample) is refused and counted by reason and the last
    valid one stays in use; plausible rogues (far off, at the rated speed) give the oracle's
    effort, and the coupling effort never exceeds w * force_limit. (Before issue 26 the native
    law used every finite peer, future stamps as fresh, and its feed-forward on the peer's
    velocity had no bound.)"""
    from arash_control.reference.coupling import Anchor, coupling_effort, peer_problem, weight

    limit = ConsoleConfig.load().velocity_limit
    a = 0.5
    w = weight(role, a)
    rng = np.random.default_rng(13)
    controller = make(model, role, feedforward=True)
    controller.set_authority(a, 0.0)
    offset = controller.position_offset
    anchor = None  # starts where the console is at its first sample (no force on entry)
    used = None  # (q, qd, stamp) of the peer state in use
    expected_rejections = {"non_finite": 0, "speed": 0, "future": 0}
    compared = 0
    for k, (kind, dq, peer_qd, ahead) in enumerate(_rogue_stream(rng, limit)):
        q = HOME + rng.normal(0, 2e-4, 3) * [1, 1, 0.05]
        qd = rng.normal(0, 0.02, 3) * [1, 1, 0.05]
        if anchor is None:
            anchor = Anchor(q + offset, coupling.catch_up_speed)
        stamp = (k + 1) * PERIOD_NS
        peer_q, peer_stamp = q + dq, stamp + ahead * PERIOD_NS
        problem = peer_problem(coupling, peer_q, peer_qd, (stamp - peer_stamp) * 1e-9, limit)
        accepted = controller.native.set_peer(peer_q.tolist(), peer_qd.tolist(), peer_stamp)
        assert accepted == (problem not in ("non_finite", "speed")), (k, kind)
        if problem is None:
            used = (peer_q, peer_qd, peer_stamp)
        else:
            expected_rejections[problem] += 1
        result = controller.native.step_values(stamp, stamp, q, qd, ENABLED)
        assert result.peer_rejected == expected_rejections, k
        r, rd = anchor.advance(used[0] + offset, used[1], 0.0 if k == 0 else 1e-3)
        expected = coupling_effort(
            coupling,
            role,
            a,
            model,
            q + offset,
            qd,
            used[0] + offset,
            used[1],
            True,
            peer_age=(stamp - used[2]) * 1e-9,
            anchor=(r, rd),
        )
        assert np.all(np.abs(result.coupling_effort) <= w * coupling.force_limit + 1e-12), k
        if k * 1e-3 > controller.native_config.enable_fade_time + 1e-3:  # after the fade-in
            np.testing.assert_allclose(result.effort, expected, atol=1e-9, err_msg=f"{k} {kind}")
            compared += 1
    assert compared > 800 and min(expected_rejections.values()) > 20
    reports = [text for _, key, text in controller.native.pop_reports() if key == "peer_rejected"]
    # at most one report per second of sample time (0.9 s here), with the count
    assert len(reports) == 1 and "rejected" in reports[0], reports


def test_a_peer_stamped_in_the_future_does_not_keep_the_coupling_on(model, coupling):
    """Issue 26 item 5: one peer state stamped +60 s, then silence: before issue 26 its age read
    0 (a peer 'after' the sample is fresh) and the coupling stayed on, pulling the console
    onto the frozen peer for 60 s. Now it is refused; the last valid state ages and the
    coupling goes off after peer_timeout, as for any silent peer."""
    controller = make(model, "trainee", feedforward=True)
    peer = HOME + np.array([0.0, 0.0, 0.002])
    settle(controller, HOME, ZERO, peer, ZERO)  # coupled, the anchor on the peer
    k = 400
    controller.set_peer(peer + [0.0, 0.0, 0.01], ZERO, k * PERIOD_NS + 60 * 10**9)
    timeout_ticks = int(round(coupling.peer_timeout * 1000))
    for k in range(400, 400 + timeout_ticks + 5):
        result = step(controller, k, HOME, ZERO)
    assert np.allclose(result.coupling_effort, 0.0) and result.peer_age > coupling.peer_timeout
    assert result.peer_rejected["future"] == 1
    keys = [key for _, key, _ in controller.native.pop_reports()]
    assert "peer_rejected" in keys and "peer_stale" in keys


# ----------------------------------------------------------------------------- a real core
def test_a_rogue_peer_cannot_push_a_real_core_beyond_force_limit():
    """Issue 26 items 4 and 5 in the driver's real-time core (its thread, real UDP to a board
    the test steps STATE by STATE, the in-core couple controller, the peer mailbox the DDS
    thread or the other core writes): a rogue writes into the trainer's peer mailbox at
    a = 0.5. Verdicts at the board, from every COMMAND's DAC codes, by counts:

    1. the issue's rogue: the trainer's own position and stamp with qd_d = 2 m/s (until issue
       26: 5 N on d against a bound of 1.25 N): refused, so no coupling at all;
    2. a plausible rogue at the rated speed, far off: the coupling saturates at
       w * force_limit (until issue 26 the feed-forward added w (f_v Fv qd + f_c Fc) on top);
    3. the same, stamped +60 s: refused; the last valid state goes stale, the coupling off.
    """
    from arash_control.control.controller import InCoreController
    from arash_driver.settings import DriverSettings, core_config
    from arash_driver import protocol as P
    from test_native_core import DRIVE, RawBoard, take_all

    kind = _native.RequestKind
    limit = ConsoleConfig.load().velocity_limit
    a = 0.5
    controller = InCoreController(
        send=lambda *_: (True, ""),
        follow=lambda *_: True,
        model=ConsoleModel.load("cad"),
        mode="couple",
        coupling_role="trainer",
        coupling_authority=a,
        friction_feedforward=True,
    )
    config = CouplingConfig.load()
    board = RawBoard()
    # clock_window: this board is stepped slower than real time, and a sliding window would
    # move the stamps' offset (one sample's stamp jumping, the rogue's then reading stale)
    settings = DriverSettings.from_parameters(
        {
            "board_port": board.port,
            "link_timeout": 5.0,
            "core_priority": 0,
            "lock_memory": False,
            "clock_window": 10.0,  # the bound (driver.md); the test is shorter
        }
    )
    core = _native.Core(core_config(settings), *controller.core_arguments())
    mailbox = _native.PeerMailbox()
    core.set_peer_mailboxes(None, mailbox)
    ring = core.add_sample_consumer(1 << 14)
    core.start()
    try:
        assert core.call(kind.ACTIVATE, b"", 2.0)[0]
        board.wait_hello()
        board.send(board.state_bytes())
        assert wait_for(lambda: core.call(kind.ENABLE, b"", 2.0)[0], 5.0)
        board.commands(0.05)

        def tick(rogue) -> tuple[np.ndarray, object]:
            """One STATE (the core reads the mailbox, steps, answers); then the rogue writes
            its state for the next one from this sample (as a rogue on the topic would)."""
            board.send(board.state_bytes())
            answer = None
            board.sock.settimeout(5.0)  # lock-step by hand: wait for this STATE's answer
            while answer is None:
                command = P.decode_command(board.sock.recvfrom(2048)[0])
                board.in_force = command.seq
                board.status = P.STATUS_ENABLED if command.enable else 0
                answer = command if command.state_seq == board.seq else None
            (batch,) = take_all(core, ring, 1, 2.0)
            stamp, q = int(batch.stamp_ns[-1]), np.asarray(batch.position[-1])
            if rogue is not None:
                mailbox.write(*rogue(stamp, q))
            return np.asarray(DRIVE.dac_to_effort(answer.dac)), batch

        # the console's own effort at rest (the board's counts do not move): gravity and
        # elasticity, after the fade-in; no peer yet
        own = None
        for _ in range(40):
            own, batch = tick(None)
        w = 1.0 - a
        quantum = np.asarray(DRIVE.effort_per_code)

        # 1. the rogue: refused (speed), no coupling
        rejected = 0
        for _ in range(200):
            effort, batch = tick(lambda s, q: (s, q, [0.0, 0.0, 2.0]))
            assert np.all(np.abs(effort - own) <= quantum), effort
            rejected = int(batch.peer_rejected[-1])
        assert rejected >= 199
        # 2. plausible, at the rated speed, far off: saturated at w * force_limit
        far = np.array([0.3, 0.3, 0.02])
        peak, coupled = np.zeros(3), 0
        for _ in range(1500):  # the anchor catches up at catch_up_speed (0.6 s on psi)
            effort, batch = tick(lambda s, q: (s, q + far, limit))
            peak = np.maximum(peak, np.abs(effort - own))
            assert np.all(np.abs(effort - own) <= w * config.force_limit + quantum), effort
            coupled += bool(np.any(np.asarray(batch.coupling_effort[-1]) != 0.0))
        np.testing.assert_allclose(peak, w * config.force_limit, atol=2 * quantum.max())
        # (the first tick has no valid peer yet: the rogue writes after each sample)
        assert coupled == 1499 and float(batch.peer_age[-1]) < config.peer_timeout
        # 3. stamped +60 s: refused, the last valid one goes stale, the coupling off. How many
        # ticks that takes depends on this board's pace: stepped faster than real time, the
        # stamps follow the receive times (a new minimum offset each STATE), slower, the ticks
        # (1 ms each); either way the age passes peer_timeout within peer_timeout / 1 ms ticks
        # or that much wall time, so the verdict is that it does, within a bound of ticks.
        future = 0
        while future < 5000:
            effort, batch = tick(lambda s, q: (s + 60 * 10**9, q + far, limit))
            future += 1
            if float(batch.peer_age[-1]) > config.peer_timeout:
                break
        assert float(batch.peer_age[-1]) > config.peer_timeout, future
        assert np.allclose(np.asarray(batch.coupling_effort[-1]), 0.0)
        assert np.all(np.abs(effort - own) <= quantum), effort
        assert int(batch.peer_rejected[-1]) >= rejected + future - 1
        events = core.take_events(256, 0.1)
        assert any("peer state rejected" in text for _kind, _key, text in events), events
    finally:
        core.stop()
        board.close()
