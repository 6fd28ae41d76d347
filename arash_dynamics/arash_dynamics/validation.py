"""Validation report of the model on the paper's validation trajectory (Sec. IV-D, Fig. 6).

``python -m arash_dynamics.validation --out DIR [--params cad identified] [--samples 1001]``
(also ``ros_ws/validation_report.sh``) samples the ``validation`` trajectory of
``config/trajectories.yaml`` (a sinusoid, t in [0, duration]; q, qd, qdd analytic), computes the
joint torques with :meth:`ConsoleModel.inverse_dynamics` (RNEA on Pinocchio) and with the
independent implementation of eqs. 12a-12c in ``test/oracles/spec_dynamics.py`` (imported by path), and
writes per parameter set:

- ``validation_torques_<set>.csv``: t, q, qd, qdd, the model's tau and the reference's tau,
- ``validation_torques_<set>.png``: tau_phi, tau_psi, f_d vs t, both overlaid, and the difference,

plus ``validation_summary.json`` (max |tau| per joint, max disagreement between the routes, the
trajectory's peak speeds against the console's limits). The CSVs are also the regression fixtures
of ``test/data/``. No rclpy here.
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any, Mapping, Sequence

import numpy as np

from .config import JOINT_NAMES, ConfigError, ConsoleConfig, config_dir, load_yaml, number, vector
from .model import ConsoleModel

TORQUE_NAMES = ("tau_phi", "tau_psi", "f_d")
TORQUE_UNITS = ("N m", "N m", "N")
CSV_COLUMNS = (
    ["t"]
    + list(JOINT_NAMES)
    + [f"{j}_dot" for j in JOINT_NAMES]
    + [f"{j}_ddot" for j in JOINT_NAMES]
    + list(TORQUE_NAMES)
    + [f"ref_{n}" for n in TORQUE_NAMES]
)
_SOURCE_TREE_REFERENCE = (
    Path(__file__).resolve().parents[2] / "test" / "oracles" / "spec_dynamics.py"
)


@dataclass(frozen=True)
class Sinusoid:
    """``q_i(t) = offset_i + amplitude_i sin(omega_i t + phase_i)`` [rad, m], t in [0, duration] s."""

    offset: np.ndarray
    amplitude: np.ndarray
    omega: np.ndarray
    phase: np.ndarray
    duration: float

    @classmethod
    def from_mapping(cls, raw: Mapping[str, Any], where: str) -> "Sinusoid":
        """Read a ``kind: sinusoid`` entry of ``trajectories.yaml``.

        Raises:
            ConfigError: another kind, or a missing or malformed field (the message names it).
        """
        if not isinstance(raw, Mapping) or raw.get("kind") != "sinusoid":
            raise ConfigError(f"{where}: expected a mapping with kind: sinusoid")
        return cls(
            offset=vector(raw, "offset", where),
            amplitude=vector(raw, "amplitude", where),
            omega=vector(raw, "omega", where),
            phase=vector(raw, "phase", where),
            duration=number(raw, "duration", where, positive=True),
        )

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q, qd, qdd)``, each (len(t), 3), at the times ``t`` [s]."""
        angle = np.outer(t, self.omega) + self.phase
        sin, cos = np.sin(angle), np.cos(angle)
        q = self.offset + self.amplitude * sin
        qd = self.amplitude * self.omega * cos
        qdd = -self.amplitude * self.omega**2 * sin
        return q, qd, qdd


def load_validation_trajectory(
    path: str | os.PathLike[str] | None = None, name: str = "validation"
) -> Sinusoid:
    """The sinusoid ``name`` of ``trajectories.yaml`` (default: the one in :func:`config_dir`).

    Raises:
        ConfigError: the file, the entry or a field is missing or malformed.
    """
    path = Path(path) if path is not None else config_dir() / "trajectories.yaml"
    raw = load_yaml(path)
    entries = raw.get("trajectories")
    if not isinstance(entries, Mapping) or name not in entries:
        raise ConfigError(f"{path}: no trajectory {name!r} under 'trajectories'")
    return Sinusoid.from_mapping(entries[name], f"{path}: trajectories.{name}")


def reference_path(path: str | os.PathLike[str] | None = None) -> Path | None:
    """The independent implementation's file: ``path`` if given, else the source tree's
    ``test/oracles/spec_dynamics.py`` (None when that does not exist, e.g. in a colcon install).

    Raises:
        ConfigError: an explicitly given ``path`` does not exist.
    """
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"reference implementation {path} does not exist")
        return path
    return _SOURCE_TREE_REFERENCE if _SOURCE_TREE_REFERENCE.is_file() else None


def load_reference(path: str | os.PathLike[str]) -> ModuleType:
    """Import the independent implementation (``spec_dynamics.py``) from its path.

    Raises:
        ConfigError: the file cannot be imported.
    """
    path = Path(path)
    spec = importlib.util.spec_from_file_location("arash_spec_dynamics", path)
    if spec is None or spec.loader is None:
        raise ConfigError(f"cannot import the reference implementation {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    try:
        spec.loader.exec_module(module)
    except (OSError, SyntaxError, ImportError) as exc:
        del sys.modules[spec.name]
        raise ConfigError(f"cannot import the reference implementation {path}: {exc}") from exc
    return module


@dataclass(frozen=True)
class ValidationResult:
    """Torques of one parameter set along the trajectory; arrays (n, 3) except ``t`` (n,)."""

    params: str
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau_model: np.ndarray
    tau_reference: np.ndarray
    #: ``M qdd + C qd + g`` of the model (its second route, next to RNEA)
    tau_mcg: np.ndarray


def compute(
    params: str, trajectory: Sinusoid, samples: int, reference: ModuleType
) -> ValidationResult:
    """Sample the trajectory at ``samples`` evenly spaced times and compute the torques.

    Raises:
        ParameterSetError: unknown or malformed parameter set.
        ValueError: ``samples`` < 2.
    """
    if samples < 2:
        raise ValueError(f"samples must be >= 2, got {samples}")
    model = ConsoleModel.load(params)
    spec = reference.SpecDynamics.load(params)
    t = np.linspace(0.0, trajectory.duration, samples)
    q, qd, qdd = trajectory.sample(t)
    tau_model = np.empty_like(q)
    tau_reference = np.empty_like(q)
    tau_mcg = np.empty_like(q)
    for index in range(samples):
        tau_model[index] = model.inverse_dynamics(q[index], qd[index], qdd[index])
        tau_reference[index] = spec.inverse_dynamics(q[index], qd[index], qdd[index])
        mass, coriolis, gravity = model.dynamics_terms(q[index], qd[index])
        tau_mcg[index] = mass @ qdd[index] + coriolis @ qd[index] + gravity
    return ValidationResult(params, t, q, qd, qdd, tau_model, tau_reference, tau_mcg)


def write_csv(result: ValidationResult, path: Path) -> None:
    """One row per sample, columns :data:`CSV_COLUMNS`, full float precision."""
    table = np.column_stack(
        [result.t, result.q, result.qd, result.qdd, result.tau_model, result.tau_reference]
    )
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(CSV_COLUMNS)
        for row in table:
            writer.writerow([repr(float(value)) for value in row])


def read_csv(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Columns of a CSV written by :func:`write_csv`, by name.

    Raises:
        ConfigError: the file is missing, its header differs, or a value is not a number.
    """
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            rows = list(csv.reader(handle))
    except OSError as exc:
        raise ConfigError(f"cannot read {path}: {exc.strerror or exc}") from exc
    if not rows or rows[0] != list(CSV_COLUMNS):
        raise ConfigError(f"{path}: header must be {','.join(CSV_COLUMNS)}")
    try:
        table = np.array([[float(value) for value in row] for row in rows[1:]])
    except ValueError as exc:
        raise ConfigError(f"{path}: {exc}") from exc
    if table.ndim != 2 or table.shape[1] != len(CSV_COLUMNS):
        raise ConfigError(f"{path}: every row needs {len(CSV_COLUMNS)} values")
    return {name: table[:, index] for index, name in enumerate(CSV_COLUMNS)}


def summarize(result: ValidationResult, console: ConsoleConfig) -> dict[str, Any]:
    """Max |tau| per joint, max disagreements, peak speed and torque against the console's limits."""
    difference = np.abs(result.tau_model - result.tau_reference)
    routes = np.abs(result.tau_model - result.tau_mcg)
    peak_speed = np.abs(result.qd).max(axis=0)
    peak_tau = np.abs(result.tau_model).max(axis=0)
    return {
        "params": result.params,
        "samples": int(result.t.size),
        "duration_s": float(result.t[-1] - result.t[0]),
        "joints": list(JOINT_NAMES),
        "torques": list(TORQUE_NAMES),
        "units": list(TORQUE_UNITS),
        "max_abs_tau": peak_tau.tolist(),
        "max_abs_difference_model_vs_reference": difference.max(axis=0).tolist(),
        "max_abs_difference_model_vs_reference_overall": float(difference.max()),
        "max_abs_difference_rnea_vs_mcg": float(routes.max()),
        "peak_joint_speed": peak_speed.tolist(),
        "exceeds_velocity_limit": (peak_speed > console.velocity_limit).tolist(),
        "exceeds_effort_limit": (peak_tau > console.effort_limit).tolist(),
    }


def plot(result: ValidationResult, path: Path) -> None:
    """Fig. 6 style: three panels of torque vs t (model and reference), the difference below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(
        2,
        3,
        figsize=(13, 6),
        sharex=True,
        gridspec_kw={"height_ratios": [3, 1]},
        constrained_layout=True,
    )
    for j, (name, unit) in enumerate(zip(TORQUE_NAMES, TORQUE_UNITS)):
        top, bottom = axes[0, j], axes[1, j]
        top.plot(result.t, result.tau_model[:, j], lw=2.0, label="model (Pinocchio RNEA)")
        top.plot(
            result.t, result.tau_reference[:, j], "--", lw=1.2, label="eqs. 12a-12c (independent)"
        )
        top.set_title(f"{name} [{unit}]")
        top.grid(True, alpha=0.3)
        bottom.plot(
            result.t, result.tau_model[:, j] - result.tau_reference[:, j], color="tab:red", lw=1.0
        )
        bottom.set_ylabel(f"difference [{unit}]")
        bottom.set_xlabel("t [s]")
        bottom.grid(True, alpha=0.3)
        bottom.ticklabel_format(axis="y", style="sci", scilimits=(0, 0))
    axes[0, 0].legend(loc="best", fontsize=8)
    figure.suptitle(f"Validation trajectory (paper Sec. IV-D), parameter set '{result.params}'")
    figure.savefig(path, dpi=120)
    plt.close(figure)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Torques of the model on the paper's validation trajectory."
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("runs/validation"),
        help="output folder (default runs/validation)",
    )
    parser.add_argument(
        "--params",
        nargs="+",
        default=["cad", "identified"],
        help="parameter sets (names or files; default: cad identified)",
    )
    parser.add_argument(
        "--samples", type=int, default=1001, help="samples over the trajectory (default 1001)"
    )
    parser.add_argument(
        "--trajectories",
        type=Path,
        default=None,
        help="trajectories file (default: config/trajectories.yaml)",
    )
    parser.add_argument(
        "--reference",
        type=Path,
        default=None,
        help="path of spec_dynamics.py (default: test/oracles/spec_dynamics.py of the source tree)",
    )
    parser.add_argument("--no-plot", action="store_true", help="write CSV and JSON only")
    args = parser.parse_args(argv)
    if args.samples < 2:
        parser.error("--samples must be >= 2")
    try:
        trajectory = load_validation_trajectory(args.trajectories)
        path = reference_path(args.reference)
        if path is None:
            raise ConfigError(
                "test/oracles/spec_dynamics.py not found: give its path with --reference"
            )
        reference = load_reference(path)
        console = ConsoleConfig.load()
        args.out.mkdir(parents=True, exist_ok=True)
        summary: dict[str, Any] = {"trajectory": "validation", "reference": str(path), "sets": {}}
        for params in args.params:
            print(f"validation: {params}: {args.samples} samples ...", file=sys.stderr)
            result = compute(params, trajectory, args.samples, reference)
            label = Path(params).stem if Path(params).suffix in (".yaml", ".yml") else params
            write_csv(result, args.out / f"validation_torques_{label}.csv")
            if not args.no_plot:
                plot(result, args.out / f"validation_torques_{label}.png")
            summary["sets"][label] = figures = summarize(result, console)
            print(
                f"validation: {label}: max |tau| = "
                + ", ".join(f"{n} {v:.4g}" for n, v in zip(TORQUE_NAMES, figures["max_abs_tau"]))
                + f"; max |model - reference| = {figures['max_abs_difference_model_vs_reference_overall']:.3g}",
                file=sys.stderr,
            )
    except ConfigError as exc:
        print(f"validation: {exc}", file=sys.stderr)
        return 2
    summary_path = args.out / "validation_summary.json"
    summary_path.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    written = "*.csv" if args.no_plot else "*.csv, *.png"
    print(
        f"validation: wrote {args.out}/validation_torques_{written} and {summary_path.name}",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
