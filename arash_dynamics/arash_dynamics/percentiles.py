"""Percentile summaries (p50, p99, max) of timing and error figures: the one home the nodes,
benchmarks and run summaries use. numpy only (no ROS), so library code may import it."""

from __future__ import annotations

from typing import Sequence

import numpy as np


def percentiles(
    values: Sequence[float] | np.ndarray, *, scale: float = 1.0
) -> dict[str, float] | None:
    """``{"p50", "p99", "max", "n"}`` of ``values`` times ``scale`` (e.g. 1e-3: ns to us);
    None when there are none."""
    array = np.asarray(values, dtype=float) * scale
    if array.size == 0:
        return None
    p50, p99 = np.percentile(array, [50, 99])
    return {"p50": float(p50), "p99": float(p99), "max": float(array.max()), "n": int(array.size)}


def histogram_percentiles_us(histogram: Sequence[int]) -> dict[str, float] | None:
    """p50/p99/max [us] of a native 1 us latency histogram (the last bin: 2 ms or more), with
    the count ``n``, ``over_500us`` (the real-time core's bound) and ``over_2ms``; None when
    empty."""
    counts = np.asarray(histogram, dtype=np.int64)
    total = int(counts.sum())
    if total == 0:
        return None
    cumulative = np.cumsum(counts)
    p50 = int(np.searchsorted(cumulative, 0.5 * total))
    p99 = int(np.searchsorted(cumulative, 0.99 * total))
    return {
        "p50": float(p50),
        "p99": float(p99),
        "max": float(np.flatnonzero(counts)[-1]),
        "n": total,
        "over_500us": int(counts[501:].sum()),
        "over_2ms": int(counts[-1]),
    }
