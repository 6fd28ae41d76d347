"""Benchmark of the model's hot paths: prints figures, asserts nothing (timing is not a test).

``python -m arash_dynamics.benchmark [--params cad] [--calls 5000] [--json FILE]`` (also
``ros_ws/benchmark_dynamics.sh``) times, one call at a time over a seeded set of workspace
states, ``dynamics_terms`` (M + C + g), ``inverse_dynamics``, ``forward_kinematics_and_jacobian``
and ``forward_dynamics`` of :class:`ConsoleModel`, and the same operations of the independent
test implementation ``test/oracles/spec_dynamics.py`` (imported by path), with the speed ratio. It prints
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


def time_calls(
    call: Callable[[int], object], calls: int, states: int, overhead_ns: float, start: int = 0
) -> np.ndarray:
    """Per-call durations [us] of ``call(state_index)``, cycling through the states."""
    clock = time.perf_counter_ns
    out = np.empty(calls)
    for index in range(calls):
        state = (start + index) % states
        begin = clock()
        call(state)
        out[index] = clock() - begin
    return np.maximum(out - overhead_ns, 0.0) / 1000.0


def time_operations(
    operations: dict[str, Callable[[int], object]],
    calls: int,
    states: int,
    rounds: int,
    overhead_ns: float,
    label: str,
) -> dict[str, dict[str, float]]:
    """Median, p90 (all calls) and best-round median [us] per operation.

    The operations are timed in interleaved rounds so that a burst of load from other processes
    hits all of them alike; the best round's median is the least disturbed figure.
    """
    per_round = max(calls // rounds, 1)
    samples: dict[str, list[np.ndarray]] = {name: [] for name in operations}
    for name, call in operations.items():  # warm-up: caches, lazy allocations
        time_calls(call, min(per_round, 100), states, overhead_ns)
    for round_index in range(rounds):
        print(f"  {label}: round {round_index + 1}/{rounds}", file=sys.stderr)
        for name, call in operations.items():
            samples[name].append(
                time_calls(call, per_round, states, overhead_ns, start=round_index * per_round)
            )
    figures = {}
    for name, rounds_us in samples.items():
        every = np.concatenate(rounds_us)
        figures[name] = {
            "median_us": float(np.median(every)),
            "p90_us": float(np.percentile(every, 90)),
            "best_round_median_us": float(min(np.median(r) for r in rounds_us)),
        }
    return figures


def _operations(
    model, q: list, qd: list, qdd: list, tau: list
) -> dict[str, Callable[[int], object]]:
    fkj = getattr(model, "forward_kinematics_and_jacobian", None)
    ops: dict[str, Callable[[int], object]] = {
        "dynamics_terms (M + C + g)": lambda i: model.dynamics_terms(q[i], qd[i]),
        "inverse_dynamics": lambda i: model.inverse_dynamics(q[i], qd[i], qdd[i]),
    }
    if fkj is not None:
        ops["forward_kinematics_and_jacobian"] = lambda i: fkj(q[i])
    ops["forward_dynamics"] = lambda i: model.forward_dynamics(q[i], qd[i], tau[i])
    return ops


def run(
    params: str,
    calls: int,
    reference_calls: int,
    states: int,
    seed: int,
    reference: Path | None,
    rounds: int = 5,
) -> dict:
    """Time every operation; return the figures (also printed)."""
    model = ConsoleModel.load(params)
    rng = np.random.default_rng(seed)
    q = rng.uniform(model.workspace_lower, model.workspace_upper, size=(states, 3))
    qd = rng.uniform(-1.0, 1.0, size=(states, 3)) * np.array([3.0, 3.0, 0.1])
    qdd = rng.uniform(-1.0, 1.0, size=(states, 3)) * np.array([30.0, 30.0, 1.0])
    tau = np.array([model.inverse_dynamics(*state) for state in zip(q, qd, qdd)])
    # Lists of separate contiguous vectors: the timed lambda then costs a list index, not a view.
    q, qd, qdd, tau = ([row.copy() for row in array] for array in (q, qd, qdd, tau))
    overhead = _timer_overhead_ns()
    results: dict = {
        "params": params,
        "calls": calls,
        "rounds": rounds,
        "states": states,
        "timer_overhead_ns": overhead,
        "python": platform.python_version(),
        "pinocchio": pin.__version__,
        "numpy": np.__version__,
        "model": {},
        "reference": {},
    }
    print(
        f"benchmark: parameter set {params}, {calls} calls per operation over {states} states in {rounds} "
        f"rounds (timer overhead {overhead:.0f} ns subtracted)",
        file=sys.stderr,
    )
    results["model"] = time_operations(
        _operations(model, q, qd, qdd, tau), calls, states, rounds, overhead, "model"
    )
    if reference is not None:
        spec = load_reference(reference).SpecDynamics.load(params)
        results["reference"] = time_operations(
            _operations(spec, q, qd, qdd, tau),
            reference_calls,
            states,
            min(rounds, reference_calls),
            overhead,
            "reference (test/oracles/spec_dynamics.py)",
        )
    return results


def format_table(results: dict) -> str:
    """The figures as a plain-text table."""
    lines = [
        f"ConsoleModel ({results['params']}), per call [us], Python {results['python']}, "
        f"Pinocchio {results['pinocchio']}, numpy {results['numpy']}",
        f"{'operation':34s} {'median':>8s} {'p90':>8s} {'best':>8s} {'target':>8s} {'met':>4s}   "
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
            f"{name:34s} {figures['median_us']:8.2f} {figures['p90_us']:8.2f} {figures['best_round_median_us']:8.2f} "
            f"{target_text:>8s} {met:>4s}   {ref_text}"
        )
    lines.append(
        "median, p90: over all calls; best: the least disturbed round's median; target: met by the median"
    )
    lines.append("ratio = reference (test/oracles/spec_dynamics.py) median / model median")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Time the console model's hot paths (prints figures)."
    )
    parser.add_argument(
        "--params", default="cad", help="parameter set name or file (default: cad)"
    )
    parser.add_argument(
        "--calls", type=int, default=5000, help="timed calls per model operation (default 5000)"
    )
    parser.add_argument(
        "--reference-calls",
        type=int,
        default=300,
        help="timed calls per reference operation (default 300)",
    )
    parser.add_argument(
        "--rounds", type=int, default=5, help="interleaved timing rounds (default 5)"
    )
    parser.add_argument(
        "--states",
        type=int,
        default=200,
        help="random workspace states cycled through (default 200)",
    )
    parser.add_argument("--seed", type=int, default=2, help="seed of the states (default 2)")
    parser.add_argument(
        "--reference",
        type=Path,
        default=None,
        help="path of spec_dynamics.py (default: test/oracles/spec_dynamics.py of the source tree)",
    )
    parser.add_argument(
        "--no-reference", action="store_true", help="do not time the reference implementation"
    )
    parser.add_argument(
        "--json", type=Path, default=None, help="also write the figures to this JSON file"
    )
    args = parser.parse_args(argv)
    for flag in ("calls", "reference_calls", "states", "rounds"):
        if getattr(args, flag) < 1:
            parser.error(f"--{flag.replace('_', '-')} must be >= 1")
    reference = None
    if not args.no_reference:
        from .validation import reference_path

        reference = reference_path(args.reference)
        if reference is None:
            print(
                "benchmark: test/oracles/spec_dynamics.py not found: reference not timed (use --reference PATH)",
                file=sys.stderr,
            )
    results = run(
        args.params,
        args.calls,
        args.reference_calls,
        args.states,
        args.seed,
        reference,
        args.rounds,
    )
    print(format_table(results))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
        print(f"benchmark: wrote {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
