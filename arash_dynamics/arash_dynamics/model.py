"""Kinematics and rigid-body dynamics of the console, on Pinocchio. No rclpy.

The Pinocchio model is built from the generated URDF without its mimic tags, i.e. as the
expanded tree of the spec: joints ``[phi, psi, coupler_a, coupler_b, d]`` with the constant map
``q_tree = G q`` (the couplers turn by ``-psi``). Then ``M = G^T M_tree G``,
``C = G^T C_tree G``, ``g = G^T g_tree`` and ``tau = G^T rnea(G q, G qd, G qdd)``; every
routine used is exact on a tree, and ``test/test_dynamics_*.py`` checks the results against an
independent implementation of the paper's eqs. 12a-12c and against physical identities.

Joint order ``[phi, psi, d]``; SI units (rad, m, N m, N); the paper's base frame B (X up) for
every Cartesian quantity.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from .config import JOINT_NAMES, ConsoleConfig, JointLosses, MechanismConfig, ParameterSet
from .urdf import BASE_FRAME, RCM_FRAME, TIP_FRAME, generate_urdf


#: Rounding allowance of the inverse kinematics' workspace check [rad, m] (not a physical limit).
_ROUNDING_MARGIN = 1e-12


class ModelInputError(ValueError):
    """An argument of a model function has the wrong shape or a non-finite value."""


class WorkspaceError(ValueError):
    """A pose or joint vector lies outside the console's workspace."""


class SingularityDistance(NamedTuple):
    """Distance to the singularities of eq. 6 (``det Jv = -d^2 sin(psi+alpha)``)."""

    rcm: float  #: |d| [m]: the RCM singularity is d = 0
    parallelogram: float  #: min_k |psi + alpha - k pi| [rad]


def joint_vector(value, name: str, length: int = 3) -> np.ndarray:
    """Return ``value`` as a finite float array of shape ``(length,)``.

    Raises:
        ModelInputError: naming ``name``, for a wrong shape or a NaN/inf entry.
    """
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ModelInputError(
            f"{name} must be a numeric vector of length {length}: {exc}"
        ) from exc
    if array.shape != (length,):
        raise ModelInputError(f"{name} must have shape ({length},), got {array.shape}")
    # A finite sum proves every entry finite (cheaper than isfinite().all() on the hot path);
    # an overflowing sum of finite entries falls through to the exact check.
    if not math.isfinite(sum(array.tolist())) and not np.isfinite(array).all():
        raise ModelInputError(f"{name} has a non-finite entry: {array.tolist()}")
    return array


@dataclass(frozen=True)
class _TreeMap:
    """``q_tree = G q`` for the expanded tree (mimic joints as independent joints)."""

    matrix: np.ndarray  # (nv_tree, 3)


class ConsoleModel:
    """Kinematics and dynamics of ARASH:ASiST for one parameter set.

    Build it with :meth:`load`. The Pinocchio model and data are built once and reused; an
    instance is therefore not thread-safe (give each thread its own, :meth:`copy`).
    """

    def __init__(self, mechanism: MechanismConfig, params: ParameterSet, urdf_xml: str):
        self.mechanism = mechanism
        self.params = params
        self.urdf_xml = urdf_xml
        self.joint_names = JOINT_NAMES
        geo = mechanism.geometry
        self._theta = geo.theta
        self._alpha = geo.alpha
        self._l1234 = geo.l1234
        self._rcm_tolerance = mechanism.rcm_tolerance
        self.workspace_lower = mechanism.workspace_lower
        self.workspace_upper = mechanism.workspace_upper

        model = pin.buildModelFromXML(urdf_xml)  # mimic tags ignored: the expanded tree
        model.gravity.linear = np.array([0.0, 0.0, -mechanism.gravity])
        self._model = model
        self._data = model.createData()
        self._tree = _TreeMap(self._tree_matrix(model))
        self._G = self._tree.matrix
        self._GT = np.ascontiguousarray(self._G.T)
        self._mass_projection = _upper_projection(self._G)
        self._tip_id = model.getFrameId(TIP_FRAME)
        self._base_id = model.getFrameId(BASE_FRAME)
        self._rcm_id = model.getFrameId(RCM_FRAME)
        # world -> B is a fixed rotation (no translation): B quantities = R_wb^T world quantities.
        pin.framesForwardKinematics(model, self._data, pin.neutral(model))
        self._R_bw = self._data.oMf[self._base_id].rotation.T.copy()
        self._R_bw6 = np.zeros((6, 6))
        self._R_bw6[:3, :3] = self._R_bw
        self._R_bw6[3:, 3:] = self._R_bw

    # ------------------------------------------------------------------ construction
    @classmethod
    def load(
        cls,
        params: str | os.PathLike[str] = "cad",
        *,
        mechanism: MechanismConfig | None = None,
    ) -> "ConsoleModel":
        """Build the model of one parameter set.

        Args:
            params: ``"cad"``, ``"identified"`` (the sets of ``config/mechanism.yaml``) or the path
                of a parameter file with the same layout.
            mechanism: an already loaded ``mechanism.yaml`` (default: load it).

        Raises:
            ParameterSetError: unknown set or malformed parameter file.
            ConfigError: malformed ``mechanism.yaml`` or ``console.yaml``.
        """
        mechanism = mechanism if mechanism is not None else MechanismConfig.load()
        parameter_set = mechanism.parameter_set(params)
        console = ConsoleConfig.load()
        xml = generate_urdf(
            mechanism,
            parameter_set,
            effort_limit=console.effort_limit,
            velocity_limit=console.velocity_limit,
        )
        return cls(mechanism, parameter_set, xml)

    def copy(self) -> "ConsoleModel":
        """An independent instance (own Pinocchio data), e.g. for another thread."""
        return ConsoleModel(self.mechanism, self.params, self.urdf_xml)

    @staticmethod
    def _tree_matrix(model: pin.Model) -> np.ndarray:
        if model.nq != model.nv:
            raise RuntimeError("the console's tree must have only 1-dof joints")
        mapping = {
            "phi": (0, 1.0),
            "psi": (1, 1.0),
            "coupler_a_joint": (1, -1.0),
            "coupler_b_joint": (1, -1.0),
            "d": (2, 1.0),
        }
        matrix = np.zeros((model.nv, 3))
        for joint_id in range(1, model.njoints):
            name = model.names[joint_id]
            column, sign = mapping[name]
            matrix[model.joints[joint_id].idx_v, column] = sign
        return matrix

    @property
    def pinocchio_model(self) -> pin.Model:
        """The expanded-tree Pinocchio model (read it; do not modify it)."""
        return self._model

    @property
    def joint_losses(self) -> JointLosses:
        """The joint losses of this model: the parameter file's own ``joint_losses`` (e.g. an
        identified file), else those of ``mechanism.yaml``."""
        return self.params.losses if self.params.losses is not None else self.mechanism.losses

    @property
    def tree_map(self) -> np.ndarray:
        """``G`` (nv_tree x 3) with ``q_tree = G q``."""
        return self._G

    # ------------------------------------------------------------------ kinematics
    def forward_kinematics(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Instrument-tip position [m] (3,) and orientation (3, 3) in the base frame (eqs. 1-4)."""
        qt = self._G.dot(joint_vector(q, "q"))
        pin.forwardKinematics(self._model, self._data, qt)
        placement = pin.updateFramePlacement(self._model, self._data, self._tip_id)
        return self._R_bw.dot(placement.translation), self._R_bw.dot(placement.rotation)

    def tip_position(self, q) -> np.ndarray:
        """Instrument-tip position [m] in the base frame."""
        return self.forward_kinematics(q)[0]

    def jacobian(self, q) -> np.ndarray:
        """Geometric Jacobian (6, 3) of the tip in the base frame, ``[Jv; Jw]`` (eq. 5)."""
        qt = self._G.dot(joint_vector(q, "q"))
        jac = pin.computeFrameJacobian(
            self._model, self._data, qt, self._tip_id, pin.LOCAL_WORLD_ALIGNED
        )
        return self._R_bw6.dot(jac.dot(self._G))

    def forward_kinematics_and_jacobian(self, q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tip position, orientation and Jacobian in one pass."""
        qt = self._G.dot(joint_vector(q, "q"))
        jac = pin.computeFrameJacobian(
            self._model, self._data, qt, self._tip_id, pin.LOCAL_WORLD_ALIGNED
        )
        placement = pin.updateFramePlacement(self._model, self._data, self._tip_id)
        R_bw = self._R_bw
        return (
            R_bw.dot(placement.translation),
            R_bw.dot(placement.rotation),
            self._R_bw6.dot(jac.dot(self._G)),
        )

    def tip_velocity(self, q, qd) -> np.ndarray:
        """Tip twist (6,) in the base frame: linear [m/s] then angular [rad/s]."""
        return self.jacobian(q) @ joint_vector(qd, "qd")

    def rcm_position(self) -> np.ndarray:
        """The remote centre of motion in the base frame [m] (fixed)."""
        return self._l1234 * np.array([math.sin(self._theta), 0.0, math.cos(self._theta)])

    def inverse_kinematics(self, p, *, reference=None, check_workspace: bool = True) -> np.ndarray:
        """Joint vector ``[phi, psi, d]`` that puts the tip at ``p`` (base frame, m); closed form.

        ``q`` is a spherical coordinate of the tip about the RCM: ``d = +-|r|`` with
        ``r = Ry(theta)^T (p - rcm)``; of the two solutions the one with ``sin(psi+alpha) > 0``
        and ``|phi| < pi/2`` (the console's workspace) is returned.

        At the RCM (``|r|`` below ``rcm_tolerance`` of the config) phi and psi are free: the
        result is ``d = 0`` with ``(phi, psi) = reference`` (default ``(0, 0)``).

        With ``check_workspace`` a solution within rounding (1e-12) of the workspace boundary is
        clipped onto it, so ``inverse_kinematics(forward_kinematics(q))`` succeeds on the boundary.

        Raises:
            ModelInputError: ``p`` or ``reference`` malformed.
            WorkspaceError: the solution lies outside the workspace (when ``check_workspace``).
        """
        p = joint_vector(p, "p")
        r = _ry(self._theta).T @ (p - self.rcm_position())
        radius = float(np.linalg.norm(r))
        if radius < self._rcm_tolerance:
            ref = np.zeros(2) if reference is None else joint_vector(reference, "reference", 2)
            q = np.array([ref[0], ref[1], 0.0])
        else:
            # Choose the sign of d so that the tool axis points with r for d > 0; |phi| < pi/2.
            sign = 1.0 if r[0] >= 0.0 else -1.0
            if abs(r[0]) < 1e-15 and abs(r[1]) < 1e-15:
                raise WorkspaceError(
                    f"p={p.tolist()} lies on the parallelogram singularity (psi + alpha = k pi)"
                )
            d = sign * radius
            u = r / d
            phi = math.atan2(u[1], u[0])
            psi_alpha = math.atan2(math.hypot(u[0], u[1]), u[2])
            q = np.array([phi, psi_alpha - self._alpha, d])
        if check_workspace:
            # A pose on the workspace boundary must come back inside it: allow the rounding of
            # the round trip (~1e-17) and clip onto the boundary.
            self.check_workspace(
                q, -_ROUNDING_MARGIN, what=f"inverse kinematics of p={p.tolist()}"
            )
            q = np.clip(q, self.workspace_lower, self.workspace_upper)
        return q

    # ------------------------------------------------------------------ workspace
    def in_workspace(self, q, margin=0.0) -> bool:
        """True if ``lower + margin <= q <= upper - margin`` for every joint."""
        q = joint_vector(q, "q")
        return bool(
            np.all(q >= self.workspace_lower + margin)
            and np.all(q <= self.workspace_upper - margin)
        )

    def check_workspace(self, q, margin=0.0, *, what: str = "q") -> None:
        """Raise :class:`WorkspaceError` naming the joint if ``q`` is outside the workspace."""
        q = joint_vector(q, "q")
        lower = self.workspace_lower + margin
        upper = self.workspace_upper - margin
        for index, name in enumerate(JOINT_NAMES):
            if not lower[index] <= q[index] <= upper[index]:
                raise WorkspaceError(
                    f"{what}: joint {name} = {q[index]:.6g} outside the workspace "
                    f"[{lower[index]:.6g}, {upper[index]:.6g}]"
                )

    def singularity_distance(self, q) -> SingularityDistance:
        """Distances to the RCM singularity (``|d|``) and the parallelogram one (eq. 6)."""
        q = joint_vector(q, "q")
        angle = q[1] + self._alpha
        return SingularityDistance(
            rcm=abs(float(q[2])), parallelogram=abs(angle - math.pi * round(angle / math.pi))
        )

    # ------------------------------------------------------------------ dynamics
    # Hot paths (the benchmark's figures): ndarray.dot instead of `@` and no np.triu, which cost
    # more than the Pinocchio calls themselves on these 5x5 matrices.
    def _tree_state(self, q, qd):
        G = self._G
        return G.dot(joint_vector(q, "q")), G.dot(joint_vector(qd, "qd"))

    def _project_mass(self, tree_upper: np.ndarray) -> np.ndarray:
        """``G^T M_tree G`` from the upper triangle of crba's result (its lower one is stale)."""
        return self._mass_projection.dot(tree_upper.ravel()).reshape(3, 3)

    def mass_matrix(self, q) -> np.ndarray:
        """Joint-space inertia matrix M(q) (3, 3), symmetric positive definite."""
        qt = self._G.dot(joint_vector(q, "q"))
        return self._project_mass(pin.crba(self._model, self._data, qt))

    def coriolis_matrix(self, q, qd) -> np.ndarray:
        """Coriolis and centrifugal matrix C(q, qd) (3, 3), Christoffel-consistent (eq. 12b)."""
        qt, vt = self._tree_state(q, qd)
        return self._GT.dot(pin.computeCoriolisMatrix(self._model, self._data, qt, vt)).dot(
            self._G
        )

    def gravity(self, q) -> np.ndarray:
        """Gravity torques g(q) (3,): [N m, N m, N] (eq. 12c)."""
        qt = self._G.dot(joint_vector(q, "q"))
        return self._GT.dot(pin.computeGeneralizedGravity(self._model, self._data, qt))

    def dynamics_terms(self, q, qd) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(M, C, g)`` at one state in one pass."""
        qt, vt = self._tree_state(q, qd)
        model, data, G, GT = self._model, self._data, self._G, self._GT
        mass = self._project_mass(pin.crba(model, data, qt))
        coriolis = GT.dot(pin.computeCoriolisMatrix(model, data, qt, vt)).dot(G)
        gravity = GT.dot(pin.computeGeneralizedGravity(model, data, qt))
        return mass, coriolis, gravity

    def inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        """``tau = M qdd + C qd + g`` (3,) by recursive Newton-Euler on the tree."""
        qt, vt = self._tree_state(q, qd)
        at = self._G.dot(joint_vector(qdd, "qdd"))
        return self._GT.dot(pin.rnea(self._model, self._data, qt, vt, at))

    def nonlinear_effects(self, q, qd) -> np.ndarray:
        """``C(q, qd) qd + g(q)`` (3,)."""
        qt, vt = self._tree_state(q, qd)
        return self._GT.dot(pin.nonLinearEffects(self._model, self._data, qt, vt))

    def forward_dynamics(self, q, qd, tau) -> np.ndarray:
        """Joint accelerations ``qdd = M^-1 (tau - C qd - g)`` (3,)."""
        tau = joint_vector(tau, "tau")
        qt, vt = self._tree_state(q, qd)
        model, data = self._model, self._data
        mass = self._project_mass(pin.crba(model, data, qt))
        bias = self._GT.dot(pin.nonLinearEffects(model, data, qt, vt))
        return _solve_spd3(mass, tau - bias)

    def kinetic_energy(self, q, qd) -> float:
        """``0.5 qd^T M qd`` [J]."""
        qd = joint_vector(qd, "qd")
        return 0.5 * float(qd @ self.mass_matrix(q) @ qd)

    def potential_energy(self, q) -> float:
        """Gravitational potential energy [J] (zero at the base frame's origin height)."""
        qt = self._G.dot(joint_vector(q, "q"))
        return float(pin.computePotentialEnergy(self._model, self._data, qt))

    def __repr__(self) -> str:
        return f"ConsoleModel(params={self.params.name!r})"


def _upper_projection(G: np.ndarray) -> np.ndarray:
    """``P`` (9, n*n) with ``(G^T S G).ravel() = P @ U.ravel()``, ``S`` the symmetric matrix whose
    upper triangle is ``U``'s (entries below U's diagonal are not read)."""
    n = G.shape[0]
    projection = np.zeros((3, 3, n, n))
    for a in range(n):
        for b in range(a, n):
            block = np.outer(G[a], G[b])
            projection[:, :, a, b] = block if a == b else block + block.T
    return projection.reshape(9, n * n)


def _solve_spd3(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``matrix^-1 rhs`` for a symmetric positive definite 3x3 by LDL^T in scalars.

    About 5x faster than ``np.linalg.solve`` at this size (its dispatch dominates) and stable for
    SPD matrices; a pivot that is not positive falls back to ``np.linalg.solve``.
    """
    (a00, a01, a02), (_, a11, a12), (_, _, a22) = matrix.tolist()
    b0, b1, b2 = rhs.tolist()
    d0 = a00
    if d0 > 0.0:
        l10, l20 = a01 / d0, a02 / d0
        d1 = a11 - l10 * a01
        if d1 > 0.0:
            l21 = (a12 - l20 * a01) / d1
            d2 = a22 - l20 * a02 - l21 * l21 * d1
            if d2 > 0.0:
                y1 = b1 - l10 * b0
                y2 = b2 - l20 * b0 - l21 * y1
                x2 = y2 / d2
                x1 = y1 / d1 - l21 * x2
                x0 = b0 / d0 - l10 * x1 - l20 * x2
                return np.array([x0, x1, x2])
    return np.linalg.solve(matrix, rhs)


def _ry(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
