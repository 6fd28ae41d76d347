"""The virtual eye's rendering cost per tick in the native core (issue 24's target: <= 5 us),
and (``--contact``) the retina contact's settled figures in closed loop.

``python -m arash_control.tools.eye_benchmark [--samples 20000] [--task navigation]``: the native
renderer (``arash_driver/native/control/eye_render.cpp``: forward kinematics, Jacobian, tissue
and fixture forces, clip, J^T F) timed in C++ around each call, on states whose tips lie
everywhere in the eye (inside, in the retina, in the lens, in the margin) with random joint
velocities. Prints p50/p99/max/mean [ns] of the native call, and for reference the Python
oracle's (``arash_control.eye.forces.render``) on the first 2000 states.

``python -m arash_control.tools.eye_benchmark --contact [--gains 1,2] [--horizons 0,0.001]
[--viscous-scales 0.8,1,1.2]``:
the lock-step push into the retina (``arash_control.eye.contact``: the emulator and the core
answering STATE by STATE, the emulated hand 2 mm beyond the retina) at each force-gain factor
and prediction horizon [s] (default: eye.yaml's alone) and scale of the plant's d-axis
viscous loss (default 1: the identified console), and per run the settled force's error
against ``force_gain k delta`` (the truth), its spread, and its spectrum's largest peak above
the hand's band (20 Hz) as a fraction of the static force. Counts and truth only: the figures
are the same on any machine; there is no timing in them.

A timing figure taken on a machine shared with other work carries that load; re-measure on a
quiet one with the same command (``nice -n 10`` when others must not be slowed).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from typing import Any, Sequence

import numpy as np

from arash_dynamics.model import ConsoleModel
from arash_dynamics.percentiles import percentiles

from arash_driver.native_model import native_model
from arash_dynamics.eye_config import EyeConfig, TasksConfig
from ..eye.contact import HAND_BAND_HZ, ContactFigures, retina_push
from ..eye.forces import render
from arash_driver.eye_settings import eye_settings


def states(model: ConsoleModel, eye: EyeConfig, count: int, seed: int = 0):
    """``count`` joint states (q, qd) with tips spread over the globe and the lens."""
    rng = np.random.default_rng(seed)
    q, qd = [], []
    for k in range(count):
        centre, radius = (
            (eye.lens_centre, 1.2 * eye.lens_radius)
            if k % 4 == 0
            else (eye.centre, eye.radius + 6e-4)
        )
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        p = centre + radius * rng.uniform(0.0, 1.0) ** (1 / 3) * direction
        q.append(list(model.inverse_kinematics(p, check_workspace=False)))
        qd.append(list(rng.normal(size=3) * np.array([0.5, 0.5, 0.02])))
    return q, qd


def benchmark(samples: int = 20000, task: str = "anti_tremor") -> dict[str, Any]:
    """Per-call times [ns] of the native renderer and of the Python oracle, and the share of
    states that rendered a force."""
    model = ConsoleModel.load("cad")
    eye = EyeConfig.load(mechanism=model.mechanism)
    fixtures = TasksConfig.load(eye).task(task).fixtures
    from arash_driver import _native

    renderer = _native.eye.EyeRenderer(native_model(model), eye_settings(eye, fixtures))
    q, qd = states(model, eye, samples)
    renderer._time_renders(q[:1000], qd[:1000])  # warm the caches
    native = np.asarray(renderer._time_renders(q, qd), dtype=float)
    with_force = sum(np.linalg.norm(renderer.render(a, b)["rendered"]) > 0 for a, b in zip(q, qd))
    oracle = []
    for a, b in zip(q[:2000], qd[:2000]):
        start = time.perf_counter_ns()
        render(model, eye, fixtures, a, b)
        oracle.append(time.perf_counter_ns() - start)
    return {
        "task": task,
        "samples": samples,
        "with_force": int(with_force),
        "native_ns": native,
        "oracle_ns": np.asarray(oracle, dtype=float),
    }


def _floats(text: str) -> list[float]:
    """``"1,2"`` -> ``[1.0, 2.0]`` (argparse's type).

    Raises:
        argparse.ArgumentTypeError: not a comma-separated list of finite numbers.
    """
    try:
        values = [float(part) for part in text.split(",") if part.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not a list of numbers: {text!r}") from exc
    if not values or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"not a list of finite numbers: {text!r}")
    return values


def contact(
    gains: Sequence[float],
    horizons: Sequence[float | None],
    viscous_scales: Sequence[float] = (1.0,),
) -> list[ContactFigures]:
    """The settled retina contact's figures at every (viscous scale of the plant's d axis,
    horizon [s] or None for eye.yaml's, gain factor), lock-step
    (:func:`arash_control.eye.contact.retina_push`).

    Raises:
        LockstepError: a run could not be made.
        EyeConfigError: a horizon the core refuses.
    """
    model = ConsoleModel.load("identified")  # the plant's truth: gravity compensated exactly
    eye = EyeConfig.load(mechanism=model.mechanism)
    out = []
    for scale in viscous_scales:
        for horizon in horizons:
            for gain in gains:
                figures, _, _ = retina_push(
                    gain, horizon, model=model, eye=eye, viscous_scale=scale
                )
                out.append(figures)
    return out


def print_contact(rows: Sequence[ContactFigures]) -> None:
    """The contact figures as a table."""
    print(
        "retina contact, lock-step (the hand 2 mm beyond the retina); settled: the last 0.5 s; "
        f"spectrum above {HAND_BAND_HZ:g} Hz"
    )
    print(
        f"{'loss':>5s} {'gain':>5s} {'K [N/m]':>8s} {'h [ms]':>6s} {'force [N]':>9s} {'error':>7s} "
        f"{'spread':>7s} {'peak > band':>12s} {'at [Hz]':>7s} {'of force':>8s} "
        f"{'depth pk [um]':>13s} {'max/bound':>9s}"
    )
    for f in rows:
        # a contact that leaves the retina has no meaningful ratio
        error = f"{f.force_error * 100:6.2f}%" if f.force_error < 10.0 else "    off"
        print(
            f"{f.viscous_scale:5.2g} {f.gain_factor:5.2g} {f.stiffness:8.0f} {f.prediction_horizon * 1e3:6.2f} "
            f"{f.static_force:9.4f} {error} {f.spread * 100:6.2f}% "
            f"{f.peak_amplitude * 1e3:9.3f} mN {f.peak_frequency:7.1f} "
            f"{f.peak_fraction * 100:7.3f}% {f.penetration_peak * 1e6:13.3f} "
            f"{f.max_penetration / f.penetration_bound:9.3f}"
        )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--samples", type=int, default=20000)
    parser.add_argument("--task", default="anti_tremor", help="whose fixtures (default: both on)")
    parser.add_argument(
        "--contact", action="store_true", help="the retina contact in lock-step, not the cost"
    )
    parser.add_argument(
        "--gains", type=_floats, default=[1.0, 2.0], help="force-gain factors (--contact)"
    )
    parser.add_argument(
        "--horizons",
        type=_floats,
        default=None,
        help="prediction horizons [s] (--contact; default eye.yaml's)",
    )
    parser.add_argument(
        "--viscous-scales",
        type=_floats,
        default=[1.0],
        help="the plant's d-axis viscous loss over the identified one (--contact)",
    )
    args = parser.parse_args(argv)
    if args.contact:
        print_contact(contact(args.gains, args.horizons or [None], args.viscous_scales))
        return 0
    result = benchmark(args.samples, args.task)
    print(
        f"eye rendering, task {result['task']} fixtures, {result['samples']} states "
        f"({result['with_force']} with a force)"
    )
    print(f"{'':24s} {'p50':>9s} {'p99':>9s} {'max':>9s} {'mean':>9s}  [ns]")
    for label, values in (
        ("native render (C++)", result["native_ns"]),
        ("Python oracle", result["oracle_ns"]),
    ):
        figures = percentiles(values)
        print(
            f"{label:24s} {figures['p50']:9.0f} {figures['p99']:9.0f} {figures['max']:9.0f} "
            f"{values.mean():9.0f}"
        )
    p99 = percentiles(result["native_ns"])["p99"]
    verdict = "within" if p99 <= 5000 else "ABOVE"
    print(f"native p99 {p99 / 1000:.2f} us: {verdict} the 5 us target per tick")
    return 0 if math.isfinite(p99) else 1


if __name__ == "__main__":
    sys.exit(main())
