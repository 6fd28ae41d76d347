#!/usr/bin/env python3
"""Start dual-user training: two consoles, /trainer and /trainee, coupled with an authority.

Without ``--trainer-board`` / ``--trainee-board`` each console is an emulator on its own UDP
port, with an emulated operator's hand when a scenario gives one. The two consoles and the
coupling run in one process (``arash_control.training.training_node``: the cores are linked
through lock-free mailboxes). ``ros_ws/training.sh`` runs this; ``--help`` lists the options.

Every process writes ``<run-dir>/<name>.log``. Ctrl-C or SIGTERM stops everything this script
started, both consoles' amplifiers first. ``<run-dir>/training.json`` gets the figures: the
delay each coupling saw, both consoles' freshness at the board, the hands' forces.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))

import yaml  # noqa: E402
from launch_console import (  # noqa: E402
    PYTHON,
    EyeTask,
    Launch,
    _free_udp_port,
    _parse_board,
    add_task_arguments,
    run_launch,
    watch,
)
from supervisor import LaunchError, Supervisor  # noqa: E402

ROLES = ("trainer", "trainee")
STOP_ORDER = [
    "training", "training_trainer", "training_trainee", "recorder", "emulator_trainer", "emulator_trainee",
]  # fmt: skip
#: The training topics of the session bag (besides each console's own).
TRAINING_TOPICS = (
    "/training/authority",
    "/training/tip_distance",
    "/training/trainer_force",
    "/training/trainee_force",
)
CONSOLE_TOPICS = ("measured_js", "servo_jf", "setpoint_js", "operating_state", "buttons")
#: A task session's too: the virtual eye's wrenches (ros_common.TOPIC_TISSUE_WRENCH,
#: TOPIC_RENDERED_WRENCH), which each console's core renders for the task.
EYE_TOPICS = ("eye/tissue_wrench", "eye/rendered_wrench")


def _authority(text: str) -> float:
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"--authority must be in [0, 1], got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    for role in ROLES:
        parser.add_argument(
            f"--{role}-board",
            type=_parse_board,
            default=None,
            metavar="HOST:PORT",
            help=f"the {role}'s real board; default: an emulated console",
        )
        parser.add_argument(
            f"--{role}-emulator-arg",
            action="append",
            default=[],
            metavar="ARG",
            help=f"extra argument for the {role}'s emulator (repeatable)",
        )
    parser.add_argument(
        "--emulator-port",
        type=int,
        default=7711,
        help="UDP port of the first emulator (the next one above it; default 7711, a free one "
        "if taken; 0: free ones the kernel chooses, for runs side by side)",
    )
    parser.add_argument(
        "--arrangement",
        choices=("one_process", "two_process"),
        default="one_process",
        help="one_process (default): both consoles in one process, the cores linked directly; "
        "two_process: a process per console (as on two hosts), the cores coupled over DDS",
    )
    parser.add_argument(
        "--authority",
        type=_authority,
        default=None,
        help="initial authority a in [0, 1] (1: the trainer leads; default: config/training.yaml)",
    )
    parser.add_argument(
        "--schedule",
        default="",
        metavar="T:A,...",
        help="authority steps (seconds after enable : authority), each ramped, e.g. 10:0.5,20:0",
    )
    parser.add_argument(
        "--scenario",
        default=None,
        metavar="NAME|FILE.yaml",
        help="a scenario of config/training.yaml (or a file): both hands and the authority schedule",
    )
    parser.add_argument(
        "--trainer", default="trainer", help="the trainer's name or ID (bag metadata)"
    )
    parser.add_argument(
        "--trainee", default="trainee", help="the trainee's name or ID (bag metadata)"
    )
    parser.add_argument(
        "--seconds",
        type=float,
        default=None,
        help="stop after this many seconds enabled, not before an authority schedule has played "
        "(its last step in force; at most 60 s more)",
    )
    parser.add_argument(
        "--record", action="store_true", help="record one session bag of both consoles"
    )
    parser.add_argument(
        "--run-dir", type=Path, default=None, help="run folder (default runs/<date>_training)"
    )
    parser.add_argument("--no-enable", action="store_true", help="do not enable the amplifiers")
    parser.add_argument(
        "--cpus", choices=("auto", "none"), default="auto", help="placement as ros_ws/console.sh"
    )
    parser.add_argument(
        "--startup-timeout", type=float, default=60.0, help="s for each process to come up"
    )
    add_task_arguments(parser, hands="both emulated hands (the scenario's, else training.yaml's)")
    return parser


class TrainingLaunch(Launch):
    """The training session's processes and the monitors that enable and watch both consoles."""

    def __init__(self, args: argparse.Namespace):
        super().__init__(args, "training", [getattr(args, f"{role}_board") for role in ROLES])
        self.scenario = None
        self.schedule = args.schedule
        self.eye_task = EyeTask(args.task, self.run_dir) if args.task else None
        self.hand_roles: list[str] = []  # the emulators started with a hand (on SIGUSR1)

    # ------------------------------------------------------------------ pieces
    def _scenario(self) -> None:
        """Load the scenario (if any): its authority schedule, unless --schedule gives one."""
        if self.args.scenario is None:
            return
        from arash_control.training.scenario import load_scenario

        self.scenario = load_scenario(self.args.scenario)
        steps = list(self.scenario.authority)
        if steps and steps[0][0] == 0.0 and self.args.authority is None:
            # the scenario's authority at t = 0 is the one both cores start with (no ramp)
            self.args.authority = steps.pop(0)[1]
        if not self.schedule:
            self.schedule = ",".join(f"{t:g}:{a:g}" for t, a in steps)

    def _hand_args(self, role: str) -> list[str]:
        """The emulator's hand options for ``role``: a table built from the scenario; with
        ``--task`` the role's hand (the scenario's, else training.yaml's, ``--skill`` for the
        trainee's) doing the task, unless it is passive (stiffness 0: it rests). Either hand
        starts on SIGUSR1 (:meth:`_start_hands`), not at its own console's enable: the two
        consoles' enables are apart by what the machine's load makes of them (0.05 s, once
        0.58 s), and two hands on one path played that far apart were what the shared
        scenario's deviation measured."""
        arguments: list[str] = []
        if self.eye_task is not None:
            from arash_control.eye.task_hands import task_hand

            base = None if self.scenario is None else self.scenario.hand(role)
            skill = self.args.skill if role == "trainee" else None
            spec = task_hand(role, skill=skill, hand=base)
            if spec.stiffness > 0.0:
                arguments = self.eye_task.hand_arguments(role, spec)
        if not arguments and self.scenario is not None:
            from arash_control.training.hands import emulator_arguments

            arguments = emulator_arguments(self.scenario, role, self.run_dir / f"{role}_hand.npy")
        if not arguments or self.args.no_enable:
            return arguments  # (--no-enable: each hand from its console's enable, whenever)
        return [*arguments, "--hand-start-on-signal"]

    def write_params_file(self, boards: dict[str, tuple[str, int]]) -> Path:
        content = {}
        for role in ROLES:
            host, port = boards[role]
            driver = {"board_host": host, "board_port": port}
            if self.args.arrangement == "two_process":
                peer = ROLES[1 - ROLES.index(role)]
                # the peer's control stream: its newest state, from a real-time thread
                driver["peer_topic"] = (
                    f"/{peer}/control/measured_js"  # ros_common.TOPIC_MEASURED_JS_CONTROL
                )
            controller = {
                "mode": "couple",
                "coupling_role": role,
                "friction_feedforward": True,
                "model_params": "identified",
            }
            if self.args.authority is not None:
                controller["authority"] = self.args.authority
            if self.eye_task is not None:
                # both consoles render the same eye, each its own contact (docs/eye.md)
                driver["eye_task"] = self.eye_task.name
            content[f"/{role}/driver"] = {"ros__parameters": driver}
            content[f"/{role}/controller"] = {"ros__parameters": controller}
        if self.args.authority is not None:
            content["/training/coupling"] = {"ros__parameters": {"authority": self.args.authority}}
        path = self.run_dir / "params.yaml"
        path.write_text(yaml.safe_dump(content, sort_keys=False))
        return path

    def _initial_authority(self) -> float:
        if self.args.authority is not None:
            return float(self.args.authority)
        from arash_control.training.coupling import CouplingConfig

        return CouplingConfig.load().authority_initial

    def _metadata(self) -> str:
        raw = yaml.safe_load((REPO / "config" / "training.yaml").read_text())
        return json.dumps(
            {
                "trainer": self.args.trainer,
                "trainee": self.args.trainee,
                "arrangement": self.args.arrangement,
                # the authority at t = 0 (--authority or config), then the schedule's steps
                "authority_schedule": [[0.0, self._initial_authority()]]
                + [
                    [float(t), float(a)]
                    for t, a in (
                        step.split(":") for step in filter(None, self.schedule.split(","))
                    )
                ],
                "scenario": None if self.scenario is None else self.scenario.as_dict(),
                "coupling": raw.get("coupling"),
            }
        )

    # ------------------------------------------------------------------ run
    def run(self) -> int:
        with Supervisor(self.run_dir, env=self.child_env) as sup:
            try:
                self._scenario()
                self._start_all(sup)
                from console_monitor import ConsoleMonitor  # rclpy only after the children are up

                monitors = {
                    role: ConsoleMonitor(
                        f"/{role}", log=lambda text, r=role: sup.say(f"{r}: {text}")
                    )
                    for role in ROLES
                }
                try:
                    code = self._enable_and_watch(sup, monitors)
                    for role, monitor in monitors.items():
                        ok, message = monitor.call_trigger("disable", timeout=3.0)
                        sup.say(f"{role}: disable: {'ok' if ok else 'failed'} {message}")
                        monitor.write_summary(self.run_dir / f"{role}_monitor.json")
                finally:
                    for monitor in monitors.values():
                        monitor.close()
            except LaunchError as exc:
                sup.say(f"ERROR: {exc}")
                code = 1
            finally:
                sup.stop_all(STOP_ORDER)
        bag = self.run_dir / "session_bag"
        if self.eye_task is not None and self.args.record and (bag / "metadata.yaml").exists():
            self.eye_task.index(bag, self.args.index, sup.say)
        self._summary(sup)
        sup.say(f"run folder: {self.run_dir}")
        return code

    def _start_all(self, sup: Supervisor) -> None:
        args = self.args
        boards: dict[str, tuple[str, int]] = {}
        preferred = args.emulator_port
        for role in ROLES:
            board = getattr(args, f"{role}_board")
            if board is not None:
                boards[role] = board
                continue
            port = _free_udp_port(preferred)
            preferred = port + 1
            hand = self._hand_args(role)
            if hand:
                self.hand_roles.append(role)
            cmd = [
                PYTHON, "-m", "arash_driver.emulator", "--port", str(port),
                "--truth-log", str(self.run_dir / f"{role}_truth.csv"),
                "--event-log", str(self.run_dir / f"{role}_emulator_events.jsonl"),
                "--hold-until-enabled",
                *hand,
                *getattr(args, f"{role}_emulator_arg"),
            ]  # fmt: skip
            sup.start(f"emulator_{role}", cmd)
            boards[role] = ("127.0.0.1", port)
        # both boards start at once (each its 1-3 s of imports and model), then both are waited for
        for role in ROLES:
            if getattr(args, f"{role}_board") is None:
                sup.wait_for_log(f"emulator_{role}", "EMULATOR READY", args.startup_timeout)
        params = self.write_params_file(boards)
        node = [
            PYTHON,
            "-m",
            "arash_control.training.training_node",
            "--stats-dir",
            str(self.run_dir),
        ]
        ros_args = ["--ros-args", "--params-file", str(params)]
        if args.arrangement == "one_process":
            sup.start("training", [*node, "--schedule", self.schedule, *ros_args])
        else:
            sup.start(
                "training_trainer",
                [*node, "--consoles", "trainer", "--schedule", self.schedule, *ros_args],
            )
            sup.start(
                "training_trainee",
                [*node, "--consoles", "trainee", "--no-coupling-node", *ros_args],
            )
        if args.record:
            console_topics = CONSOLE_TOPICS + (EYE_TOPICS if self.eye_task is not None else ())
            topics = [f"/{role}/{topic}" for role in ROLES for topic in console_topics]
            task = [] if self.eye_task is None else ["--eye-task", self.eye_task.metadata()]
            sup.start(
                "recorder",
                [
                    PYTHON,
                    "-P",
                    "-m",
                    "arash_control.session.bag_recorder",
                    "--ns",
                    "/trainee",
                    "--output",
                    str(self.run_dir / "session_bag"),
                    "--trainee",
                    args.trainee,
                    "--trainer",
                    args.trainer,
                    "--training-metadata",
                    self._metadata(),
                    *task,
                    *topics,
                    *TRAINING_TOPICS,
                ],  # fmt: skip
                critical=False,
            )

    def _enable_and_watch(self, sup: Supervisor, monitors: dict) -> int:
        args = self.args
        for role, monitor in monitors.items():
            if not monitor.wait_operating_state(
                timeout=args.startup_timeout, abandon=lambda: bool(sup.dead_children())
            ):
                raise LaunchError(
                    f"no operating_state from /{role}/driver within {args.startup_timeout:.0f} s"
                )
        if not args.no_enable:
            # Both at once, once both drivers are active (each takes its enable at once): each
            # emulated hand's script starts at its console's enable.
            for role, monitor in monitors.items():
                if not monitor.wait_active(
                    args.startup_timeout, abandon=lambda: bool(sup.dead_children())
                ):
                    raise LaunchError(
                        f"/{role}/driver not active within {args.startup_timeout:.0f} s"
                    )
            with ThreadPoolExecutor(max_workers=len(monitors)) as pool:
                replies = {role: pool.submit(m.enable, 10.0) for role, m in monitors.items()}
            for role, reply in replies.items():
                ok, message = reply.result()
                sup.say(f"{role}: enable: {'ok' if ok else 'REFUSED'} {message}")
                if not ok:
                    raise LaunchError(f"the {role}'s driver refused to enable: {message}")
            self._start_hands(sup, monitors)
        return watch(
            sup,
            self,
            lambda elapsed: "  |  ".join(
                f"{role}: {m.progress_line(elapsed, args.seconds)}" for role, m in monitors.items()
            ),
            args.seconds,
            hold=lambda: self._schedule_pending(sup),
        )

    def _start_hands(self, sup: Supervisor, monitors: dict) -> None:
        """Start both emulated hands together (SIGUSR1 to each emulator with a hand) once both
        consoles are ENABLED, or with what there is (said) once one FAULTed, a process died or
        ``--startup-timeout`` passed."""
        hands = self.hand_roles
        if not hands:
            return
        late = [
            role
            for role in hands
            if not monitors[role].wait_operating_state(
                self.args.startup_timeout,
                abandon=lambda m=monitors[role]: (
                    bool(sup.dead_children()) or m.operating_state == "FAULT"
                ),
                state="ENABLED",
            )
        ]
        started = [role for role in hands if sup.signal(f"emulator_{role}", signal.SIGUSR1)]
        sup.say(
            f"hands started together: {', '.join(started) or 'none'}"
            + (f" (not seen ENABLED: {', '.join(late)})" if late else "")
        )

    def _schedule_pending(self, sup: Supervisor) -> str:
        """What --seconds still waits for: the authority schedule played to its last step (the
        scenario's clock starts when both consoles are coupled, which a loaded machine delays),
        "" once it has or without a schedule."""
        from arash_control.training.coupling_node import SCHEDULE_PLAYED

        if not self.schedule or self.args.no_enable:
            return ""
        node = "training" if self.args.arrangement == "one_process" else "training_trainer"
        return "" if sup.log_contains(node, SCHEDULE_PLAYED) else "the authority schedule played"

    def _summary(self, sup: Supervisor) -> None:
        figures: dict = {"run_dir": str(self.run_dir), "arrangement": self.args.arrangement}
        for path in sorted(self.run_dir.glob("coupling_*.json")):
            part = json.loads(path.read_text())
            figures[path.stem] = part
            for role, f in part.get("peer_age", {}).items():
                sup.say(
                    f"{role}: the coupling saw the peer's state {f['p50_ms']:.2f} ms old (p50), "
                    f"{f['p99_ms']:.2f} ms (p99), {f['max_ms']:.2f} ms (max) over {f['samples']} samples"
                )
            for role, f in (part.get("peer_transport") or {}).items():
                if f:
                    sup.say(
                        f"{role}: the peer's measured_js took {f['p50']:.0f} / {f['p99']:.0f} / {f['max']:.0f} us "
                        "(p50/p99/max) from its publisher to this core's DDS thread"
                    )
        (self.run_dir / "training.json").write_text(json.dumps(figures, indent=1))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_launch(TrainingLaunch(args), args)


if __name__ == "__main__":
    raise SystemExit(main())
