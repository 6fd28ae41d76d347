"""The identified parameter file, in the layout ``ConsoleModel.load(params=)`` and the
controller's ``model_params`` take. No rclpy."""

from __future__ import annotations

import os
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping

import yaml

from arash_dynamics.config import (
    JOINT_NAMES,
)

from .least_squares import Fit, IdentificationResult
from .settings import IdentificationError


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
