"""The identification's settings (``config/identification.yaml``) and its domain error. No rclpy."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from arash_dynamics.config import (
    ConfigError,
    config_dir,
    load_yaml,
    number,
    vector,
)


class IdentificationError(ValueError):
    """The data cannot be identified from (too short, gaps, no excitation, wrong shape, ...) or a
    setting is malformed. The message names the problem and, where there is one, the source."""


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
