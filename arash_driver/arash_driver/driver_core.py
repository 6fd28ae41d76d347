"""Core of the console driver (no rclpy): velocity filter, and (below) the driver's bookkeeping.

Everything here is plain Python + numpy so that it is tested on its own and reused by other
nodes (the velocity filter by the controllers, for instance).

Units: SI everywhere (rad, m, s, N m, N); times in integer nanoseconds (``*_ns``) or
microseconds of the board clock (``tick_us``).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "DriverCoreError",
    "VelocityFilter",
]


class DriverCoreError(ValueError):
    """A driver setting or an input of the driver core is invalid; the message names it."""


# ---------------------------------------------------------------------------- velocity filter
class VelocityFilter:
    """Velocity of floor-quantised encoder positions: a 2nd-order tracking observer.

    The observer (an alpha-beta filter, the discrete form of a type-2 tracking loop) keeps an
    estimate ``(x, v)`` per axis and, for each new measured position ``y`` taken ``dt`` after the
    previous one::

        x_pred = x + v dt
        e      = y - x_pred
        x      = x_pred + alpha e
        v      = v + (beta / dt) e

    The gains place both poles of the loop at ``z = exp(s dt)`` for the continuous poles of
    ``s^2 + 2 zeta w s + w^2`` (``w = 2 pi * frequency``): ``alpha = 1 - p1 p2``,
    ``beta = (1 - p1)(1 - p2)``. They are recomputed for the actual ``dt`` (a lost sample gives
    a longer step, and a long gap tends to ``alpha = beta = 1``: the mean velocity over the gap).

    Properties (``T`` the period, ``w`` as above):

    * the velocity estimate is a 2nd-order low-pass of the true velocity,
      ``V_hat/V ~ w^2 / (s^2 + 2 zeta w s + w^2)``: -3 dB at ``f_n`` for ``zeta = 1/sqrt(2)``;
    * no steady-state error on a constant velocity; a constant acceleration ``a`` is followed
      with the velocity error ``a * lag``, ``lag = T (alpha/beta - 1/2)`` (about ``2 zeta / w``),
      i.e. the estimate is the true velocity delayed by ``lag`` (see :meth:`lag`);
    * quantisation noise: for white position noise of rms ``sigma`` the velocity noise is
      ``sigma * noise_gain(T)`` (see :meth:`noise_gain`); floor quantisation of a moving axis
      gives ``sigma = count / sqrt(12)``.

    The defaults in ``config/driver.yaml`` (``f_n = 50 Hz``, ``zeta = 0.707`` at 1 kHz) give a
    lag of 4.0 ms and a velocity noise of about 0.019 rad/s (1.1 deg/s) on phi, psi and 46 um/s
    on d, against the 0.63 rad/s and 1.5 mm/s steps of a plain one-tick difference.
    """

    def __init__(self, *, frequency, damping: float = 1.0, nominal_period: float = 0.001):
        """
        Args:
            frequency: natural frequency ``f_n`` [Hz] per axis (a scalar applies to all), > 0
                and below the Nyquist frequency of ``nominal_period``.
            damping: ``zeta`` > 0 (1 = critically damped, no overshoot).
            nominal_period: the expected sample period [s] (gains are cached for it).

        Raises:
            DriverCoreError: a non-finite or out-of-range argument.
        """
        freq = np.atleast_1d(np.asarray(frequency, dtype=float)).copy()
        if freq.ndim != 1 or not np.all(np.isfinite(freq)) or np.any(freq <= 0):
            raise DriverCoreError(f"velocity filter frequency must be finite and > 0, got {frequency!r}")
        if not (math.isfinite(damping) and damping > 0):
            raise DriverCoreError(f"velocity filter damping must be finite and > 0, got {damping!r}")
        if not (math.isfinite(nominal_period) and nominal_period > 0):
            raise DriverCoreError(f"velocity filter nominal_period must be > 0, got {nominal_period!r}")
        if np.any(freq * nominal_period >= 0.5):
            raise DriverCoreError(
                f"velocity filter frequency {freq.tolist()} Hz is not below the Nyquist frequency "
                f"{0.5 / nominal_period} Hz of the period {nominal_period} s"
            )
        self.frequency = freq
        self.damping = float(damping)
        self.nominal_period = float(nominal_period)
        self._nominal_gains = self.gains(self.nominal_period)
        self._x: np.ndarray | None = None
        self._v: np.ndarray | None = None

    def gains(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``(alpha, beta)`` per axis for a step of ``dt`` seconds (> 0)."""
        w = 2.0 * math.pi * self.frequency
        zeta = self.damping
        if zeta >= 1.0:
            root = math.sqrt(zeta * zeta - 1.0)
            p1 = np.exp((-zeta + root) * w * dt)
            p2 = np.exp((-zeta - root) * w * dt)
            prod, total = p1 * p2, p1 + p2
        else:
            radius = np.exp(-zeta * w * dt)
            angle = math.sqrt(1.0 - zeta * zeta) * w * dt
            prod, total = radius * radius, 2.0 * radius * np.cos(angle)
        alpha = 1.0 - prod
        beta = 1.0 + prod - total
        return alpha, beta

    def noise_gain(self, dt: float | None = None) -> np.ndarray:
        """Steady-state rms velocity [unit/s] per unit rms of white position noise, per axis.

        The alpha-beta filter's classic result ``sigma_v^2 / sigma^2 = 2 beta^2 /
        (alpha (4 - 2 alpha - beta)) / dt^2``.
        """
        dt = self.nominal_period if dt is None else float(dt)
        alpha, beta = self.gains(dt)
        return np.sqrt(2.0 * beta * beta / (alpha * (4.0 - 2.0 * alpha - beta))) / dt

    def lag(self, dt: float | None = None) -> np.ndarray:
        """Delay [s] of the velocity estimate behind the true velocity, per axis.

        Exact for the discrete filter under constant acceleration (steady state):
        ``dt (alpha / beta - 1/2)``.
        """
        dt = self.nominal_period if dt is None else float(dt)
        alpha, beta = self.gains(dt)
        return dt * (alpha / beta - 0.5)

    @property
    def initialised(self) -> bool:
        return self._x is not None

    @property
    def position(self) -> np.ndarray | None:
        """The filtered position (a copy), None before the first sample."""
        return None if self._x is None else self._x.copy()

    @property
    def velocity(self) -> np.ndarray | None:
        """The velocity estimate (a copy), None before the first sample."""
        return None if self._v is None else self._v.copy()

    def reset(self, position=None, velocity=None) -> None:
        """Forget the state; with ``position`` start from it (and ``velocity``, default 0)."""
        if position is None:
            self._x = self._v = None
            return
        x = np.asarray(position, dtype=float).copy()
        self._x = x
        self._v = np.zeros_like(x) if velocity is None else np.asarray(velocity, dtype=float).copy()

    def update(self, position, dt: float) -> np.ndarray:
        """Feed one measured position taken ``dt`` s after the previous one; returns the velocity.

        The first sample initialises the filter at rest. Returns a new array.

        Raises:
            DriverCoreError: ``dt`` not finite and > 0 (after the first sample), or a position of
                another length than the first one, or a non-finite position.
        """
        y = np.asarray(position, dtype=float)
        if not np.all(np.isfinite(y)):
            raise DriverCoreError(f"velocity filter: non-finite position {y.tolist()}")
        if self._x is None or self._v is None:
            self.reset(y)
            assert self._v is not None
            return self._v.copy()
        if y.shape != self._x.shape:
            raise DriverCoreError(f"velocity filter: position of shape {y.shape}, expected {self._x.shape}")
        if not (math.isfinite(dt) and dt > 0):
            raise DriverCoreError(f"velocity filter: dt must be finite and > 0, got {dt!r}")
        alpha, beta = self._nominal_gains if dt == self.nominal_period else self.gains(dt)
        predicted = self._x + self._v * dt
        error = y - predicted
        self._x = predicted + alpha * error
        self._v = self._v + (beta / dt) * error
        return self._v.copy()
