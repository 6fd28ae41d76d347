"""The session index: every task session's scores in one SQLite file per lab. No rclpy.

The bags stay the source of truth: a row is what :func:`~arash_control.eye.scoring.score_bag`
computes from a bag, and :func:`rebuild` recomputes the whole index from a folder of bags. The
file's default place is ``config/eye.yaml``'s ``index.path``, relative to the sessions folder
(``$ARASH_SESSIONS_DIR``, else ``<repo>/sessions``).

Table ``scores``, one row per console of a session (docs/eye.md#the-session-index): the
session's ``start_ns`` (the bag's first message, ns since the epoch) and ``role``
(``trainer``/``trainee``) are the key; ``bag`` is the bag's folder when it was indexed; every
metric of :class:`~arash_control.eye.scoring.TaskScore` has a column (NaN stored as NULL).
"""

from __future__ import annotations

import math
import os
import sqlite3
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from arash_dynamics.config import config_dir
from arash_dynamics.model import ConsoleModel

from ..session.bag_metadata import BagError
from arash_dynamics.eye_config import SCORED_METRICS, EyeConfig, TasksConfig
from .scoring import ScoringError, SessionScores, score_bag

SCHEMA_VERSION = "1"
METRIC_COLUMNS = ("completion", "score", *SCORED_METRICS)  # one column per scored metric
_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS scores (
    start_ns INTEGER NOT NULL,
    role TEXT NOT NULL,
    person TEXT NOT NULL,
    trainee TEXT NOT NULL,
    trainer TEXT NOT NULL,
    task TEXT NOT NULL,
    namespace TEXT NOT NULL,
    bag TEXT NOT NULL,
    {", ".join(f"{c} REAL" for c in METRIC_COLUMNS)},
    PRIMARY KEY (start_ns, role)
);
"""


class SessionIndexError(BagError):
    """The index file cannot be opened or is not a session index."""


@dataclass(frozen=True)
class IndexRow:
    """One row of ``scores``."""

    start_ns: int
    role: str
    person: str
    trainee: str
    trainer: str
    task: str
    namespace: str
    bag: str
    metrics: dict[str, float | None]


def sessions_dir() -> Path:
    """``$ARASH_SESSIONS_DIR``, else ``<repo>/sessions`` (next to ``config/``)."""
    env = os.environ.get("ARASH_SESSIONS_DIR")
    return Path(env) if env else config_dir().parent / "sessions"


def default_index_path(eye: EyeConfig) -> Path:
    """The lab's index file: ``index.path`` of eye.yaml, relative to :func:`sessions_dir`."""
    path = Path(eye.index_path)
    return path if path.is_absolute() else sessions_dir() / path


def connect(path: str | os.PathLike[str]) -> sqlite3.Connection:
    """Open (creating it and its folder if needed) the index at ``path``.

    Raises:
        SessionIndexError: not an SQLite file, or an index of another schema version.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        db = sqlite3.connect(path)
        db.executescript(_SCHEMA)
        row = db.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        if row is None:
            db.execute("INSERT INTO meta VALUES ('schema_version', ?)", (SCHEMA_VERSION,))
            db.commit()
        elif row[0] != SCHEMA_VERSION:
            db.close()
            raise SessionIndexError(
                f"{path}: index schema {row[0]}, this software writes {SCHEMA_VERSION}: "
                "rebuild it from the bags (ros_ws/progress.sh --rebuild DIR)"
            )
    except (sqlite3.Error, OSError) as exc:
        raise SessionIndexError(f"cannot open the session index {path}: {exc}") from exc
    return db


def _value(x: float | int | None) -> float | None:
    return None if x is None or (isinstance(x, float) and math.isnan(x)) else float(x)


def write_session(db: sqlite3.Connection, session: SessionScores) -> int:
    """Insert (or replace) the rows of one scored session; returns the rows written."""
    with db:
        for console in session.consoles:
            score = console.score
            db.execute(
                f"INSERT OR REPLACE INTO scores VALUES (?, ?, ?, ?, ?, ?, ?, ?, "
                f"{', '.join('?' for _ in METRIC_COLUMNS)})",
                (
                    session.start_ns,
                    console.role,
                    console.person,
                    session.trainee,
                    session.trainer,
                    session.task,
                    console.namespace,
                    str(session.bag),
                    *(_value(getattr(score, c)) for c in METRIC_COLUMNS),
                ),
            )
    return len(session.consoles)


def index_bag(
    db: sqlite3.Connection,
    bag: str | os.PathLike[str],
    *,
    model: ConsoleModel,
    eye: EyeConfig,
    tasks: TasksConfig,
) -> SessionScores | None:
    """Score one bag and write its rows; None (nothing written) when it names no task.

    Raises:
        BagError: the bag cannot be read.
        ScoringError: from :func:`~arash_control.eye.scoring.score_bag`.
    """
    session = score_bag(bag, model=model, eye=eye, tasks=tasks)
    if session is not None:
        write_session(db, session)
    return session


def find_bags(folder: str | os.PathLike[str]) -> list[Path]:
    """Every bag folder (a folder holding ``metadata.yaml``) under ``folder``, sorted."""
    return sorted(p.parent for p in Path(folder).rglob("metadata.yaml"))


def rebuild(
    db: sqlite3.Connection,
    folder: str | os.PathLike[str],
    *,
    model: ConsoleModel,
    eye: EyeConfig,
    tasks: TasksConfig,
    warn: Callable[[str], None] | None = None,
) -> dict[str, int]:
    """Empty ``scores`` and index every bag under ``folder`` again.

    A bag that cannot be read or scored is skipped and reported through ``warn`` (the rest of
    the lab's record still rebuilds); the counts say how many.

    Returns:
        ``{"bags": found, "sessions": indexed, "skipped": unreadable, "no_task": without task}``.
    """
    counts = {"bags": 0, "sessions": 0, "skipped": 0, "no_task": 0}
    with db:
        db.execute("DELETE FROM scores")
    for bag in find_bags(folder):
        counts["bags"] += 1
        try:
            session = index_bag(db, bag, model=model, eye=eye, tasks=tasks)
        except (BagError, ScoringError) as exc:
            counts["skipped"] += 1
            if warn is not None:
                warn(f"skipped {bag}: {exc}")
            continue
        counts["sessions" if session is not None else "no_task"] += 1
    return counts


def rows(
    db: sqlite3.Connection, *, person: str | None = None, roles: Iterable[str] | None = None
) -> list[IndexRow]:
    """Rows in start order, optionally of one ``person`` and of some ``roles``."""
    query = "SELECT * FROM scores"
    clauses, args = [], []
    if person is not None:
        clauses.append("person = ?")
        args.append(person)
    if roles is not None:
        roles = list(roles)
        clauses.append(f"role IN ({', '.join('?' for _ in roles)})")
        args.extend(roles)
    if clauses:
        query += " WHERE " + " AND ".join(clauses)
    query += " ORDER BY start_ns, role"
    out = []
    for row in db.execute(query, args):
        fixed, metrics = row[:8], row[8:]
        out.append(IndexRow(*fixed, metrics=dict(zip(METRIC_COLUMNS, metrics))))
    return out


def session_rows(db: sqlite3.Connection, start_ns: int) -> list[IndexRow]:
    """Every console's row of the session that started at ``start_ns``."""
    return [r for r in rows(db) if r.start_ns == start_ns]
