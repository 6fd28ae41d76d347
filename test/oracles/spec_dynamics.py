"""Independent reference implementation of the console's rigid-body dynamics (test side only).

Written straight from ``docs/spec/mechanism.md`` ("The eight rigid bodies", eqs. 12a-12c of the
paper), to check the Pinocchio model of ``arash_dynamics.model`` against something that shares
none of its code: it reads the raw YAML of ``config/mechanism.yaml`` itself (no
``arash_dynamics.config``), builds every body's pose from the spec's body table, writes the
per-body Jacobians out analytically, and sums

- eq. 12a: ``M = sum_i (Jv_i^T m_i Jv_i + Jw_i^T R_i I_i R_i^T Jw_i)``,
- eq. 12b: ``C_ij = sum_k 1/2 (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) qd_k`` with ``dM/dq_k`` by
  complex-step differentiation (exact to rounding: ``Im M(q + i h e_k) / h``, no subtraction),
- eq. 12c: ``g = -sum_i m_i Jv_i^T g_M`` with ``g_M = Ry(theta)^T [-g0, 0, 0]``.

Everything is in the mechanism frame M (origin on the phi axis; offsets along that axis drop
out). Only numpy and PyYAML. Joint order ``[phi, psi, d]``, SI units.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[2]
MECHANISM_YAML = REPO / "config" / "mechanism.yaml"

_EZ = np.array([0.0, 0.0, 1.0])
_EY = np.array([0.0, 1.0, 0.0])
_COMPLEX_STEP = 1e-30


def rz(angle):
    """Elementary rotation about z; works for real and complex angles (complex step)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0 * c], [s, c, 0.0 * c], [0.0 * c, 0.0 * c, 1.0 + 0.0 * c]])


def ry(angle):
    """Elementary rotation about y; works for real and complex angles."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0 * c, s], [0.0 * c, 1.0 + 0.0 * c, 0.0 * c], [-s, 0.0 * c, c]])


def ry_prime(angle):
    """d Ry(a) / da."""
    c, s = np.cos(angle), np.sin(angle)
    z = 0.0 * c
    return np.array([[-s, z, c], [z, z, z], [-c, z, -s]])


@dataclass(frozen=True)
class SpecBody:
    """One row of the spec's body table, in the yoke frame (after ``Rz(phi)``).

    Centre of mass ``v = Ry(psi + beta) a + b (+ d Ry(psi+alpha) e_z if slides)``; orientation
    ``Rz(phi) Ry(psi + beta)`` if ``turns`` else ``Rz(phi)``.
    """

    name: str
    mass: float
    inertia: np.ndarray  # about the centre of mass, body frame
    turns: bool
    beta: float
    a: np.ndarray
    b: np.ndarray
    slides: bool


class SpecDynamics:
    """M, C, g of eqs. 12a-12c for one parameter set, from the spec's body table."""

    def __init__(self, mechanism_raw: dict, params_raw: dict):
        geo = mechanism_raw["geometry"]
        self.theta = float(geo["theta"])
        self.alpha = float(geo["alpha"])
        l5, lx46, lz46 = float(geo["l5"]), float(geo["lx46"]), float(geo["lz46"])
        self.gravity_m = ry(self.theta).T @ np.array([-float(mechanism_raw["gravity"]), 0.0, 0.0])
        bodies_raw, psi0 = _resolve(mechanism_raw, params_raw)
        self.psi0 = psi0
        rho = [np.array(b["com"], dtype=float) for b in bodies_raw]
        zero = np.zeros(3)
        x5 = np.array([l5, 0.0, 0.0])
        # (turns, beta, a, b, slides): the spec's table, body by body.
        table = [
            (True, psi0, rho[0], zero, False),  # 0: R = Rz Ry(psi+psi0), c = R rho0
            (False, 0.0, zero, rho[1], False),  # 1: R = Rz, c = R rho1
            (True, 0.0, rho[2], zero, False),  # 2: R = Rz Ry(psi), c = R rho2
            (True, 0.0, rho[3], zero, False),  # 3: same
            (False, 0.0, x5, rho[4], False),  # 4: c = Rz (Ry(psi) [l5,0,0] + rho4)
            (
                False,
                0.0,
                np.array([lx46, 0.0, lz46]),
                rho[5],
                False,
            ),  # 5: c = Rz (Ry(psi) [lx46,0,lz46] + rho5)
            (True, 0.0, x5 + rho[6], zero, False),  # 6: c = R ([l5,0,0] + rho6)
            (True, 0.0, x5 + rho[7], zero, True),  # 7: c = R ([l5,0,0] + rho7) + d u
        ]
        self.bodies = tuple(
            SpecBody(
                name=str(raw["name"]),
                mass=float(raw["mass"]),
                inertia=_tensor(raw["inertia"]),
                turns=turns,
                beta=beta,
                a=a,
                b=b,
                slides=slides,
            )
            for raw, (turns, beta, a, b, slides) in zip(bodies_raw, table)
        )

    @classmethod
    def load(
        cls, params: str = "cad", mechanism_path: str | Path = MECHANISM_YAML
    ) -> "SpecDynamics":
        """A set of ``mechanism.yaml`` by name, or a parameter file by path (same layout)."""
        mechanism_raw = yaml.safe_load(Path(mechanism_path).read_text(encoding="utf-8"))
        sets = mechanism_raw["parameter_sets"]
        params_raw = (
            sets[params]
            if params in sets
            else yaml.safe_load(Path(params).read_text(encoding="utf-8"))
        )
        return cls(mechanism_raw, params_raw)

    # ------------------------------------------------------------------ per-body kinematics
    def body_kinematics(self, body: SpecBody, q):
        """Centre of mass c (3,), orientation R (3, 3), Jv (3, 3), Jw (3, 3), all in frame M."""
        phi, psi, d = q[0], q[1], q[2]
        rot_z = rz(phi)
        v = ry(psi + body.beta) @ body.a + body.b
        dv_dpsi = ry_prime(psi + body.beta) @ body.a
        dv_dd = 0.0 * v
        if body.slides:
            axis = ry(psi + self.alpha) @ _EZ
            v = v + d * axis
            dv_dpsi = dv_dpsi + d * (ry_prime(psi + self.alpha) @ _EZ)
            dv_dd = axis
        ez_cross_v = np.array([-v[1], v[0], 0.0 * v[0]])
        jv = np.column_stack([rot_z @ ez_cross_v, rot_z @ dv_dpsi, rot_z @ dv_dd])
        zero = 0.0 * v
        if body.turns:
            rotation = rot_z @ ry(psi + body.beta)
            jw = np.column_stack([_EZ + zero, rot_z @ _EY, zero])
        else:
            rotation = rot_z
            jw = np.column_stack([_EZ + zero, zero, zero])
        return rot_z @ v, rotation, jv, jw

    # ------------------------------------------------------------------ eqs. 12a-12c
    def mass_matrix(self, q) -> np.ndarray:
        """Eq. 12a (3, 3); complex ``q`` gives a complex result (for the complex step)."""
        q = np.asarray(q)
        mass = np.zeros((3, 3), dtype=q.dtype)
        for body in self.bodies:
            _, rotation, jv, jw = self.body_kinematics(body, q)
            inertia_m = rotation @ body.inertia @ rotation.T
            mass = mass + body.mass * (jv.T @ jv) + jw.T @ inertia_m @ jw
        return mass

    def mass_matrix_derivatives(self, q) -> np.ndarray:
        """``dM/dq_k`` (3, 3, 3), index ``[k, i, j]``, by complex step."""
        q = np.asarray(q, dtype=float)
        out = np.empty((3, 3, 3))
        for k in range(3):
            shifted = q.astype(complex)
            shifted[k] += 1j * _COMPLEX_STEP
            out[k] = self.mass_matrix(shifted).imag / _COMPLEX_STEP
        return out

    def christoffel(self, q) -> np.ndarray:
        """Christoffel symbols of the first kind ``Gamma[i, j, k]`` (eq. 12b without qd)."""
        dm = self.mass_matrix_derivatives(q)  # [k, i, j]
        dm_ijk = np.transpose(dm, (1, 2, 0))  # dM_ij/dq_k
        dm_ikj = np.transpose(dm, (1, 0, 2))  # dM_ik/dq_j
        dm_jki = np.transpose(dm, (0, 2, 1))  # dM_jk/dq_i, indexed [i, j, k]
        return 0.5 * (dm_ijk + dm_ikj - dm_jki)

    def coriolis_matrix(self, q, qd) -> np.ndarray:
        """Eq. 12b (3, 3)."""
        return self.christoffel(q) @ np.asarray(qd, dtype=float)

    def gravity(self, q) -> np.ndarray:
        """Eq. 12c (3,)."""
        q = np.asarray(q)
        torque = np.zeros(3, dtype=q.dtype)
        for body in self.bodies:
            _, _, jv, _ = self.body_kinematics(body, q)
            torque = torque - body.mass * (jv.T @ self.gravity_m)
        return torque

    def potential_energy(self, q):
        """``V = -sum m_i g_M . c_i`` [J] (zero reference on the phi axis)."""
        q = np.asarray(q)
        energy = 0.0 * q[0]
        for body in self.bodies:
            com, _, _, _ = self.body_kinematics(body, q)
            energy = energy - body.mass * (self.gravity_m @ com)
        return energy

    def inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        """``tau = M qdd + C qd + g`` (eq. 11)."""
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        return (
            self.mass_matrix(q) @ np.asarray(qdd, dtype=float)
            + self.coriolis_matrix(q, qd) @ qd
            + self.gravity(q)
        )

    def dynamics_terms(self, q, qd):
        """``(M, C, g)``."""
        q = np.asarray(q, dtype=float)
        return self.mass_matrix(q), self.coriolis_matrix(q, qd), self.gravity(q)

    def forward_dynamics(self, q, qd, tau) -> np.ndarray:
        """``qdd = M^-1 (tau - C qd - g)``."""
        mass, coriolis, gravity = self.dynamics_terms(q, qd)
        return np.linalg.solve(
            mass, np.asarray(tau, dtype=float) - coriolis @ np.asarray(qd, dtype=float) - gravity
        )


def _tensor(moments: dict) -> np.ndarray:
    """The spec's reading: listed products of inertia enter the tensor negated."""
    ixx, iyy, izz = (float(moments[k]) for k in ("ixx", "iyy", "izz"))
    ixy, ixz, iyz = (float(moments[k]) for k in ("ixy", "ixz", "iyz"))
    return np.array([[ixx, -ixy, -ixz], [-ixy, iyy, -iyz], [-ixz, -iyz, izz]])


def _resolve(mechanism_raw: dict, params_raw: dict) -> tuple[list[dict], float]:
    """Bodies and psi0 of a set, following ``inherits`` (mass and psi0 overrides)."""
    if "inherits" in params_raw:
        parent_bodies, parent_psi0 = _resolve(
            mechanism_raw, mechanism_raw["parameter_sets"][params_raw["inherits"]]
        )
        masses = params_raw.get("masses")
        bodies = [
            {**body, "mass": masses[i]} if masses is not None else dict(body)
            for i, body in enumerate(parent_bodies)
        ]
        return bodies, float(params_raw.get("psi0", parent_psi0))
    return list(params_raw["bodies"]), float(params_raw["psi0"])


_TIP_GEOMETRY: dict[tuple[Path, int, int], tuple[float, float, float]] = {}


def _tip_geometry(mechanism_yaml: Path) -> tuple[float, float, float]:
    """``(theta, alpha, l1 + l2 + l3 + l4)`` of ``mechanism_yaml``'s geometry, parsed once per
    version of the file (its modification time and size): the tests call :func:`spec_tip_pose`
    thousands of times, and the YAML parse (10 ms) was nearly all of each call."""
    stat = mechanism_yaml.stat()
    key = (mechanism_yaml, stat.st_mtime_ns, stat.st_size)
    if key not in _TIP_GEOMETRY:
        geometry = yaml.safe_load(mechanism_yaml.read_text(encoding="utf-8"))["geometry"]
        _TIP_GEOMETRY[key] = (
            geometry["theta"],
            geometry["alpha"],
            geometry["l1"] + geometry["l2"] + geometry["l3"] + geometry["l4"],
        )
    return _TIP_GEOMETRY[key]


def spec_tip_pose(q, mechanism_yaml: Path = MECHANISM_YAML) -> tuple[np.ndarray, np.ndarray]:
    """The instrument tip in the base frame B, straight from the spec (eqs. 1-4): position
    ``Ry(theta) (d u) + l1234 [s_theta, 0, c_theta]`` [m] and orientation
    ``Ry(theta) Rz(phi) Ry(psi + alpha)``, with ``u`` the last column of the latter in M."""
    theta, alpha, l1234 = _tip_geometry(Path(mechanism_yaml))
    phi, psi, d = (float(v) for v in q)
    in_m = rz(phi) @ ry(psi + alpha)
    position = ry(theta) @ (d * in_m @ _EZ) + l1234 * np.array([np.sin(theta), 0.0, np.cos(theta)])
    return position, ry(theta) @ in_m
