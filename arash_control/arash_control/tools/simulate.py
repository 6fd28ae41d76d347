"""Deterministic in-process closed loop: emulated plant + board timing + controller.

No sockets, no rclpy, no wall clock: tick ``k`` is at ``t_k = k * period``. The controller is the
native one (:class:`~arash_control.control.controller.NativeController`, what the console runs)
unless ``engine="python"`` (``--engine python``) picks the Python oracle
(:class:`~arash_control.reference.controller.ControllerCore`); :class:`ClosedLoop` takes either.

* Plant: the emulator's physics, the native plant (``arash_driver.plant.native_plant``; in
  :func:`run_case`) or any plant with its methods, e.g. its Python oracle
  ``arash_driver.reference.plant.ConsolePlant`` (an order of magnitude slower, the same to
  1e-11).
* Sensing: at tick ``k`` the sample is the plant's encoder reading at ``t_k``
  (``measured_position()``) and the velocity of the driver's own filter
  (``arash_driver.velocity.VelocityFilter``, with the driver's configured frequency and
  damping unless given).
* Actuation: the effort computed from sample ``k`` is in force from tick ``k+1`` for one tick
  (one full tick of delay, as on the board), DAC-quantised and saturated by the plant
  (``realised_effort``, i.e. ``applied_effort(effort_to_dac(effort))``; without
  DAC quantisation only saturated). A tick the controller does not command (None) applies zero
  effort (amplifiers off, as the driver does when nobody commands).
* Metric: the tip error ``|p(q_true) - p(q_desired)|`` [um] (console.md), with ``p`` the tip
  position of the plant's model.

Command line (figures and an optional PNG plot)::

    python -m arash_control.tools.simulate --law idc --gains tuned --feedforward --duration 15 --plot out.png
    python -m arash_control.tools.simulate --table        # tip errors per law, gain set, feed-forward
    python -m arash_control.tools.simulate --engine python  # the same with the Python oracle
    python -m arash_control.tools.simulate --robustness   # perturbed consoles: arash_control.tools.robustness
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from arash_driver.settings import default_parameters
from arash_driver.velocity import VelocityFilter
from arash_driver.reference.plant import ConsolePlant
from arash_driver.plant import PlantOptions, native_plant
from arash_dynamics.model import ConsoleModel

from arash_dynamics.operating_state import STATE_ENABLED

from ..control.controller_config import ControllerSettings, Sample
from ..control.laws import LAW_NAMES, gain_set_names
from ..reference.engines import ENGINES, make_controller
from ..control.trajectories import TrajectorySample


class SimulationError(ValueError):
    """Bad simulation arguments; the message names them."""


class Controller(Protocol):
    """What the closed loop needs of a controller (NativeController and ControllerCore both)."""

    setpoint: TrajectorySample | None
    segment: str

    def step(self, sample) -> np.ndarray | None:
        """The effort for ``sample``, or None (not commanding)."""


def driver_velocity_filter(period: float = 0.001) -> VelocityFilter:
    """The driver's velocity filter with its configured frequency and damping (``config/driver.yaml``).

    Raises:
        ConfigError: the driver's configuration is missing or malformed.
    """
    params = default_parameters()  # config/driver.yaml (+ console.yaml, mechanism.yaml)
    return VelocityFilter(
        frequency=params["velocity_filter_frequency"],
        damping=float(params["velocity_filter_damping"]),
        nominal_period=period,
    )


@dataclass
class SimulationResult:
    """Per-tick records of a run (arrays (N,) or (N, 3); NaN where there was no value)."""

    time: np.ndarray
    q_true: np.ndarray
    qd_true: np.ndarray
    q_measured: np.ndarray
    qd_measured: np.ndarray
    q_desired: np.ndarray
    qd_desired: np.ndarray
    effort_command: np.ndarray
    effort_applied: np.ndarray
    tip_error_um: np.ndarray
    segment: list[str]
    wall_time: float
    step_times: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def window(self, segment: str | None = None, after: float = 0.0) -> np.ndarray:
        """Boolean mask of the ticks playing ``segment`` (any when None) from ``after`` s on."""
        mask = self.time >= after
        if segment is not None:
            mask &= np.array([s == segment for s in self.segment])
        return mask

    def tip_error(self, mask: np.ndarray | None = None) -> tuple[float, float]:
        """(max, rms) tip error [um] over ``mask`` (default: every tick with a setpoint).

        Raises:
            SimulationError: the mask selects no tick with a setpoint.
        """
        values = self.tip_error_um if mask is None else self.tip_error_um[mask]
        values = values[np.isfinite(values)]
        if values.size == 0:
            raise SimulationError("no tick with a setpoint in the selected window")
        return float(values.max()), float(np.sqrt(np.mean(values * values)))


class PlantWithModel:
    """A plant (e.g. the native one, ``arash_driver.plant.native_plant``) with the ``model``
    attribute :class:`ClosedLoop` reads for tip errors (its truth)."""

    def __init__(self, plant, model: ConsoleModel):
        self._plant = plant
        self.model = model

    def __getattr__(self, name: str):
        return getattr(self._plant, name)


class ClosedLoop:
    """A controller core in closed loop with a plant (module docstring).

    Args (keyword-only):
        controller: the controller under test (native or the Python oracle).
        plant: the emulated console (its options decide quantisation and losses).
        velocity_filter: the driver's filter (default :func:`driver_velocity_filter`).
        period: tick [s].
        operating_state: the console's state, a constant or a function of time [s].
        sample_hook: ``hook(k, sample) -> sample`` to corrupt or delay measurements in tests.
        external: ``external(t) -> (3,)`` joint torques of a hand (default none).
    """

    def __init__(
        self,
        *,
        controller: Controller,
        plant: ConsolePlant,
        velocity_filter: VelocityFilter | None = None,
        period: float = 0.001,
        operating_state: str | Callable[[float], str] = STATE_ENABLED,
        sample_hook: Callable[[int, Sample], Sample] | None = None,
        external: Callable[[float], np.ndarray] | None = None,
    ):
        if not (math.isfinite(period) and period > 0):
            raise SimulationError(f"period must be > 0 s, got {period!r}")
        self.controller = controller
        self.plant = plant
        self.filter = (
            velocity_filter if velocity_filter is not None else driver_velocity_filter(period)
        )
        self.period = float(period)
        self.period_ns = int(round(period * 1e9))
        self.operating_state = operating_state
        self.sample_hook = sample_hook
        self.external = external
        self.tick = 0
        self._in_force = np.zeros(3)

    def _state_at(self, t: float) -> str:
        return self.operating_state(t) if callable(self.operating_state) else self.operating_state

    def run(
        self,
        duration: float,
        *,
        progress: Callable[[float], None] | None = None,
        timing: bool = False,
    ) -> SimulationResult:
        """Run ``duration`` seconds of emulated time from the current tick.

        ``progress(fraction)`` is called about every 10 %; ``timing`` records the wall time of
        every controller step (``SimulationResult.step_times``).

        Raises:
            SimulationError: a non-positive duration.
            PlantError: the plant's state became non-finite.
        """
        if not (math.isfinite(duration) and duration > 0):
            raise SimulationError(f"duration must be > 0 s, got {duration!r}")
        n = int(round(duration / self.period))
        plant, core, period = self.plant, self.controller, self.period
        rec = {
            key: np.full((n, 3), np.nan)
            for key in (
                "q_true",
                "qd_true",
                "q_measured",
                "qd_measured",
                "q_desired",
                "qd_desired",
                "effort_command",
                "effort_applied",
            )
        }
        times = np.empty(n)
        segments: list[str] = []
        step_times = np.empty(n) if timing else np.zeros(0)
        started = time.perf_counter()
        report_every = max(1, n // 10)
        for i in range(n):
            k = self.tick
            t = k * period
            measured = plant.measured_position()
            velocity = self.filter.update(measured, period)
            sample = Sample(k * self.period_ns, measured, velocity, self._state_at(t))
            if self.sample_hook is not None:
                sample = self.sample_hook(k, sample)
            if timing:
                t0 = time.perf_counter()
                effort = core.step(sample)
                step_times[i] = time.perf_counter() - t0
            else:
                effort = core.step(sample)
            times[i] = t
            rec["q_true"][i] = plant.q
            rec["qd_true"][i] = plant.qd
            rec["q_measured"][i] = measured
            rec["qd_measured"][i] = velocity
            rec["effort_applied"][i] = self._in_force
            if core.setpoint is not None:
                rec["q_desired"][i] = core.setpoint.q
                rec["qd_desired"][i] = core.setpoint.qd
            segments.append(core.segment)
            external = self.external(t) if self.external is not None else None
            plant.step(self._in_force, period, external=external)
            if effort is None:
                self._in_force = np.zeros(3)
            else:
                rec["effort_command"][i] = effort
                self._in_force = plant.realised_effort(effort)
            self.tick += 1
            if progress is not None and (i + 1) % report_every == 0:
                progress((i + 1) / n)
        wall = time.perf_counter() - started
        tip = np.full(n, np.nan)
        model = plant.model
        for i in np.flatnonzero(np.isfinite(rec["q_desired"][:, 0])):
            tip[i] = 1e6 * float(
                np.linalg.norm(
                    model.tip_position(rec["q_true"][i]) - model.tip_position(rec["q_desired"][i])
                )
            )
        return SimulationResult(
            time=times,
            tip_error_um=tip,
            segment=segments,
            wall_time=wall,
            step_times=step_times,
            **rec,
        )


def plot_result(result: SimulationResult, path, *, title: str = "") -> None:
    """A PNG of the run: joint positions (desired, true), tip error, commanded effort."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(5, 1, figsize=(10, 12), sharex=True)
    units = ("rad", "rad", "mm")
    scale = (1.0, 1.0, 1e3)
    for j, name in enumerate(("phi", "psi", "d")):
        ax = axes[j]
        ax.plot(result.time, result.q_desired[:, j] * scale[j], label="desired")
        ax.plot(result.time, result.q_true[:, j] * scale[j], "--", label="true")
        ax.set_ylabel(f"{name} [{units[j]}]")
        ax.legend(loc="upper right")
    axes[3].plot(result.time, result.tip_error_um)
    axes[3].set_ylabel("tip error [um]")
    for j, name in enumerate(("phi [N m]", "psi [N m]", "d [N]")):
        axes[4].plot(result.time, result.effort_command[:, j], label=name)
    axes[4].set_ylabel("effort command")
    axes[4].legend(loc="upper right")
    axes[4].set_xlabel("time [s]")
    if title:
        axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def tracking_seconds(core: Any, trajectory: str) -> float:
    """Emulated seconds that cover a track start of ``core``: the start-up move, half a second,
    the trajectory (one period, at most 60 s) and a margin.

    Raises:
        SimulationError: the core refused the trajectory (it is not tracking).
    """
    if core.mode != "track":
        raise SimulationError(f"trajectory {trajectory!r} refused: {core.trajectory_error}")
    traj = core.trajectory.trajectory
    length = traj.period if math.isfinite(traj.period) else traj.duration
    return core.settings.move_min_duration + 0.5 + min(length, 60.0) + 0.25


def run_case(
    *,
    law: str,
    gains: str | None,
    controller_params: str = "cad",
    truth_params: str = "identified",
    losses: bool = True,
    feedforward: bool = False,
    trajectory: str = "tracking",
    omega: float | None = None,
    duration: float | None = None,
    count_quantisation: bool = True,
    dac_quantisation: bool = True,
    progress: Callable[[float], None] | None = None,
    timing: bool = False,
    engine: str = "native",
    position_estimate: str | None = None,
) -> tuple[SimulationResult, Controller]:
    """One closed-loop run in track mode from the emulator's initial pose on the emulator's
    native plant, with the controller of ``engine`` (``native``, or ``python`` for the oracle).

    ``duration`` default: the start-up move plus one period of the trajectory (or its length).
    ``position_estimate``: control.yaml's entry of that name (default: the config's, and
    ``count_edge`` without count quantisation, where positions are exact).

    Raises:
        SimulationError: the trajectory is refused, or an unknown engine.
    """
    if engine not in ENGINES:
        raise SimulationError(f"unknown engine {engine!r}: use one of {', '.join(ENGINES)}")
    model = ConsoleModel.load(controller_params)
    options = PlantOptions(
        viscous=losses,
        coulomb=losses,
        elasticity=losses,
        count_quantisation=count_quantisation,
        dac_quantisation=dac_quantisation,
        truth_params=truth_params,
    )
    truth = ConsoleModel.load(truth_params)
    plant = PlantWithModel(native_plant(options, model=truth), truth)
    settings = ControllerSettings.load()
    if position_estimate is None and not count_quantisation:  # exact positions: nothing to centre
        position_estimate = "count_edge"
    if position_estimate is not None:
        settings = dataclasses.replace(settings, position_estimate=position_estimate)
    core = make_controller(
        engine,
        model=model,
        settings=settings,
        mode="track",
        law=law,
        gain_set=gains,
        trajectory=trajectory,
        trajectory_omega=omega,
        friction_feedforward=feedforward,
    )
    default_duration = tracking_seconds(core, trajectory)
    if duration is None:
        duration = default_duration
    loop = ClosedLoop(controller=core, plant=plant)
    return loop.run(duration, progress=progress, timing=timing), core


def _progress(label: str) -> Callable[[float], None]:
    def show(fraction: float) -> None:
        print(
            f"\r{label}: {100 * fraction:3.0f} %",
            end="" if fraction < 1 else "\n",
            file=sys.stderr,
            flush=True,
        )

    return show


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--robustness" in argv:  # the robustness table has its own options (its module)
        from .robustness import main as robustness_main

        return robustness_main([a for a in argv if a != "--robustness"])
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--law", default="idc", choices=LAW_NAMES)
    parser.add_argument(
        "--gains",
        default=None,
        help="gain set of config/control.yaml (default: the law's default)",
    )
    parser.add_argument(
        "--model", default="cad", help="controller's parameter set (cad, identified, a path)"
    )
    parser.add_argument("--truth", default="identified", help="plant's parameter set")
    parser.add_argument(
        "--no-losses", action="store_true", help="plant without friction and elasticity"
    )
    parser.add_argument("--feedforward", action="store_true", help="joint-loss feed-forward on")
    parser.add_argument("--trajectory", default="tracking")
    parser.add_argument("--omega", type=float, default=None)
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        help="s of emulated time (default: move + one period)",
    )
    parser.add_argument("--no-count-quantisation", action="store_true")
    parser.add_argument("--no-dac-quantisation", action="store_true")
    parser.add_argument("--plot", default=None, help="write a PNG plot here")
    parser.add_argument("--json", default=None, help="write the figures as JSON here")
    parser.add_argument(
        "--table",
        action="store_true",
        help="tip errors of every law x gain set x feed-forward on tracking (cad controller, identified plant with losses)",
    )
    parser.add_argument(
        "--robustness",
        action="store_true",
        help="the table on seeded perturbed consoles (its options: --robustness --help)",
    )
    parser.add_argument(
        "--engine",
        default="native",
        choices=ENGINES,
        help="controller: native (default, what the console runs) or python (the oracle)",
    )
    args = parser.parse_args(argv)
    from ..control.controller_config import ControllerSettings

    if args.table:
        laws_config = ControllerSettings.load().laws
        rows = []
        print(
            "| law | gain set | feed-forward | max tip error [um] | RMS [um] | saturated steps |"
        )
        print("|---|---|---|---|---|---|")
        for law in LAW_NAMES:
            for gains in gain_set_names(laws_config, law):
                for ff in (False, True):
                    result, core = run_case(
                        law=law,
                        gains=gains,
                        feedforward=ff,
                        engine=args.engine,
                        progress=_progress(f"{law}/{gains}/ff={ff}"),
                    )
                    peak, rms = result.tip_error(result.window("tracking"))
                    rows.append(
                        {
                            "law": law,
                            "gains": gains,
                            "feedforward": ff,
                            "max_um": peak,
                            "rms_um": rms,
                            "saturated": core.saturations,
                        }
                    )
                    print(
                        f"| {law} | {gains} | {'on' if ff else 'off'} | {peak:.1f} | {rms:.1f} | {core.saturations} |",
                        flush=True,
                    )
        if args.json:
            with open(args.json, "w", encoding="utf-8") as handle:
                json.dump(rows, handle, indent=1)
        return 0
    result, core = run_case(
        law=args.law,
        gains=args.gains,
        controller_params=args.model,
        truth_params=args.truth,
        losses=not args.no_losses,
        feedforward=args.feedforward,
        trajectory=args.trajectory,
        omega=args.omega,
        duration=args.duration,
        count_quantisation=not args.no_count_quantisation,
        dac_quantisation=not args.no_dac_quantisation,
        progress=_progress("simulating"),
        timing=True,
        engine=args.engine,
    )
    peak, rms = result.tip_error(result.window(args.trajectory))
    steps = result.step_times * 1e6
    figures = {
        "engine": args.engine,
        "law": args.law,
        "gains": core.law.gain_set,
        "feedforward": args.feedforward,
        "trajectory": args.trajectory,
        "max_tip_error_um": peak,
        "rms_tip_error_um": rms,
        "saturated_steps": core.saturations,
        "step_median_us": float(np.median(steps)),
        "step_p99_us": float(np.percentile(steps, 99)),
        "emulated_s": float(result.time[-1] + 1e-3),
        "wall_s": result.wall_time,
    }
    for key, value in figures.items():
        print(f"{key}: {value:.4g}" if isinstance(value, float) else f"{key}: {value}")
    if args.plot:
        plot_result(
            result,
            args.plot,
            title=f"{args.law}/{core.law.gain_set} ff={args.feedforward} on {args.trajectory}",
        )
        print(f"plot: {args.plot}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump(figures, handle, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
