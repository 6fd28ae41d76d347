"""Figures of an identified model on other data (cross-validation), a model's torques, and the
condition number of an excitation trajectory. No rclpy."""

from __future__ import annotations

import numpy as np

from arash_dynamics.config import (
    ConsoleConfig,
    JointLosses,
)
from arash_dynamics.model import ConsoleModel

from .least_squares import Fit, IdentificationResult, design_matrix, fit_figures
from .regressor import ClosedChainRegressor, base_parameters
from .samples import SessionSamples
from .settings import IdentificationSettings


def predict(result: IdentificationResult, data: SessionSamples) -> np.ndarray:
    """Torques (N, 3) of the identified base parameters and losses on ``data``'s states."""
    regressor = ClosedChainRegressor(ConsoleModel.load(result.settings.prior))
    a, _ = design_matrix(regressor, result.base, data)
    return (a @ np.concatenate([result.beta, result.losses])).reshape(-1, 3)


def validate(result: IdentificationResult, data: SessionSamples) -> Fit:
    """Figures of the identified model on another data set (cross-validation): every row whose
    joint moves faster than ``min_speed`` (as in the fit), no outlier rejection."""
    predicted = predict(result, data).reshape(-1)
    tau = data.tau.reshape(-1)
    joints = np.tile(np.arange(3), len(data.time))
    use = np.abs(data.qd.reshape(-1)) >= result.settings.min_speed[joints]
    return fit_figures(tau[use], predicted[use], joints[use], len(data.time))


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
