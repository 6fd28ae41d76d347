"""The whole chain, record -> identify -> control, on a perturbed emulated console. No rclpy.

In-process and deterministic (the emulator's native plant and the native controller with the
board's timing, :mod:`arash_control.tools.simulate`): a seeded truth (``identified`` with masses
+-10 % and joint losses +-25 %), an excitation session written as a bag, ``identify`` on that
bag, then the paper's tracking trajectory for ``--seconds`` against the same truth with the
nominal model (``cad`` and the published losses) and with the identified file, in one run.

::

    python -m arash_control.identification.benchmark [--seed 1] [--seconds 600] [--out DIR]

Prints the figures of issue 13 (torque relative RMS of the identified set against the truth on
the validation trajectories, the error of each loss coefficient, the closed-loop tip errors)
and the wall time of every stage; writes ``benchmark.json`` (and the bag, the truth and the
identified file) to ``--out``. Asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from arash_dynamics.config import JOINT_NAMES, save_parameter_set
from arash_dynamics.model import ConsoleModel

from .least_squares import identify
from .parameter_file import write_parameter_file
from .settings import IdentificationSettings
from .validation import model_torques
from .excitation_bag import run_session, truth_set, write_session_bag
from .identify import session_samples
from ..control.trajectories import load_trajectory

LOSS_TERMS = ("viscous", "coulomb", "elasticity")


def torque_figures(
    truth: ConsoleModel, model: ConsoleModel, trajectories: Sequence[str]
) -> dict[str, list[float]]:
    """Per trajectory, per joint: RMS(tau_model - tau_truth) / RMS(tau_truth) over one period."""
    out = {}
    for name in trajectories:
        traj = load_trajectory(name)
        s = traj.sample_many(np.arange(0.0, traj.period, 0.005))
        a = model_torques(truth, truth.joint_losses, s.q, s.qd, s.qdd)
        b = model_torques(model, model.joint_losses, s.q, s.qd, s.qdd)
        out[name] = np.sqrt(np.mean((a - b) ** 2, axis=0) / np.mean(a**2, axis=0)).tolist()
    return out


def loss_errors(truth: ConsoleModel, model: ConsoleModel) -> dict[str, list[float | None]]:
    """Relative error of each loss coefficient (None where the truth's is 0: the absolute value)."""
    out = {}
    for term in LOSS_TERMS:
        want, got = getattr(truth.joint_losses, term), getattr(model.joint_losses, term)
        out[term] = [float((g - w) / w) if w > 0 else None for g, w in zip(got, want)]
    return out


def tracking_error(truth, controller_params: str, seconds: float) -> dict[str, float]:
    result = run_session(
        truth, trajectory="tracking", seconds=seconds, controller_params=controller_params
    )
    mask = np.array([segment == "tracking" for segment in result.segment])
    peak, rms = result.tip_error(mask)
    return {"max_um": peak, "rms_um": rms, "seconds_on_trajectory": float(mask.sum() * 1e-3)}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m arash_control.identification.benchmark",
        description=__doc__.split("\n\n")[0],
    )
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--seconds", type=float, default=600.0, help="closed-loop seconds per model (default 600)"
    )
    parser.add_argument(
        "--out", type=Path, default=None, help="folder for the bag, files and benchmark.json"
    )
    args = parser.parse_args(argv)
    out = args.out if args.out is not None else Path(tempfile.mkdtemp(prefix="ident_benchmark_"))
    out.mkdir(parents=True, exist_ok=True)
    walls: dict[str, float] = {}

    t0 = time.perf_counter()
    truth = truth_set(args.seed)
    truth_path = save_parameter_set(truth, out / f"truth_seed{args.seed}.yaml")
    bag = out / f"excitation_seed{args.seed}"
    write_session_bag(
        run_session(truth), bag, note=f"identification benchmark, truth seed {args.seed}"
    )
    walls["record"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    settings = IdentificationSettings.load()
    result = identify(session_samples(bag, settings), settings=settings)
    ident_path = write_parameter_file(result, out / "identified.yaml")
    identified = ConsoleModel.load(str(ident_path))
    walls["identify"] = time.perf_counter() - t0

    truth_model = ConsoleModel.load(str(truth_path))
    figures = {
        "torque_relative_rms": torque_figures(
            truth_model, identified, ("tracking", "cross_validation")
        ),
        "torque_relative_rms_nominal": torque_figures(
            truth_model, ConsoleModel.load("cad"), ("tracking", "cross_validation")
        ),
        "loss_relative_error": loss_errors(truth_model, identified),
        "fit": result.fit.as_mapping(),
        "condition_number": result.condition_number,
        "consistency": result.consistency.method,
    }
    t0 = time.perf_counter()
    figures["tracking_nominal"] = tracking_error(truth, "cad", args.seconds)
    walls["control_nominal"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    figures["tracking_identified"] = tracking_error(truth, str(ident_path), args.seconds)
    walls["control_identified"] = time.perf_counter() - t0
    figures["wall_time_s"] = walls
    (out / "benchmark.json").write_text(json.dumps(figures, indent=2))

    print(f"truth: {truth.description}")
    for name, values in figures["torque_relative_rms"].items():
        nominal = figures["torque_relative_rms_nominal"][name]
        print(
            f"torque rel. RMS on {name}: identified "
            + ", ".join(f"{j} {100 * v:.3f} %" for j, v in zip(JOINT_NAMES, values))
            + "; cad "
            + ", ".join(f"{j} {100 * v:.1f} %" for j, v in zip(JOINT_NAMES, nominal))
        )
    for term, values in figures["loss_relative_error"].items():
        print(
            f"{term:10s} error: "
            + ", ".join(
                f"{j} {'(truth 0)' if v is None else f'{100 * v:+.3f} %'}"
                for j, v in zip(JOINT_NAMES, values)
            )
        )
    for key in ("tracking_nominal", "tracking_identified"):
        f = figures[key]
        print(
            f"{key}: max {f['max_um']:.2f} um, RMS {f['rms_um']:.2f} um over {f['seconds_on_trajectory']:.0f} s"
        )
    print(
        "wall time: " + ", ".join(f"{k} {v:.1f} s" for k, v in walls.items()) + f"; files in {out}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
