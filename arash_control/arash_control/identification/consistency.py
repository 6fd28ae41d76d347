"""Base parameters turned into a full per-body set that is physically consistent: the set
closest to the prior, or, when that one is not physical, a log-det barrier Newton method that
keeps every spatial inertia positive definite. No rclpy."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from arash_dynamics.config import (
    BODY_NAMES,
    ParameterSet,
)

from .regressor import (
    PARAMETERS_PER_BODY,
    BaseParameters,
    ClosedChainRegressor,
    body_consistency,
    spatial_inertia,
)
from .settings import IdentificationError, IdentificationSettings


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
