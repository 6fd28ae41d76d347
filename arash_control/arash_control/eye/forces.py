"""The virtual eye's force law: the oracle of the native rendering. Pure numpy, no rclpy.

Phase 2 renders this law in the native core at 1 kHz (``arash_driver/native/control/
eye_render.cpp``, every answered STATE); this module is its Python twin, the oracle the native
rendering is tested against (test/eye/test_eye_native_render.py; one rule, two implementations:
this one is the reference, not a second production path; scoring uses it on recorded states). Everything is a pure function of ``(q, qd, config)`` in SI units,
base frame, at the tool tip (docs/eye.md#the-force-law):

- tip ``p`` and velocity ``v = Jv qd`` from the model's forward kinematics and Jacobian;
- tissue force (the force the retina puts on the tool), over the retina with penetration
  ``delta > 0`` (:mod:`.geometry`): ``F_t = max(0, k delta + b delta_dot) (-n)``, ``n`` the
  globe's outward normal, ``delta_dot = v . n``; ``k = retina.stiffness``, ``b = retina.damping``.
  Unilateral: the retina pushes, never pulls (a tool withdrawn fast feels no suction);
- virtual fixtures (forces the console adds, not tissue), each on or off per task, with
  ``k_f = fixtures.stiffness``, ``b_f = fixtures.damping``:
  lens: inside the forbidden sphere by ``e = -s_L > 0``: ``max(0, k_f e + b_f e_dot) n_L``;
  no-fly: over the retina within ``m = fixtures.no_fly_margin`` of the wall,
  ``e = m - (R - r) > 0``: ``max(0, k_f e + b_f e_dot) (-n)``;
- the retina as rendered ``F_p``: the tissue law at the penetration predicted
  ``h = render.prediction_horizon`` ahead, ``max(0, k (delta + ahead) + b delta_dot) (-n)``
  while ``delta > 0``, ``ahead`` Newton's quadratic through the last three STATEs' distances
  ``r`` evaluated ``h`` after this one (:func:`radial_prediction`; the board applies a COMMAND
  a tick after its STATE and holds it a tick: the prediction compensates that known delay,
  docs/eye.md "Stability"; at rest ``F_p = F_t``). The one input beyond ``(q, qd)``: the two
  STATEs before, their distance and tick time (``previous``);
- rendered force ``F_r = clip(force_gain F_p + F_fixtures, force_clip)`` (the norm clipped,
  the direction kept);
- joint efforts ``tau = J^T [F_r; 0]`` (the Jacobian transpose of the model's geometric Jacobian,
  the wrench a pure force at the tip), which phase 2 adds to the controller's effort before the
  safety path (the rated limits and guards bound the sum).

The tissue wrench is what is logged (unscaled); the rendered wrench is what the console renders.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from arash_dynamics.model import ConsoleModel, joint_vector

from arash_dynamics.eye_config import EyeConfig, Fixtures
from .geometry import TipGeometry, tip_geometry


@dataclass(frozen=True)
class EyeForces:
    """The rendering of one state (SI units, base frame, at the tool tip)."""

    tip: np.ndarray  #: tip position [m]
    tip_velocity: np.ndarray  #: tip linear velocity [m/s]
    geometry: TipGeometry
    tissue_wrench: np.ndarray  #: (6,) [N, N m]: force the tissue puts on the tool, unscaled
    retina_force: np.ndarray  #: (3,) [N]: the tissue law at the predicted penetration, unscaled
    radial_rate: float  #: (r - r_1) / dt_1 [m/s] from the previous STATE (0: none)
    radial_acceleration: float  #: twice the second divided difference [m/s^2] (0: < 3 STATEs)
    predicted_penetration: float  #: delta + ahead [m] while delta > 0, else 0
    fixture_force: np.ndarray  #: (3,) [N]: the fixtures' force (already at the console's scale)
    rendered_wrench: np.ndarray  #: (6,) [N, N m]: clip(gain retina + fixtures)
    joint_effort: np.ndarray  #: (3,) [N m, N m, N]: J^T rendered_wrench
    clipped: bool  #: the rendered force's norm reached force_clip


def _spring_damper(stiffness: float, damping: float, depth: float, rate: float) -> float:
    """``max(0, k depth + b rate)``: a unilateral spring-damper's force magnitude [N]."""
    return max(0.0, stiffness * depth + damping * rate)


def tissue_force(eye: EyeConfig, geometry: TipGeometry, v: np.ndarray) -> np.ndarray:
    """Force [N] (3,) of the retina on the tool at a tip with ``geometry`` moving at ``v``."""
    if geometry.penetration <= 0.0:
        return np.zeros(3)
    rate = float(np.dot(v, geometry.normal))  # d delta / dt
    magnitude = _spring_damper(
        eye.retina_stiffness, eye.retina_damping, geometry.penetration, rate
    )
    return -magnitude * geometry.normal


#: The longest step [ns] between two STATEs the prediction differences (the core's
#: kMaxRateGapNs): ten ticks, eye_config.MAX_PREDICTION_HORIZON.
MAX_RATE_GAP_NS = 10_000_000


def _usable(step_ns: int) -> bool:
    return 0 < step_ns <= MAX_RATE_GAP_NS


def radial_prediction(
    r: float, time_ns: int, previous: Sequence[tuple[float, int]], horizon: float
) -> tuple[float, float, float]:
    """How far the distance ``r`` [m] measured at ``time_ns`` [ns] moves in the next
    ``horizon`` [s]: ``(rate [m/s], acceleration [m/s^2], ahead [m])``.

    ``previous``: the STATEs before, newest first, each ``(r [m], time_ns [ns])`` (two are
    used). Newton's quadratic through the three distances, ``ahead = h f[t0, t1] +
    h (h + dt_1) f[t0, t1, t2]`` (divided differences; on a uniform 1 ms grid with h = 1 ms,
    ``ahead = (r0 - r1) + (r0 - 2 r1 + r2)``); linear with one STATE before, 0 with none; a
    step outside ``(0, MAX_RATE_GAP_NS]`` ends the history there.
    """
    rate = acceleration = ahead = 0.0
    if len(previous) >= 1 and _usable(time_ns - previous[0][1]):
        r1, t1 = previous[0]
        dt1 = float(time_ns - t1) * 1e-9
        rate = (r - r1) / dt1
        ahead = horizon * rate
        if len(previous) >= 2 and _usable(t1 - previous[1][1]):
            r2, t2 = previous[1]
            dt2 = float(t1 - t2) * 1e-9
            second = (rate - (r1 - r2) / dt2) / (dt1 + dt2)
            acceleration = 2.0 * second
            ahead += horizon * (horizon + dt1) * second
    return rate, acceleration, ahead


def retina_force(
    eye: EyeConfig, geometry: TipGeometry, v: np.ndarray, ahead: float
) -> tuple[np.ndarray, float]:
    """The retina as rendered: ``(force [N] (3,), predicted penetration [m])``, unscaled.

    The tissue law at the penetration predicted ``ahead`` [m] further (:func:`radial_prediction`
    over ``eye.prediction_horizon``), ``max(0, k (delta + ahead) + b delta_dot) (-n)``, while
    the measured ``delta > 0`` (the contact's onset stays the measured wall; off contact
    ``(0, 0.0)``). At rest (``ahead = 0``) it equals :func:`tissue_force`.
    """
    if geometry.penetration <= 0.0:
        return np.zeros(3), 0.0
    rate = float(np.dot(v, geometry.normal))  # d delta / dt (the driver's filtered velocity)
    predicted = geometry.penetration + ahead
    magnitude = _spring_damper(eye.retina_stiffness, eye.retina_damping, predicted, rate)
    return -magnitude * geometry.normal, predicted


def fixture_force(
    eye: EyeConfig, fixtures: Fixtures, geometry: TipGeometry, v: np.ndarray
) -> np.ndarray:
    """Force [N] (3,) of the virtual fixtures switched on in ``fixtures``."""
    force = np.zeros(3)
    k, b = eye.fixture_stiffness, eye.fixture_damping
    if fixtures.lens and geometry.lens_distance < 0.0:
        # depth rate: moving inward (against the outward normal) deepens
        rate = -float(np.dot(v, geometry.lens_normal))
        force += _spring_damper(k, b, -geometry.lens_distance, rate) * geometry.lens_normal
    if fixtures.no_fly and geometry.over_retina:
        depth = eye.no_fly_margin - geometry.wall_distance
        if depth > 0.0:
            rate = float(np.dot(v, geometry.normal))
            force -= _spring_damper(k, b, depth, rate) * geometry.normal
    return force


def clip_norm(force: np.ndarray, limit: float) -> tuple[np.ndarray, bool]:
    """``force`` scaled down to norm ``limit`` if above it: ``(force, clipped)``."""
    norm = float(np.linalg.norm(force))
    if norm > limit:
        return force * (limit / norm), True
    return force, False


def render(
    model: ConsoleModel,
    eye: EyeConfig,
    fixtures: Fixtures,
    q,
    qd,
    time_ns: int = 0,
    previous: Sequence[tuple[float, int]] = (),
) -> EyeForces:
    """The eye's forces at the joint state ``(q, qd)`` (module docstring): the oracle.

    ``time_ns``: when the state was measured (the board's tick time) [ns]; ``previous``: the
    STATEs before it, newest first, each ``(geometry.r [m], time_ns [ns])``, for the prediction
    (:func:`radial_prediction`); empty (a state alone): no prediction.

    Raises:
        ModelInputError: ``q`` or ``qd`` malformed (shape, non-finite).
    """
    qd = joint_vector(qd, "qd")
    tip, _, jacobian = model.forward_kinematics_and_jacobian(q)
    v = jacobian[:3] @ qd
    geometry = tip_geometry(eye, tip)
    tissue = tissue_force(eye, geometry, v)
    rate_r, acceleration_r, ahead = radial_prediction(
        geometry.r, time_ns, previous, eye.prediction_horizon
    )
    retina, predicted = retina_force(eye, geometry, v, ahead)
    fixture = fixture_force(eye, fixtures, geometry, v)
    rendered, clipped = clip_norm(eye.force_gain * retina + fixture, eye.force_clip)
    rendered_wrench = np.concatenate([rendered, np.zeros(3)])
    return EyeForces(
        tip=tip,
        tip_velocity=v,
        geometry=geometry,
        tissue_wrench=np.concatenate([tissue, np.zeros(3)]),
        retina_force=retina,
        radial_rate=rate_r,
        radial_acceleration=acceleration_r,
        predicted_penetration=predicted,
        fixture_force=fixture,
        rendered_wrench=rendered_wrench,
        joint_effort=jacobian.T @ rendered_wrench,
        clipped=clipped,
    )
