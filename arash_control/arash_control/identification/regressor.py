"""The closed chain's joint-torque regressor and its base parameters. No rclpy.

``Y`` (3, 80): ``Y = G^T Y_tree(G q, G qd, G qdd) A``, Pinocchio's
``computeJointTorqueRegressor`` on the expanded tree of
:class:`~arash_dynamics.model.ConsoleModel` projected with the model's constant map ``G``, and
``A`` (50, 80) the map that lumps the bodies rigidly attached to one tree joint into that joint's
inertia (parallel-axis theorem in the first-moment form). Base parameters: a QR decomposition
with column pivoting of ``Y`` stacked over random states (see the package's docstring).
Standard parameters per body in Pinocchio's order ``[m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy,
I_xz, I_yz, I_zz]`` [kg, kg m, kg m^2].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from arash_dynamics.config import (
    BODY_NAMES,
    JOINT_NAMES,
    Body,
    ConsoleConfig,
    ParameterSet,
)
from arash_dynamics.model import ConsoleModel

from .settings import IdentificationError, IdentificationSettings

#: Standard parameters of one body, in Pinocchio's ``toDynamicParameters`` order.
BODY_PARAMETER_NAMES: tuple[str, ...] = (
    "m",
    "mx",
    "my",
    "mz",
    "Ixx",
    "Ixy",
    "Iyy",
    "Ixz",
    "Iyz",
    "Izz",
)
PARAMETERS_PER_BODY = len(BODY_PARAMETER_NAMES)
#: Joint-loss parameters, in the order of the loss columns of the regressor.
LOSS_PARAMETER_NAMES: tuple[str, ...] = tuple(
    f"{term}_{joint}" for term in ("viscous", "coulomb", "elasticity") for joint in JOINT_NAMES
)


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _inertia_from_vector(theta: np.ndarray) -> np.ndarray:
    """The symmetric 3x3 ``I`` of a 10-vector (Pinocchio order)."""
    _, _, _, _, xx, xy, yy, xz, yz, zz = theta
    return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])


def _vector_from_parts(mass: float, first_moment: np.ndarray, inertia: np.ndarray) -> np.ndarray:
    return np.array(
        [
            mass,
            *first_moment,
            inertia[0, 0],
            inertia[0, 1],
            inertia[1, 1],
            inertia[0, 2],
            inertia[1, 2],
            inertia[2, 2],
        ]
    )


def transform_body_parameters(
    theta: np.ndarray, rotation: np.ndarray, translation: np.ndarray
) -> np.ndarray:
    """A body's 10 standard parameters moved from its frame ``b`` into a frame ``j`` where ``b``
    sits at ``(rotation, translation)``: ``m' = m``, ``h' = R h + m p``,
    ``I'_o = R I_o R^T - [p][R h] - [R h][p] - m [p][p]`` (``[.]`` the cross-product matrix).
    Linear in ``theta`` (so it applies to any vector, not only to physical inertias)."""
    mass, first = float(theta[0]), np.asarray(theta[1:4], dtype=float)
    inertia = _inertia_from_vector(theta)
    rh = rotation @ first
    sp, srh = _skew(translation), _skew(rh)
    moved = rotation @ inertia @ rotation.T - sp @ srh - srh @ sp - mass * sp @ sp
    return _vector_from_parts(mass, rh + mass * translation, moved)


def body_standard_parameters(body: Body) -> np.ndarray:
    """The 10 standard parameters of a body of a parameter set, in its own frame: mass [kg],
    ``m c`` [kg m], the inertia about the frame's origin ``I_c - m [c][c]`` [kg m^2]."""
    com = np.asarray(body.com, dtype=float)
    inertia = body.inertia_tensor() - body.mass * _skew(com) @ _skew(com)
    return _vector_from_parts(body.mass, body.mass * com, inertia)


def body_from_standard_parameters(name: str, theta: np.ndarray) -> Body:
    """Inverse of :func:`body_standard_parameters` (moments in the spec's listing convention:
    the products enter the tensor negated).

    Raises:
        IdentificationError: a mass that is not > 0.
    """
    mass = float(theta[0])
    if not mass > 0.0:
        raise IdentificationError(f"body {name}: mass {mass!r} is not > 0")
    com = np.asarray(theta[1:4], dtype=float) / mass
    tensor = _inertia_from_vector(theta) + mass * _skew(com) @ _skew(com)
    return Body(
        name=name,
        mass=mass,
        com=com,
        ixx=float(tensor[0, 0]),
        iyy=float(tensor[1, 1]),
        izz=float(tensor[2, 2]),
        ixy=float(-tensor[0, 1]),
        ixz=float(-tensor[0, 2]),
        iyz=float(-tensor[1, 2]),
    )


def spatial_inertia(theta: np.ndarray) -> np.ndarray:
    """The 6x6 spatial inertia ``[[I_o, [h]], [[h]^T, m 1]]`` of a 10-vector; it is positive
    definite exactly when ``m > 0`` and the inertia about the centre of mass is (its Schur
    complement is ``I_o + [h][h]/m = I_c``)."""
    mass = float(theta[0])
    sh = _skew(np.asarray(theta[1:4], dtype=float))
    out = np.zeros((6, 6))
    out[:3, :3] = _inertia_from_vector(theta)
    out[:3, 3:] = sh
    out[3:, :3] = sh.T
    out[3:, 3:] = mass * np.eye(3)
    return out


def body_consistency(theta: np.ndarray) -> tuple[bool, float, np.ndarray]:
    """``(physical, mass, eigenvalues of the inertia about the centre of mass)`` of a 10-vector:
    physical = mass > 0 and those eigenvalues > 0."""
    mass = float(theta[0])
    if not mass > 0.0:
        return False, mass, np.full(3, np.nan)
    com = np.asarray(theta[1:4]) / mass
    eig = np.linalg.eigvalsh(_inertia_from_vector(theta) + mass * _skew(com) @ _skew(com))
    return bool(eig[0] > 0.0), mass, eig


class ClosedChainRegressor:
    """The joint-torque regressor of the closed chain on the standard parameters of the eight
    bodies (module docstring), and the joint-loss columns.

    Not thread-safe (one Pinocchio data).
    """

    def __init__(self, model: ConsoleModel):
        self.model = model
        self._pin = model.pinocchio_model
        self._data = self._pin.createData()
        self._G = model.tree_map
        self._GT = np.ascontiguousarray(self._G.T)
        n_tree = self._pin.njoints - 1
        self.body_map = np.zeros(
            (PARAMETERS_PER_BODY * n_tree, PARAMETERS_PER_BODY * len(BODY_NAMES))
        )
        basis = np.eye(PARAMETERS_PER_BODY)
        for index, name in enumerate(BODY_NAMES):
            frame_id = self._pin.getFrameId(name, pin.FrameType.BODY)
            if frame_id >= len(self._pin.frames):
                raise RuntimeError(f"the model has no body frame {name!r}")
            frame = self._pin.frames[frame_id]
            joint = frame.parentJoint
            if not 1 <= joint <= n_tree:
                raise RuntimeError(f"body {name!r} hangs on joint {joint}, not a moving joint")
            rotation, translation = frame.placement.rotation, frame.placement.translation
            block = np.column_stack(
                [transform_body_parameters(unit, rotation, translation) for unit in basis]
            )
            rows = slice(PARAMETERS_PER_BODY * (joint - 1), PARAMETERS_PER_BODY * joint)
            cols = slice(PARAMETERS_PER_BODY * index, PARAMETERS_PER_BODY * (index + 1))
            self.body_map[rows, cols] = block
        #: Names of the 80 standard parameters, ``<body>.<parameter>``.
        self.parameter_names: tuple[str, ...] = tuple(
            f"{body}.{p}" for body in BODY_NAMES for p in BODY_PARAMETER_NAMES
        )

    @property
    def n_parameters(self) -> int:
        return self.body_map.shape[1]

    def standard_parameters(self, params: ParameterSet) -> np.ndarray:
        """The 80 standard parameters of a parameter set, each body in the frame it has in this
        regressor's model. A set whose ``psi0`` differs (the published ``identified`` set) has
        its counterweight arm turned: its parameters are moved into this model's frame of that
        body (exact: the same physical body, expressed in another frame)."""
        parts = []
        own_psi0 = self.model.params.psi0
        for body in params.bodies:
            theta = body_standard_parameters(body)
            if body.name == "counterweight_arm" and params.psi0 != own_psi0:
                c, s_ = math.cos(params.psi0 - own_psi0), math.sin(params.psi0 - own_psi0)
                turn = np.array([[c, 0.0, s_], [0.0, 1.0, 0.0], [-s_, 0.0, c]])
                theta = transform_body_parameters(theta, turn, np.zeros(3))
            parts.append(theta)
        return np.concatenate(parts)

    def tree_parameters(self, theta: np.ndarray) -> np.ndarray:
        """The 50 lumped parameters of the expanded tree's joints for the body parameters ``theta``."""
        return self.body_map @ theta

    def rigid_body(self, q, qd, qdd) -> np.ndarray:
        """``Y`` (3, 80) with ``Y theta = M(q) qdd + C(q, qd) qd + g(q)`` [N m, N m, N]."""
        G = self._G
        y_tree = pin.computeJointTorqueRegressor(
            self._pin,
            self._data,
            G.dot(np.asarray(q, float)),
            G.dot(np.asarray(qd, float)),
            G.dot(np.asarray(qdd, float)),
        )
        return self._GT.dot(y_tree).dot(self.body_map)

    def rigid_body_many(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """``Y`` of N states stacked (3N, 80): rows ``3k + j`` are joint ``j`` of state ``k``."""
        n = len(q)
        out = np.empty((3 * n, self.n_parameters))
        for k in range(n):
            out[3 * k : 3 * k + 3] = self.rigid_body(q[k], qd[k], qdd[k])
        return out

    @staticmethod
    def losses_many(
        q: np.ndarray, qd: np.ndarray, coulomb: np.ndarray | None = None
    ) -> np.ndarray:
        """Loss columns (3N, 9) in the order of :data:`LOSS_PARAMETER_NAMES`:
        ``Fv_j qd_j``, ``Fc_j sign(qd_j)``, ``Ke_j q_j`` on the rows of joint ``j`` (``coulomb``
        replaces ``sign(qd)`` where given: the filtered sign of recorded data)."""
        n = len(q)
        sign = np.sign(qd) if coulomb is None else coulomb
        out = np.zeros((3 * n, 9))
        for j in range(3):
            rows = np.arange(n) * 3 + j
            out[rows, j] = qd[:, j]
            out[rows, 3 + j] = sign[:, j]
            out[rows, 6 + j] = q[:, j]
        return out


def pivoted_qr(matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Householder QR with column pivoting (Businger-Golub): ``matrix[:, perm] = Q R``.

    Returns ``(R, perm)`` with ``|R_00| >= |R_11| >= ...`` (numpy's ``qr`` does not pivot and
    scipy is not a dependency here)."""
    a = np.array(matrix, dtype=float)
    m, n = a.shape
    perm = np.arange(n)
    for k in range(min(m, n)):
        norms = np.einsum("ij,ij->j", a[k:, k:], a[k:, k:])
        j = k + int(np.argmax(norms))
        if j != k:
            a[:, [k, j]] = a[:, [j, k]]
            perm[[k, j]] = perm[[j, k]]
        x = a[k:, k].copy()
        norm_x = float(np.linalg.norm(x))
        if norm_x == 0.0:
            continue
        alpha = -math.copysign(norm_x, x[0])
        v = x
        v[0] -= alpha
        v /= np.linalg.norm(v)
        a[k:, k:] -= 2.0 * np.outer(v, v @ a[k:, k:])
    return np.triu(a[: min(m, n), :]), perm


@dataclass(frozen=True)
class BaseParameters:
    """The base parameters of the regressor: ``beta = theta[independent] + K_d theta[dependent]``
    and ``Y theta = Y[:, independent] beta``.

    Attributes:
        independent: indices of the standard parameters that form the base (pivot order).
        dependent: the others.
        combination: ``K_d`` (r, 80 - r).
        pivots: ``|R_kk| / |R_00|`` of the scaled QR, all 80 (to judge the tolerance).
        tolerance: the relative pivot below which a column counted as dependent.
        names: the standard parameter names (80).
    """

    independent: np.ndarray
    dependent: np.ndarray
    combination: np.ndarray
    pivots: np.ndarray
    tolerance: float
    names: tuple[str, ...]

    @property
    def rank(self) -> int:
        return len(self.independent)

    def matrix(self) -> np.ndarray:
        """``K`` (r, 80) with ``beta = K theta``."""
        k = np.zeros((self.rank, len(self.names)))
        k[np.arange(self.rank), self.independent] = 1.0
        k[:, self.dependent] = self.combination
        return k

    def from_standard(self, theta: np.ndarray) -> np.ndarray:
        """``beta`` of the 80 standard parameters ``theta``."""
        return theta[self.independent] + self.combination @ theta[self.dependent]

    def labels(self, threshold: float = 1e-9) -> list[str]:
        """One readable label per base parameter: the standard one it is named after, plus the
        dependent ones it absorbs (coefficients above ``threshold``)."""
        out = []
        for row, index in enumerate(self.independent):
            terms = [self.names[index]]
            for col, dep in enumerate(self.dependent):
                coef = self.combination[row, col]
                if abs(coef) > threshold:
                    terms.append(f"{coef:+.4g} {self.names[dep]}")
            out.append(" ".join(terms))
        return out


def random_states(
    model: ConsoleModel, count: int, seed: int, acceleration: np.ndarray
) -> tuple[np.ndarray, ...]:
    """``count`` seeded random states: q uniform in the workspace, qd within the rated speeds of
    ``console.yaml``, qdd within ``acceleration``."""
    rng = np.random.default_rng(seed)
    velocity = ConsoleConfig.load().velocity_limit
    q = rng.uniform(model.workspace_lower, model.workspace_upper, size=(count, 3))
    qd = rng.uniform(-velocity, velocity, size=(count, 3))
    qdd = rng.uniform(-acceleration, acceleration, size=(count, 3))
    return q, qd, qdd


def base_parameters(
    regressor: ClosedChainRegressor, settings: IdentificationSettings
) -> BaseParameters:
    """The base parameters from a QR with column pivoting of ``Y`` stacked over random states
    (``base_parameters`` of the settings), columns scaled to unit norm first."""
    q, qd, qdd = random_states(
        regressor.model, settings.base_samples, settings.base_seed, settings.base_acceleration
    )
    stacked = regressor.rigid_body_many(q, qd, qdd)
    scale = np.linalg.norm(stacked, axis=0)
    # Columns of rounding noise only (parameters that do not act at all) are zero columns.
    dead = scale < settings.column_tolerance * scale.max()
    stacked[:, dead] = 0.0
    scale[dead] = 1.0
    r_matrix, perm = pivoted_qr(stacked / scale)
    diag = np.abs(np.diag(r_matrix))
    pivots = np.zeros(regressor.n_parameters)
    pivots[: len(diag)] = diag / diag[0]
    rank = int(np.sum(pivots > settings.qr_tolerance))
    independent, dependent = perm[:rank], perm[rank:]
    r11, r12 = r_matrix[:rank, :rank], r_matrix[:rank, rank:]
    # Scaled: Y_s2 = Y_s1 R11^-1 R12; unscaled: beta = theta_1 + D1^-1 R11^-1 R12 D2 theta_2.
    combination = (np.linalg.solve(r11, r12) * scale[dependent]) / scale[independent][:, None]
    return BaseParameters(
        independent,
        dependent,
        combination,
        pivots,
        settings.qr_tolerance,
        regressor.parameter_names,
    )
