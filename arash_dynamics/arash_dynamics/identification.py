"""Dynamic identification of the console from recorded sessions. No rclpy.

The model identified (docs/spec/mechanism.md, eq. 11 and "Joint friction and cable elasticity")::

    tau = Y(q, qd, qdd) theta  +  Fv qd + Fc sign(qd) + Ke q

* ``theta`` (80,): the standard parameters of the eight bodies, each in its own frame, in
  Pinocchio's order ``[m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]`` with ``I``
  about the body frame's origin [kg, kg m, kg m^2].
* ``Y`` (3, 80): the closed chain's joint-torque regressor,
  ``Y = G^T Y_tree(G q, G qd, G qdd) A``: Pinocchio's ``computeJointTorqueRegressor`` on the
  expanded tree of :class:`~arash_dynamics.model.ConsoleModel` (5 joints, 50 parameters),
  projected with the model's constant map ``G`` (``q_tree = G q``), and ``A`` (50, 80) the linear
  map that lumps the bodies rigidly attached to one tree joint into that joint's inertia (each
  body moved from its own frame into the joint frame: parallel-axis theorem in the first-moment
  form). Because G has constant 0/+-1 entries, ``G^T rnea_tree(G q, G qd, G qdd) = tau`` and the
  regressor is exact; tests check ``Y theta`` against the model's inverse dynamics and against
  the independent implementation of the paper's equations.
* Base parameters: ``Y`` has rank ``r < 80`` (rigidly joined bodies, axes that do not move).
  A QR decomposition with column pivoting of ``Y`` stacked over random states (columns scaled to
  unit norm; tolerance ``base_parameters.qr_tolerance`` of ``config/identification.yaml``) gives
  ``r`` independent columns and ``beta = theta_1 + K_d theta_2`` with ``Y theta = Y_1 beta``.
* Joint losses: ``Fv``, ``Fc``, ``Ke`` per joint (9 more columns), constrained >= 0.

Data: :func:`prepare_session` turns recorded positions (encoder-quantised) and efforts into
filtered samples: a symmetric FIR low-pass (Blackman windowed sinc, zero phase), applied to the
positions and, in parallel, to the efforts, then central differences for ``qd`` and ``qdd``, the
filter's edges dropped, decimated. :func:`identify` solves weighted least squares (weights
``1/sigma_j`` per joint), drops rows of joints moving slower than ``min_speed`` (stiction, the
sign of the Coulomb term) and rejects outliers beyond ``outlier_sigma``; it reports standard
deviations and residuals, and turns the base parameters into a full per-body set that is
physically consistent (see :func:`consistent_parameters`). :func:`validate` gives the figures on
another session; :func:`write_parameter_file` writes the file that ``ConsoleModel.load(params=)``
and the controller's ``model_params`` take.

Units: SI throughout (s, rad, m, kg, N m, N). Joint order ``[phi, psi, d]``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pinocchio as pin
import yaml

from .config import (
    BODY_NAMES,
    JOINT_NAMES,
    Body,
    ConfigError,
    ConsoleConfig,
    JointLosses,
    ParameterSet,
    config_dir,
    load_yaml,
    number,
    vector,
)
from .model import ConsoleModel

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


class IdentificationError(ValueError):
    """The data cannot be identified from (too short, gaps, no excitation, wrong shape, ...) or a
    setting is malformed. The message names the problem and, where there is one, the source."""


# ---------------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class IdentificationSettings:
    """Typed view of ``config/identification.yaml`` (see the comments there; SI units)."""

    base_samples: int
    base_seed: int
    base_acceleration: np.ndarray
    qr_tolerance: float
    column_tolerance: float
    filter_cutoff: float
    filter_taps: int
    decimation: int
    min_speed: np.ndarray
    outlier_sigma: float
    max_iterations: int
    sigma_floor: float
    min_duration: float
    max_gap_periods: float
    min_range: np.ndarray
    min_effort_rms: float
    max_condition: float
    prior: str
    length_scale: float
    barrier_start: float
    barrier_end: float
    barrier_factor: float
    prior_weight: float
    excitation_sample_period: float
    source: str

    @classmethod
    def load(cls, path: str | os.PathLike[str] | None = None) -> "IdentificationSettings":
        """Load the settings (default ``config/identification.yaml``).

        Raises:
            ConfigError: missing file or malformed field (named).
        """
        path = Path(path) if path is not None else config_dir() / "identification.yaml"
        raw = load_yaml(path)
        where = str(path)

        def section(name: str) -> Mapping[str, Any]:
            value = raw.get(name)
            if not isinstance(value, Mapping):
                raise ConfigError(f"{where}: missing section '{name}'")
            return value

        base, filt, ls = section("base_parameters"), section("filter"), section("least_squares")
        checks, cons, exc = section("checks"), section("consistency"), section("excitation_report")

        def integer(mapping: Mapping[str, Any], key: str, sec: str, minimum: int) -> int:
            value = mapping.get(key)
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                raise ConfigError(
                    f"{where}: {sec}.{key} must be an integer >= {minimum}, got {value!r}"
                )
            return value

        taps = integer(filt, "taps", "filter", 3)
        if taps % 2 == 0:
            raise ConfigError(
                f"{where}: filter.taps must be odd (a symmetric, zero-phase FIR), got {taps}"
            )
        prior = cons.get("prior")
        if not isinstance(prior, str) or not prior:
            raise ConfigError(f"{where}: consistency.prior must be a parameter set name or file")
        return cls(
            base_samples=integer(base, "samples", "base_parameters", 30),
            base_seed=integer(base, "seed", "base_parameters", 0),
            base_acceleration=vector(
                base, "acceleration", f"{where}: base_parameters", nonnegative=True
            ),
            qr_tolerance=number(base, "qr_tolerance", f"{where}: base_parameters", positive=True),
            column_tolerance=number(
                base, "column_tolerance", f"{where}: base_parameters", positive=True
            ),
            filter_cutoff=number(filt, "cutoff", f"{where}: filter", positive=True),
            filter_taps=taps,
            decimation=integer(filt, "decimation", "filter", 1),
            min_speed=vector(ls, "min_speed", f"{where}: least_squares", nonnegative=True),
            outlier_sigma=number(ls, "outlier_sigma", f"{where}: least_squares", positive=True),
            max_iterations=integer(ls, "max_iterations", "least_squares", 1),
            sigma_floor=number(ls, "sigma_floor", f"{where}: least_squares", positive=True),
            min_duration=number(checks, "min_duration", f"{where}: checks", positive=True),
            max_gap_periods=number(checks, "max_gap_periods", f"{where}: checks", positive=True),
            min_range=vector(checks, "min_range", f"{where}: checks", nonnegative=True),
            min_effort_rms=number(checks, "min_effort_rms", f"{where}: checks", positive=True),
            max_condition=number(checks, "max_condition", f"{where}: checks", positive=True),
            prior=prior,
            length_scale=number(cons, "length_scale", f"{where}: consistency", positive=True),
            barrier_start=number(cons, "barrier_start", f"{where}: consistency", positive=True),
            barrier_end=number(cons, "barrier_end", f"{where}: consistency", positive=True),
            barrier_factor=number(cons, "barrier_factor", f"{where}: consistency", positive=True),
            prior_weight=number(cons, "prior_weight", f"{where}: consistency", positive=True),
            excitation_sample_period=number(
                exc, "sample_period", f"{where}: excitation_report", positive=True
            ),
            source=where,
        )


# ---------------------------------------------------------------------------------- regressor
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


# ---------------------------------------------------------------------------------- data
@dataclass(frozen=True)
class SessionSamples:
    """Samples ready for the least squares (filtered, differentiated, decimated).

    Attributes:
        time: [s] (N,); q [rad, rad, m], qd, qdd, tau [N m, N m, N] (N, 3).
        source: where the data came from (a bag's path), for messages and the file's header.
        period: the recording's sample period [s].
        duration: seconds of samples kept.
        coulomb: the Coulomb column ``sign(qd)`` (N, 3), filtered like ``tau`` for recorded data.
    """

    time: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    source: str
    period: float
    duration: float
    coulomb: np.ndarray | None = None

    def coulomb_column(self) -> np.ndarray:
        """``sign(qd)`` as the regressor uses it (the filtered one where the data has it)."""
        return self.coulomb if self.coulomb is not None else np.sign(self.qd)


def lowpass_kernel(cutoff: float, period: float, taps: int) -> np.ndarray:
    """Symmetric FIR low-pass: sinc at ``cutoff`` [Hz] times a Blackman window, unit DC gain.

    Raises:
        IdentificationError: a cutoff at or above the Nyquist frequency of ``period``.
    """
    nyquist = 0.5 / period
    if not 0.0 < cutoff < nyquist:
        raise IdentificationError(
            f"filter cutoff {cutoff} Hz must lie in (0, {nyquist:g}) Hz for a {period * 1e3:g} ms period"
        )
    n = np.arange(taps) - (taps - 1) / 2
    kernel = np.sinc(2.0 * cutoff * period * n) * np.blackman(taps)
    return kernel / kernel.sum()


def _convolve_valid(x: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """``np.convolve(x, kernel, 'valid')`` column by column through the FFT."""
    n, taps = len(x), len(kernel)
    size = 1 << int(math.ceil(math.log2(n + taps - 1)))
    spectrum = np.fft.rfft(kernel, size)
    full = np.fft.irfft(np.fft.rfft(x, size, axis=0) * spectrum[:, None], size, axis=0)[
        : n + taps - 1
    ]
    return full[taps - 1 : n]


def prepare_session(
    time: np.ndarray,
    position: np.ndarray,
    effort: np.ndarray,
    settings: IdentificationSettings,
    *,
    source: str = "session",
) -> SessionSamples:
    """Filtered samples of one recorded session.

    ``effort[k]`` is the effort in force during the tick that starts at ``time[k]`` (what the
    driver's ``measured_js`` reports): it is taken as the value at mid-tick and interpolated back
    to ``time[k]`` before the filter (half a sample of delay otherwise).

    Args:
        time: sample times [s] (N,), strictly increasing, evenly spaced.
        position: measured joint positions (N, 3) [rad, rad, m].
        effort: applied joint efforts (N, 3) [N m, N m, N].
        settings: the identification settings (filter, checks).
        source: a name for messages (e.g. the bag's path).

    Raises:
        IdentificationError: malformed arrays, time not increasing, a gap (a lost sample), too
            short, no effort, or a joint that does not move enough (no excitation); the message
            names the source and the problem.
    """
    try:
        t = np.asarray(time, dtype=float)
        q = np.asarray(position, dtype=float)
        e = np.asarray(effort, dtype=float)
    except (TypeError, ValueError) as exc:
        raise IdentificationError(f"{source}: non-numeric data: {exc}") from exc
    if t.ndim != 1 or q.shape != (len(t), 3) or e.shape != (len(t), 3):
        raise IdentificationError(
            f"{source}: time (N,), position (N, 3) and effort (N, 3) expected, got {t.shape}, {q.shape}, {e.shape}"
        )
    if len(t) < 3:
        raise IdentificationError(f"{source}: too short: {len(t)} samples")
    if not (np.isfinite(t).all() and np.isfinite(q).all() and np.isfinite(e).all()):
        raise IdentificationError(f"{source}: non-finite time, position or effort")
    steps = np.diff(t)
    if np.any(steps <= 0.0):
        k = int(np.flatnonzero(steps <= 0.0)[0])
        raise IdentificationError(
            f"{source}: time does not increase at sample {k + 1} (t = {t[k + 1]:.6f} s)"
        )
    period = float(np.median(steps))
    gaps = np.flatnonzero(steps > settings.max_gap_periods * period)
    if gaps.size:
        k = int(gaps[0])
        lost = int(round(steps[k] / period)) - 1
        raise IdentificationError(
            f"{source}: gap in the data: {steps[k] * 1e3:.3g} ms ({lost} samples lost) at t = {t[k] - t[0]:.3f} s "
            f"({gaps.size} gaps in all); identification needs an unbroken recording"
        )
    taps = settings.filter_taps
    needed = settings.min_duration + (2 * taps + 1) * period
    if t[-1] - t[0] < needed:
        raise IdentificationError(
            f"{source}: too short: {t[-1] - t[0]:.3f} s of data, at least {needed:.3f} s needed "
            f"({settings.min_duration:g} s plus twice the filter's {taps} taps)"
        )
    travel = q.max(axis=0) - q.min(axis=0)
    for j, name in enumerate(JOINT_NAMES):
        if travel[j] < settings.min_range[j]:
            raise IdentificationError(
                f"{source}: no excitation: joint {name} moves over {travel[j]:.4g} "
                f"({'m' if j == 2 else 'rad'}), at least {settings.min_range[j]:.4g} needed"
            )
    effort_rms = np.sqrt(np.mean(e * e, axis=0))
    if np.all(effort_rms < settings.min_effort_rms):
        raise IdentificationError(
            f"{source}: no effort recorded (RMS {effort_rms.tolist()}): the amplifiers were off or nothing commanded"
        )
    # Effort at the sample times: the average of the ticks before and after (ZOH mid-tick).
    e_at = np.empty_like(e)
    e_at[1:] = 0.5 * (e[1:] + e[:-1])
    e_at[0] = e[0]
    kernel = lowpass_kernel(settings.filter_cutoff, period, taps)
    h = (taps - 1) // 2
    n = len(t)
    qf = _convolve_valid(q, kernel)  # samples [h, n - h)
    qd = (qf[2:] - qf[:-2]) / (2.0 * period)  # samples [h + 1, n - h - 1)
    qdd = (qf[2:] - 2.0 * qf[1:-1] + qf[:-2]) / (period * period)
    # The Coulomb column goes through the same filter as the efforts (parallel filtering: a
    # filtered step of the effort at a reversal against a sharp sign would be a model error).
    coulomb = _convolve_valid(np.sign(qd), kernel)  # samples [2h + 1, n - 2h - 1)
    tau = _convolve_valid(e_at, kernel)  # samples [h, n - h)
    first, last = 2 * h + 1, n - 2 * h - 1
    pick = slice(first - (h + 1), last - (h + 1), settings.decimation)
    keep = slice(0, None, settings.decimation)
    return SessionSamples(
        time=t[first:last][keep],
        q=qf[first - h : last - h][keep],
        qd=qd[pick],
        qdd=qdd[pick],
        tau=tau[first - h : last - h][keep],
        source=source,
        period=period,
        duration=float(t[last - 1] - t[first]),
        coulomb=coulomb[keep],
    )


def fill_short_gaps(
    time: np.ndarray,
    position: np.ndarray,
    effort: np.ndarray,
    max_lost: int,
    max_gap_periods: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Fill gaps of at most ``max_lost`` lost samples by linear interpolation (times on the
    nominal period, positions and efforts linear between the samples either side).

    For samples lost on the way to the bag (DDS): the positions are smooth over a few
    milliseconds, and an effort lost is interpolated between its neighbours. Longer gaps are
    left as they are (``prepare_session`` then refuses them).

    Returns:
        ``(time, position, effort, filled)``: the arrays with the inserted samples, and how many
        samples were inserted.
    """
    t = np.asarray(time, dtype=float)
    q = np.asarray(position, dtype=float)
    e = np.asarray(effort, dtype=float)
    if len(t) < 3 or max_lost < 1:
        return t, q, e, 0
    steps = np.diff(t)
    period = float(np.median(steps))
    lost = np.rint(steps / period).astype(int) - 1
    fill = np.flatnonzero((steps > max_gap_periods * period) & (lost <= max_lost) & (lost >= 1))
    if fill.size == 0:
        return t, q, e, 0
    pieces_t, pieces_q, pieces_e = [], [], []
    start = 0
    for k in fill:
        pieces_t.append(t[start : k + 1])
        pieces_q.append(q[start : k + 1])
        pieces_e.append(e[start : k + 1])
        n = int(lost[k])
        fractions = np.arange(1, n + 1) / (n + 1)
        pieces_t.append(t[k] + fractions * (t[k + 1] - t[k]))
        pieces_q.append(q[k] + fractions[:, None] * (q[k + 1] - q[k]))
        pieces_e.append(e[k] + fractions[:, None] * (e[k + 1] - e[k]))
        start = k + 1
    pieces_t.append(t[start:])
    pieces_q.append(q[start:])
    pieces_e.append(e[start:])
    return (
        np.concatenate(pieces_t),
        np.vstack(pieces_q),
        np.vstack(pieces_e),
        int(lost[fill].sum()),
    )


def exact_samples(
    model: ConsoleModel,
    losses: JointLosses,
    time: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    qdd: np.ndarray,
    *,
    source: str = "synthetic",
) -> SessionSamples:
    """Noise-free samples of known states: ``tau`` = the model's inverse dynamics plus ``losses``
    (for tests and for the torque figures of a known truth)."""
    tau = np.array([model.inverse_dynamics(a, b, c) for a, b, c in zip(q, qd, qdd)])
    tau += losses.viscous * qd + losses.coulomb * np.sign(qd) + losses.elasticity * q
    period = float(np.median(np.diff(time))) if len(time) > 1 else 0.0
    return SessionSamples(
        np.asarray(time, float),
        np.asarray(q, float),
        np.asarray(qd, float),
        np.asarray(qdd, float),
        tau,
        source,
        period,
        float(time[-1] - time[0]) if len(time) else 0.0,
    )


# ---------------------------------------------------------------------------------- least squares
@dataclass(frozen=True)
class Consistency:
    """How the full per-body parameters were obtained from the base parameters.

    Attributes:
        method: ``"closest to prior"`` (physical as it is) or ``"constrained"`` (the closest set
            was not physical; the spatial inertias were constrained positive definite).
        physical: every body has mass > 0 and a positive definite inertia.
        bodies: per body ``(name, mass, smallest eigenvalue of I_c)`` of the written set.
        unconstrained_violations: bodies that were not physical before the constraint.
        base_shift_sigma: largest ``|beta_written - beta_LS| / std`` (0 when not constrained).
    """

    method: str
    physical: bool
    bodies: tuple[tuple[str, float, float], ...]
    unconstrained_violations: tuple[str, ...]
    base_shift_sigma: float


@dataclass(frozen=True)
class Fit:
    """Figures of a fit or a validation on one data set (torques [N m, N m, N])."""

    relative_residual: float  #: ||tau - tau_hat|| / ||tau|| over the rows used
    relative_rms: tuple[float, float, float]  #: per joint RMS(tau - tau_hat) / RMS(tau)
    fit_percent: tuple[
        float, float, float
    ]  #: per joint 100 (1 - ||tau - tau_hat|| / ||tau - mean tau||)
    rows: int
    samples: int

    def as_mapping(self) -> dict[str, Any]:
        return {
            "relative_residual": float(self.relative_residual),
            "relative_rms": {n: float(v) for n, v in zip(JOINT_NAMES, self.relative_rms)},
            "fit_percent": {n: float(v) for n, v in zip(JOINT_NAMES, self.fit_percent)},
            "rows": int(self.rows),
            "samples": int(self.samples),
        }


@dataclass(frozen=True)
class IdentificationResult:
    """What :func:`identify` found.

    Attributes:
        base: the base-parameter structure; ``beta`` its identified values, ``beta_std`` their
            standard deviations; ``losses`` (9,) ``[Fv, Fc, Ke]`` per joint with ``losses_std``.
        theta: the 80 written standard parameters (physically consistent, see ``consistency``).
        parameter_set: ``theta`` as a :class:`ParameterSet` with the identified joint losses.
        fit: figures on the identification data; ``sigma`` per joint [N m, N m, N].
        rejected: rows dropped as outliers; ``slow_rows``: rows dropped for low speed.
        fixed_at_zero: loss parameters the LS made negative, fixed at 0 and re-solved.
        condition_number: of the column-normalised weighted regressor of the data.
        sources: the data sets used.
    """

    base: BaseParameters
    beta: np.ndarray
    beta_std: np.ndarray
    losses: np.ndarray
    losses_std: np.ndarray
    theta: np.ndarray
    parameter_set: ParameterSet
    consistency: Consistency
    fit: Fit
    sigma: np.ndarray
    rejected: int
    slow_rows: int
    fixed_at_zero: tuple[str, ...]
    condition_number: float
    sources: tuple[str, ...]
    prior: ParameterSet
    settings: IdentificationSettings = field(repr=False)

    def joint_losses(self) -> JointLosses:
        return JointLosses(
            viscous=self.losses[0:3].copy(),
            coulomb=self.losses[3:6].copy(),
            elasticity=self.losses[6:9].copy(),
        )


def _design(
    regressor: ClosedChainRegressor, base: BaseParameters, data: SessionSamples
) -> tuple[np.ndarray, np.ndarray]:
    """(rows (3N, r + 9), tau (3N,)) of one data set."""
    rigid = regressor.rigid_body_many(data.q, data.qd, data.qdd)[:, base.independent]
    return np.hstack(
        [rigid, regressor.losses_many(data.q, data.qd, data.coulomb_column())]
    ), data.tau.reshape(-1)


def _fit_figures(tau: np.ndarray, predicted: np.ndarray, joints: np.ndarray, samples: int) -> Fit:
    rel_rms, fp = [], []
    for j in range(3):
        sel = joints == j
        err = tau[sel] - predicted[sel]
        ref = tau[sel]
        rms_ref = float(np.sqrt(np.mean(ref * ref))) if ref.size else float("nan")
        rel_rms.append(
            float(np.sqrt(np.mean(err * err))) / rms_ref if rms_ref > 0 else float("nan")
        )
        spread = float(np.linalg.norm(ref - ref.mean())) if ref.size else float("nan")
        fp.append(
            100.0 * (1.0 - float(np.linalg.norm(err)) / spread) if spread > 0 else float("nan")
        )
    return Fit(
        relative_residual=float(np.linalg.norm(tau - predicted) / np.linalg.norm(tau)),
        relative_rms=tuple(rel_rms),
        fit_percent=tuple(fp),
        rows=int(tau.size),
        samples=int(samples),
    )


def _effective_samples(residual: np.ndarray) -> float:
    """Bartlett's effective sample count of a residual with lag-1 autocorrelation ``rho``:
    ``N (1 - rho) / (1 + rho)`` (the filtered data's residuals are correlated)."""
    n = residual.size
    if n < 3:
        return float(n)
    r = residual - residual.mean()
    denom = float(r @ r)
    rho = float(r[1:] @ r[:-1]) / denom if denom > 0 else 0.0
    rho = min(max(rho, 0.0), 0.99)
    return n * (1.0 - rho) / (1.0 + rho)


def identify(
    data: Sequence[SessionSamples],
    *,
    model: ConsoleModel | None = None,
    settings: IdentificationSettings | None = None,
    base: BaseParameters | None = None,
    reject_outliers: bool = True,
) -> IdentificationResult:
    """Identify base parameters and joint losses from one or more data sets (module docstring).

    Args:
        data: prepared samples (:func:`prepare_session`, :func:`exact_samples`).
        model: the structure (geometry, tree) and the prior of the consistency step (default
            ``ConsoleModel.load(settings.prior)``).
        settings: default ``IdentificationSettings.load()``.
        base: a precomputed :func:`base_parameters` (default: computed).
        reject_outliers: reject rows beyond ``outlier_sigma`` (iteratively).

    Raises:
        IdentificationError: no data, too few rows, or a regressor too badly conditioned
            (not enough excitation; names the condition number and the least excited parameter).
    """
    settings = settings if settings is not None else IdentificationSettings.load()
    model = model if model is not None else ConsoleModel.load(settings.prior)
    if not data:
        raise IdentificationError("no data sets given")
    regressor = ClosedChainRegressor(model)
    base = base if base is not None else base_parameters(regressor, settings)
    blocks = [_design(regressor, base, d) for d in data]
    a_all = np.vstack([b[0] for b in blocks])
    tau_all = np.concatenate([b[1] for b in blocks])
    speeds = np.vstack([d.qd for d in data])
    joints = np.tile(np.arange(3), len(speeds))
    slow = np.abs(speeds.reshape(-1)) < settings.min_speed[joints]
    use = ~slow
    n_par = a_all.shape[1]
    if use.sum() < 3 * n_par:
        raise IdentificationError(
            f"too few rows: {int(use.sum())} usable rows (joints moving faster than min_speed) for {n_par} parameters; "
            f"record a longer or faster excitation ({', '.join(d.source for d in data)})"
        )
    names = [f"base[{base.names[i]}]" for i in base.independent] + list(LOSS_PARAMETER_NAMES)
    free = np.ones(n_par, dtype=bool)
    fixed: list[str] = []
    tau_rms = np.array(
        [
            float(np.sqrt(np.mean(tau_all[use & (joints == j)] ** 2)))
            if np.any(use & (joints == j))
            else 0.0
            for j in range(3)
        ]
    )
    sigma_floor = settings.sigma_floor * np.maximum(tau_rms, 1e-12)

    def solve(rows: np.ndarray, weights: np.ndarray) -> np.ndarray:
        a = a_all[rows][:, free] * weights[rows][:, None]
        sol, *_ = np.linalg.lstsq(a, tau_all[rows] * weights[rows], rcond=None)
        out = np.zeros(n_par)
        out[free] = sol
        return out

    rejected = np.zeros_like(use)
    sigma = np.ones(3)
    params = np.zeros(n_par)
    loss_offset = base.rank
    for _ in range(settings.max_iterations):
        rows = use & ~rejected
        weights = 1.0 / sigma[joints]
        params = solve(rows, weights)
        # Friction and elasticity cannot be negative: fix such a term at 0 and solve again.
        negative = [k for k in range(loss_offset, n_par) if free[k] and params[k] < 0.0]
        while negative:
            for k in negative:
                free[k] = False
                fixed.append(f"{LOSS_PARAMETER_NAMES[k - loss_offset]} (LS: {params[k]:.4g})")
            params = solve(rows, weights)
            negative = [k for k in range(loss_offset, n_par) if free[k] and params[k] < 0.0]
        residual = tau_all - a_all @ params
        new_sigma = np.array(
            [
                max(
                    float(np.sqrt(np.mean(residual[rows & (joints == j)] ** 2)))
                    if np.any(rows & (joints == j))
                    else 0.0,
                    sigma_floor[j],
                )
                for j in range(3)
            ]
        )
        new_rejected = rejected
        if reject_outliers:
            new_rejected = use & (np.abs(residual) > settings.outlier_sigma * new_sigma[joints])
        converged = np.array_equal(new_rejected, rejected) and np.allclose(
            new_sigma, sigma, rtol=1e-3
        )
        sigma, rejected = new_sigma, new_rejected
        if converged:
            break
    rows = use & ~rejected
    weights = 1.0 / sigma[joints]
    params = solve(rows, weights)
    a_w = a_all[rows][:, free] * weights[rows][:, None]
    col_norm = np.linalg.norm(a_w, axis=0)
    if np.any(col_norm == 0.0):
        dead = [names[k] for k, c in zip(np.flatnonzero(free), col_norm) if c == 0.0]
        raise IdentificationError(
            f"no excitation of {', '.join(dead)}: their regressor columns are zero in the data "
            f"({', '.join(d.source for d in data)})"
        )
    singular = np.linalg.svd(a_w / col_norm, compute_uv=False)
    condition = float(singular[0] / singular[-1]) if singular[-1] > 0 else float("inf")
    if condition > settings.max_condition:
        # The parameter worst determined: largest diagonal of the scaled covariance.
        cov_scaled = np.linalg.pinv((a_w / col_norm).T @ (a_w / col_norm))
        worst = names[int(np.flatnonzero(free)[int(np.argmax(np.diag(cov_scaled)))])]
        raise IdentificationError(
            f"not enough excitation: the data's regressor has condition number {condition:.3g} "
            f"(column-normalised, at most {settings.max_condition:g}); least determined: {worst} "
            f"({', '.join(d.source for d in data)})"
        )
    residual_w = (tau_all - a_all @ params)[rows] * weights[rows]
    n_rows, n_free = int(rows.sum()), int(free.sum())
    chi2 = float(residual_w @ residual_w) / max(n_rows - n_free, 1)
    # Rows are interleaved by joint; the correlation in time is within each joint's rows.
    inflation = float(
        np.mean(
            [
                residual_w[joints[rows] == j].size
                / max(_effective_samples(residual_w[joints[rows] == j]), 1.0)
                for j in range(3)
            ]
        )
    )
    cov = np.zeros((n_par, n_par))
    cov[np.ix_(free, free)] = np.linalg.inv(a_w.T @ a_w) * chi2 * inflation
    std = np.sqrt(np.diag(cov))
    beta, losses = params[:loss_offset], params[loss_offset:]
    prior = model.params
    theta, consistency = consistent_parameters(
        regressor, base, beta, cov[:loss_offset, :loss_offset], prior, settings
    )
    losses_obj = JointLosses(
        viscous=losses[0:3].copy(), coulomb=losses[3:6].copy(), elasticity=losses[6:9].copy()
    )
    bodies = tuple(
        body_from_standard_parameters(name, theta[10 * i : 10 * i + 10])
        for i, name in enumerate(BODY_NAMES)
    )
    parameter_set = ParameterSet(
        name="identified_from_bags",
        description="identified from session bags: " + ", ".join(d.source for d in data),
        psi0=prior.psi0,
        bodies=bodies,
        source="identification",
        losses=losses_obj,
    )
    predicted = a_all @ params
    fit = _fit_figures(
        tau_all[rows], predicted[rows], joints[rows], sum(len(d.time) for d in data)
    )
    return IdentificationResult(
        base=base,
        beta=beta,
        beta_std=std[:loss_offset],
        losses=losses,
        losses_std=std[loss_offset:],
        theta=theta,
        parameter_set=parameter_set,
        consistency=consistency,
        fit=fit,
        sigma=sigma,
        rejected=int(rejected.sum()),
        slow_rows=int(slow.sum()),
        fixed_at_zero=tuple(fixed),
        condition_number=condition,
        sources=tuple(d.source for d in data),
        prior=prior,
        settings=settings,
    )


# ---------------------------------------------------------------------------------- consistency
def _prior_scale(prior_theta: np.ndarray, length: float) -> np.ndarray:
    """Per-parameter scale of the distance to the prior: m, m L, m L^2 of each body."""
    scale = np.empty_like(prior_theta)
    for i in range(len(BODY_NAMES)):
        m = max(abs(prior_theta[10 * i]), 1e-6)
        scale[10 * i] = m
        scale[10 * i + 1 : 10 * i + 4] = m * length
        scale[10 * i + 4 : 10 * i + 10] = m * length * length
    return scale


def _barrier_basis() -> np.ndarray:
    """(10, 6, 6): d spatial_inertia / d theta_k (the map is linear)."""
    return np.array([spatial_inertia(row) for row in np.eye(PARAMETERS_PER_BODY)])


def consistent_parameters(
    regressor: ClosedChainRegressor,
    base: BaseParameters,
    beta: np.ndarray,
    beta_cov: np.ndarray,
    prior: ParameterSet,
    settings: IdentificationSettings,
) -> tuple[np.ndarray, Consistency]:
    """Full per-body parameters for the identified base parameters.

    First the set closest to the prior (distance scaled per body by ``m``, ``m L``, ``m L^2``,
    ``L = length_scale``) among those with exactly these base parameters:
    ``theta = theta0 + W^-1 K^T (K W^-1 K^T)^-1 (beta - K theta0)``; it reproduces the identified
    torques exactly. If a body of it is not physical (mass <= 0 or its inertia about the centre
    of mass not positive definite), the spatial inertia of every body is **constrained** positive
    definite: minimise ``(K theta - beta)^T C^-1 (K theta - beta) + w |theta - theta0|^2_W``
    (C the covariance of ``beta``) with a log-det barrier, Newton steps from the (physical) prior;
    the result then reproduces the torques only as well as the constraint allows, and
    ``base_shift_sigma`` says by how many standard deviations ``beta`` moved.
    """
    theta0 = regressor.standard_parameters(prior)
    k = base.matrix()
    scale = _prior_scale(theta0, settings.length_scale)
    w_inv = scale * scale
    kw = k * w_inv
    theta = theta0 + w_inv * (k.T @ np.linalg.solve(kw @ k.T, beta - k @ theta0))
    violations = tuple(
        name
        for i, name in enumerate(BODY_NAMES)
        if not body_consistency(theta[10 * i : 10 * i + 10])[0]
    )
    method, shift = "closest to prior", 0.0
    if violations:
        theta = _constrained(k, beta, beta_cov, theta0, scale, settings)
        std = np.sqrt(np.maximum(np.diag(beta_cov), np.finfo(float).tiny))
        shift = float(np.max(np.abs(k @ theta - beta) / std))
        method = "constrained"
    bodies = []
    physical = True
    for i, name in enumerate(BODY_NAMES):
        ok, mass, eig = body_consistency(theta[10 * i : 10 * i + 10])
        physical &= ok
        bodies.append((name, float(mass), float(eig[0])))
    return theta, Consistency(method, bool(physical), tuple(bodies), violations, shift)


def _constrained(
    k: np.ndarray,
    beta: np.ndarray,
    beta_cov: np.ndarray,
    theta0: np.ndarray,
    scale: np.ndarray,
    settings: IdentificationSettings,
) -> np.ndarray:
    """Log-det barrier Newton method for :func:`consistent_parameters` (variables scaled by ``scale``)."""
    basis = _barrier_basis()
    n_bodies = len(BODY_NAMES)
    # Work in x = theta / scale.
    ks = k * scale
    info = np.linalg.pinv(beta_cov)
    info = 0.5 * (info + info.T)
    quad = ks.T @ info @ ks
    norm = max(float(np.trace(quad)) / quad.shape[0], 1e-300)
    quad = quad / norm
    lin = ks.T @ info @ beta / norm
    x0 = theta0 / scale
    prior_w = settings.prior_weight
    bases = [basis * scale[10 * i : 10 * i + 10][:, None, None] for i in range(n_bodies)]

    def spatial(x: np.ndarray, i: int) -> np.ndarray:
        return np.tensordot(x[10 * i : 10 * i + 10], bases[i], axes=1)

    def feasible(x: np.ndarray) -> bool:
        for i in range(n_bodies):
            try:
                np.linalg.cholesky(spatial(x, i))
            except np.linalg.LinAlgError:
                return False
        return True

    def objective(x: np.ndarray, mu: float) -> float:
        value = 0.5 * x @ quad @ x - lin @ x + 0.5 * prior_w * float((x - x0) @ (x - x0))
        for i in range(n_bodies):
            value -= mu * float(np.linalg.slogdet(spatial(x, i))[1])
        return value

    if not feasible(x0):
        raise IdentificationError(
            f"the prior {settings.prior!r} is itself not physical: cannot constrain"
        )
    x = x0.copy()
    mu = settings.barrier_start
    while mu >= settings.barrier_end:
        for _ in range(50):
            grad = quad @ x - lin + prior_w * (x - x0)
            hess = quad + prior_w * np.eye(len(x))
            for i in range(n_bodies):
                s_inv = np.linalg.inv(spatial(x, i))
                e = bases[i]
                se = np.einsum("ab,kbc->kac", s_inv, e)
                sl = slice(10 * i, 10 * i + 10)
                grad[sl] -= mu * np.einsum("kaa->k", se)
                hess[sl, sl] += mu * np.einsum("kab,lba->kl", se, se)
            step = -np.linalg.solve(hess, grad)
            decrement = float(-grad @ step)
            if decrement < 1e-12:
                break
            t, f0 = 1.0, objective(x, mu)
            while t > 1e-12:
                trial = x + t * step
                if feasible(trial) and objective(trial, mu) <= f0 - 0.25 * t * decrement:
                    break
                t *= 0.5
            else:
                break
            x = x + t * step
        mu *= settings.barrier_factor
    return x * scale


# ---------------------------------------------------------------------------------- truths
def perturbation_factors(
    bodies: int, seed: int, *, mass_fraction: float, loss_fraction: float
) -> tuple[np.ndarray, np.ndarray]:
    """The factors :func:`perturbed_parameter_set` draws for ``seed``: one per body's mass
    (``bodies``,) uniform in ``1 +- mass_fraction``, then (3, 3) for the joint losses uniform in
    ``1 +- loss_fraction`` (rows viscous, Coulomb, elasticity; columns phi, psi, d)."""
    rng = np.random.default_rng(seed)
    masses = rng.uniform(1.0 - mass_fraction, 1.0 + mass_fraction, bodies)
    losses = rng.uniform(1.0 - loss_fraction, 1.0 + loss_fraction, (3, 3))
    return masses, losses


def perturbed_parameter_set(
    params: ParameterSet,
    losses: JointLosses,
    seed: int,
    *,
    mass_fraction: float = 0.10,
    loss_fraction: float = 0.25,
    name: str | None = None,
) -> ParameterSet:
    """A seeded console that differs from ``params``: every body's mass times a factor uniform in
    ``1 +- mass_fraction`` (centres of mass and inertias about them scaled with the mass, i.e. the
    same shape made denser), every joint-loss coefficient times one in ``1 +- loss_fraction``.
    The result carries its losses (``ParameterSet.losses``): written with ``save_parameter_set``
    it is a truth file for the emulator's ``--params``."""
    factors, scale = perturbation_factors(
        len(params.bodies), seed, mass_fraction=mass_fraction, loss_fraction=loss_fraction
    )
    bodies = tuple(
        Body(
            name=b.name,
            mass=b.mass * f,
            com=np.array(b.com),
            ixx=b.ixx * f,
            iyy=b.iyy * f,
            izz=b.izz * f,
            ixy=b.ixy * f,
            ixz=b.ixz * f,
            iyz=b.iyz * f,
        )
        for b, f in zip(params.bodies, factors)
    )
    perturbed = JointLosses(
        viscous=losses.viscous * scale[0],
        coulomb=losses.coulomb * scale[1],
        elasticity=losses.elasticity * scale[2],
    )
    return ParameterSet(
        name=name or f"{params.name}_perturbed_{seed}",
        description=(
            f"{params.name} with masses (and inertias) x U(1 +- {mass_fraction:g}) and joint losses x "
            f"U(1 +- {loss_fraction:g}), seed {seed}"
        ),
        psi0=params.psi0,
        bodies=bodies,
        source=f"perturbed_parameter_set(seed={seed})",
        losses=perturbed,
    )


# ---------------------------------------------------------------------------------- validation
def predict(result: IdentificationResult, data: SessionSamples) -> np.ndarray:
    """Torques (N, 3) of the identified base parameters and losses on ``data``'s states."""
    regressor = ClosedChainRegressor(ConsoleModel.load(result.settings.prior))
    a, _ = _design(regressor, result.base, data)
    return (a @ np.concatenate([result.beta, result.losses])).reshape(-1, 3)


def validate(result: IdentificationResult, data: SessionSamples) -> Fit:
    """Figures of the identified model on another data set (cross-validation): every row whose
    joint moves faster than ``min_speed`` (as in the fit), no outlier rejection."""
    predicted = predict(result, data).reshape(-1)
    tau = data.tau.reshape(-1)
    joints = np.tile(np.arange(3), len(data.time))
    use = np.abs(data.qd.reshape(-1)) >= result.settings.min_speed[joints]
    return _fit_figures(tau[use], predicted[use], joints[use], len(data.time))


def model_torques(
    model: ConsoleModel, losses: JointLosses, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray
) -> np.ndarray:
    """``inverse_dynamics + Fv qd + Fc sign(qd) + Ke q`` (N, 3) of a model and losses."""
    tau = np.array([model.inverse_dynamics(a, b, c) for a, b, c in zip(q, qd, qdd)])
    return tau + losses.viscous * qd + losses.coulomb * np.sign(qd) + losses.elasticity * q


def excitation_condition(
    trajectory,
    model: ConsoleModel | None = None,
    settings: IdentificationSettings | None = None,
    *,
    weights: np.ndarray | None = None,
) -> float:
    """Condition number of the base regressor (with the loss columns) stacked over one period of
    ``trajectory`` (an ``arash_control.control.trajectories`` object with ``sample_many`` and ``period``),
    rows weighted by ``weights`` (default: 1 / the rated efforts), columns normalised."""
    settings = settings if settings is not None else IdentificationSettings.load()
    model = model if model is not None else ConsoleModel.load(settings.prior)
    regressor = ClosedChainRegressor(model)
    base = base_parameters(regressor, settings)
    times = np.arange(0.0, float(trajectory.period), settings.excitation_sample_period)
    s = trajectory.sample_many(times)
    rigid = regressor.rigid_body_many(s.q, s.qd, s.qdd)[:, base.independent]
    a = np.hstack([rigid, regressor.losses_many(s.q, s.qd)])
    w = weights if weights is not None else 1.0 / ConsoleConfig.load().effort_limit
    a = a * np.tile(w, len(times))[:, None]
    a = a / np.linalg.norm(a, axis=0)
    singular = np.linalg.svd(a, compute_uv=False)
    return float(singular[0] / singular[-1])


# ---------------------------------------------------------------------------------- output
def write_parameter_file(
    result: IdentificationResult,
    path: str | os.PathLike[str],
    *,
    validation: Mapping[str, Fit] | None = None,
    created: datetime | None = None,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write the identified set in the layout of ``ConsoleModel.load(params=path)`` and the
    controller's ``model_params``: ``name``, ``description``, ``psi0``, the eight ``bodies`` and
    ``joint_losses`` (the feed-forward's ``Fv``, ``Fc``, ``Ke``), plus an ``identification``
    mapping (sources, date, settings file, fit and validation figures, base parameters with
    their standard deviations, the consistency step). A comment header repeats the figures.

    Raises:
        IdentificationError: the file cannot be written.
    """
    path = Path(path)
    created = created if created is not None else datetime.now(timezone.utc)
    mapping = result.parameter_set.to_mapping()
    mapping["name"] = path.stem
    fit = result.fit
    labels = result.base.labels()
    info: dict[str, Any] = {
        "sources": list(result.sources),
        "created": created.isoformat(timespec="seconds"),
        "settings": result.settings.source,
        "prior": result.prior.name,
        "condition_number": float(result.condition_number),
        "fit": fit.as_mapping(),
        "sigma": {n: float(v) for n, v in zip(JOINT_NAMES, result.sigma)},
        "rows_rejected_outliers": int(result.rejected),
        "rows_dropped_slow": int(result.slow_rows),
        "losses_fixed_at_zero": list(result.fixed_at_zero),
        "consistency": {
            "method": result.consistency.method,
            "physical": bool(result.consistency.physical),
            "not_physical_before_constraint": list(result.consistency.unconstrained_violations),
            "base_shift_sigma": float(result.consistency.base_shift_sigma),
        },
        "joint_losses_std": {
            term: [float(v) for v in result.losses_std[3 * i : 3 * i + 3]]
            for i, term in enumerate(("viscous", "coulomb", "elasticity"))
        },
        "base_parameters": [
            {"name": label, "value": float(v), "std": float(s)}
            for label, v, s in zip(labels, result.beta, result.beta_std)
        ],
    }
    if validation:
        info["validation"] = {name: f.as_mapping() for name, f in validation.items()}
    if extra:
        info.update(dict(extra))
    mapping["identification"] = info
    lines = [
        "# ARASH:ASiST parameter set identified from session bags (ros_ws/identify.sh).",
        f"# Created {info['created']} from: {', '.join(result.sources)}",
        f"# Fit: relative residual {fit.relative_residual:.4g}; FP % "
        + ", ".join(f"{n} {v:.2f}" for n, v in zip(JOINT_NAMES, fit.fit_percent))
        + f"; condition number {result.condition_number:.4g}; {result.base.rank} base parameters + 9 losses.",
    ]
    for name, f in (validation or {}).items():
        lines.append(
            f"# Validation on {name}: relative residual {f.relative_residual:.4g}; FP % "
            + ", ".join(f"{n} {v:.2f}" for n, v in zip(JOINT_NAMES, f.fit_percent))
        )
    lines.append(
        f"# Consistency: {result.consistency.method}; physical: {result.consistency.physical}."
    )
    lines.append(
        "# Layout of one entry of parameter_sets in config/mechanism.yaml plus joint_losses; load it with"
    )
    lines.append(
        '# ConsoleModel.load(params="<this file>") or the controller parameter model_params:=<this file>.'
    )
    text = (
        "\n".join(lines)
        + "\n"
        + yaml.safe_dump(mapping, sort_keys=False, default_flow_style=None, width=120)
    )
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise IdentificationError(f"cannot write {path}: {exc.strerror or exc}") from exc
    return path
