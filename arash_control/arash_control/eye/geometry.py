"""The eye in the console's base frame: globe, retina, lens. Pure numpy, no rclpy.

The port (the sclerotomy) is the console's RCM. The globe is a sphere (centre ``c``, radius
``R``, config/eye.yaml ``globe``); the retina its inner surface within ``cap_half_angle`` of the
posterior pole ``c - R a`` (``a`` the anterior axis); the lens a forbidden sphere (centre
``c + (R - depth) a``, radius ``r_L``). For a tip at ``p`` (docs/eye.md#the-frame):

- ``r = |p - c|``; the wall distance ``s = R - r`` (> 0 inside the globe, < 0 beyond the wall);
- the outward normal ``n = (p - c) / r`` (at the centre itself, where it is undefined, the
  posterior axis ``-a``);
- the retina angle ``beta = angle(p - c, -a)``; the tip is over the retina when
  ``beta <= cap_half_angle``;
- the penetration ``delta = max(0, r - R)`` over the retina, 0 elsewhere (beyond the wall
  outside the retina the tip has left the eye through the port: no tissue);
- the lens distance ``s_L = |p - c_L| - r_L`` (> 0 outside the lens) and its outward normal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from arash_dynamics.eye_config import EyeConfig

#: Below this distance [m] from a centre a normal is undefined and the fallback is used.
_CENTRE_EPSILON = 1e-12


@dataclass(frozen=True)
class TipGeometry:
    """Where a tip point lies in the eye (module docstring; SI units, base frame)."""

    r: float  #: distance from the globe's centre [m]
    wall_distance: float  #: R - r [m]: > 0 inside the globe
    normal: np.ndarray  #: outward unit normal of the globe at the tip's direction
    retina_angle: float  #: [rad] from the posterior pole
    over_retina: bool  #: retina_angle <= cap_half_angle
    penetration: float  #: [m] into the retina (0 when not over it or inside the globe)
    lens_distance: float  #: |p - c_L| - r_L [m]: < 0 inside the lens' forbidden sphere
    lens_normal: np.ndarray  #: outward unit normal of the lens' sphere


def tip_geometry(eye: EyeConfig, p: np.ndarray) -> TipGeometry:
    """The geometry of the tip point ``p`` [m, base frame] (module docstring)."""
    p = np.asarray(p, dtype=float)
    offset = p - eye.centre
    r = float(np.linalg.norm(offset))
    posterior = -eye.anterior_axis
    normal = offset / r if r > _CENTRE_EPSILON else posterior.copy()
    cosine = float(np.dot(normal, posterior))
    retina_angle = math.acos(max(-1.0, min(1.0, cosine)))
    over = retina_angle <= eye.retina_cap_half_angle
    to_lens = p - eye.lens_centre
    lens_r = float(np.linalg.norm(to_lens))
    lens_normal = to_lens / lens_r if lens_r > _CENTRE_EPSILON else eye.anterior_axis.copy()
    return TipGeometry(
        r=r,
        wall_distance=eye.radius - r,
        normal=normal,
        retina_angle=retina_angle,
        over_retina=over,
        penetration=max(0.0, r - eye.radius) if over else 0.0,
        lens_distance=lens_r - eye.lens_radius,
        lens_normal=lens_normal,
    )


def tip_geometry_many(eye: EyeConfig, points: np.ndarray) -> dict[str, np.ndarray]:
    """:func:`tip_geometry` of ``points`` (n, 3) at once: arrays ``r``, ``wall_distance``,
    ``retina_angle``, ``over_retina``, ``penetration``, ``lens_distance`` (n,)."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    offset = points - eye.centre
    r = np.linalg.norm(offset, axis=1)
    posterior = -eye.anterior_axis
    safe = np.where(r > _CENTRE_EPSILON, r, 1.0)
    cosine = np.where(r > _CENTRE_EPSILON, offset @ posterior / safe, 1.0)
    angle = np.arccos(np.clip(cosine, -1.0, 1.0))
    over = angle <= eye.retina_cap_half_angle
    return {
        "r": r,
        "wall_distance": eye.radius - r,
        "retina_angle": angle,
        "over_retina": over,
        "penetration": np.where(over, np.maximum(0.0, r - eye.radius), 0.0),
        "lens_distance": np.linalg.norm(points - eye.lens_centre, axis=1) - eye.lens_radius,
    }
