"""The metrics of a dual-user training session, from tip paths and time series. Pure numpy.

Units: SI in and out (s, m, m/s, N); the report converts to um and mm for people. A tip path is
an array (n, 3) of positions [m] in the base frame, with its sample times (n,) [s] increasing.

Filters are zero-phase and applied in the frequency domain with the magnitude response of a
Butterworth filter (:func:`butterworth_gain`): the signal is extended at both ends by its odd
reflection (continuous in value and slope), the straight line through the ends of the extension
is taken out (so the periodic extension the FFT assumes has no jump), the spectrum is multiplied
by the gain and transformed back. No phase shift, so a band-passed tremor stays aligned with the
motion; exact gain: a 10 Hz sine passes the 8-12 Hz band-pass of order 4 with gain 1 - 5e-9.

Definitions (docs/training.md, the session report):

- tremor RMS: ``sqrt(mean |p_bp(t)|^2)`` of the tip position band-passed per axis to the tremor
  band, over the samples more than ``settle`` seconds from either end of the recording;
- path length: the sum of the tip displacements ``sum |p[k+1] - p[k]|``;
- time on task: from the first to the last sample at which the tip speed exceeds a threshold,
  the speed being that of the tip low-passed at ``speed_cutoff`` (below the tremor band, so a
  tremor alone does not count as motion);
- tip distance: ``|p_trainee(t) - p_trainer(t)|`` at the trainee's samples, the trainer's path
  interpolated linearly onto them (the two boards' ticks are not simultaneous);
- lag: the shift ``tau`` (trainee behind the trainer when > 0) that minimises the RMS of
  ``|p_trainee(t) - p_trainer(t - tau)|``, sought in ``[-max_lag, max_lag]``;
- shape deviation: the mean distance from each trainee tip point to the nearest point of the
  trainer's path (a polyline), which ignores lag;
- authority: time-weighted statistics of a(t) and its ramps.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np


class MetricsError(ValueError):
    """A metric cannot be computed from the data given; the message says which input and why."""


# ---------------------------------------------------------------------------------- filters
def butterworth_gain(
    f: np.ndarray, *, order: int, low: float | None = None, high: float | None = None
) -> np.ndarray:
    """Magnitude response of a Butterworth filter at frequencies ``f`` [Hz].

    ``low`` and ``high`` given: band-pass ``1 / sqrt(1 + ((f^2 - f0^2) / (f B))^(2 order))``,
    ``f0 = sqrt(low high)``, ``B = high - low`` (the analogue low-pass to band-pass transform:
    -3 dB at ``low`` and ``high``, 1 at ``f0``); only ``high``: low-pass
    ``1 / sqrt(1 + (f / high)^(2 order))``.

    Raises:
        MetricsError: no ``high``, ``order < 1``, or ``not 0 < low < high``.
    """
    if high is None or not high > 0:
        raise MetricsError(f"a filter needs an upper edge > 0 Hz, got high={high!r}")
    if int(order) != order or order < 1:
        raise MetricsError(f"filter order must be an integer >= 1, got {order!r}")
    f = np.abs(np.asarray(f, dtype=float))
    if low is None:
        return 1.0 / np.sqrt(1.0 + (f / high) ** (2 * order))
    if not 0 < low < high:
        raise MetricsError(f"band edges must satisfy 0 < low < high, got {low!r}, {high!r}")
    with np.errstate(divide="ignore"):
        x = (f**2 - low * high) / (f * (high - low))
    gain = 1.0 / np.sqrt(1.0 + x ** (2 * order))
    return np.where(f > 0, gain, 0.0)


def zero_phase_filter(
    x: np.ndarray, fs: float, gain: Callable[[np.ndarray], np.ndarray]
) -> np.ndarray:
    """``x`` (n,) or (n, k), sampled uniformly at ``fs`` [Hz], filtered with zero phase by the
    magnitude response ``gain(f)`` (see the module docstring for the end handling).

    The straight line taken out before the transform is put back multiplied by ``gain(0)`` (a
    low-pass keeps it, a band-pass removes it).

    Raises:
        MetricsError: fewer than 2 samples, or ``fs`` not > 0.
    """
    x = np.asarray(x, dtype=float)
    if len(x) < 2:
        raise MetricsError(f"cannot filter {len(x)} sample(s)")
    if not fs > 0:
        raise MetricsError(f"sample rate must be > 0 Hz, got {fs!r}")
    column = x.reshape(len(x), -1)
    n = len(column)
    pad = n - 1
    left = 2.0 * column[0] - column[pad:0:-1]
    right = 2.0 * column[-1] - column[-2 : -pad - 2 : -1]
    extended = np.concatenate([left, column, right])
    ramp = np.linspace(0.0, 1.0, len(extended))[:, None]
    line = extended[0] + ramp * (extended[-1] - extended[0])
    spectrum = np.fft.rfft(extended - line, axis=0)
    freqs = np.fft.rfftfreq(len(extended), 1.0 / fs)
    filtered = np.fft.irfft(spectrum * gain(freqs)[:, None], n=len(extended), axis=0)
    filtered += float(gain(np.zeros(1))[0]) * line
    return filtered[pad : pad + n].reshape(x.shape)


def uniform_grid(t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """``x`` (n, k) at times ``t`` [s] linearly interpolated onto a uniform grid at the median
    sample rate: ``(t_uniform, x_uniform, fs)``.

    Raises:
        MetricsError: fewer than 2 samples, or times not increasing.
    """
    t = np.asarray(t, dtype=float)
    if len(t) < 2:
        raise MetricsError(f"need at least 2 samples, got {len(t)}")
    steps = np.diff(t)
    if np.any(steps <= 0):
        raise MetricsError("sample times must be strictly increasing")
    fs = 1.0 / float(np.median(steps))
    grid = t[0] + np.arange(int(math.floor((t[-1] - t[0]) * fs + 1e-9)) + 1) / fs
    x = np.asarray(x, dtype=float).reshape(len(t), -1)
    return grid, np.column_stack([np.interp(grid, t, x[:, k]) for k in range(x.shape[1])]), fs


# ---------------------------------------------------------------------------------- metrics
@dataclass(frozen=True)
class Tremor:
    """The tremor of a tip path: RMS [m] of the band-passed position, and the signal."""

    rms: float
    t: np.ndarray  # uniform grid [s]
    band_signal: np.ndarray  # (n, 3) band-passed tip position [m]
    used: np.ndarray  # (n,) bool: the samples the RMS is taken over (away from the ends)


def tremor(
    t: np.ndarray, tip: np.ndarray, *, band: tuple[float, float], order: int, settle: float
) -> Tremor:
    """Tremor RMS of a tip path (module docstring), on the path resampled uniformly.

    Raises:
        MetricsError: too few samples, a sample rate below twice the band's upper edge, or a
            recording not longer than ``2 settle``.
    """
    grid, p, fs = uniform_grid(t, tip)
    low, high = band
    if fs < 2.0 * high:
        raise MetricsError(
            f"sample rate {fs:.1f} Hz is below twice the band's upper edge {high} Hz"
        )
    used = (grid - grid[0] >= settle) & (grid[-1] - grid >= settle)
    if not np.any(used):
        raise MetricsError(
            f"the recording ({grid[-1] - grid[0]:.2f} s) is not longer than twice the filter's "
            f"settling time ({settle} s)"
        )
    band_signal = zero_phase_filter(
        p, fs, lambda f: butterworth_gain(f, order=order, low=low, high=high)
    )
    rms = math.sqrt(float(np.mean(np.sum(band_signal[used] ** 2, axis=1))))
    return Tremor(rms, grid, band_signal, used)


def path_length(tip: np.ndarray) -> np.ndarray:
    """Cumulative path length [m] at each sample (0 at the first): its last value is the path
    length."""
    steps = np.linalg.norm(np.diff(np.asarray(tip, dtype=float), axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def tip_speed(t: np.ndarray, tip: np.ndarray, *, cutoff: float, order: int) -> tuple:
    """Speed [m/s] of the tip low-passed at ``cutoff`` [Hz]: ``(t_uniform, speed)``.

    Raises:
        MetricsError: too few samples, times not increasing.
    """
    grid, p, fs = uniform_grid(t, tip)
    smooth = zero_phase_filter(p, fs, lambda f: butterworth_gain(f, order=order, high=cutoff))
    return grid, np.linalg.norm(np.gradient(smooth, grid, axis=0), axis=1)


def time_on_task(t: np.ndarray, speed: np.ndarray, threshold: float) -> tuple[float, float] | None:
    """``(start, end)`` [s]: the first and the last time ``speed`` exceeds ``threshold``
    (linearly interpolated between the samples around each crossing); None if it never does."""
    above = np.flatnonzero(speed > threshold)
    if len(above) == 0:
        return None

    def crossing(k0: int, k1: int) -> float:
        s0, s1 = speed[k0] - threshold, speed[k1] - threshold
        return float(t[k0] + (t[k1] - t[k0]) * s0 / (s0 - s1)) if s0 != s1 else float(t[k1])

    first, last = int(above[0]), int(above[-1])
    start = crossing(first - 1, first) if first > 0 else float(t[0])
    end = crossing(last, last + 1) if last < len(t) - 1 else float(t[-1])
    return start, end


def interpolate(t_from: np.ndarray, x: np.ndarray, t_to: np.ndarray) -> np.ndarray:
    """``x`` (n, k) at ``t_from`` linearly interpolated at ``t_to`` (NaN outside its range)."""
    x = np.asarray(x, dtype=float).reshape(len(t_from), -1)
    out = np.column_stack([np.interp(t_to, t_from, x[:, k]) for k in range(x.shape[1])])
    out[(t_to < t_from[0]) | (t_to > t_from[-1])] = np.nan
    return out


def tip_distance(
    t: np.ndarray, tip: np.ndarray, t_ref: np.ndarray, tip_ref: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``|tip(t) - tip_ref(t)|`` [m] at the times ``t`` within ``t_ref``'s range:
    ``(times, distances)``.

    Raises:
        MetricsError: the two recordings do not overlap in time.
    """
    ref = interpolate(t_ref, tip_ref, t)
    ok = np.all(np.isfinite(ref), axis=1)
    if not np.any(ok):
        raise MetricsError("the two tip paths do not overlap in time")
    return t[ok], np.linalg.norm(np.asarray(tip)[ok] - ref[ok], axis=1)


def lag(
    t: np.ndarray, tip: np.ndarray, t_ref: np.ndarray, tip_ref: np.ndarray, *, max_lag: float
) -> tuple[float, float]:
    """The lag [s] of ``tip`` behind ``tip_ref`` and the RMS distance [m] at that lag.

    Coarse to fine: every 10 sample periods over ``[-max_lag, max_lag]``, then every period
    around the best, then the vertex of the parabola through the best and its neighbours.

    Raises:
        MetricsError: too few samples, or no shift leaves an overlap.
    """
    grid, p, fs = uniform_grid(t, tip)
    period = 1.0 / fs

    def mse(shift: float) -> float:
        ref = interpolate(t_ref, tip_ref, grid - shift)
        ok = np.all(np.isfinite(ref), axis=1)
        if np.sum(ok) < 2:
            return math.inf
        return float(np.mean(np.sum((p[ok] - ref[ok]) ** 2, axis=1)))

    steps = int(round(max_lag / period))
    coarse = {k: mse(k * period) for k in range(-steps, steps + 1, 10)}
    best = min(coarse, key=coarse.get)
    if not math.isfinite(coarse[best]):
        raise MetricsError("no shift within max_lag leaves the two tip paths overlapping")
    fine = {k: mse(k * period) for k in range(best - 10, best + 11) if abs(k) <= steps}
    best = min(fine, key=fine.get)
    shift = best * period
    if best - 1 in fine and best + 1 in fine:
        m0, m1, m2 = fine[best - 1], fine[best], fine[best + 1]
        curvature = m0 - 2 * m1 + m2
        if curvature > 0 and math.isfinite(m0 + m2):
            shift += 0.5 * period * (m0 - m2) / curvature
    return shift, math.sqrt(max(mse(shift), 0.0))


def resample_by_arc_length(path: np.ndarray, spacing: float, max_points: int) -> np.ndarray:
    """The polyline ``path`` (n, 3) resampled at equal arc-length steps of ``spacing`` [m]
    (longer steps if that would need more than ``max_points`` points); ends kept."""
    cumulative = path_length(path)
    total = cumulative[-1]
    if total <= 0:
        return np.asarray(path[:1], dtype=float)
    count = min(max_points, int(math.ceil(total / spacing)) + 1)
    s = np.linspace(0.0, total, max(count, 2))
    keep = np.concatenate([[True], np.diff(cumulative) > 0])  # drop repeated points
    return interpolate(cumulative[keep], np.asarray(path)[keep], s)


def _squared_distance_to_segments(
    points: np.ndarray, start: np.ndarray, step: np.ndarray, length2: np.ndarray
) -> np.ndarray:
    """Squared distance [m^2] from each of ``points`` (m, 3) to the nearest of the segments
    ``start + [0, 1] step`` (``length2``: their squared lengths, > 0)."""
    out = np.empty(len(points))
    chunk = max(1, 2_000_000 // len(start))  # bounds the (chunk, segments, 3) temporaries
    for first in range(0, len(points), chunk):
        p = points[first : first + chunk, None, :]
        along = np.clip(np.sum((p - start) * step, axis=2) / length2, 0.0, 1.0)
        nearest = start + along[..., None] * step
        out[first : first + chunk] = np.min(np.sum((p - nearest) ** 2, axis=2), axis=1)
    return out


def distance_to_path(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance [m] from each of ``points`` (m, 3) to the nearest point of the polyline ``path``
    (n, 3) (its segments; a single point when n = 1).

    Exact, without trying every segment for every point: the segments are taken in blocks of
    about sqrt(n) consecutive ones, each inside a ball (centre c, radius r: its vertices' mean
    and their largest distance from it). The nearest point of a block is at least
    ``|p - c| - r`` from ``p`` and at most ``|p - c| + r``, so only the blocks whose lower
    bound is within the smallest upper bound can hold the nearest segment; their segments are
    measured one by one (a path of 5 000 segments: some tens of segments per point, not
    5 000)."""
    points = np.asarray(points, dtype=float)
    path = np.asarray(path, dtype=float)
    if len(path) == 1:
        return np.linalg.norm(points - path[0], axis=1)
    start, step = path[:-1], np.diff(path, axis=0)
    length2 = np.maximum(np.sum(step**2, axis=1), 1e-300)
    segments = len(start)
    size = max(16, math.isqrt(segments))
    if len(points) == 0 or segments <= 2 * size:
        return np.sqrt(_squared_distance_to_segments(points, start, step, length2))
    blocks = range(0, segments, size)
    centre = np.array([path[k : k + size + 1].mean(axis=0) for k in blocks])
    radius = np.array(
        [
            np.max(np.linalg.norm(path[k : k + size + 1] - c, axis=1))
            for k, c in zip(blocks, centre)
        ]
    )
    to_centre = np.sqrt(np.sum((points[:, None, :] - centre) ** 2, axis=2))  # (m, blocks)
    bound = np.min(to_centre + radius, axis=1)
    # Rounding may not drop the block that holds the nearest segment: a margin far above it.
    scale = np.max(np.abs(path)) + np.max(np.abs(points))
    candidate = to_centre - radius <= (bound + 1e-9 * scale)[:, None]
    out = np.full(len(points), np.inf)
    for b, k in enumerate(blocks):
        which = np.flatnonzero(candidate[:, b])
        if len(which):
            piece = slice(k, k + size)
            near = _squared_distance_to_segments(
                points[which], start[piece], step[piece], length2[piece]
            )
            out[which] = np.minimum(out[which], near)
    return np.sqrt(out)


def shape_deviation(
    tip: np.ndarray, tip_ref: np.ndarray, *, spacing: float, max_points: int
) -> tuple[np.ndarray, np.ndarray]:
    """Distance [m] from the tip points to the nearest point of the reference path:
    ``(indices, distances)``, at most ``max_points`` points evenly spread over the samples,
    the reference resampled by :func:`resample_by_arc_length`. The mean of the distances is the
    shape deviation."""
    tip = np.asarray(tip, dtype=float)
    index = np.unique(np.linspace(0, len(tip) - 1, min(len(tip), max_points)).astype(int))
    path = resample_by_arc_length(tip_ref, spacing, max_points)
    return index, distance_to_path(tip[index], path)


def time_weighted(t: np.ndarray, x: np.ndarray) -> float:
    """The mean of ``x`` over time (trapezoids), or ``x[0]`` for one sample."""
    if len(t) < 2 or t[-1] <= t[0]:
        return float(x[0])
    return float(np.sum(0.5 * (x[1:] + x[:-1]) * np.diff(t)) / (t[-1] - t[0]))


def authority_summary(t: np.ndarray, a: np.ndarray, *, tolerance: float = 1e-9) -> dict[str, Any]:
    """Statistics of the authority a(t): initial, final, min, max, time-weighted mean, the time
    the trainee led (a < 0.5) and the trainer led (a > 0.5) [s], and the ramps: each run of
    consecutive changes larger than ``tolerance`` as ``{start_s, end_s, from, to}`` (at the
    resolution of the samples)."""
    t = np.asarray(t, dtype=float)
    a = np.asarray(a, dtype=float)
    dt = np.append(np.diff(t), 0.0)  # a sample holds until the next one
    ramps = []
    changing = np.abs(np.diff(a)) > tolerance
    k = 0
    while k < len(changing):
        if not changing[k]:
            k += 1
            continue
        end = k
        while end + 1 < len(changing) and changing[end + 1]:
            end += 1
        ramps.append(
            {
                "start_s": float(t[k]),
                "end_s": float(t[end + 1]),
                "from": float(a[k]),
                "to": float(a[end + 1]),
            }
        )
        k = end + 1
    return {
        "initial": float(a[0]),
        "final": float(a[-1]),
        "min": float(np.min(a)),
        "max": float(np.max(a)),
        "mean": time_weighted(t, a),
        "trainee_led_s": float(np.sum(dt[a < 0.5])),
        "trainer_led_s": float(np.sum(dt[a > 0.5])),
        "ramps": ramps,
    }


def magnitude_summary(t: np.ndarray, vectors: np.ndarray) -> dict[str, float]:
    """``|v|`` of vectors (n, 3) over time: ``max``, ``rms`` and ``mean`` (time-weighted,
    trapezoids), and the RMS of each component (``rms_x``, ``rms_y``, ``rms_z``)."""
    vectors = np.asarray(vectors, dtype=float)
    norm = np.linalg.norm(vectors, axis=1)
    out = {
        "max": float(np.max(norm)),
        "rms": math.sqrt(time_weighted(t, norm**2)),
        "mean": time_weighted(t, norm),
    }
    for k, axis in enumerate("xyz"):
        out[f"rms_{axis}"] = math.sqrt(time_weighted(t, vectors[:, k] ** 2))
    return out
