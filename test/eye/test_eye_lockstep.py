"""The virtual eye in closed loop, lock-step: the emulated console (the native emulator's physics
and board, in a thread of this process) and the driver's real-time core (its thread, real UDP on
loopback, the in-core controller compensating gravity, the eye rendered in the core) answer each
other STATE by STATE (the harness: arash_control.eye.contact). The emulated hand (a
spring-damper at the tip, the emulator's own) pushes the tip into the retina or pulls it into
the lens.

Verdicts by counts and by the emulator's truth, not by wall clock: at equilibrium the force the
hand feels back (the emulator's truth log of the hand's force) is ``force_gain x k x delta``
within 5 %, ``delta`` the true penetration from the truth joints by the Python model (not the
core's), at the configured gain and at twice it; the settled force has no chatter (its spread,
and its spectrum above the hand's band); the penetration stays below the hand's bound; the lens
fixture holds the tip within the depth its stiffness allows, and without it the same hand
reaches the lens' centre.

The plant has no Coulomb friction and no elasticity here (its viscous loss stays): a friction
dead band would let the equilibrium lie anywhere inside it, and the 5 % verdict is the contact's.
"""

from __future__ import annotations

import numpy as np
import pytest
from arash_control.eye.contact import (
    HAND_BAND_HZ,
    HAND_STIFFNESS,
    SETTLED_S,
    PERIOD,
    hand_table,
    penetration,
    retina_push,
    retina_target,
    run_lockstep,
)
from arash_dynamics.eye_config import EyeConfig, Fixtures
from arash_driver.eye_settings import eye_settings
from arash_dynamics.model import ConsoleModel

MODEL = ConsoleModel.load("identified")  # the plant's truth: gravity compensated exactly
EYE = EyeConfig.load(mechanism=MODEL.mechanism)
LENS_HOLD_S = 5.0
#: No chatter: the felt force's largest spectral amplitude above HAND_BAND_HZ (20 Hz) is below
#: this fraction of the static force. Measured (eye_benchmark --contact, docs/eye.md "Stability"):
#: 0.064 % at the gain, 0.18 % at twice it; the measured law at twice the gain (h = 0) 23 %.
CHATTER_FRACTION = 0.005


def run(settings, table: np.ndarray) -> dict:
    return run_lockstep(settings, table, MODEL)


@pytest.mark.parametrize("gain_factor", [1.0, 2.0])
def test_pushing_into_the_retina_feels_gain_times_stiffness_times_penetration(gain_factor):
    figures, out, eye = retina_push(gain_factor, model=MODEL, eye=EYE)
    # equilibrium: the hand's force is k delta within 5 %
    assert figures.force_error <= 0.05, figures
    # no chatter: the settled force is steady (its spread below 1 % of its mean) and has no
    # peak above the hand's band
    assert figures.spread <= 0.01, figures
    assert figures.peak_fraction <= CHATTER_FRACTION, figures
    # penetration bounded by the hand: its spring fully stretched to the target (2 mm) against
    # the wall alone, with 10 % for the approach's dynamics
    assert figures.max_penetration <= 1.1 * figures.penetration_bound, figures
    assert figures.settled_penetration > 0.5 * figures.penetration_bound  # it did press in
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


@pytest.mark.slow
def test_without_the_prediction_twice_the_gain_chatters():
    """The verdicts above can fail: at twice the gain with the prediction off (the rendering
    before issue 24's stabilisation) the contact limit-cycles above the hand's band, the board's
    delay acting as a negative damping K h (docs/eye.md "Stability")."""
    figures, _, _ = retina_push(2.0, prediction_horizon=0.0, model=MODEL, eye=EYE)
    assert figures.peak_frequency > HAND_BAND_HZ
    assert figures.peak_fraction > 5 * CHATTER_FRACTION, figures
    assert figures.spread > 0.01, figures


def test_without_the_eye_the_hand_goes_through_the_retina():
    """The same push with no renderer: nothing stops the tip short of the hand's target (the
    verdict above can fail)."""
    out = run(None, hand_table(MODEL, retina_target(EYE)))
    delta = penetration(MODEL, EYE, out["q"])
    assert delta[-200:].mean() > 0.0018
    assert not out["eye_rendered"].any()


@pytest.mark.parametrize("lens", [True, False])
def test_the_lens_fixture_holds(lens):
    assert np.linalg.norm(EYE.lens_centre - EYE.port) < 0.016  # within d's reach
    MODEL.inverse_kinematics(EYE.lens_centre)  # raises WorkspaceError if unreachable
    settings = eye_settings(EYE, Fixtures(lens=lens, no_fly=False))
    # sideways the tip moves by turning phi and psi about the RCM, a few mm away: their viscous
    # loss is large at the tip, and the hand takes seconds to get there
    out = run(settings, hand_table(MODEL, EYE.lens_centre, hold=LENS_HOLD_S))
    tips = np.array([MODEL.tip_position(row) for row in out["q"]])
    depth = EYE.lens_radius - np.linalg.norm(tips - EYE.lens_centre, axis=1)  # > 0: inside
    settled = slice(-int(SETTLED_S / PERIOD), None)
    if not lens:
        assert depth[settled].mean() > 0.95 * EYE.lens_radius  # the hand reaches the centre
        return
    k_f, r_l = EYE.fixture_stiffness, EYE.lens_radius
    allowed = HAND_STIFFNESS * r_l / (HAND_STIFFNESS + k_f)  # the equilibrium of the two springs
    assert depth.max() <= 1.1 * allowed, (depth.max(), allowed)
    assert depth[settled].mean() > 0.5 * allowed  # the hand did pull it into the region
    felt = np.linalg.norm(out["hand_force"], axis=1)[settled]
    ratio = felt / (k_f * depth[settled])
    assert np.all(np.abs(ratio - 1.0) <= 0.05), (ratio.min(), ratio.max())
