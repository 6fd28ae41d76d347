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
- rendered force ``F_r = clip(force_gain F_t + F_fixtures, force_clip)`` (the norm clipped,
  the direction kept);
- joint efforts ``tau = J^T [F_r; 0]`` (the Jacobian transpose of the model's geometric Jacobian,
  the wrench a pure force at the tip), which phase 2 adds to the controller's effort before the
  safety path (the rated limits and guards bound the sum).

The tissue wrench is what is logged (unscaled); the rendered wrench is what the console renders.
"""

from __future__ import annotations

from dataclasses import dataclass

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
    fixture_force: np.ndarray  #: (3,) [N]: the fixtures' force (already at the console's scale)
    rendered_wrench: np.ndarray  #: (6,) [N, N m]: clip(gain tissue + fixtures)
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


def render(model: ConsoleModel, eye: EyeConfig, fixtures: Fixtures, q, qd) -> EyeForces:
    """The eye's forces at the joint state ``(q, qd)`` (module docstring): the oracle.

    Raises:
        ModelInputError: ``q`` or ``qd`` malformed (shape, non-finite).
    """
    qd = joint_vector(qd, "qd")
    tip, _, jacobian = model.forward_kinematics_and_jacobian(q)
    v = jacobian[:3] @ qd
    geometry = tip_geometry(eye, tip)
    tissue = tissue_force(eye, geometry, v)
    fixture = fixture_force(eye, fixtures, geometry, v)
    rendered, clipped = clip_norm(eye.force_gain * tissue + fixture, eye.force_clip)
    rendered_wrench = np.concatenate([rendered, np.zeros(3)])
    return EyeForces(
        tip=tip,
        tip_velocity=v,
        geometry=geometry,
        tissue_wrench=np.concatenate([tissue, np.zeros(3)]),
        fixture_force=fixture,
        rendered_wrench=rendered_wrench,
        joint_effort=jacobian.T @ rendered_wrench,
        clipped=clipped,
    )
