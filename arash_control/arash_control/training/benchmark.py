"""The dual-user training figures: who follows whom, how closely, and the delay the coupling sees.

``ros_ws/benchmark_training.sh [--seconds 30] [--cases a1,a0,a1_two_process] [--run-dir DIR]``

Each case is a real run of ``ros_ws/launch_training.py`` (two emulated consoles over real UDP,
their cores coupled, the session recorder) with a scenario of config/training.yaml:

* ``a1``: a = 1, the trainer's hand on the paper's tracking trajectory, the trainee's hand
  passive and compliant (``follow_trainer``): the trainee's tip must follow within 100 um RMS;
* ``a0``: a = 0, the trainee's hand (with its lag, offset, tremor) leads, the trainer's is
  passive (``follow_trainee``): the trainer's console follows;
* ``a1_two_process``: ``a1`` with a process per console, the cores coupled over DDS.

Figures, from each run's bag and files: the time-aligned tip distance (RMS, max; the session
report's metric), the peer-state age each core coupled to (p50/p99/max), the DDS transport time
(two processes), each emulated board's stalled fraction (a run above 0.1 % is flagged: the host
was too busy for its figures to count). Prints a table, writes ``<run-dir>/benchmark.json``;
asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from datetime import datetime
from pathlib import Path
from typing import Any

from arash_dynamics.model import ConsoleModel

from .report import TrainingReportSettings, compute_training_metrics, load_training

REPO = Path(__file__).resolve().parents[3]
LAUNCHER = REPO / "ros_ws" / "launch_training.py"
MAX_STALLED_FRACTION = 0.001
#: case -> (scenario, arrangement, what the figure is)
CASES: dict[str, tuple[str, str, str]] = {
    "a1": (
        "follow_trainer",
        "one_process",
        "a = 1: the trainee's tip follows the trainer's (target <= 100 um RMS)",
    ),
    "a0": ("follow_trainee", "one_process", "a = 0: the trainer's tip follows the trainee's"),
    "a1_two_process": ("follow_trainer", "two_process", "a = 1 over DDS, a process per console"),
}


def _stalled(run_dir: Path, role: str) -> float | None:
    path = run_dir / f"{role}_emulator_events.jsonl"
    if not path.is_file():
        return None
    for line in reversed(path.read_text().splitlines()):
        event = json.loads(line)
        if event.get("event") == "exit":
            return event.get("stalled_fraction")
    return None


def run_case(name: str, run_dir: Path, seconds: float) -> dict[str, Any]:
    """One case: the launcher's run, then its figures."""
    scenario, arrangement, what = CASES[name]
    cmd = [
        sys.executable, "-P", str(LAUNCHER), "--scenario", scenario, "--arrangement", arrangement,
        "--seconds", str(seconds), "--record", "--run-dir", str(run_dir),
    ]  # fmt: skip
    print(f"[benchmark] {name}: {' '.join(cmd[3:])}", flush=True)
    done = subprocess.run(cmd, capture_output=True, text=True)
    (run_dir / "launch.log").write_text(done.stdout + done.stderr)
    figures: dict[str, Any] = {"case": name, "what": what, "launcher_exit_code": done.returncode}
    for path in sorted(run_dir.glob("coupling_*.json")):
        part = json.loads(path.read_text())
        figures.setdefault("peer_age_ms", {}).update(part.get("peer_age", {}))
        for role, transport in (part.get("peer_transport") or {}).items():
            if transport:
                figures.setdefault("dds_transport_us", {})[role] = transport
    stalls = {role: _stalled(run_dir, role) for role in ("trainer", "trainee")}
    figures["board_stalled_fraction"] = stalls
    figures["valid"] = all(s is not None and s <= MAX_STALLED_FRACTION for s in stalls.values())
    settings = TrainingReportSettings.load()
    data = load_training(run_dir / "session_bag", settings=settings)
    metrics, unavailable, _ = compute_training_metrics(
        data, model=ConsoleModel.load("identified"), settings=settings
    )
    figures["tip_distance_um"] = metrics.get("deviation", {}).get("tip_distance_um")
    figures["unavailable"] = unavailable
    return figures


def format_table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| case | tip distance RMS / max [um] | peer-state age p50 / p99 / max [ms] (trainer; trainee) | DDS transport p50 / p99 / max [us] | boards stalled | |",
        "|---|---|---|---|---|---|",
    ]
    for row in rows:
        tip = row.get("tip_distance_um")
        ages = row.get("peer_age_ms", {})
        age_text = "; ".join(
            f"{a['p50_ms']:.2f} / {a['p99_ms']:.2f} / {a['max_ms']:.2f}"
            for role in ("trainer", "trainee")
            if (a := ages.get(role))
        )
        transport = "; ".join(
            f"{t['p50']:.0f} / {t['p99']:.0f} / {t['max']:.0f}"
            for t in row.get("dds_transport_us", {}).values()
        )
        stalls = ", ".join(
            "n/a" if s is None else f"{100 * s:.3f} %"
            for s in row["board_stalled_fraction"].values()
        )
        lines.append(
            f"| {row['case']} | {'n/a' if not tip else f'{tip["rms"]:.1f} / {tip["max"]:.1f}'} | {age_text or 'n/a'} "
            f"| {transport or '-'} | {stalls} | {'valid' if row['valid'] else 'NOT VALID (board stalls > 0.1 %)'} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="benchmark_training.sh", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument(
        "--seconds", type=float, default=30.0, help="run length per case (default 30)"
    )
    parser.add_argument(
        "--cases", default=",".join(CASES), help=f"comma-separated, of {', '.join(CASES)}"
    )
    parser.add_argument("--run-dir", type=Path, default=None)
    options = parser.parse_args(argv)
    cases = [c for c in options.cases.split(",") if c]
    unknown = sorted(set(cases) - set(CASES))
    if unknown or not cases:
        parser.error(f"--cases: unknown {unknown}; use {', '.join(CASES)}")
    if not options.seconds > 5:
        parser.error("--seconds must be more than 5 (start-up and the hands' approach)")
    root = (
        options.run_dir or REPO / "runs" / f"training_benchmark_{datetime.now():%Y-%m-%dT%H-%M-%S}"
    ).resolve()
    rows = []
    for name in cases:
        run_dir = root / name
        if run_dir.exists() and any(run_dir.iterdir()):
            parser.error(f"{run_dir} is not empty: a benchmark needs fresh folders")
        run_dir.mkdir(parents=True, exist_ok=True)
        rows.append(run_case(name, run_dir, options.seconds))
    (root / "benchmark.json").write_text(json.dumps(rows, indent=1))
    print(format_table(rows))
    print(f"[benchmark] figures: {root / 'benchmark.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
