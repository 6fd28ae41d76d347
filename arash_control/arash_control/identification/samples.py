"""Recorded positions and efforts turned into identification samples (zero-phase FIR low-pass,
central differences, edges dropped, decimated), gap filling and exact samples. No rclpy."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from arash_dynamics.config import (
    JOINT_NAMES,
    JointLosses,
)
from arash_dynamics.model import ConsoleModel

from .settings import IdentificationError, IdentificationSettings


@dataclass(frozen=True)
class SessionSamples:
    """Samples ready for the least squares (filtered, differentiated, decimated).

    Attributes:
        time: [s] (N,); q [rad, rad, m], qd, qdd, tau [N m, N m, N] (N, 3).
        source: where the data came from (a bag's path), for messages and the file's header.
        period: the recording's sample period [s].
        duration: seconds of samples kept.
        coulomb: the Coulomb column ``sign(qd)`` (N, 3), filtered like ``tau`` for recorded data.
    """

    time: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    source: str
    period: float
    duration: float
    coulomb: np.ndarray | None = None

    def coulomb_column(self) -> np.ndarray:
        """``sign(qd)`` as the regressor uses it (the filtered one where the data has it)."""
        return self.coulomb if self.coulomb is not None else np.sign(self.qd)


def lowpass_kernel(cutoff: float, period: float, taps: int) -> np.ndarray:
    """Symmetric FIR low-pass: sinc at ``cutoff`` [Hz] times a Blackman window, unit DC gain.

    Raises:
        IdentificationError: a cutoff at or above the Nyquist frequency of ``period``.
    """
    nyquist = 0.5 / period
    if not 0.0 < cutoff < nyquist:
        raise IdentificationError(
            f"filter cutoff {cutoff} Hz must lie in (0, {nyquist:g}) Hz for a {period * 1e3:g} ms period"
        )
    n = np.arange(taps) - (taps - 1) / 2
    kernel = np.sinc(2.0 * cutoff * period * n) * np.blackman(taps)
    return kernel / kernel.sum()


def _convolve_valid(x: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """``np.convolve(x, kernel, 'valid')`` column by column through the FFT."""
    n, taps = len(x), len(kernel)
    size = 1 << int(math.ceil(math.log2(n + taps - 1)))
    spectrum = np.fft.rfft(kernel, size)
    full = np.fft.irfft(np.fft.rfft(x, size, axis=0) * spectrum[:, None], size, axis=0)[
        : n + taps - 1
    ]
    return full[taps - 1 : n]


def prepare_session(
    time: np.ndarray,
    position: np.ndarray,
    effort: np.ndarray,
    settings: IdentificationSettings,
    *,
    source: str = "session",
) -> SessionSamples:
    """Filtered samples of one recorded session.

    ``effort[k]`` is the effort in force during the tick that starts at ``time[k]`` (what the
    driver's ``measured_js`` reports): it is taken as the value at mid-tick and interpolated back
    to ``time[k]`` before the filter (half a sample of delay otherwise).

    Args:
        time: sample times [s] (N,), strictly increasing, evenly spaced.
        position: measured joint positions (N, 3) [rad, rad, m].
        effort: applied joint efforts (N, 3) [N m, N m, N].
        settings: the identification settings (filter, checks).
        source: a name for messages (e.g. the bag's path).

    Raises:
        IdentificationError: malformed arrays, time not increasing, a gap (a lost sample), too
            short, no effort, or a joint that does not move enough (no excitation); the message
            names the source and the problem.
    """
    try:
        t = np.asarray(time, dtype=float)
        q = np.asarray(position, dtype=float)
        e = np.asarray(effort, dtype=float)
    except (TypeError, ValueError) as exc:
        raise IdentificationError(f"{source}: non-numeric data: {exc}") from exc
    if t.ndim != 1 or q.shape != (len(t), 3) or e.shape != (len(t), 3):
        raise IdentificationError(
            f"{source}: time (N,), position (N, 3) and effort (N, 3) expected, got {t.shape}, {q.shape}, {e.shape}"
        )
    if len(t) < 3:
        raise IdentificationError(f"{source}: too short: {len(t)} samples")
    if not (np.isfinite(t).all() and np.isfinite(q).all() and np.isfinite(e).all()):
        raise IdentificationError(f"{source}: non-finite time, position or effort")
    steps = np.diff(t)
    if np.any(steps <= 0.0):
        k = int(np.flatnonzero(steps <= 0.0)[0])
        raise IdentificationError(
            f"{source}: time does not increase at sample {k + 1} (t = {t[k + 1]:.6f} s)"
        )
    period = float(np.median(steps))
    gaps = np.flatnonzero(steps > settings.max_gap_periods * period)
    if gaps.size:
        k = int(gaps[0])
        lost = int(round(steps[k] / period)) - 1
        raise IdentificationError(
            f"{source}: gap in the data: {steps[k] * 1e3:.3g} ms ({lost} samples lost) at t = {t[k] - t[0]:.3f} s "
            f"({gaps.size} gaps in all); identification needs an unbroken recording"
        )
    taps = settings.filter_taps
    needed = settings.min_duration + (2 * taps + 1) * period
    if t[-1] - t[0] < needed:
        raise IdentificationError(
            f"{source}: too short: {t[-1] - t[0]:.3f} s of data, at least {needed:.3f} s needed "
            f"({settings.min_duration:g} s plus twice the filter's {taps} taps)"
        )
    travel = q.max(axis=0) - q.min(axis=0)
    for j, name in enumerate(JOINT_NAMES):
        if travel[j] < settings.min_range[j]:
            raise IdentificationError(
                f"{source}: no excitation: joint {name} moves over {travel[j]:.4g} "
                f"({'m' if j == 2 else 'rad'}), at least {settings.min_range[j]:.4g} needed"
            )
    effort_rms = np.sqrt(np.mean(e * e, axis=0))
    if np.all(effort_rms < settings.min_effort_rms):
        raise IdentificationError(
            f"{source}: no effort recorded (RMS {effort_rms.tolist()}): the amplifiers were off or nothing commanded"
        )
    # Effort at the sample times: the average of the ticks before and after (ZOH mid-tick).
    e_at = np.empty_like(e)
    e_at[1:] = 0.5 * (e[1:] + e[:-1])
    e_at[0] = e[0]
    kernel = lowpass_kernel(settings.filter_cutoff, period, taps)
    h = (taps - 1) // 2
    n = len(t)
    qf = _convolve_valid(q, kernel)  # samples [h, n - h)
    qd = (qf[2:] - qf[:-2]) / (2.0 * period)  # samples [h + 1, n - h - 1)
    qdd = (qf[2:] - 2.0 * qf[1:-1] + qf[:-2]) / (period * period)
    # The Coulomb column goes through the same filter as the efforts (parallel filtering: a
    # filtered step of the effort at a reversal against a sharp sign would be a model error).
    coulomb = _convolve_valid(np.sign(qd), kernel)  # samples [2h + 1, n - 2h - 1)
    tau = _convolve_valid(e_at, kernel)  # samples [h, n - h)
    first, last = 2 * h + 1, n - 2 * h - 1
    pick = slice(first - (h + 1), last - (h + 1), settings.decimation)
    keep = slice(0, None, settings.decimation)
    return SessionSamples(
        time=t[first:last][keep],
        q=qf[first - h : last - h][keep],
        qd=qd[pick],
        qdd=qdd[pick],
        tau=tau[first - h : last - h][keep],
        source=source,
        period=period,
        duration=float(t[last - 1] - t[first]),
        coulomb=coulomb[keep],
    )


def fill_short_gaps(
    time: np.ndarray,
    position: np.ndarray,
    effort: np.ndarray,
    max_lost: int,
    max_gap_periods: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Fill gaps of at most ``max_lost`` lost samples by linear interpolation (times on the
    nominal period, positions and efforts linear between the samples either side).

    For samples lost on the way to the bag (DDS): the positions are smooth over a few
    milliseconds, and an effort lost is interpolated between its neighbours. Longer gaps are
    left as they are (``prepare_session`` then refuses them).

    Returns:
        ``(time, position, effort, filled)``: the arrays with the inserted samples, and how many
        samples were inserted.
    """
    t = np.asarray(time, dtype=float)
    q = np.asarray(position, dtype=float)
    e = np.asarray(effort, dtype=float)
    if len(t) < 3 or max_lost < 1:
        return t, q, e, 0
    steps = np.diff(t)
    period = float(np.median(steps))
    lost = np.rint(steps / period).astype(int) - 1
    fill = np.flatnonzero((steps > max_gap_periods * period) & (lost <= max_lost) & (lost >= 1))
    if fill.size == 0:
        return t, q, e, 0
    pieces_t, pieces_q, pieces_e = [], [], []
    start = 0
    for k in fill:
        pieces_t.append(t[start : k + 1])
        pieces_q.append(q[start : k + 1])
        pieces_e.append(e[start : k + 1])
        n = int(lost[k])
        fractions = np.arange(1, n + 1) / (n + 1)
        pieces_t.append(t[k] + fractions * (t[k + 1] - t[k]))
        pieces_q.append(q[k] + fractions[:, None] * (q[k + 1] - q[k]))
        pieces_e.append(e[k] + fractions[:, None] * (e[k + 1] - e[k]))
        start = k + 1
    pieces_t.append(t[start:])
    pieces_q.append(q[start:])
    pieces_e.append(e[start:])
    return (
        np.concatenate(pieces_t),
        np.vstack(pieces_q),
        np.vstack(pieces_e),
        int(lost[fill].sum()),
    )


def exact_samples(
    model: ConsoleModel,
    losses: JointLosses,
    time: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    qdd: np.ndarray,
    *,
    source: str = "synthetic",
) -> SessionSamples:
    """Noise-free samples of known states: ``tau`` = the model's inverse dynamics plus ``losses``
    (for tests and for the torque figures of a known truth)."""
    tau = np.array([model.inverse_dynamics(a, b, c) for a, b, c in zip(q, qd, qdd)])
    tau += losses.viscous * qd + losses.coulomb * np.sign(qd) + losses.elasticity * q
    period = float(np.median(np.diff(time))) if len(time) > 1 else 0.0
    return SessionSamples(
        np.asarray(time, float),
        np.asarray(q, float),
        np.asarray(qd, float),
        np.asarray(qdd, float),
        tau,
        source,
        period,
        float(time[-1] - time[0]) if len(time) else 0.0,
    )
