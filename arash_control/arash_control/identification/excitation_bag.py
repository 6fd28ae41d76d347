"""An emulated excitation session written as a session bag, in-process and deterministic. No rclpy.

The console (native controller in track mode, IDC ``tuned`` with the joint-loss feed-forward,
its model ``cad``) runs the ``excitation`` trajectory on the emulator's native plant, whose truth
is a seeded perturbation of the ``identified`` set (masses +-10 %, joint losses +-25 %:
:func:`arash_dynamics.truths.perturbed_parameter_set`), with the board's timing (the
effort computed from sample k in force during tick k+1), the encoder's floor quantisation and
the DAC. The bag holds what the console's recorder writes for these topics, one message per
tick: ``<ns>/measured_js`` (position from the counts, the driver's filtered velocity, the effort
in force during that tick, stamp = the tick's time), ``<ns>/operating_state`` (``ENABLED``) and,
with ``--all-topics``, ``setpoint_js`` and ``servo_jf``. The truth is written beside it
(``--truth-output``) so that a test can compare what identification finds.

::

    python -m arash_control.identification.excitation_bag --output DIR [--seed 1] [--trajectory excitation]
        [--truth-output FILE.yaml] [--seconds S] [--all-topics]

``ros_ws/make_excitation_bag.sh`` regenerates the fixture ``test/data/bags/excitation_seed1``.
A real console records the same session with
``ros_ws/console.sh --enable --mode track --trajectory excitation --record``.
"""

from __future__ import annotations

import argparse
import struct
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from arash_driver.plant import PlantOptions, native_plant
from arash_dynamics.config import JOINT_NAMES, ParameterSet, save_parameter_set
from arash_dynamics.truths import perturbed_parameter_set
from arash_dynamics.model import ConsoleModel

from ..control.controller import NativeController
from ..control.controller_config import ControllerSettings
from ..session.bag_metadata import BagError, make_qos, serialize_string, utc_iso
from ..session.bag_writer import BagWriter
from ..tools.simulate import (
    ClosedLoop,
    PlantWithModel,
    SimulationError,
    SimulationResult,
    tracking_seconds,
)

#: First stamp of a generated bag [ns] (fixed: the same arguments give the same bag).
T0_NS = 1_800_000_000_000_000_000
NAMESPACE = "/arash"


def truth_set(seed: int) -> ParameterSet:
    """The seeded perturbed console of the fixture (from ``identified`` and its joint losses)."""
    base = ConsoleModel.load("identified")
    return perturbed_parameter_set(base.params, base.joint_losses, seed, name=f"truth_seed{seed}")


def run_session(truth: ParameterSet, **kwargs) -> SimulationResult:
    """Closed loop on a plant whose truth is ``truth`` (its losses included); the keyword
    arguments are :func:`run_console`'s.

    Raises:
        SimulationError: the trajectory is refused.
    """
    return run_console(truth, **kwargs)[0]


def run_console(
    truth: ParameterSet,
    *,
    trajectory: str = "excitation",
    omega: float | None = None,
    seconds: float | None = None,
    controller_params: str = "cad",
    law: str = "idc",
    gains: str = "tuned",
    feedforward: bool = True,
    settings: ControllerSettings | None = None,
) -> tuple[SimulationResult, NativeController]:
    """:func:`run_session` and the controller it ran (e.g. for its learned Coulomb correction).

    ``seconds`` default: the start-up move, one period of the trajectory and 0.25 s.
    ``settings``: the controller's ``control.yaml`` (default: load it).

    Raises:
        SimulationError: the trajectory is refused.
    """
    from arash_dynamics.config import MechanismConfig
    from arash_dynamics.urdf import generate_urdf

    mechanism = MechanismConfig.load()
    truth_model = ConsoleModel(mechanism, truth, generate_urdf(mechanism, truth))
    plant = PlantWithModel(
        native_plant(PlantOptions(), model=truth_model, mechanism=mechanism), truth_model
    )
    core = NativeController(
        model=ConsoleModel.load(controller_params),
        settings=settings,
        mode="track",
        law=law,
        gain_set=gains,
        trajectory=trajectory,
        trajectory_omega=omega,
        friction_feedforward=feedforward,
    )
    default_seconds = tracking_seconds(core, trajectory)
    if seconds is None:
        seconds = default_seconds
    return ClosedLoop(controller=core, plant=plant).run(seconds), core


def _names_cdr(names: tuple[str, ...]) -> bytes:
    """The part of the JointState CDR after the stamp up to the arrays: the empty frame_id
    (length 1, its NUL, padding) and the joint names (count, then length, bytes, NUL)."""
    body = bytearray(b"\x01\x00\x00\x00\x00\x00\x00\x00")
    body += struct.pack("<I", len(names))
    for name in names:
        body += b"\x00" * (-(8 + len(body)) % 4)
        text = name.encode() + b"\x00"
        body += struct.pack("<I", len(text)) + text
    return bytes(body)


_CDR_LE = b"\x00\x01\x00\x00"  # the encapsulation: XCDR1, little-endian
_NAMES_CDR = _names_cdr(tuple(JOINT_NAMES))


def joint_state_cdr(
    stamp_ns: int, position=None, velocity=None, effort=None, names=tuple(JOINT_NAMES)
) -> bytes:
    """A ``sensor_msgs/JointState`` (empty frame_id; the three joints unless ``names`` says
    otherwise) as CDR (the recorder stores CDR).

    Laid out here, little-endian XCDR1 (a bag holds one per tick, and rosbags' generic
    serializer was most of what writing one cost): byte for byte what
    rosbags' serializer gives (test/oracles/rosbags_cdr.py, the oracle test_identify_bags and
    test_session_report check it against)."""
    body = bytearray(struct.pack("<iI", stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000))
    body += _NAMES_CDR if tuple(names) == tuple(JOINT_NAMES) else _names_cdr(tuple(names))
    for values in (position, velocity, effort):
        values = np.asarray(values if values is not None else [], dtype="<f8").reshape(-1)
        body += b"\x00" * (-len(body) % 4)
        body += struct.pack("<I", len(values))
        if len(values):
            body += b"\x00" * (-len(body) % 8)
            body += values.tobytes()
    return _CDR_LE + bytes(body)


@dataclass(frozen=True)
class WrittenSession:
    path: Path
    samples: int
    seconds: float
    max_tip_error_um: float


def write_session_bag(
    result: SimulationResult, path: Path, *, note: str, all_topics: bool = False
) -> WrittenSession:
    """Write the run as a bag (module docstring).

    Raises:
        BagError: the folder exists or cannot be written.
    """
    period_ns = 1_000_000
    custom = {
        "trainee": "excitation",
        "namespace": NAMESPACE,
        "note": note,
        "start_time": utc_iso(T0_NS),
        "start_time_ns": str(T0_NS),
        "arash_format": "1",
    }
    with BagWriter(path, custom_data=custom) as bag:
        stream = [make_qos(depth=1000)]
        bag.add_topic(f"{NAMESPACE}/measured_js", "sensor_msgs/msg/JointState", stream)
        bag.add_topic(
            f"{NAMESPACE}/operating_state",
            "std_msgs/msg/String",
            [make_qos(transient_local=True, depth=1)],
        )
        if all_topics:
            bag.add_topic(f"{NAMESPACE}/setpoint_js", "sensor_msgs/msg/JointState", stream)
            bag.add_topic(f"{NAMESPACE}/servo_jf", "sensor_msgs/msg/JointState", stream)
        bag.write(f"{NAMESPACE}/operating_state", T0_NS, serialize_string("ENABLED"))
        for k in range(len(result.time)):
            stamp = T0_NS + k * period_ns
            bag.write(
                f"{NAMESPACE}/measured_js",
                stamp + 20_000,
                joint_state_cdr(
                    stamp, result.q_measured[k], result.qd_measured[k], result.effort_applied[k]
                ),
            )
            if all_topics and np.isfinite(result.q_desired[k, 0]):
                bag.write(
                    f"{NAMESPACE}/setpoint_js",
                    stamp + 30_000,
                    joint_state_cdr(stamp, result.q_desired[k], result.qd_desired[k]),
                )
            if all_topics and np.isfinite(result.effort_command[k, 0]):
                bag.write(
                    f"{NAMESPACE}/servo_jf",
                    stamp + 30_000,
                    joint_state_cdr(stamp, effort=result.effort_command[k]),
                )
            bag.maybe_flush()
    tip = result.tip_error_um[np.isfinite(result.tip_error_um)]
    return WrittenSession(
        path,
        len(result.time),
        float(result.time[-1] + 0.001),
        float(tip.max()) if tip.size else float("nan"),
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m arash_control.identification.excitation_bag",
        description=__doc__.split("\n\n")[0],
    )
    parser.add_argument(
        "--output", required=True, type=Path, metavar="DIR", help="bag folder to create"
    )
    parser.add_argument(
        "--seed", type=int, default=1, help="seed of the perturbed truth (default %(default)s)"
    )
    parser.add_argument(
        "--truth-params",
        default=None,
        metavar="FILE",
        help="use this truth file instead of the seeded perturbation",
    )
    parser.add_argument(
        "--truth-output", type=Path, default=None, metavar="FILE.yaml", help="write the truth here"
    )
    parser.add_argument("--trajectory", default="excitation")
    parser.add_argument(
        "--omega", type=float, default=None, help="trajectory_omega (cross_validation)"
    )
    parser.add_argument(
        "--seconds", type=float, default=None, help="emulated seconds (default: move + one period)"
    )
    parser.add_argument("--all-topics", action="store_true", help="also setpoint_js and servo_jf")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    try:
        if args.truth_params:
            truth = ConsoleModel.load(args.truth_params).params
        else:
            truth = truth_set(args.seed)
        result = run_session(
            truth, trajectory=args.trajectory, omega=args.omega, seconds=args.seconds
        )
        if args.truth_output is not None:
            save_parameter_set(truth, args.truth_output)
        note = (
            f"in-process emulated session (arash_control.identification.excitation_bag): trajectory {args.trajectory}, "
            f"truth {truth.name}: {truth.description}"
        )
        written = write_session_bag(result, args.output, note=note, all_topics=args.all_topics)
    except (SimulationError, BagError, ValueError) as exc:
        print(f"excitation_bag: error: {exc}", file=sys.stderr)
        return 2
    print(
        f"wrote {written.path}: {written.samples} samples ({written.seconds:.3f} s), max tip error "
        f"{written.max_tip_error_um:.1f} um, truth {truth.name} ({time.perf_counter() - started:.1f} s)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
