"""The emulator's log writers: the truth CSV, the event JSONL, and lines on stderr.

The native tick thread (``native/emulator/emulator.cpp``) fills two rings, truth rows and events; the
Python face of ``arash_driver.emulator`` drains them into these writers:

- :class:`TruthLog`: ``--truth-log FILE.csv``, one row per STATE the board sent, columns
  :data:`TRUTH_LOG_COLUMNS` (console.md);
- :class:`EventLog`: ``--event-log FILE.jsonl``, one JSON object per event, and throttled
  ``emulator: event ...`` lines on stderr (unless ``--quiet``; the frequent wire events are
  logged in the file only);
- :func:`note`: one ``emulator: ...`` line on stderr (progress, stalls, events).

Each file is flushed and closed exactly once (:class:`_LogFile`, a context manager).
"""

from __future__ import annotations

import collections
import csv
import json
import math
import os
import sys
import time
from typing import Any, Self, Sequence, TextIO

TRUTH_LOG_COLUMNS = (
    "seq,tick_us,t,q_phi,q_psi,q_d,qd_phi,qd_psi,qd_d,counts_phi,counts_psi,counts_d,"
    "effort_phi,effort_psi,effort_d,dac_phi,dac_psi,dac_d,cmd_seq,cmd_state_seq,status,buttons,rx_errors,"
    "hand_fx,hand_fy,hand_fz,hand_target_x,hand_target_y,hand_target_z"
).split(",")

#: Board events that are frequent by nature: logged in the event log, not echoed on stderr.
_QUIET_EVENTS = frozenset(
    {
        "rx_error",
        "stale_command",
        "state_lost",
        "state_duplicated",
        "state_reordered",
        "state_corrupted",
        "send_error",
        "foreign_command",
    }
)


class _LogFile:
    """A text log file (or none) that is flushed and closed exactly once; a context manager."""

    def __init__(self, path: str | os.PathLike[str] | None, **open_args: Any):
        self._file: TextIO | None = (
            open(path, "w", encoding="utf-8", **open_args) if path else None
        )

    def flush(self) -> None:
        if self._file is not None and not self._file.closed:
            self._file.flush()

    def close(self) -> None:
        if self._file is not None and not self._file.closed:
            self._file.flush()
            self._file.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class TruthLog(_LogFile):
    """Ground-truth CSV, one row per STATE the board sent (the emulator flushes it periodically)."""

    def __init__(self, path: str | os.PathLike[str]):
        super().__init__(path, newline="")
        self._writer = csv.writer(self._file)
        self._writer.writerow(TRUTH_LOG_COLUMNS)
        self.flush()

    def write(self, row: Sequence[Any]) -> None:
        self._writer.writerow(row)


class EventLog(_LogFile):
    """Events as JSON lines (file, optional) and as throttled lines on stderr (unless quiet)."""

    def __init__(self, path: str | os.PathLike[str] | None, *, quiet: bool, echo_period: float):
        super().__init__(path)
        self._quiet = quiet
        self._echo_period = echo_period
        self._last_echo: dict[str, float] = {}
        self._suppressed: collections.Counter[str] = collections.Counter()
        self.counts: collections.Counter[str] = collections.Counter()

    def write(self, name: str, fields: dict[str, Any]) -> None:
        self.counts[name] += 1
        record = {"event": name, **fields}
        if self._file is not None:
            self._file.write(json.dumps(record, separators=(",", ":")) + "\n")
            if name not in _QUIET_EVENTS:
                self._file.flush()
        if self._quiet or name in _QUIET_EVENTS:
            return
        now = time.monotonic()
        if now - self._last_echo.get(name, -math.inf) < self._echo_period:
            self._suppressed[name] += 1
            return
        self._last_echo[name] = now
        more = self._suppressed.pop(name, 0)
        details = " ".join(f"{key}={value}" for key, value in fields.items())
        note(f"event {name} {details}" + (f" (+{more} more since the last)" if more else ""))


def note(text: str) -> None:
    """One line on stderr (progress, stalls, events)."""
    print(f"emulator: {text}", file=sys.stderr, flush=True)
