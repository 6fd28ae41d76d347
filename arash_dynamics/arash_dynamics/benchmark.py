"""Benchmark of the model's hot paths: prints figures, asserts nothing (timing is not a test).

``python -m arash_dynamics.benchmark [--params cad] [--calls 5000] [--json FILE]`` (also
``ros_ws/benchmark_dynamics.sh``) times, one call at a time over a seeded set of workspace
states, ``dynamics_terms`` (M + C + g), ``inverse_dynamics``, ``forward_kinematics_and_jacobian``
and ``forward_dynamics`` of :class:`ConsoleModel`, and the same operations of the independent
test implementation ``test/spec_dynamics.py`` (imported by path), with the speed ratio. It prints
the median and the 90th percentile per call in microseconds, net of the timer's own overhead, and
the targets of issue 2. Timing on a loaded machine is pessimistic: compare medians.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import pinocchio as pin

from .model import ConsoleModel
from .validation import load_reference

#: Targets of issue 2 for one call [us] (median); None = no target.
TARGETS_US = {
    "dynamics_terms (M + C + g)": 10.0,
    "inverse_dynamics": 5.0,
    "forward_kinematics_and_jacobian": 10.0,
    "forward_dynamics": None,
}


def _timer_overhead_ns(samples: int = 2000) -> float:
    """Median cost of one empty perf_counter_ns pair [ns]."""
    clock = time.perf_counter_ns
    deltas = np.empty(samples)
    for index in range(samples):
        start = clock()
        deltas[index] = clock() - start
    return float(np.median(deltas))


def time_calls(call: Callable[[int], object], calls: int, states: int, overhead_ns: float) -> np.ndarray:
    """Per-call durations [us] of ``call(state_index)``, cycling through the states."""
    clock = time.perf_counter_ns
    for index in range(min(calls, 200)):  # warm-up: caches, lazy allocations
        call(index % states)
    out = np.empty(calls)
    for index in range(calls):
        state = index % states
        start = clock()
        call(state)
        out[index] = clock() - start
    return np.maximum(out - overhead_ns, 0.0) / 1000.0


def _operations(model, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, tau: np.ndarray) -> dict[str, Callable[[int], object]]:
    fkj = getattr(model, "forward_kinematics_and_jacobian", None)
    ops: dict[str, Callable[[int], object]] = {
        "dynamics_terms (M + C + g)": lambda i: model.dynamics_terms(q[i], qd[i]),
        "inverse_dynamics": lambda i: model.inverse_dynamics(q[i], qd[i], qdd[i]),
    }
    if fkj is not None:
        ops["forward_kinematics_and_jacobian"] = lambda i: fkj(q[i])
    ops["forward_dynamics"] = lambda i: model.forward_dynamics(q[i], qd[i], tau[i])
    return ops


def run(params: str, calls: int, reference_calls: int, states: int, seed: int, reference: Path | None) -> dict:
    """Time every operation; return the figures (also printed)."""
    model = ConsoleModel.load(params)
    rng = np.random.default_rng(seed)
    q = rng.uniform(model.workspace_lower, model.workspace_upper, size=(states, 3))
    qd = rng.uniform(-1.0, 1.0, size=(states, 3)) * np.array([3.0, 3.0, 0.1])
    qdd = rng.uniform(-1.0, 1.0, size=(states, 3)) * np.array([30.0, 30.0, 1.0])
    tau = np.array([model.inverse_dynamics(*state) for state in zip(q, qd, qdd)])
    overhead = _timer_overhead_ns()
    results: dict = {
        "params": params,
        "calls": calls,
        "states": states,
        "timer_overhead_ns": overhead,
        "python": platform.python_version(),
        "pinocchio": pin.__version__,
        "numpy": np.__version__,
        "model": {},
        "reference": {},
    }
    print(f"benchmark: parameter set {params}, {calls} calls per operation over {states} states "
          f"(timer overhead {overhead:.0f} ns subtracted)", file=sys.stderr)
    for name, call in _operations(model, q, qd, qdd, tau).items():
        print(f"  timing model: {name} ...", file=sys.stderr)
        us = time_calls(call, calls, states, overhead)
        results["model"][name] = {"median_us": float(np.median(us)), "p90_us": float(np.percentile(us, 90))}
    if reference is not None:
        spec = load_reference(reference).SpecDynamics.load(params)
        for name, call in _operations(spec, q, qd, qdd, tau).items():
            print(f"  timing reference: {name} ...", file=sys.stderr)
            us = time_calls(call, reference_calls, states, overhead)
            results["reference"][name] = {"median_us": float(np.median(us)), "p90_us": float(np.percentile(us, 90))}
    return results


def format_table(results: dict) -> str:
    """The figures as a plain-text table."""
    lines = [
        f"ConsoleModel ({results['params']}), per call [us], Python {results['python']}, "
        f"Pinocchio {results['pinocchio']}, numpy {results['numpy']}",
        f"{'operation':34s} {'median':>8s} {'p90':>8s} {'target':>8s} {'met':>4s}   "
        f"{'spec median':>11s} {'spec p90':>9s} {'ratio':>7s}",
    ]
    for name, figures in results["model"].items():
        target = TARGETS_US.get(name)
        met = "-" if target is None else ("yes" if figures["median_us"] <= target else "NO")
        target_text = "-" if target is None else f"{target:.1f}"
        ref = results["reference"].get(name)
        if ref is not None:
            ref_text = f"{ref['median_us']:11.1f} {ref['p90_us']:9.1f} {ref['median_us'] / figures['median_us']:6.0f}x"
        else:
            ref_text = f"{'-':>11s} {'-':>9s} {'-':>7s}"
        lines.append(
            f"{name:34s} {figures['median_us']:8.2f} {figures['p90_us']:8.2f} {target_text:>8s} {met:>4s}   {ref_text}"
        )
    lines.append("ratio = reference (test/spec_dynamics.py) median / model median")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Time the console model's hot paths (prints figures).")
    parser.add_argument("--params", default="cad", help="parameter set name or file (default: cad)")
    parser.add_argument("--calls", type=int, default=5000, help="timed calls per model operation (default 5000)")
    parser.add_argument("--reference-calls", type=int, default=300,
                        help="timed calls per reference operation (default 300)")
    parser.add_argument("--states", type=int, default=200, help="random workspace states cycled through (default 200)")
    parser.add_argument("--seed", type=int, default=2, help="seed of the states (default 2)")
    parser.add_argument("--reference", type=Path, default=None,
                        help="path of spec_dynamics.py (default: test/spec_dynamics.py of the source tree)")
    parser.add_argument("--no-reference", action="store_true", help="do not time the reference implementation")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures to this JSON file")
    args = parser.parse_args(argv)
    for flag in ("calls", "reference_calls", "states"):
        if getattr(args, flag) < 1:
            parser.error(f"--{flag.replace('_', '-')} must be >= 1")
    reference = None
    if not args.no_reference:
        from .validation import reference_path

        reference = reference_path(args.reference)
        if reference is None:
            print("benchmark: test/spec_dynamics.py not found: reference not timed (use --reference PATH)",
                  file=sys.stderr)
    results = run(args.params, args.calls, args.reference_calls, args.states, args.seed, reference)
    print(format_table(results))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
        print(f"benchmark: wrote {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
