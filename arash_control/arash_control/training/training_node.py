"""Dual-user training in one process: the trainer's and the trainee's consoles and their coupling.

``python -m arash_control.training.training_node [--stats-dir DIR] [--schedule T:A,...]
[--epoch-ns NS] [--executor single] --ros-args --params-file P.yaml`` (``ros_ws/training.sh``
starts it and writes ``P.yaml`` keyed by ``/trainer/driver``, ``/trainer/controller``,
``/trainee/driver``, ``/trainee/controller``).

Each console is what ``console_node`` runs (a driver whose native core hosts the controller)
in its namespace, ``/trainer`` and ``/trainee``. The two cores are linked through two
lock-free mailboxes (``_native.PeerMailbox``): each core writes every sample's state into its
own and couples its controller (couple mode, ``coupling_role``) to the newest state in the
other's, on the 1 kHz path, without Python. ``/training/coupling``
(:class:`~arash_control.training.coupling_node.CouplingNode`) holds the authority and publishes
the topics for people. At exit the amplifiers of both consoles go off first.
"""

from __future__ import annotations

import argparse
import functools
import gc
import json
import sys
from pathlib import Path

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.lifecycle import TransitionCallbackReturn

from arash_driver import _native
from arash_driver.driver_node import DriverNode, place_driver_process, write_stats
from arash_dynamics import placement
from arash_dynamics.config import ConfigError
from arash_dynamics.ros_common import (
    EXECUTOR_NAMES,
    install_stop_signals,
    log_line,
    make_executor,
    spin,
)

from ..console_node import build_console
from ..controller_node import ControllerNode
from .coupling_node import (
    ROLES,
    CouplingNode,
    PeerAges,
    parameter_target,
    remote_parameter_target,
)


def parse_schedule(text: str) -> list[tuple[float, float]]:
    """``"0:1,10:0.5"`` -> [(0.0, 1.0), (10.0, 0.5)]: (t [s], authority) steps.

    Raises:
        ValueError: a malformed step, a negative time or an authority outside [0, 1].
    """
    steps = []
    for item in filter(None, (part.strip() for part in text.split(","))):
        t_text, sep, a_text = item.partition(":")
        try:
            t, a = float(t_text), float(a_text)
        except ValueError:
            raise ValueError(f"schedule step {item!r} must be T:A (seconds:authority)") from None
        if not sep or t < 0 or not 0.0 <= a <= 1.0:
            raise ValueError(f"schedule step {item!r}: need T >= 0 s and A in [0, 1]")
        steps.append((t, a))
    return steps


def _console(role: str, mailboxes: dict | None) -> tuple[DriverNode, ControllerNode]:
    """One console as console_node builds it, in ``/<role>``, its core linked to the other's."""
    driver, controller = build_console(f"/{role}")
    if mailboxes is not None:
        peer = ROLES[1 - ROLES.index(role)]
        driver.set_peer_mailboxes(mailboxes[role], mailboxes[peer])
    return driver, controller


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="training_node", description=__doc__.split("\n")[0])
    parser.add_argument(
        "--stats-dir",
        type=Path,
        default=None,
        help="write per-console stats and coupling.json here at exit",
    )
    parser.add_argument(
        "--schedule",
        default="",
        metavar="T:A,...",
        help="authority steps (s:authority), each ramped",
    )
    parser.add_argument(
        "--epoch-ns",
        type=int,
        default=None,
        help="CLOCK_MONOTONIC ns of the schedule's t = 0 (default: start)",
    )
    parser.add_argument(
        "--consoles",
        default="trainer,trainee",
        help="the consoles this process runs (default both: one process, cores linked by mailboxes); "
        "one of them: the other runs in another process and the cores couple over DDS (driver peer_topic)",
    )
    parser.add_argument(
        "--no-coupling-node", action="store_true", help="do not run /training/coupling here"
    )
    parser.add_argument(
        "--executor",
        choices=EXECUTOR_NAMES,
        default="single",
        help="rclpy executor of the faces (default: single)",
    )
    return parser


def main(args: list[str] | None = None) -> int:
    """Run both consoles and the coupling; 0 on a clean stop, 1 if start-up failed, 2 for a bad
    argument."""
    argv = sys.argv if args is None else args
    parser = build_parser()
    options = parser.parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    try:
        schedule = parse_schedule(options.schedule)
    except ValueError as exc:
        parser.error(str(exc))
    local = [role for role in ROLES if role in options.consoles.split(",")]
    if not local:
        parser.error(f"--consoles must name trainer and/or trainee, got {options.consoles!r}")
    stop_signals = install_stop_signals()  # before rclpy.init: its handlers chain to these
    rclpy.init(args=argv)
    # Both here: the cores are linked directly; one here: its driver takes the peer over DDS.
    mailboxes = {role: _native.PeerMailbox() for role in ROLES} if len(local) == 2 else None
    drivers: dict[str, DriverNode] = {}
    controllers: dict[str, ControllerNode] = {}
    for role in local:
        drivers[role], controllers[role] = _console(role, mailboxes)
    # One here: its driver's native DDS thread writes the peer's state (its control stream) into
    # this mailbox, and the coupling node reads the remote console's position from it too.
    remote_mailbox = None
    if mailboxes is None:
        remote_mailbox = _native.PeerMailbox()
        drivers[local[0]].set_peer_mailboxes(None, remote_mailbox)
    try:
        place_driver_process("training", *drivers.values())
    except ConfigError as exc:
        print(f"training_node: placement: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    coupling = None
    ages = PeerAges()  # without the coupling node here: this process's own figures
    if options.no_coupling_node:
        for role in local:
            drivers[role].add_sample_consumer(
                f"peer-age-{role}", functools.partial(ages.observe, role)
            )
    else:
        coupling = CouplingNode(targets={}, schedule=schedule, epoch_monotonic_ns=options.epoch_ns)
        for role in ROLES:
            if role in local:
                coupling.add_target(role, parameter_target(controllers[role]))
                drivers[role].add_sample_consumer(
                    f"coupling-{role}", functools.partial(coupling.observe, role)
                )
            else:
                coupling.add_target(role, remote_parameter_target(coupling, f"/{role}/controller"))
                coupling.observe_remote(role, f"/{role}", remote_mailbox)
    executor = make_executor(options.executor)
    try:
        for role, driver in drivers.items():
            if driver.get_parameter("autostart").value:
                for step in (driver.trigger_configure, driver.trigger_activate):
                    if step() != TransitionCallbackReturn.SUCCESS:
                        driver.get_logger().error(f"{role}: start-up failed (see above)")
                        return 1
        placement.report("training", say=next(iter(drivers.values())).get_logger().info)
        for node in (*drivers.values(), *controllers.values(), coupling):
            if node is not None:
                executor.add_node(node)
        gc.collect()
        gc.freeze()  # the 1 kHz paths need no Python; this keeps the faces' pauses short
        stop_signals.interrupt = False  # from here a signal ends the spin by the shutdown alone
        spin(executor, options.executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        # Torque off on both consoles first, whatever happened above (and no second signal
        # cuts it short).
        try:
            stop_signals.shield()
        except KeyboardInterrupt:  # the first signal, landing as the stop began: it is the stop
            pass
        for driver in drivers.values():
            driver.safe_stop()
        if coupling is not None:
            log_line(coupling, "info", coupling.summary())
        for role, controller in controllers.items():
            log_line(controller, "info", f"{role}: {controller.summary()}")
        if options.stats_dir is not None:
            options.stats_dir.mkdir(parents=True, exist_ok=True)
            for role, driver in drivers.items():
                write_stats(str(options.stats_dir / f"{role}_stats.json"), driver)
            tag = "_".join(local)
            (options.stats_dir / f"coupling_{tag}.json").write_text(
                json.dumps(
                    {
                        "arrangement": "one_process" if len(local) == 2 else "two_process",
                        "consoles": local,
                        "peer_age": (
                            coupling.peer_age_figures() if coupling is not None else ages.figures()
                        ),
                        "peer_transport": {
                            role: driver.peer_transport() for role, driver in drivers.items()
                        },
                        "authority_log": coupling.authority_log if coupling is not None else [],
                    },
                    indent=1,
                )
            )
        executor.shutdown(timeout_sec=1.0)
        for node in (coupling, *controllers.values(), *drivers.values()):
            if node is not None:
                node.destroy_node()
        rclpy.try_shutdown()
        if stop_signals.summary():  # last: the signals that came during the shutdown count too
            print(f"training_node: {stop_signals.summary()}", file=sys.stderr, flush=True)
        stop_signals.ignore_until_exit()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
