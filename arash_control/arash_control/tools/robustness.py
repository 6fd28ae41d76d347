"""Tracking on consoles that are not their model: the robustness table (issue 22). No rclpy.

In-process and deterministic (:mod:`arash_control.tools.simulate`'s closed loop: the emulator's native
plant, the native controller, the board's timing, the driver's velocity filter). Each console is
a seeded perturbation of the emulator's truth (``identified``) with the ranges of
``emulator.perturbation`` in ``config/console.yaml`` (masses within 8 %, every joint-loss
coefficient within 20 %: :class:`arash_driver.plant.Perturbation`, the mechanism of the
identification's truth files); seed ``0`` in the tables is the unperturbed console itself.

On each console the paper's ``tracking`` trajectory runs for ``seconds`` after the start-up
move, for every case (law, gain set, with or without the Coulomb adaptation of
``control.yaml``), with the joint-loss feed-forward on, once with the nominal model (``cad``)
and once with the model identified on that console (an excitation session on it with the
nominal controller, :mod:`arash_control.identification.excitation_bag`, then :func:`identify`).

::

    python -m arash_control.tools.simulate --robustness [--seeds 1-10] [--seconds 60] [--no-identified]
        [--cases idc/tuned,idc/tuned/fixed,...] [--json FILE] [--out DIR]

Prints Markdown tables (per console for the headline case, then worst and median per case) and
writes everything as JSON. Asserts nothing.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from arash_driver.plant import Perturbation
from arash_dynamics.model import ConsoleModel

from ..control.controller_config import ControllerSettings

#: What a case is: (law, gain set, Coulomb adaptation on).
Case = tuple[str, str, bool]

#: Every law and gain set with the adaptation (the default), and today's controller without it
#: for the gain sets that have an integral (the adaptation needs one).
DEFAULT_CASES: tuple[Case, ...] = (
    ("idc", "tuned", True),
    ("idc", "tuned", False),
    ("idc", "stiff_pd", True),
    ("idc", "paper", True),
    ("slotine_li", "tuned", True),
    ("slotine_li", "tuned", False),
    ("slotine_li", "paper", True),
)
HEADLINE: Case = ("idc", "tuned", True)
#: The targets of issue 22 [um]: nominal model max and RMS, identified max.
TARGET_MAX_UM = 25.0
TARGET_RMS_UM = 5.0
TARGET_IDENTIFIED_MAX_UM = 10.0


class RobustnessError(ValueError):
    """Bad arguments (seeds, cases, seconds); the message names them."""


def case_name(case: Case) -> str:
    law, gains, adaptive = case
    return f"{law}/{gains}" + ("" if adaptive else "/fixed")


def parse_cases(text: str) -> tuple[Case, ...]:
    """``idc/tuned,slotine_li/tuned/fixed``: ``/fixed`` is without the Coulomb adaptation.

    Raises:
        RobustnessError: a malformed entry.
    """
    cases = []
    for item in (part.strip() for part in text.split(",") if part.strip()):
        parts = item.split("/")
        if len(parts) not in (2, 3) or (len(parts) == 3 and parts[2] != "fixed"):
            raise RobustnessError(f"case {item!r}: use LAW/GAIN_SET or LAW/GAIN_SET/fixed")
        cases.append((parts[0], parts[1], len(parts) == 2))
    if not cases:
        raise RobustnessError("no case given")
    return tuple(cases)


def parse_seeds(text: str) -> tuple[int, ...]:
    """``1-10``, ``0,3,8`` or a mix (0: the unperturbed console).

    Raises:
        RobustnessError: a malformed or negative seed.
    """
    seeds: list[int] = []
    try:
        for part in (p.strip() for p in text.split(",") if p.strip()):
            if "-" in part:
                low, high = (int(v) for v in part.split("-", 1))
                seeds.extend(range(low, high + 1))
            else:
                seeds.append(int(part))
    except ValueError as exc:
        raise RobustnessError(f"seeds {text!r}: use e.g. 1-10 or 0,3,8") from exc
    if not seeds or min(seeds) < 0:
        raise RobustnessError(f"seeds {text!r}: integers >= 0 (0: unperturbed)")
    return tuple(dict.fromkeys(seeds))


def console(seed: int) -> tuple[ConsoleModel, dict | None]:
    """The console of ``seed`` (0: the emulator's truth itself) and what was drawn."""
    base = ConsoleModel.load("identified")
    if seed == 0:
        return base, None
    return Perturbation.from_config().truth(seed, base)


def settings_for(adaptive: bool, settings: ControllerSettings | None = None) -> ControllerSettings:
    """``control.yaml`` with the Coulomb adaptation as asked."""
    settings = settings if settings is not None else ControllerSettings.load()
    adaptation = dataclasses.replace(settings.coulomb_adaptation, enabled=adaptive)
    return dataclasses.replace(settings, coulomb_adaptation=adaptation)


@dataclass(frozen=True)
class Figures:
    """One tracking run's tip error [um] over the trajectory, and what the controller learned."""

    max_um: float
    rms_um: float
    seconds: float
    saturations: int
    reversal_max_um: float  #: the largest tip error within 0.5 s after a reversal of d
    band_um: float  #: RMS of the tip error's 8-12 Hz part (the hand's band) [um]
    learned: tuple[float, float, float]

    def as_mapping(self) -> dict:
        return dataclasses.asdict(self)


def tracking_figures(
    truth: ConsoleModel,
    case: Case,
    *,
    controller_params: str = "cad",
    seconds: float = 60.0,
) -> Figures:
    """``tracking`` for ``seconds`` after the start-up move on ``truth`` (module docstring).

    Raises:
        SimulationError: the trajectory is refused.
    """
    from ..identification.excitation_bag import run_console

    law, gains, adaptive = case
    settings = settings_for(adaptive)
    result, core = run_console(
        truth.params,
        trajectory="tracking",
        seconds=settings.move_min_duration + 0.5 + seconds + 0.25,
        controller_params=controller_params,
        law=law,
        gains=gains,
        feedforward=True,
        settings=settings,
    )
    mask = np.array([segment == "tracking" for segment in result.segment])
    peak, rms = result.tip_error(mask)
    return Figures(
        max_um=peak,
        rms_um=rms,
        seconds=float(mask.sum() * 1e-3),
        saturations=int(core.saturations),
        reversal_max_um=reversal_peak(result, mask),
        band_um=band_rms(result.tip_error_um[mask], 1e-3, 8.0, 12.0),
        learned=tuple(float(v) for v in core.coulomb_correction),
    )


def band_rms(values: np.ndarray, period: float, low: float, high: float) -> float:
    """RMS of the part of ``values`` (sampled every ``period`` s) between ``low`` and ``high``
    Hz (FFT, mean removed; Parseval)."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    if x.size < 2:
        return 0.0
    spectrum = np.fft.rfft(x - x.mean())
    freq = np.fft.rfftfreq(x.size, period)
    band = (freq >= low) & (freq <= high)
    return float(np.sqrt(2.0 * np.sum(np.abs(spectrum[band]) ** 2)) / x.size)


def reversal_peak(result, mask: np.ndarray, after: float = 0.5) -> float:
    """The largest tip error [um] within ``after`` s after a reversal of d's desired velocity
    (on the trajectory), 0 if there is none."""
    qd = result.qd_desired[:, 2]
    sign = np.sign(np.where(mask, qd, 0.0))
    flips = np.flatnonzero((sign[1:] * sign[:-1]) < 0) + 1
    ticks = int(round(after / 1e-3))
    peaks = [np.nanmax(result.tip_error_um[k : k + ticks]) for k in flips]
    return float(max(peaks)) if peaks else 0.0


def identify_console(truth: ConsoleModel, out: Path, seed: int) -> Path:
    """An excitation session on ``truth`` with the nominal controller, written as a bag in
    ``out`` and identified; the identified parameter file's path.

    Raises:
        IdentificationError, BagError: as identification does.
    """
    from ..identification.excitation_bag import run_session, write_session_bag
    from ..identification.identify import session_samples
    from ..identification.least_squares import identify
    from ..identification.parameter_file import write_parameter_file
    from ..identification.settings import IdentificationSettings

    bag = out / f"excitation_seed{seed}"
    if bag.is_dir() and (bag / "metadata.yaml").is_file():
        shutil.rmtree(bag)  # this tool's own bag of an earlier run into the same folder
    write_session_bag(run_session(truth.params), bag, note=f"robustness, console seed {seed}")
    settings = IdentificationSettings.load()
    result = identify(session_samples(bag, settings), settings=settings)
    return write_parameter_file(result, out / f"identified_seed{seed}.yaml")


def run(
    seeds: Sequence[int],
    cases: Sequence[Case] = DEFAULT_CASES,
    *,
    seconds: float = 60.0,
    identified: bool = True,
    out: Path | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Every case on every console (module docstring): ``{"consoles": [...], "runs": [...]}``.

    Raises:
        RobustnessError: no seed, no case or a bad duration.
    """
    if not seeds or not cases:
        raise RobustnessError("give at least one seed and one case")
    if not (math.isfinite(seconds) and seconds > 0):
        raise RobustnessError(f"seconds must be > 0, got {seconds!r}")
    out = out if out is not None else Path(tempfile.mkdtemp(prefix="robustness_"))
    out.mkdir(parents=True, exist_ok=True)
    say = progress or (lambda _text: None)
    consoles, runs = [], []
    for seed in seeds:
        truth, record = console(seed)
        nominal = ConsoleModel.load("cad").joint_losses.coulomb
        coulomb = truth.joint_losses.coulomb
        entry = {
            "seed": seed,
            "perturbation": record,
            "coulomb_error": [
                float((c - n) / n) if n > 0 else 0.0 for c, n in zip(coulomb, nominal)
            ],
        }
        models = [("nominal", "cad")]
        if identified:
            started = time.perf_counter()
            path = identify_console(truth, out, seed)
            entry["identified_file"] = str(path)
            entry["identify_wall_s"] = time.perf_counter() - started
            models.append(("identified", str(path)))
        consoles.append(entry)
        for model_name, params in models:
            for case in cases:
                started = time.perf_counter()
                figures = tracking_figures(truth, case, controller_params=params, seconds=seconds)
                runs.append(
                    {
                        "seed": seed,
                        "case": case_name(case),
                        "model": model_name,
                        **figures.as_mapping(),
                        "wall_s": time.perf_counter() - started,
                    }
                )
                say(
                    f"seed {seed} {model_name} {case_name(case)}: max {figures.max_um:.1f} um, "
                    f"RMS {figures.rms_um:.2f} um ({time.perf_counter() - started:.0f} s)"
                )
    return {"seconds": seconds, "out": str(out), "consoles": consoles, "runs": runs}


def _find(runs, seed, case, model):
    for row in runs:
        if row["seed"] == seed and row["case"] == case and row["model"] == model:
            return row
    return None


def format_tables(report: dict, headline: Case = HEADLINE) -> str:
    """The Markdown tables of a :func:`run` report."""
    runs, consoles = report["runs"], report["consoles"]
    cases = list(dict.fromkeys(row["case"] for row in runs))
    models = list(dict.fromkeys(row["model"] for row in runs))
    lines = []
    head = case_name(headline)
    fixed = head + "/fixed"
    lines.append(
        f"Per console, {head} with the feed-forward, {report['seconds']:g} s of tracking "
        "(max / RMS tip error [um]; Fc error: the console's Coulomb friction against the model's, "
        "psi, d):"
    )
    lines.append("")
    cols = ["console", "Fc error psi, d"]
    if fixed in cases:
        cols.append("without adaptation (nominal)")
    cols.append("nominal model")
    if "identified" in models:
        cols.append("identified model")
    cols.append("learned Fc psi, d")
    lines.append("| " + " | ".join(cols) + " |")
    lines.append("|" + "---|" * len(cols))
    for entry in consoles:
        seed = entry["seed"]
        err = entry["coulomb_error"]
        cells = [
            "unperturbed" if seed == 0 else f"seed {seed}",
            f"{100 * err[1]:+.1f} %, {100 * err[2]:+.1f} %",
        ]
        if fixed in cases:
            row = _find(runs, seed, fixed, "nominal")
            cells.append("-" if row is None else f"{row['max_um']:.1f} / {row['rms_um']:.2f}")
        row = _find(runs, seed, head, "nominal")
        cells.append("-" if row is None else f"{row['max_um']:.1f} / {row['rms_um']:.2f}")
        if "identified" in models:
            ident = _find(runs, seed, head, "identified")
            cells.append(
                "-" if ident is None else f"{ident['max_um']:.1f} / {ident['rms_um']:.2f}"
            )
        if row is not None:
            nominal = ConsoleModel.load("cad").joint_losses.coulomb
            learned = row["learned"]
            cells.append(
                f"{100 * learned[1] / nominal[1]:+.1f} %, {100 * learned[2] / nominal[2]:+.1f} %"
            )
        else:
            cells.append("-")
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    perturbed = [c["seed"] for c in consoles if c["seed"] != 0]
    lines.append(
        f"Per case over the {len(perturbed)} perturbed consoles (unperturbed apart): worst and "
        f"median max, worst RMS [um]; consoles within {TARGET_MAX_UM:g} um max and "
        f"{TARGET_RMS_UM:g} um RMS:"
    )
    lines.append("")
    lines.append(
        "| case | model | worst max | median max | worst RMS | within | worst 8-12 Hz RMS "
        "| unperturbed max / RMS |"
    )
    lines.append("|---|---|---|---|---|---|---|---|")
    for model in models:
        for case in cases:
            rows = [r for r in runs if r["case"] == case and r["model"] == model]
            pert = [r for r in rows if r["seed"] != 0]
            base = [r for r in rows if r["seed"] == 0]
            if not rows:
                continue
            if pert:
                maxima = np.array([r["max_um"] for r in pert])
                rms = np.array([r["rms_um"] for r in pert])
                within = int(np.sum((maxima <= TARGET_MAX_UM) & (rms <= TARGET_RMS_UM)))
                band = max(r.get("band_um", float("nan")) for r in pert)
                cells = [
                    f"{maxima.max():.1f}",
                    f"{np.median(maxima):.1f}",
                    f"{rms.max():.2f}",
                    f"{within}/{len(pert)}",
                    f"{band:.3f}",
                ]
            else:
                cells = ["-", "-", "-", "-", "-"]
            cells.append(f"{base[0]['max_um']:.1f} / {base[0]['rms_um']:.2f}" if base else "-")
            lines.append(f"| {case} | {model} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``simulate --robustness`` (its options are parsed by simulate's main)."""
    import argparse
    import json

    parser = argparse.ArgumentParser(prog="python -m arash_control.tools.simulate --robustness")
    parser.add_argument("--seeds", default="0-10", help="consoles (0: unperturbed; default 0-10)")
    parser.add_argument("--seconds", type=float, default=60.0, help="s of tracking (default 60)")
    parser.add_argument("--no-identified", action="store_true", help="nominal model only")
    parser.add_argument(
        "--cases",
        default=",".join(case_name(c) for c in DEFAULT_CASES),
        help="LAW/GAIN_SET[/fixed],... (/fixed: without the Coulomb adaptation)",
    )
    parser.add_argument("--json", default=None, help="write the report here")
    parser.add_argument(
        "--out", type=Path, default=None, help="folder for bags and identified files"
    )
    args = parser.parse_args(argv)
    try:
        report = run(
            parse_seeds(args.seeds),
            parse_cases(args.cases),
            seconds=args.seconds,
            identified=not args.no_identified,
            out=args.out,
            progress=lambda text: print(text, file=sys.stderr, flush=True),
        )
    except RobustnessError as exc:
        print(f"robustness: error: {exc}", file=sys.stderr)
        return 2
    print(format_tables(report))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    return 0
