#!/usr/bin/env python3
"""Start the whole console: emulator (unless a board is given), driver, dynamics node, controller,
optionally the session recorder. This replaces `ros2 launch`; ``ros_ws/console.sh`` runs it.

Every process writes to ``<run-dir>/<name>.log``. Ctrl-C or SIGTERM stops everything this
script started (the amplifiers are disabled first, then driver, controller, dynamics node,
recorder, emulator). A process that dies is reported at once and the rest are brought down the
same safe way. Two consoles can run side by side in different namespaces (``--ns``) with
different emulator ports.

Arrangements (``--arrangement``): ``combined`` (default: driver and controller in one process,
the 1 kHz path calls the control law directly; topics still published) or ``separate`` (driver
and controller as two processes talking over ``measured_js``/``servo_jf``).
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Callable

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))

import yaml  # noqa: E402
from supervisor import LaunchError, Supervisor  # noqa: E402

PYTHON = sys.executable
STOP_ORDER = [
    "console",
    "driver",
    "controller",
    "dynamics",
    "state_publisher",
    "foxglove",
    "recorder",
    "echo",
    "emulator",
]
BURNER = "while True: pass"


def _free_udp_port(preferred: int) -> int:
    """``preferred`` if no one listens on it, else a free port chosen by the kernel."""
    for port in (preferred, 0):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(("127.0.0.1", port))
            except OSError:
                continue
            return probe.getsockname()[1]
    raise LaunchError("no free UDP port for the emulator")


def _parse_board(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"--board must be HOST:PORT, got {text!r}")
    return host, int(port)


def placement_env(cpus: str, boards: list[tuple[str, int] | None]) -> dict[str, str]:
    """The environment that tells each child how to place itself (the CPU plan,
    ``config/realtime.yaml``, which every process applies to itself: the launcher pins
    nothing). ``boards``: each console's board, None for an emulator started here. With
    ``cpus`` none: no placement (``ARASH_CPUS``); the board is local when any console's is
    (``ARASH_BOARD``), so a process that does not talk to the board (controller, dynamics node,
    recorder) plans as the driver does."""
    from arash_dynamics.placement import ENV_BOARD, ENV_CPUS, is_loopback

    local = any(board is None or is_loopback(board[0]) for board in boards)
    env = {ENV_BOARD: "local" if local else "remote"}
    if cpus == "none":
        env[ENV_CPUS] = "none"
    return env


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--ns", default="/arash", help="console namespace (default /arash)")
    parser.add_argument(
        "--board",
        type=_parse_board,
        default=None,
        metavar="HOST:PORT",
        help="a real board's address; default: start the emulated console",
    )
    parser.add_argument(
        "--emulator-port",
        type=int,
        default=7701,
        help="UDP port of the emulator (default 7701, a free one if taken)",
    )
    parser.add_argument(
        "--emulator-arg",
        action="append",
        default=[],
        metavar="ARG",
        help="extra argument for the emulator (repeatable), e.g. --emulator-arg=--no-friction",
    )
    parser.add_argument(
        "--perturb",
        type=int,
        default=None,
        metavar="SEED",
        help="emulate a console that is not its model (masses and joint losses drawn with this "
        "seed, emulator.perturbation of console.yaml); its truth is written to the run folder "
        "as perturbed_truth.yaml",
    )
    parser.add_argument(
        "--lockstep",
        action="store_true",
        help="lock-step emulator and driver (deterministic, not real time)",
    )
    parser.add_argument("--arrangement", choices=("combined", "separate"), default="combined")
    parser.add_argument(
        "--mode",
        default=None,
        help="controller mode at start (disabled, gravity, hold, track, follow; default track, "
        "gravity with --task: the hand moves the instrument)",
    )
    parser.add_argument(
        "--trajectory", default="tracking", help="trajectory for mode track (default tracking)"
    )
    parser.add_argument(
        "--control-law", default=None, help="idc or slotine_li (default: config/control.yaml)"
    )
    parser.add_argument(
        "--model-params", default=None, help="controller model: cad, identified or a file"
    )
    parser.add_argument(
        "--controller-param",
        action="append",
        default=[],
        metavar="NAME:=VALUE",
        help="extra controller ROS parameter (repeatable)",
    )
    parser.add_argument(
        "--driver-param",
        action="append",
        default=[],
        metavar="NAME:=VALUE",
        help="extra driver ROS parameter (repeatable)",
    )
    parser.add_argument(
        "--executor",
        choices=("single", "multi", "events"),
        default="single",
        help="rclpy executor of the combined driver+controller process (default single)",
    )
    parser.add_argument(
        "--cpus",
        choices=("auto", "none"),
        default="auto",
        help="auto (default): every process places itself where the CPU plan of "
        "config/realtime.yaml says, as when started by hand (the emulated board on the last CPU, "
        "the core on the first); none: no placement (ARASH_CPUS=none)",
    )
    parser.add_argument(
        "--no-dynamics", action="store_true", help="do not start the dynamics node"
    )
    parser.add_argument(
        "--visualise",
        action="store_true",
        help="also start the state publisher: robot_description, /tf_static, /tf (RViz, "
        "Foxglove; docs/visualisation.md)",
    )
    parser.add_argument(
        "--foxglove",
        type=int,
        default=None,
        metavar="PORT",
        help="also serve the console to Foxglove on ws://127.0.0.1:PORT (implies --visualise)",
    )
    parser.add_argument(
        "--record", action="store_true", help="record a session bag into the run folder"
    )
    parser.add_argument(
        "--echo",
        action="store_true",
        help="run a `ros2 topic echo`-like subscriber of measured_js beside the console (load)",
    )
    parser.add_argument(
        "--burners",
        type=int,
        default=0,
        metavar="N",
        help="run N CPU-burning processes at normal priority beside the console (load)",
    )
    parser.add_argument(
        "--enable", action="store_true", help="enable the amplifiers once the driver is up"
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        help="stop after this many seconds of enabled running",
    )
    parser.add_argument(
        "--states",
        type=int,
        default=None,
        metavar="N",
        help="stop once the driver has taken N STATEs (its /diagnostics): a lock-step run's "
        "length in board ticks, whatever the machine's speed",
    )
    parser.add_argument(
        "--commanded",
        type=int,
        default=None,
        metavar="N",
        help="stop once the driver has sent N COMMANDs with a controller's effort (its "
        "/diagnostics sent_control): a lock-step run's length counted from when the controller "
        "commands, however late a separate controller starts (a FAULT first: exit 1)",
    )
    parser.add_argument(
        "--run-dir", type=Path, default=None, help="run folder (default runs/<date>_<ns>)"
    )
    add_task_arguments(parser, hands="the emulated hand")
    parser.add_argument(
        "--hand",
        choices=("trainer", "trainee"),
        default="trainee",
        help="with --task: whose hand of config/training.yaml does the task (default trainee, "
        "with its impairments; trainer: none)",
    )
    parser.add_argument("--trainee", default=None, help="the trainee's name or ID (bag metadata)")
    parser.add_argument("--trainer", default=None, help="the trainer's name or ID (bag metadata)")
    parser.add_argument(
        "--startup-timeout", type=float, default=60.0, help="s to wait for each process to come up"
    )
    return parser


def _skill(text: str) -> float:
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"--skill must be in [0, 1], got {text}")
    return value


def add_task_arguments(parser: argparse.ArgumentParser, *, hands: str) -> None:
    """``--task``, ``--skill``, ``--index``: a task session on the virtual eye (docs/eye.md)."""
    parser.add_argument(
        "--task",
        default=None,
        metavar="NAME",
        help=f"a task of config/tasks.yaml (navigation, anti_tremor, peel): {hands} do it, the "
        "driver renders the eye (eye_task), the bag names it and goes into the session index",
    )
    parser.add_argument(
        "--skill",
        type=_skill,
        default=None,
        metavar="S",
        help="with --task: the trainee's hand's skill in [0, 1] (lag, offset, tremor scaled by "
        "1 - S; default config/training.yaml's)",
    )
    parser.add_argument(
        "--index",
        type=Path,
        default=None,
        metavar="PATH",
        help="with --task --record: the session index the bag's scores go into (default "
        "config/eye.yaml's index.path under $ARASH_SESSIONS_DIR)",
    )


class EyeTask:
    """A launcher's task on the virtual eye (``--task``): the task of config/tasks.yaml, the
    emulated hands' tables, the recorder's ``eye_task`` metadata, the session index afterwards.
    """

    def __init__(self, name: str, run_dir: Path):
        from arash_dynamics.eye_config import EyeConfig, TasksConfig

        self.eye = EyeConfig.load()
        self.tasks = TasksConfig.load(self.eye)
        self.task = self.tasks.task(name)  # EyeConfigError names the known tasks
        self.name = name
        self.run_dir = run_dir
        self.hands: dict[str, dict] = {}
        self.duration = 0.0

    def hand_arguments(self, role: str, spec, *, duration: float | None = None) -> list[str]:
        """Write ``role``'s table doing the task (``<run-dir>/<role>_hand.npy``); the emulator's
        options."""
        from arash_control.eye.task_hands import hand_metadata, write_task_hand

        out = self.run_dir / f"{role}_hand.npy"
        _sidecar, path = write_task_hand(
            self.eye, self.tasks, self.name, role, out, spec=spec, duration=duration
        )
        self.hands[role] = hand_metadata(role, spec)
        self.duration = max(self.duration, path.duration)
        return ["--hand-table", str(out)]

    def metadata(self) -> str:
        """The recorder's ``eye_task`` (JSON)."""
        from arash_control.eye.scoring import task_metadata

        return json.dumps(task_metadata(self.task, self.hands))

    def index(self, bag: Path, index_path: Path | None, say: Callable[[str], None]) -> bool:
        """Score the recorded ``bag`` and write its rows into the session index; False (said)
        when it cannot be."""
        from arash_control.eye.index import connect, default_index_path, write_session
        from arash_control.eye.scoring import ScoringError, score_bag
        from arash_control.session.bag_metadata import BagError
        from arash_dynamics.model import ConsoleModel

        path = index_path if index_path is not None else default_index_path(self.eye)
        try:
            session = score_bag(
                bag, model=ConsoleModel.load("cad"), eye=self.eye, tasks=self.tasks
            )
            if session is None:
                raise ScoringError(f"{bag} names no task")
            db = connect(path)
            try:
                write_session(db, session)
            finally:
                db.close()
        except (BagError, ScoringError) as exc:
            say(f"task {self.name}: NOT INDEXED: {exc}")
            return False
        for console in session.consoles:
            s = console.score
            say(
                f"task {self.name}: {console.role} ({console.person}) score {s.score:.1f}, "
                f"completion {s.completion:.2f}, time {s.time_s:.2f} s, path "
                f"{s.path_length_m * 1e3:.1f} mm, contacts {s.retina_contacts}"
            )
        say(f"task {self.name}: indexed in {path}")
        return True


class Launch:
    """What every launcher has: its options, its run folder (``--run-dir`` or
    ``runs/<date>_<tag>``), the environment that tells its children how to place themselves
    (:func:`placement_env`), and the stop request its signal handlers set."""

    def __init__(self, args: argparse.Namespace, tag: str, boards: list[tuple[str, int] | None]):
        self.args = args
        stamp = datetime.now().strftime("%Y-%m-%dT%H-%M-%S")
        self.run_dir = (args.run_dir or REPO / "runs" / f"{stamp}_{tag}").resolve()
        self.run_dir.mkdir(parents=True, exist_ok=True)
        # A plain attribute, not a threading.Event: request_stop runs in the SIGINT/SIGTERM
        # handler, and Event.set() there deadlocks when the signal lands while the main thread
        # holds the Event's lock inside wait() (seen: the launcher ignored a SIGINT for 60 s).
        self.stop_reason = ""
        self.child_env = placement_env(args.cpus, boards)
        # The launcher's own threads (its monitors' DDS) off the board's CPU, as any host tool
        from arash_dynamics.placement import place_as_tool

        self.child_env.update(
            place_as_tool(
                self.child_env, say=lambda text: print(f"[launch] {text}", file=sys.stderr)
            )
        )

    def request_stop(self, reason: str) -> None:
        """Stop the watch loop (within 0.1 s); the first reason wins. Safe in a signal handler:
        it takes no lock."""
        if not self.stop_reason:
            self.stop_reason = reason


class ConsoleLaunch(Launch):
    """The console's processes for one namespace, and the monitor that enables and watches them."""

    def __init__(self, args: argparse.Namespace):
        super().__init__(args, args.ns.strip("/").replace("/", "_") or "root", [args.board])
        self.eye_task = EyeTask(args.task, self.run_dir) if args.task else None
        if args.mode is None:
            args.mode = "gravity" if self.eye_task is not None else "track"

    # ------------------------------------------------------------------ commands
    def emulator_cmd(self, port: int) -> list[str]:
        cmd = [
            PYTHON,
            "-m",
            "arash_driver.emulator",
            "--port",
            str(port),
            "--truth-log",
            str(self.run_dir / "truth.csv"),
            "--event-log",
            str(self.run_dir / "emulator_events.jsonl"),
        ]
        if self.args.lockstep:
            cmd.append("--lockstep")
        if self.args.perturb is not None:
            cmd += [
                "--perturb",
                str(self.args.perturb),
                "--truth-output",
                str(self.run_dir / "perturbed_truth.yaml"),
            ]
        if self.eye_task is not None:
            from arash_control.eye.task_hands import task_hand

            skill = self.args.skill if self.args.hand == "trainee" else None
            spec = task_hand(self.args.hand, skill=skill)
            # the console at rest at the port until enabled: the hand starts there with it
            cmd += ["--hold-until-enabled", *self.eye_task.hand_arguments(self.args.hand, spec)]
        return cmd + list(self.args.emulator_arg)

    def driver_params(self, host: str, port: int) -> list[str]:
        params = [f"board_host:={host}", f"board_port:={port}"]
        if self.args.lockstep:
            params.append("lockstep:=true")
        if self.eye_task is not None:
            # the eye rendered in the core for this task (its fixtures, docs/eye.md)
            params.append(f"eye_task:={self.eye_task.name}")
        return params + list(self.args.driver_param)

    def controller_params(self) -> list[str]:
        params = [f"mode:={self.args.mode}", f"trajectory:={self.args.trajectory}"]
        if self.eye_task is not None and self.args.mode == "gravity":
            # the hand moves the instrument: gravity and the joint losses compensated with the
            # identified model, as in training
            params.append("friction_feedforward:=true")
            if not self.args.model_params:
                params.append("model_params:=identified")
        if self.args.control_law:
            params.append(f"control_law:={self.args.control_law}")
        if self.args.model_params:
            params.append(f"model_params:={self.args.model_params}")
        if self.args.lockstep:  # every sample must be answered: no best-effort skip
            params.append("measured_best_effort:=false")
            # the stamps are the lock-step board's time, ahead of the wall clock: none is "future"
            params.append("lockstep:=true")
        return params + list(self.args.controller_param)

    def write_params_file(self, driver: list[str], controller: list[str]) -> Path:
        """A ROS 2 params file for the driver and controller nodes of this namespace.

        (``-p node:name:=value`` cannot name a node in a namespace; a params file keyed by the
        fully qualified node name can.) Values are read as YAML, as ``ros2 param set`` does.
        """
        ns = self.args.ns.rstrip("/")
        content = {}
        for node, items in (("driver", driver), ("controller", controller)):
            values = {}
            for item in items:
                name, sep, value = item.partition(":=")
                if not sep or not name:
                    raise LaunchError(f"parameter {item!r} must be NAME:=VALUE")
                values[name] = yaml.safe_load(value)
            content[f"{ns}/{node}"] = {"ros__parameters": values}
        path = self.run_dir / "params.yaml"
        path.write_text(yaml.safe_dump(content, sort_keys=False))
        return path

    # ------------------------------------------------------------------ run
    def run(self) -> int:
        args = self.args
        with Supervisor(self.run_dir, env=self.child_env) as sup:
            try:
                self._start_all(sup)
                from console_monitor import ConsoleMonitor  # rclpy only after the children are up

                with ConsoleMonitor(args.ns, log=sup.say) as monitor:
                    dead: list = []

                    def died() -> bool:
                        dead.extend(child for child in sup.dead_children() if child.critical)
                        return bool(dead)

                    if not monitor.wait_operating_state(
                        timeout=args.startup_timeout, abandon=died
                    ):
                        if dead:
                            child = dead[0]
                            raise LaunchError(
                                f"{child.name} exited with code {child.exit_code} during start-up; "
                                f"see {child.log_path}"
                            )
                        raise LaunchError(
                            f"no operating_state from the driver in {args.ns} within {args.startup_timeout:.0f} s"
                        )
                    if args.enable:
                        if args.arrangement == "separate":
                            # Enabled before its controller answers, the console gets zero
                            # current and sags until the controller is up (seen: a speed-guard
                            # FAULT 0.44 s after an enable that came before the controller node).
                            sup.wait_for_log("controller", " controller on ", args.startup_timeout)
                        ok, message = monitor.enable(timeout=10.0)
                        sup.say(f"enable: {'ok' if ok else 'REFUSED'} {message}")
                        if not ok:
                            raise LaunchError(f"the driver refused to enable: {message}")
                    code = self._watch(sup, monitor)
                    # Amplifiers off first, while everything still runs.
                    ok, message = monitor.call_trigger("disable", timeout=3.0)
                    sup.say(f"disable: {'ok' if ok else 'failed'} {message}")
                    monitor.write_summary(self.run_dir / "monitor.json")
            except LaunchError as exc:
                sup.say(f"ERROR: {exc}")
                code = 1
            finally:
                sup.stop_all(STOP_ORDER)
        self._index(sup)
        sup.say(f"run folder: {self.run_dir}")
        return code

    def _index(self, sup: Supervisor) -> None:
        """A recorded task session's scores into the session index."""
        bag = self.run_dir / "session_bag"
        if self.eye_task is not None and self.args.record and (bag / "metadata.yaml").exists():
            self.eye_task.index(bag, self.args.index, sup.say)

    def _recorder_metadata(self) -> list[str]:
        """The recorder's session options: the names, the task."""
        out = []
        for option in ("trainee", "trainer"):
            if getattr(self.args, option) is not None:
                out += [f"--{option}", getattr(self.args, option)]
        if self.eye_task is not None:
            out += ["--eye-task", self.eye_task.metadata()]
        return out

    def _start_all(self, sup: Supervisor) -> None:
        args = self.args
        if args.board is None:
            port = _free_udp_port(args.emulator_port)
            sup.start("emulator", self.emulator_cmd(port))
            sup.wait_for_log("emulator", "EMULATOR READY", args.startup_timeout)
            host = "127.0.0.1"
        else:
            host, port = args.board
        params_file = self.write_params_file(
            self.driver_params(host, port), self.controller_params()
        )
        ros_args = ["--ros-args", "-r", f"__ns:={args.ns}", "--params-file", str(params_file)]
        if args.arrangement == "combined":
            record = (
                ["--record-output", str(self.run_dir / "session_bag"), *self._recorder_metadata()]
                if args.record
                else []
            )
            sup.start(
                "console",
                [
                    PYTHON,
                    "-m",
                    "arash_control.console_node",
                    "--sample-log",
                    str(self.run_dir / "sample_log.csv"),
                    "--stats-out",
                    str(self.run_dir / "stats.json"),
                    *record,
                    "--executor",
                    args.executor,
                    *ros_args,
                ],
            )
        else:
            sup.start(
                "driver",
                [
                    PYTHON,
                    "-m",
                    "arash_driver.driver_node",
                    "--sample-log",
                    str(self.run_dir / "sample_log.csv"),
                    "--stats-out",
                    str(self.run_dir / "stats.json"),
                    *ros_args,
                ],
            )
            # Lock-step is not real time: normal scheduling, as for the driver's core.
            priority = ["--priority", "0"] if args.lockstep else []
            sup.start(
                "controller",
                [
                    PYTHON,
                    "-m",
                    "arash_control.controller_node",
                    *priority,
                    "--sample-log",
                    str(self.run_dir / "controller_log.csv"),
                    *ros_args,
                ],
            )
        if not args.no_dynamics:
            sup.start(
                "dynamics",
                [
                    PYTHON,
                    "-m",
                    "arash_dynamics.dynamics_node",
                    "--ros-args",
                    "-r",
                    f"__ns:={args.ns}",
                    # the driver's CRTK face publishes measured_cp (docs/crtk.md)
                    "-p",
                    "publish_measured_cp:=false",
                ],
                critical=False,
            )
        if args.visualise or args.foxglove is not None:
            sup.start(
                "state_publisher",
                [
                    PYTHON,
                    "-m",
                    "arash_dynamics.state_publisher_node",
                    "--ros-args",
                    "-r",
                    f"__ns:={args.ns}",
                ],
                critical=False,
            )
        if args.foxglove is not None:
            sup.start(
                "foxglove",
                [
                    PYTHON,
                    "-m",
                    "arash_control.foxglove_bridge",
                    "--port",
                    str(args.foxglove),
                    "--ns",
                    args.ns,
                ],
                critical=False,
            )
        if args.echo:
            topic = f"{args.ns.rstrip('/')}/measured_js"
            sup.start(
                "echo",
                [
                    PYTHON,
                    "-m",
                    "arash_control.tools.topic_echo",
                    topic,
                    "--output",
                    str(self.run_dir / "echo.yaml"),
                ],
                critical=False,
            )
        for index in range(args.burners):
            sup.start(f"burner{index}", [PYTHON, "-c", BURNER], critical=False)
        if args.record and args.arrangement == "separate":
            # (combined: the console process records, the 1 kHz streams from the core's ring)
            sup.start(
                "recorder",
                [
                    PYTHON,
                    "-P",
                    "-m",
                    "arash_control.session.bag_recorder",
                    "--ns",
                    args.ns,
                    "--output",
                    str(self.run_dir / "session_bag"),
                    *self._recorder_metadata(),
                ],
                critical=False,
            )

    def _watch(self, sup: Supervisor, monitor) -> int:
        return watch(
            sup,
            self,
            lambda elapsed: monitor.progress_line(elapsed, self.args.duration),
            self.args.duration,
            states=self.args.states,
            states_taken=lambda: int(monitor.diagnostics.get("states", 0) or 0),
            commanded=self.args.commanded,
            commanded_sent=lambda: int(monitor.diagnostics.get("sent_control", 0) or 0),
            faulted=lambda: monitor.operating_state == "FAULT",
        )


def watch(
    sup: Supervisor,
    launch,
    progress,
    duration: float | None,
    *,
    states: int | None = None,
    states_taken: Callable[[], int] = lambda: 0,
    commanded: int | None = None,
    commanded_sent: Callable[[], int] = lambda: 0,
    faulted: Callable[[], bool] = lambda: False,
    hold: Callable[[], str] = lambda: "",
    hold_limit: float = 60.0,
) -> int:
    """Until ``launch.stop_reason`` is set (a signal, the ``duration`` [s], ``states`` STATEs
    taken by the driver as ``states_taken()`` reports them, ``commanded`` COMMANDs with a
    controller's effort as ``commanded_sent()`` reports them, a critical process that died, or
    in a counted run, ``states`` or ``commanded``, the console FAULTed as ``faulted()`` says):
    every dead process reported, ``progress(elapsed)`` once a second. 1 if a critical process
    died or a counted run FAULTed, else 0. (A FAULT stops the count for good: nobody resets it
    in a scripted run, which waited until its caller's timeout.)

    ``hold()`` names what the run still waits for ("" for nothing): the ``duration`` does not
    end the run before it comes, for at most ``hold_limit`` s more (then it ends, saying so)."""
    started = time.monotonic()
    next_progress = started
    code = 0
    while not launch.stop_reason:
        time.sleep(0.1)
        for child in sup.dead_children():
            sup.say(
                f"PROCESS DIED: {child.name} exited with code {child.exit_code}; see {child.log_path}"
            )
            if child.critical:
                launch.request_stop(f"{child.name} died")
                code = 1
        now = time.monotonic()
        if now >= next_progress:
            sup.say(progress(now - started))
            next_progress = now + 1.0
        if duration is not None and now - started >= duration:
            waiting = hold()
            if not waiting:
                launch.request_stop(f"duration {duration:g} s reached")
            elif now - started >= duration + hold_limit:
                launch.request_stop(
                    f"duration {duration:g} s reached and {hold_limit:g} s more without {waiting}"
                )
        if states is not None and states_taken() >= states:
            launch.request_stop(f"{states} STATEs taken")
        if commanded is not None and commanded_sent() >= commanded:
            launch.request_stop(f"{commanded} COMMANDs with the controller's effort sent")
        if (states is not None or commanded is not None) and faulted():
            launch.request_stop(
                "the console FAULTed before the count was reached (its driver's log says why)"
            )
            code = 1
    sup.say(f"stopping: {launch.stop_reason}")
    return code


def run_launch(launch, args: argparse.Namespace) -> int:
    """Stop ``launch`` on SIGINT/SIGTERM, write its options to ``launch.json``, run it."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, _frame: launch.request_stop(signal.Signals(signum).name))
    (launch.run_dir / "launch.json").write_text(
        json.dumps(
            {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}, indent=2
        )
    )
    return launch.run()


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.perturb is not None and (args.board is not None or args.perturb < 0):
        parser.error("--perturb SEED (an integer >= 0) is for the emulated console, not --board")
    return run_launch(ConsoleLaunch(args), args)


if __name__ == "__main__":
    raise SystemExit(main())
