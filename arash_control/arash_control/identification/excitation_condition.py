"""How exciting a trajectory is for identification, and whether the console may run it. No rclpy.

::

    python -m arash_control.identification.excitation_condition [TRAJECTORY ...] [--params cad]

For each named trajectory of ``config/trajectories.yaml`` (default: excitation, tracking,
cross_validation): the condition number of the base + joint-loss regressor stacked over one
period (:func:`.validation.excitation_condition`: rows weighted by the rated
efforts, columns normalised), and the controller's own acceptance check (workspace, rated speed,
80 % of the rated effort with the joint losses) with the peaks as fractions of the limits.
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from arash_dynamics.config import JOINT_NAMES, ConsoleConfig
from arash_dynamics.model import ConsoleModel

from .settings import IdentificationSettings
from .validation import excitation_condition
from ..control.controller_config import (
    ControllerError,
    ControllerSettings,
    TrajectoryRefused,
    full_losses,
    prepare_trajectory,
)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m arash_control.identification.excitation_condition",
        description=__doc__.split("\n\n")[0],
    )
    parser.add_argument(
        "trajectories", nargs="*", default=["excitation", "tracking", "cross_validation"]
    )
    parser.add_argument(
        "--params", default="cad", help="model of the check and the regressor (default cad)"
    )
    args = parser.parse_args(argv)
    model = ConsoleModel.load(args.params)
    console = ConsoleConfig.load()
    settings = ControllerSettings.load()
    ident = IdentificationSettings.load()
    status = 0
    for name in args.trajectories:
        try:
            prepared = prepare_trajectory(
                name,
                model=model.copy(),
                settings=settings,
                losses=full_losses(settings, model.joint_losses),
                effort_limit=console.effort_limit,
                velocity_limit=console.velocity_limit,
            )
        except (ControllerError, TrajectoryRefused) as exc:
            print(f"{name}: {exc}")
            status = 1
            continue
        report = prepared.report
        cond = excitation_condition(prepared.trajectory, model, ident)
        speed = 100 * report.peak_speed / console.velocity_limit
        effort = 100 * report.peak_effort / console.effort_limit
        print(
            f"{name}: condition number {cond:.4g}; accepted; peak speed "
            + ", ".join(f"{j} {v:.0f} %" for j, v in zip(JOINT_NAMES, speed))
            + "; peak effort "
            + ", ".join(f"{j} {v:.0f} %" for j, v in zip(JOINT_NAMES, effort))
            + " of the rated limits"
        )
    return status


if __name__ == "__main__":
    sys.exit(main())
