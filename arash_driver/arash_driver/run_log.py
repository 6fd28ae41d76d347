"""Per-sample CSV log of the 1 kHz loop (what the run summary is computed from). No rclpy.

One row per sample the in-process controller saw, keyed by the board's STATE ``seq`` (so it joins
exactly with the emulator's truth log): measurement, setpoint, commanded effort, the controller's
segment. The control thread only appends a tuple to a deque; a writer thread formats and writes
(flushed every ``flush_period`` s and at close), so the 1 kHz path never waits on the disk.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from pathlib import Path

COLUMNS = (
    "seq",
    "tick_us",
    "stamp_ns",
    "q_phi",
    "q_psi",
    "q_d",
    "qd_phi",
    "qd_psi",
    "qd_d",
    "qdes_phi",
    "qdes_psi",
    "qdes_d",
    "qddes_phi",
    "qddes_psi",
    "qddes_d",
    "effort_phi",
    "effort_psi",
    "effort_d",
    "operating_state",
    "segment",
)

_NAN3 = (math.nan, math.nan, math.nan)


class _BackgroundCsv:
    """An append-only CSV file written by a background thread: producers only append a tuple
    to a deque (cheap on a busy thread); the thread formats and writes every ``flush_period``
    s and at close. A write error stops the log and is kept in :attr:`error`.

    Raises:
        OSError: the file cannot be created (at construction, never later on a producer).
    """

    columns: tuple[str, ...] = ()
    label = "log"

    def __init__(self, path: str | Path, *, flush_period: float = 0.5):
        self.path = Path(path)
        self._file = open(self.path, "w", encoding="utf-8", buffering=1 << 16)
        self._file.write(",".join(self.columns) + "\n")
        self._rows: deque[tuple] = deque()
        self._flush_period = flush_period
        self._stop = threading.Event()
        self.rows_written = 0
        self.error: str | None = None
        self._thread = threading.Thread(target=self._run, name=self.label, daemon=True)
        self._thread.start()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _format(self, row: tuple) -> str:
        raise NotImplementedError

    def _drain(self) -> None:
        lines = []
        while self._rows:
            lines.append(self._format(self._rows.popleft()))
        if lines:
            self._file.write("".join(lines))
            self._file.flush()
            self.rows_written += len(lines)

    def _run(self) -> None:
        while not self._stop.wait(self._flush_period):
            try:
                self._drain()
            except OSError as exc:
                self.error = f"{self.label} {self.path}: {exc}"
                return

    def close(self) -> None:
        """Stop the writer, write what is queued, close the file (idempotent)."""
        if self._file.closed:
            return
        self._stop.set()
        self._thread.join(timeout=5.0)
        try:
            if self.error is None:
                self._drain()
        except OSError as exc:
            self.error = f"{self.label} {self.path}: {exc}"
        finally:
            self._file.close()


class SampleLog(_BackgroundCsv):
    """One row per STATE (:data:`COLUMNS`): the measurement, and the in-core controller's
    setpoint and effort (NaN where it did not command). Use as a context manager."""

    columns = COLUMNS
    label = "sample log"

    def append(self, sample, setpoint, effort, segment: str) -> None:
        """Queue one row (cheap: called on a busy thread). ``setpoint``/``effort`` may be None."""
        self._rows.append(
            (
                sample.seq,
                sample.tick_us,
                sample.stamp_ns,
                tuple(sample.position),
                tuple(sample.velocity),
                _NAN3 if setpoint is None else tuple(setpoint.q),
                _NAN3 if setpoint is None else tuple(setpoint.qd),
                _NAN3 if effort is None else tuple(effort),
                sample.operating_state,
                segment,
            )
        )

    def append_batch(
        self, batch, segment_name, operating_state_names=("DISABLED", "ENABLED", "FAULT")
    ) -> None:
        """Queue one row per record of a core ``SampleBatch`` (the in-core controller's
        setpoint and requested effort where it commanded, NaN elsewhere); ``segment_name(code)``
        names the records' segment codes."""
        commanding = batch.commanding
        has_setpoint = batch.has_setpoint & commanding
        rows = zip(
            batch.seq.tolist(),
            batch.tick_us.tolist(),
            batch.stamp_ns.tolist(),
            batch.position.tolist(),
            batch.velocity.tolist(),
            batch.setpoint_position.tolist(),
            batch.setpoint_velocity.tolist(),
            batch.requested_effort.tolist(),
            has_setpoint.tolist(),
            commanding.tolist(),
            batch.op_state.tolist(),
            batch.segment.tolist(),
        )
        for seq, tick, stamp, q, qd, q_des, qd_des, tau, has_sp, cmd, state, segment in rows:
            self._rows.append(
                (
                    seq,
                    tick,
                    stamp,
                    tuple(q),
                    tuple(qd),
                    tuple(q_des) if has_sp else _NAN3,
                    tuple(qd_des) if has_sp else _NAN3,
                    tuple(tau) if cmd else _NAN3,
                    operating_state_names[state],
                    segment_name(segment),
                )
            )

    def _format(self, row: tuple) -> str:
        seq, tick, stamp, q, qd, qdes, qddes, effort, state, segment = row
        numbers = ",".join(repr(float(v)) for v in (*q, *qd, *qdes, *qddes, *effort))
        return f"{seq},{tick},{stamp},{numbers},{state},{segment.replace(',', ' ')}\n"


CONTROLLER_COLUMNS = (
    "stamp_ns",
    "qdes_phi",
    "qdes_psi",
    "qdes_d",
    "qddes_phi",
    "qddes_psi",
    "qddes_d",
    "effort_phi",
    "effort_psi",
    "effort_d",
    "segment",
)


class ControllerLog(_BackgroundCsv):
    """The separate arrangement's controller side of the sample log (:data:`CONTROLLER_COLUMNS`):
    one row per sample the controller node computed from, keyed by the sample's stamp; the
    driver's sample log maps stamps to STATE seqs and :mod:`arash_control.tools.run_summary` joins
    the two."""

    columns = CONTROLLER_COLUMNS
    label = "controller log"

    def append(self, stamp_ns: int, setpoint, effort, segment: str) -> None:
        """Queue one row (``setpoint``/``effort`` may be None)."""
        self._rows.append(
            (
                int(stamp_ns),
                _NAN3 if setpoint is None else tuple(setpoint.q),
                _NAN3 if setpoint is None else tuple(setpoint.qd),
                _NAN3 if effort is None else tuple(effort),
                segment,
            )
        )

    def _format(self, row: tuple) -> str:
        stamp, qdes, qddes, effort, segment = row
        numbers = ",".join(repr(float(v)) for v in (*qdes, *qddes, *effort))
        return f"{stamp},{numbers},{segment.replace(',', ' ')}\n"
