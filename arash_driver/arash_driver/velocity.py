"""The driver's velocity observer, for in-process users (closed-loop simulations).

The filter itself is the native core's (``arash_driver._native.VelocityFilter``, the one the
1 kHz path runs); this wrapper checks the arguments and speaks numpy. The filter's analysis
(poles, lag, noise gain) is in README section driver; ``test/oracles/driver_oracle.py`` holds the
independent Python implementation the tests compare it with.
"""

from __future__ import annotations

import math

import numpy as np

from . import _native
from .settings import DriverCoreError


class VelocityFilter:
    """2nd-order tracking observer per axis on quantised positions (see the module docstring)."""

    def __init__(self, *, frequency, damping: float = 1.0, nominal_period: float = 0.001):
        """
        Args:
            frequency: natural frequency [Hz] per axis (a scalar applies to all three), > 0 and
                below the Nyquist frequency of ``nominal_period``.
            damping: zeta > 0.
            nominal_period: the expected sample period [s].

        Raises:
            DriverCoreError: a non-finite or out-of-range argument.
        """
        freq = np.broadcast_to(np.asarray(frequency, dtype=float), (3,)).copy()
        if not np.all(np.isfinite(freq)) or np.any(freq <= 0):
            raise DriverCoreError(
                f"velocity filter frequency must be finite and > 0, got {frequency!r}"
            )
        if not (math.isfinite(damping) and damping > 0):
            raise DriverCoreError(
                f"velocity filter damping must be finite and > 0, got {damping!r}"
            )
        if not (math.isfinite(nominal_period) and nominal_period > 0):
            raise DriverCoreError(
                f"velocity filter nominal_period must be > 0, got {nominal_period!r}"
            )
        if np.any(freq * nominal_period >= 0.5):
            raise DriverCoreError(
                f"velocity filter frequency {freq.tolist()} Hz is not below the Nyquist frequency "
                f"{0.5 / nominal_period} Hz of the period {nominal_period} s"
            )
        self.frequency = freq
        self.damping = float(damping)
        self.nominal_period = float(nominal_period)
        self._filter = _native.VelocityFilter(
            tuple(freq.tolist()), self.damping, self.nominal_period
        )

    @property
    def initialised(self) -> bool:
        return self._filter.initialised

    def reset(self) -> None:
        """Forget the state (the next sample starts the filter at rest)."""
        self._filter.reset()

    def update(self, position, dt: float) -> np.ndarray:
        """One measured position [rad, rad, m] taken ``dt`` s after the previous; the velocity.

        Raises:
            DriverCoreError: a non-finite position or (after the first sample) a dt not > 0.
        """
        y = np.asarray(position, dtype=float)
        if y.shape != (3,) or not np.isfinite(y).all():
            raise DriverCoreError(
                f"velocity filter: position must be 3 finite numbers, got {y.tolist()}"
            )
        if self._filter.initialised and not (math.isfinite(dt) and dt > 0):
            raise DriverCoreError(f"velocity filter: dt must be finite and > 0, got {dt!r}")
        return np.array(self._filter.update(tuple(y.tolist()), float(dt)))
