"""The coupling and authority blocks of ``config/training.yaml`` (docs/training.md).

One loader for every user of the coupling's constants: the native controller's configuration
(:func:`arash_control.native_controller.native_coupling`), the coupling node, the oracle and
the stability analysis.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from arash_dynamics.config import (
    ConfigError,
    JointLosses,
    check_number,
    config_dir,
    load_yaml,
    vector,
)

from ..laws import JointLossFeedForward

TRAINING_FILE = "training.yaml"


def _block(raw: Any, key: str, where: str) -> dict[str, Any]:
    value = raw.get(key) if isinstance(raw, dict) else None
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: missing block '{key}'")
    return value


@dataclass(frozen=True)
class AutomaticAuthority:
    """Online authority adjustment (ref. 14 of the seed paper): the trainee's deviation (tip
    distance) or the trainer's resistance (the coupling force at the trainer's tip) raises a:
    a_auto = max(ramp(distance; deviation_start, deviation_full), ramp(|F|; force_start,
    force_full)), ramp(x; lo, hi) = clip((x - lo) / (hi - lo), 0, 1)."""

    enabled: bool
    deviation_start: float  # m
    deviation_full: float  # m
    force_start: float  # N
    force_full: float  # N
    period: float  # s


@dataclass(frozen=True)
class CouplingSettings:
    """``coupling`` and ``authority`` of config/training.yaml (SI units, order phi, psi, d)."""

    stiffness: np.ndarray  # K [N m/rad, N m/rad, N/m]
    damping: np.ndarray  # B [N m s/rad, N m s/rad, N s/m]
    force_limit: np.ndarray  # |K e + B e_dot| bound [N m, N m, N]
    catch_up_speed: np.ndarray  # the anchor's speed toward the peer [rad/s, rad/s, m/s]
    peer_timeout: float  # s
    feedforward_epsilon: np.ndarray  # rad/s, rad/s, m/s
    feedforward_viscous: float
    feedforward_coulomb: float
    feedforward_elasticity: float
    authority_initial: float
    ramp_time: float  # s
    automatic: AutomaticAuthority

    @classmethod
    def load(cls, path: str | Path | None = None) -> "CouplingSettings":
        """Read and check ``config/training.yaml`` (or ``path``).

        Raises:
            ConfigError: a missing or malformed field, named with its file and key.
        """
        file = Path(path) if path is not None else config_dir() / TRAINING_FILE
        raw = load_yaml(file)
        where = f"{file.name}: coupling"
        coupling = _block(raw, "coupling", file.name)
        ff = _block(coupling, "feedforward", where)
        authority = _block(raw, "authority", file.name)
        automatic = _block(authority, "automatic", f"{file.name}: authority")
        initial = check_number(authority.get("initial"), f"{file.name}: authority.initial")
        if not 0.0 <= initial <= 1.0:
            raise ConfigError(f"{file.name}: authority.initial must be in [0, 1], got {initial}")
        start = check_number(
            automatic.get("deviation_start"),
            f"{file.name}: authority.automatic.deviation_start",
            nonnegative=True,
        )
        full = check_number(
            automatic.get("deviation_full"),
            f"{file.name}: authority.automatic.deviation_full",
            positive=True,
        )
        if full <= start:
            raise ConfigError(
                f"{file.name}: authority.automatic.deviation_full ({full}) must exceed deviation_start ({start})"
            )
        force_start = check_number(
            automatic.get("force_start"),
            f"{file.name}: authority.automatic.force_start",
            nonnegative=True,
        )
        force_full = check_number(
            automatic.get("force_full"),
            f"{file.name}: authority.automatic.force_full",
            positive=True,
        )
        if force_full <= force_start:
            raise ConfigError(
                f"{file.name}: authority.automatic.force_full ({force_full}) must exceed force_start ({force_start})"
            )
        epsilon = vector(ff, "velocity_epsilon", f"{where}.feedforward")
        if np.any(epsilon <= 0):
            raise ConfigError(
                f"{where}.feedforward: velocity_epsilon must be > 0, got {epsilon.tolist()}"
            )
        return cls(
            stiffness=vector(coupling, "stiffness", where, nonnegative=True),
            damping=vector(coupling, "damping", where, nonnegative=True),
            force_limit=vector(coupling, "force_limit", where, nonnegative=True),
            catch_up_speed=vector(coupling, "catch_up_speed", where, nonnegative=True),
            peer_timeout=check_number(
                coupling.get("peer_timeout"), f"{where}.peer_timeout", positive=True
            ),
            feedforward_epsilon=epsilon,
            feedforward_viscous=check_number(
                ff.get("viscous"), f"{where}.feedforward.viscous", nonnegative=True
            ),
            feedforward_coulomb=check_number(
                ff.get("coulomb"), f"{where}.feedforward.coulomb", nonnegative=True
            ),
            feedforward_elasticity=check_number(
                ff.get("elasticity"), f"{where}.feedforward.elasticity", nonnegative=True
            ),
            authority_initial=initial,
            ramp_time=check_number(
                authority.get("ramp_time"), f"{file.name}: authority.ramp_time", nonnegative=True
            ),
            automatic=AutomaticAuthority(
                enabled=bool(automatic.get("enabled", False)),
                deviation_start=start,
                deviation_full=full,
                force_start=force_start,
                force_full=force_full,
                period=check_number(
                    automatic.get("period"),
                    f"{file.name}: authority.automatic.period",
                    positive=True,
                ),
            ),
        )

    def feedforward(self, losses: JointLosses) -> JointLossFeedForward:
        """The coupling's loss feed-forward on (q, qd_v): the identified ``losses`` scaled by
        this block's factors."""
        return JointLossFeedForward.from_losses(
            losses,
            velocity_epsilon=self.feedforward_epsilon,
            viscous=self.feedforward_viscous,
            coulomb=self.feedforward_coulomb,
            elasticity=self.feedforward_elasticity,
        )
