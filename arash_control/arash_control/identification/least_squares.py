"""Weighted least squares on the base regressor and the joint losses (:func:`identify`), with
slow-row dropping, outlier rejection, standard deviations and the fit's figures. No rclpy."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from arash_dynamics.config import (
    BODY_NAMES,
    JOINT_NAMES,
    JointLosses,
    ParameterSet,
)
from arash_dynamics.model import ConsoleModel

from .consistency import Consistency, consistent_parameters
from .regressor import (
    LOSS_PARAMETER_NAMES,
    BaseParameters,
    ClosedChainRegressor,
    base_parameters,
    body_from_standard_parameters,
)
from .samples import SessionSamples
from .settings import IdentificationError, IdentificationSettings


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


def design_matrix(
    regressor: ClosedChainRegressor, base: BaseParameters, data: SessionSamples
) -> tuple[np.ndarray, np.ndarray]:
    """(rows (3N, r + 9), tau (3N,)) of one data set."""
    rigid = regressor.rigid_body_many(data.q, data.qd, data.qdd)[:, base.independent]
    return np.hstack(
        [rigid, regressor.losses_many(data.q, data.qd, data.coulomb_column())]
    ), data.tau.reshape(-1)


def fit_figures(tau: np.ndarray, predicted: np.ndarray, joints: np.ndarray, samples: int) -> Fit:
    """The :class:`Fit` of ``predicted`` against ``tau`` (rows of joint ``joints``), ``samples``
    the data set's sample count."""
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
        data: prepared samples (:func:`.samples.prepare_session`, :func:`.samples.exact_samples`).
        model: the structure (geometry, tree) and the prior of the consistency step (default
            ``ConsoleModel.load(settings.prior)``).
        settings: default ``IdentificationSettings.load()``.
        base: a precomputed :func:`.regressor.base_parameters` (default: computed).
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
    blocks = [design_matrix(regressor, base, d) for d in data]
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
    fit = fit_figures(tau_all[rows], predicted[rows], joints[rows], sum(len(d.time) for d in data))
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
