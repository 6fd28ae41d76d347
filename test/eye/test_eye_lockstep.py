"""The virtual eye in closed loop, lock-step: the emulated console (the native emulator's physics
and board, in a thread of this process) and the driver's real-time core (its thread, real UDP on
loopback, the in-core controller compensating gravity, the eye rendered in the core) answer each
other STATE by STATE. The emulated hand (a spring-damper at the tip, the emulator's own) pushes
the tip into the retina or pulls it into the lens.

Verdicts by counts and by the emulator's truth, not by wall clock: at equilibrium the force the
hand feels back (the emulator's truth log of the hand's force) is ``force_gain x k x delta``
within 5 %, ``delta`` the true penetration from the truth joints by the Python model (not the
core's); the penetration stays below the hand's bound; the lens fixture holds the tip within the
depth its stiffness allows, and without it the same hand reaches the lens' centre.

The plant has no Coulomb friction and no elasticity here (its viscous loss stays): a friction
dead band would let the equilibrium lie anywhere inside it, and the 5 % verdict is the contact's.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest
from arash_control.control.controller import InCoreController
from arash_driver.native_model import native_model
from arash_dynamics.eye_config import EyeConfig, Fixtures
from arash_driver.eye_settings import eye_settings
from arash_control.training.hands import initial_pose, minimum_jerk
from arash_driver import _native
from arash_driver.plant import PlantOptions, native_plant
from arash_driver.settings import DriverSettings, core_config
from arash_dynamics.model import ConsoleModel

MODEL = ConsoleModel.load("identified")  # the plant's truth: gravity compensated exactly
EYE = EyeConfig.load(mechanism=MODEL.mechanism)
POSE = initial_pose()
HAND_K, HAND_B = 300.0, 3.0  # N/m, N s/m: the hands' stiffness (config/hands.yaml's order)
APPROACH_S, HOLD_S, LENS_HOLD_S, SETTLED_S = 1.0, 1.5, 5.0, 0.5
PERIOD = 0.001
KIND = _native.RequestKind


def hand_table(target: np.ndarray, hold: float = HOLD_S) -> np.ndarray:
    """The hand's tip targets every 1 ms: minimum jerk from the resting tip to ``target``, held
    ``hold`` s."""
    start = MODEL.tip_position(POSE)
    t = np.arange(int((APPROACH_S + hold) / PERIOD)) * PERIOD
    s = minimum_jerk(t / APPROACH_S)[:, None]
    return np.ascontiguousarray(start + s * (target - start))


def run(settings, table: np.ndarray) -> dict[str, np.ndarray]:
    """One lock-step run: the core (gravity mode, the eye when ``settings``) against the
    emulator with the hand playing ``table``. Returns the truth rows after the amplifiers came on
    and the core's sample records."""
    ticks = table.shape[0] + 400  # the enable hand-shake and a little slack
    options = _native.emulator.EmulatorOptions()
    options.port = 0
    options.lockstep = True
    options.max_ticks = ticks
    options.truth_rows = True
    options.hold_until_enabled = True
    options.set_hand(HAND_K, HAND_B, table, PERIOD, 0, 0.0)
    plant = native_plant(
        PlantOptions(coulomb=False, elasticity=False, truth_params="identified"),
        initial_pose=POSE,
        model=MODEL,
    )
    emulator = _native.emulator.Emulator(options, plant)
    port = emulator.bind()
    driver = DriverSettings.from_parameters(
        {
            "board_port": port,
            "lockstep": True,
            "core_priority": 0,
            "lock_memory": False,
            "link_timeout": 5.0,
        }
    )
    controller = InCoreController(
        send=lambda *_: (True, ""),
        follow=lambda *_: True,
        model=MODEL,
        mode="gravity",
        friction_feedforward=False,
    )
    core = _native.Core(core_config(driver), *controller.core_arguments())
    if settings is not None:
        core.set_renderer(native_model(MODEL), settings)
    ring = core.add_sample_consumer(1 << 16)
    core.start()
    emulator.start()
    truth, batches = [], []
    try:
        assert core.call(KIND.ACTIVATE, b"", 5.0)[0]
        deadline = time.monotonic() + 30.0
        while not core.call(KIND.ENABLE, b"", 5.0)[0]:
            assert time.monotonic() < deadline, "the core never enabled"
            time.sleep(0.01)
        deadline = time.monotonic() + 600.0  # lock-step: as long as the machine needs
        while not emulator.finished:
            assert time.monotonic() < deadline
            truth += emulator.pop_truth(4096)
            batches.append(core.take_samples(ring, 4096, 0.05))
        emulator.join()
        truth += emulator.pop_truth(1 << 16)
    finally:
        emulator.request_stop()
        emulator.join()
        core.stop()
    batches.append(core.take_samples(ring, 1 << 16, 0.0))
    rows = np.array(truth, dtype=float)
    enabled = rows[:, 20].astype(int) & 1 != 0  # STATUS_ENABLED
    first = int(np.argmax(enabled))
    stats = emulator.stats()
    assert stats["lockstep_timeouts"] == 0 and core.stats()["lockstep_timeouts"] == 0
    samples = [b for b in batches if len(b)]
    return {
        "q": rows[first:, 3:6],
        "hand_force": rows[first:, 23:26],
        "eye_rendered": np.concatenate([b.eye_rendered for b in samples]),
        "rendered_force": np.concatenate([b.rendered_force for b in samples]),
        "stats": core.stats(),
        "last_batch": samples[-1],
    }


def penetration(q: np.ndarray) -> np.ndarray:
    """The true penetration [m] of each row's tip (Python model, retina over its cap)."""
    tips = np.array([MODEL.tip_position(row) for row in q])
    r = np.linalg.norm(tips - EYE.centre, axis=1)
    return np.maximum(0.0, r - EYE.radius)


def retina_target() -> np.ndarray:
    """2 mm beyond the retina, along the insertion direction (the posterior wall, over the cap)."""
    return EYE.centre + (EYE.radius + 0.002) * EYE.insertion_direction


@pytest.mark.parametrize(
    "gain_factor",
    [
        1.0,
        # The issue asks for twice the gain. At 10 kN/m the contact limit-cycles (about 33 Hz,
        # 150 um peak to peak, bouncing off the retina): the board applies a COMMAND from the
        # tick after its STATE, a delay of about 1.5 ticks with the hold, and a sampled wall
        # with such a delay is passive only while K < B / (1.5 T), B = 8.6 N s/m of the d axis'
        # viscous loss + the hand's 3 N s/m: about 7.7 kN/m (at 1.5x, 7.5 kN/m, a ripple of
        # 5 um and 1.2 % of the force remains).
        # docs/eye.md's 2 B / T = 17 kN/m leaves the delay out. Strict: it fails the day the
        # contact is made passive at twice the gain (a virtual coupling or passivity observer).
        pytest.param(
            2.0,
            marks=pytest.mark.xfail(strict=True, reason="the one-tick delay's passivity bound"),
        ),
    ],
)
def test_pushing_into_the_retina_feels_gain_times_stiffness_times_penetration(gain_factor):
    eye = replace(EYE, force_gain=EYE.force_gain * gain_factor)
    settings = eye_settings(eye, Fixtures(lens=True, no_fly=False))
    out = run(settings, hand_table(retina_target()))
    k = eye.force_gain * eye.retina_stiffness  # N/m at the tip
    settled = slice(-int(SETTLED_S / PERIOD), None)
    delta = penetration(out["q"])
    felt = np.linalg.norm(
        out["hand_force"], axis=1
    )  # the hand pushes as hard as it is pushed back
    # equilibrium: the hand's force is k delta within 5 %
    expected = k * delta[settled]
    off = np.abs(felt[settled] - expected) - 0.05 * expected
    assert np.all(off <= 0.0), (off.max(), expected.min())
    # no chatter: the settled force is steady (its spread below 1 % of its mean)
    assert np.ptp(felt[settled]) <= 0.01 * felt[settled].mean(), np.ptp(felt[settled])
    # penetration bounded by the hand: its spring fully stretched to the target (2 mm) against
    # the wall alone, with 10 % for the approach's dynamics
    bound = HAND_K * 0.002 / k
    assert delta.max() <= 1.1 * bound, (delta.max(), bound)
    assert delta[settled].mean() > 0.5 * bound  # it did press into the retina
    # every sample was rendered, and the core's rendered force is below the clip
    assert out["eye_rendered"].all()
    assert np.linalg.norm(out["rendered_force"], axis=1).max() <= eye.force_clip + 1e-12
    assert out["stats"]["commands_sent"]["control"] > 2000
    # the wrenches as published and recorded: WrenchStamped CDR that rclpy reads back
    from geometry_msgs.msg import WrenchStamped
    from rclpy.serialization import deserialize_message

    batch = out["last_batch"]
    for which, column in (("tissue", batch.tissue_force), ("rendered", batch.rendered_force)):
        for data, stamp, force in zip(batch.eye_wrench_cdr(which), batch.stamp_ns, column):
            message = deserialize_message(data, WrenchStamped)
            assert message.header.frame_id == "base"
            assert message.header.stamp.sec * 10**9 + message.header.stamp.nanosec == stamp
            f = message.wrench.force
            assert [f.x, f.y, f.z] == list(force)
            t = message.wrench.torque
            assert [t.x, t.y, t.z] == [0.0, 0.0, 0.0]


def test_without_the_eye_the_hand_goes_through_the_retina():
    """The same push with no renderer: nothing stops the tip short of the hand's target (the
    verdict above can fail)."""
    out = run(None, hand_table(retina_target()))
    delta = penetration(out["q"])
    assert delta[-200:].mean() > 0.0018
    assert not out["eye_rendered"].any()


@pytest.mark.parametrize("lens", [True, False])
def test_the_lens_fixture_holds(lens):
    assert np.linalg.norm(EYE.lens_centre - EYE.port) < 0.016  # within d's reach
    MODEL.inverse_kinematics(EYE.lens_centre)  # raises WorkspaceError if unreachable
    settings = eye_settings(EYE, Fixtures(lens=lens, no_fly=False))
    # sideways the tip moves by turning phi and psi about the RCM, a few mm away: their viscous
    # loss is large at the tip, and the hand takes seconds to get there
    out = run(settings, hand_table(EYE.lens_centre, hold=LENS_HOLD_S))
    tips = np.array([MODEL.tip_position(row) for row in out["q"]])
    depth = EYE.lens_radius - np.linalg.norm(tips - EYE.lens_centre, axis=1)  # > 0: inside
    settled = slice(-int(SETTLED_S / PERIOD), None)
    if not lens:
        assert depth[settled].mean() > 0.95 * EYE.lens_radius  # the hand reaches the centre
        return
    k_f, r_l = EYE.fixture_stiffness, EYE.lens_radius
    allowed = HAND_K * r_l / (HAND_K + k_f)  # the equilibrium of the two springs
    assert depth.max() <= 1.1 * allowed, (depth.max(), allowed)
    assert depth[settled].mean() > 0.5 * allowed  # the hand did pull it into the region
    felt = np.linalg.norm(out["hand_force"], axis=1)[settled]
    ratio = felt / (k_f * depth[settled])
    assert np.all(np.abs(ratio - 1.0) <= 0.05), (ratio.min(), ratio.max())
