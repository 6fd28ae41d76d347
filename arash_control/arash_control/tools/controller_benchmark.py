"""Step times of the native controller against its Python oracle, per mode.

``python -m arash_control.tools.controller_benchmark [--samples 5000]``: the native step alone (timed in
C++), the wrapper's step from Python (:class:`~arash_control.control.controller.NativeController`) and the
oracle's (:class:`~arash_control.reference.controller.ControllerCore`) on the same samples,
recorded from a closed loop on the emulator's plant. Prints a table of p50/p99/max [us].
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, Sequence

import numpy as np

from arash_dynamics.model import ConsoleModel
from arash_dynamics.percentiles import percentiles

from ..control.controller import NativeController, NativeSample, _control, operating_state_code
from ..reference.controller import ControllerCore


def benchmark(samples: int = 5000) -> list[dict[str, Any]]:
    """Step times per mode: the native step alone (timed in C++), the wrapper's step from Python,
    and the Python ControllerCore's step, on the same samples recorded from a closed loop on the
    emulator's plant. Returns one row per case with p50/p99/max [us]."""
    import time

    from arash_driver.reference.plant import ConsolePlant

    from arash_driver.plant import PlantOptions

    from ..control.controller_config import Sample
    from .simulate import ClosedLoop

    model = ConsoleModel.load("cad")
    cases = [
        ("gravity", dict(mode="gravity", friction_feedforward=True)),
        (
            "hold idc/tuned",
            dict(mode="hold", law="idc", gain_set="tuned", friction_feedforward=True),
        ),
        (
            "track idc/tuned ff",
            dict(mode="track", law="idc", gain_set="tuned", friction_feedforward=True),
        ),
        (
            "track slotine_li/tuned ff",
            dict(mode="track", law="slotine_li", gain_set="tuned", friction_feedforward=True),
        ),
        ("follow idc/tuned", dict(mode="follow", law="idc", gain_set="tuned")),
    ]
    rows = []
    for label, kwargs in cases:
        recorded: list[Sample] = []

        def keep(k: int, sample: Sample) -> Sample:
            recorded.append(sample)
            return sample

        def fresh(cls):
            core = cls(model=model, **kwargs)
            if kwargs["mode"] == "follow":
                # A target received at the run's end is fresh for the whole run (age < 0).
                core.set_follow_target(follow_goal, None, samples * 1_000_000)
            return core

        plant = ConsolePlant(PlantOptions())
        follow_goal = plant.q + np.array([0.05, -0.02, 0.002])
        ClosedLoop(controller=fresh(NativeController), plant=plant, sample_hook=keep).run(
            samples * 1e-3
        )
        natives = [
            NativeSample(
                s.stamp_ns,
                s.stamp_ns,
                s.position.tolist(),
                s.velocity.tolist(),
                operating_state_code(s.operating_state),
            )
            for s in recorded
        ]
        native_ns = _control._time_steps(fresh(NativeController).native, natives)
        wrapper, python = fresh(NativeController), fresh(ControllerCore)
        wrapper_ns, python_ns = [], []
        for sample in recorded:
            started = time.perf_counter_ns()
            wrapper.step(sample)
            wrapper_ns.append(time.perf_counter_ns() - started)
            started = time.perf_counter_ns()
            python.step(sample)
            python_ns.append(time.perf_counter_ns() - started)
        rows.append(
            {
                "case": label,
                "samples": len(recorded),
                "native_entry_us": native_ns[0] * 1e-3,
                "native": percentiles(native_ns[1:], scale=1e-3),
                "wrapper": percentiles(wrapper_ns, scale=1e-3),
                "python": percentiles(python_ns, scale=1e-3),
            }
        )
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m arash_control.tools.controller_benchmark",
        description=__doc__.split("\n\n")[0],
    )
    parser.add_argument("--samples", type=int, default=5000, help="samples per mode (1 ms each)")
    args = parser.parse_args(argv)
    if args.samples < 100:
        parser.error("--samples must be at least 100")
    rows = benchmark(args.samples)
    print(
        "step time [us]: native = C++ step() timed inside C++ (entry = the first sample, which enters the mode: "
        "for track the start-up move is planned and checked there; p50/p99/max over the others); wrapper = "
        "NativeController.step called from Python; python = ControllerCore.step (the oracle)"
    )
    print(
        "| case | samples | native entry | native p50 | p99 | max | wrapper p50 | p99 | max | python p50 | p99 | max |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for row in rows:
        cells = [
            f"{row[k][q]:.1f}"
            for k in ("native", "wrapper", "python")
            for q in ("p50", "p99", "max")
        ]
        print(
            f"| {row['case']} | {row['samples']} | {row['native_entry_us']:.1f} | "
            + " | ".join(cells)
            + " |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
