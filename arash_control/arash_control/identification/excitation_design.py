"""Design an excitation trajectory for identification: a 5-harmonic Fourier series per joint
that minimises the condition number of the identification regressor within the workspace and
the rated limits. No rclpy.

::

    python -m arash_control.identification.excitation_design [--seed 1] [--candidates 300] [--iterations 600]

Form (docs/spec/mechanism.md, "Excitation for identification"):
``q_i(t) = q0_i + sum_l (a_il/(l wf)) sin(l wf t) - (b_il/(l wf)) cos(l wf t)``, period and
harmonics and joint limits from the ``excitation`` entry of ``config/trajectories.yaml``.

* Start at rest: ``sum_l a_il = 0`` (qd(0) = 0), ``sum_l b_il / l = 0`` (q(0) = q0) and
  ``sum_l l b_il = 0`` (qdd(0) = 0), by projecting the coefficients onto that null space, so the
  controller's start-up move ends in a state the trajectory starts from.
* Each joint is scaled and offset to span its limits less ``margin`` (5 %) of the range on each
  side.
* Cost: the condition number of the base + joint-loss regressor stacked over one period
  (:func:`.validation.excitation_condition`'s weighting: rows by 1 / the rated efforts, columns
  normalised).
* Feasible: peak speed at most ``speed_fraction`` of the rated speed and peak effort (inverse
  dynamics + the published losses) at most ``effort_fraction`` of the rated effort; the result is
  then checked by the controller's own acceptance check.
* Search: seeded random candidates, then a hill climb with a shrinking step.

Prints the cost of the configured trajectory and of the design, and the design as a YAML entry
for ``config/trajectories.yaml`` (not written there: a new excitation changes the fixture bag
and the figures measured with it).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import yaml

from arash_dynamics.config import JOINT_NAMES, ConsoleConfig
from arash_dynamics.model import ConsoleModel

from .regressor import ClosedChainRegressor, base_parameters
from .settings import IdentificationSettings
from .validation import model_torques
from ..control.controller_config import (
    ControllerSettings,
    TrajectoryRefused,
    check_trajectory,
    full_losses,
)
from ..control.trajectories import FourierSeries, load_trajectory, load_trajectory_config


@dataclass(frozen=True)
class DesignSettings:
    """What the search may do (defaults: the existing excitation's rules)."""

    margin: float = 0.05  #: of each joint's range, kept free on each side
    speed_fraction: float = 0.9  #: of the rated speed, at most
    effort_fraction: float = 0.7  #: of the rated effort, at most (the acceptance check allows 0.8)
    sample_period: float = 0.1  #: s, sampling of the cost during the search


def _constraint_projection(harmonics: int) -> np.ndarray:
    """Projection (2L, 2L) of ``[a, b]`` onto ``sum a = 0, sum b/l = 0, sum l b = 0``."""
    l = np.arange(1, harmonics + 1, dtype=float)  # noqa: E741 - l: the harmonic index, as in the paper
    zeros = np.zeros(harmonics)
    c = np.array(
        [
            np.concatenate([np.ones(harmonics), zeros]),
            np.concatenate([zeros, 1.0 / l]),
            np.concatenate([zeros, l]),
        ]
    )
    return np.eye(2 * harmonics) - c.T @ np.linalg.solve(c @ c.T, c)


class ExcitationDesigner:
    """Builds, scores and searches Fourier excitations (module docstring)."""

    def __init__(
        self, *, model: ConsoleModel | None = None, settings: DesignSettings | None = None
    ):
        entry = load_trajectory_config()["excitation"]
        self.period = float(entry["period"])
        self.harmonics = int(entry["harmonics"])
        self.lower = np.array(entry["lower"], dtype=float)
        self.upper = np.array(entry["upper"], dtype=float)
        self.settings = settings if settings is not None else DesignSettings()
        self.model = model if model is not None else ConsoleModel.load("cad")
        ident = IdentificationSettings.load()
        self.regressor = ClosedChainRegressor(self.model)
        self.base = base_parameters(self.regressor, ident)
        console = ConsoleConfig.load()
        self.velocity_limit = console.velocity_limit
        self.effort_limit = console.effort_limit
        self.losses = self.model.joint_losses
        self.projection = _constraint_projection(self.harmonics)
        self.wf = 2.0 * np.pi / self.period

    def build(self, x: np.ndarray) -> FourierSeries:
        """The trajectory of raw coefficients ``x`` (3, 2L): projected onto the start-at-rest
        constraints, then scaled and offset to span the limits less the margin."""
        x = np.asarray(x, dtype=float).reshape(3, 2 * self.harmonics) @ self.projection.T
        a, b = x[:, : self.harmonics], x[:, self.harmonics :]
        probe = FourierSeries(a=a, b=b, q0=np.zeros(3), period=self.period)
        q = probe.sample_many(np.arange(0.0, self.period, 0.01)).q
        span = self.upper - self.lower
        lo, hi = self.lower + self.settings.margin * span, self.upper - self.settings.margin * span
        extent = np.maximum(q.max(axis=0) - q.min(axis=0), 1e-12)
        scale = (hi - lo) / extent
        q0 = lo - scale * q.min(axis=0)
        return FourierSeries(
            a=a * scale[:, None],
            b=b * scale[:, None],
            q0=q0,
            period=self.period,
            name="excitation",
        )

    def cost(self, traj: FourierSeries, sample_period: float | None = None) -> float:
        """Condition number of the weighted, column-normalised base + loss regressor; inf if the
        trajectory breaks the speed or effort bound of the settings."""
        step = sample_period if sample_period is not None else self.settings.sample_period
        fine = traj.sample_many(np.arange(0.0, self.period, 0.01))
        if np.any(
            np.abs(fine.qd).max(axis=0) > self.settings.speed_fraction * self.velocity_limit
        ):
            return float("inf")
        s = traj.sample_many(np.arange(0.0, self.period, step))
        tau = model_torques(self.model, self.losses, s.q, s.qd, s.qdd)
        if np.any(np.abs(tau).max(axis=0) > self.settings.effort_fraction * self.effort_limit):
            return float("inf")
        rigid = self.regressor.rigid_body_many(s.q, s.qd, s.qdd)[:, self.base.independent]
        a = np.hstack([rigid, self.regressor.losses_many(s.q, s.qd)])
        a = a * np.tile(1.0 / self.effort_limit, len(s.q))[:, None]
        norms = np.linalg.norm(a, axis=0)
        if np.any(norms == 0.0):
            return float("inf")
        singular = np.linalg.svd(a / norms, compute_uv=False)
        return float(singular[0] / singular[-1])

    def search(
        self, *, seed: int, candidates: int, iterations: int, start: np.ndarray | None = None
    ) -> tuple[np.ndarray, float]:
        """Seeded random search then hill climbing; returns ``(x, cost)`` of the best found."""
        rng = np.random.default_rng(seed)
        best_x, best = (
            (start, self.cost(self.build(start))) if start is not None else (None, float("inf"))
        )
        for _ in range(candidates):
            x = rng.normal(size=(3, 2 * self.harmonics))
            c = self.cost(self.build(x))
            if c < best:
                best_x, best = x, c
        if best_x is None:
            raise TrajectoryRefused(f"no feasible excitation among {candidates} random candidates")
        step = 0.3
        for k in range(iterations):
            trial = best_x + step * rng.normal(size=best_x.shape)
            c = self.cost(self.build(trial))
            if c < best:
                best_x, best = trial, c
            if (k + 1) % 100 == 0:
                step *= 0.7
        return best_x, best


def trajectory_entry(traj: FourierSeries, period: float) -> dict:
    """A ``config/trajectories.yaml`` entry of ``traj`` (kind fourier)."""
    return {
        "kind": "fourier",
        "period": period,
        "harmonics": int(traj.a.shape[1]),
        "q0": [float(f"{v:.9g}") for v in traj.q0],
        "a": {j: [float(f"{v:.9g}") for v in traj.a[i]] for i, j in enumerate(JOINT_NAMES)},
        "b": {j: [float(f"{v:.9g}") for v in traj.b[i]] for i, j in enumerate(JOINT_NAMES)},
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m arash_control.identification.excitation_design",
        description=__doc__.split("\n\n")[0],
    )
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--candidates", type=int, default=300)
    parser.add_argument("--iterations", type=int, default=600)
    args = parser.parse_args(argv)
    designer = ExcitationDesigner()
    current = load_trajectory("excitation")
    print(f"configured excitation: condition number {designer.cost(current, 0.05):.4g}")
    x, _ = designer.search(seed=args.seed, candidates=args.candidates, iterations=args.iterations)
    design = designer.build(x)
    settings = ControllerSettings.load()
    try:
        report = check_trajectory(
            design,
            model=designer.model.copy(),
            losses=full_losses(settings, designer.losses),
            lower=designer.model.workspace_lower + settings.check_margin,
            upper=designer.model.workspace_upper - settings.check_margin,
            velocity_limit=settings.check_velocity_fraction * designer.velocity_limit,
            effort_limit=settings.check_effort_fraction * designer.effort_limit,
            sample_period=settings.check_sample_period,
            max_horizon=settings.check_max_horizon,
        )
    except TrajectoryRefused as exc:
        print(f"design refused by the acceptance check: {exc}")
        return 1
    print(
        f"design (seed {args.seed}): condition number {designer.cost(design, 0.05):.4g}; peak speed "
        + ", ".join(
            f"{j} {100 * v:.0f} %"
            for j, v in zip(JOINT_NAMES, report.peak_speed / designer.velocity_limit)
        )
        + "; peak effort "
        + ", ".join(
            f"{j} {100 * v:.0f} %"
            for j, v in zip(JOINT_NAMES, report.peak_effort / designer.effort_limit)
        )
    )
    print(
        yaml.safe_dump(
            {"excitation": trajectory_entry(design, designer.period)},
            sort_keys=False,
            default_flow_style=None,
            width=120,
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
