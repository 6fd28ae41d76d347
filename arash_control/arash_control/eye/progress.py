"""A trainee's record over sessions, per task, with the trainer's scores as reference. No rclpy.

``python -m arash_control.eye.progress --trainee T-017 [--index PATH] [--plot out.png]
[--add BAG ...] [--rebuild DIR]`` (``ros_ws/progress.sh``): prints, per task, one line per
session of the trainee (date, score, completion, time, path length, retina contacts, peak
tissue force, tremor) with the score of the trainer's console in the same session (a training
session) and, under it, the trainer's mean over the trainer's sessions of that task as the
reference; ``--plot`` draws the score over the sessions (matplotlib, if the venv has it).

Exit codes: 0 printed; 1 the index or a bag cannot be read; 2 the config is malformed;
3 no index, or the trainee has no session in it.
"""

from __future__ import annotations

import argparse
import math
import sqlite3
import sys
from collections import defaultdict
from datetime import datetime, timezone
from pathlib import Path

from arash_dynamics.config import ConfigError

from ..session.bag_metadata import BagError
from .index import IndexRow, connect, default_index_path, index_bag, rebuild, rows
from .scoring import ScoringError


def _fmt(value: float | None, scale: float = 1.0, digits: int = 1) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value * scale:.{digits}f}"


def _date(start_ns: int) -> str:
    return datetime.fromtimestamp(start_ns / 1e9, tz=timezone.utc).strftime("%Y-%m-%d %H:%M")


def trainee_record(
    db: sqlite3.Connection, trainee: str
) -> dict[str, list[tuple[IndexRow, IndexRow | None]]]:
    """Per task, the trainee's rows in start order, each with the trainer console's row of the
    same session (None for a one-console session)."""
    mine = rows(db, person=trainee, roles=["trainee"])
    trainers = {r.start_ns: r for r in rows(db, roles=["trainer"])}
    out: dict[str, list[tuple[IndexRow, IndexRow | None]]] = defaultdict(list)
    for row in mine:
        out[row.task].append((row, trainers.get(row.start_ns)))
    return dict(out)


def trainer_reference(db: sqlite3.Connection, trainer: str, task: str) -> float | None:
    """The mean score of ``trainer``'s own console over the trainer's sessions of ``task``."""
    scores = [
        r.metrics["score"]
        for r in rows(db, person=trainer, roles=["trainer"])
        if r.task == task and r.metrics["score"] is not None
    ]
    return sum(scores) / len(scores) if scores else None


_HEADER = (
    f"{'#':>3}  {'date (UTC)':16}  {'score':>6}  {'done':>5}  {'time s':>7}  {'path mm':>8}  "
    f"{'contacts':>8}  {'peak mN':>8}  {'tremor um':>9}  {'trainer':>7}"
)


def progress_text(db: sqlite3.Connection, trainee: str) -> str:
    """The text table of :func:`trainee_record` (module docstring)."""
    record = trainee_record(db, trainee)
    lines = [f"trainee {trainee}: {sum(len(v) for v in record.values())} task session(s)"]
    for task in sorted(record):
        lines += ["", f"task {task}", _HEADER]
        trainers = set()
        for n, (row, trainer_row) in enumerate(record[task], start=1):
            m = row.metrics
            trainers.add(row.trainer)
            lines.append(
                f"{n:>3}  {_date(row.start_ns):16}  {_fmt(m['score']):>6}  "
                f"{_fmt(m['completion'], 100, 0) + '%':>5}  {_fmt(m['time_s']):>7}  "
                f"{_fmt(m['path_length_m'], 1e3):>8}  {_fmt(m['retina_contacts'], 1, 0):>8}  "
                f"{_fmt(m['peak_force_n'], 1e3, 2):>8}  {_fmt(m['tremor_m'], 1e6, 2):>9}  "
                f"{_fmt(trainer_row.metrics['score'] if trainer_row else None):>7}"
            )
        for trainer in sorted(t for t in trainers if t):
            lines.append(
                f"     reference: trainer {trainer}'s mean score "
                f"{_fmt(trainer_reference(db, trainer, task))}"
            )
    return "\n".join(lines)


def plot_progress(db: sqlite3.Connection, trainee: str, out: Path) -> str | None:
    """Draw the trainee's score per task over the sessions, the trainer's as reference, to
    ``out`` (PNG); returns None, or why no plot was drawn (no matplotlib in the venv)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.ticker import MaxNLocator
    except ImportError:
        return "matplotlib is not installed in this environment: no plot"
    record = trainee_record(db, trainee)
    tasks = sorted(record)
    fig, axes = plt.subplots(len(tasks), 1, figsize=(7, 2.6 * max(1, len(tasks))), squeeze=False)
    for ax, task in zip(axes[:, 0], tasks):
        sessions = record[task]
        n = list(range(1, len(sessions) + 1))
        ax.plot(n, [r.metrics["score"] for r, _ in sessions], "o-", label=f"{trainee}")
        trainer_n = [k for k, (_, tr) in zip(n, sessions) if tr is not None]
        if trainer_n:
            ax.plot(
                trainer_n,
                [tr.metrics["score"] for _, tr in sessions if tr is not None],
                "s--",
                label="trainer (same session)",
            )
        for trainer in sorted({r.trainer for r, _ in sessions if r.trainer}):
            reference = trainer_reference(db, trainer, task)
            if reference is not None:
                ax.axhline(reference, color="0.5", lw=0.8, ls=":", label=f"{trainer}'s mean")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_title(f"task {task}")
        ax.set_xlabel("session")
        ax.set_ylabel("score")
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return None


def main(argv: list[str] | None = None) -> int:
    """The command line (module docstring)."""
    parser = argparse.ArgumentParser(
        prog="ros_ws/progress.sh",
        description="A trainee's task scores over sessions, with the trainer's as reference.",
    )
    parser.add_argument("--trainee", required=True, help="trainee ID, e.g. T-017")
    parser.add_argument("--index", type=Path, help="index file (default: config/eye.yaml's)")
    parser.add_argument("--plot", type=Path, help="write the scores' plot (PNG) here")
    parser.add_argument("--add", type=Path, nargs="*", default=[], help="index these bags first")
    parser.add_argument(
        "--rebuild", type=Path, help="rebuild the index from every bag under this folder first"
    )
    parser.add_argument("--params", default="cad", help="model parameter set (kinematics)")
    args = parser.parse_args(argv)
    try:
        from arash_dynamics.model import ConsoleModel

        from arash_dynamics.eye_config import EyeConfig, TasksConfig

        eye = EyeConfig.load()
        tasks = TasksConfig.load(eye)
        model = ConsoleModel.load(args.params)
    except ConfigError as exc:
        print(f"progress: {exc}", file=sys.stderr)
        return 2
    path = args.index if args.index is not None else default_index_path(eye)
    if not path.exists() and args.rebuild is None and not args.add:
        print(f"progress: no session index at {path} (--rebuild DIR builds it from the bags)")
        return 3
    try:
        db = connect(path)
        try:
            if args.rebuild is not None:
                counts = rebuild(
                    db,
                    args.rebuild,
                    model=model,
                    eye=eye,
                    tasks=tasks,
                    warn=lambda m: print(f"progress: {m}", file=sys.stderr),
                )
                print(
                    f"rebuilt {path} from {args.rebuild}: {counts['sessions']} task session(s) "
                    f"of {counts['bags']} bag(s), {counts['no_task']} without a task, "
                    f"{counts['skipped']} skipped"
                )
            for bag in args.add:
                if index_bag(db, bag, model=model, eye=eye, tasks=tasks) is None:
                    print(f"progress: {bag} names no task (custom data eye_task): not indexed")
            if not rows(db, person=args.trainee, roles=["trainee"]):
                print(f"progress: trainee {args.trainee} has no task session in {path}")
                return 3
            print(progress_text(db, args.trainee))
            if args.plot is not None:
                why = plot_progress(db, args.trainee, args.plot)
                print(f"plot: {why}" if why else f"plot: {args.plot}")
        finally:
            db.close()
    except (BagError, ScoringError) as exc:
        print(f"progress: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
