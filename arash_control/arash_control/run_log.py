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
    "seq", "tick_us", "stamp_ns",
    "q_phi", "q_psi", "q_d", "qd_phi", "qd_psi", "qd_d",
    "qdes_phi", "qdes_psi", "qdes_d", "qddes_phi", "qddes_psi", "qddes_d",
    "effort_phi", "effort_psi", "effort_d",
    "operating_state", "segment",
)

_NAN3 = (math.nan, math.nan, math.nan)


class SampleLog:
    """Append-only CSV writer with a background thread. Use as a context manager.

    Raises:
        OSError: the file cannot be created (at construction, never later on the control thread;
            a later write error stops the log and is reported by :attr:`error`).
    """

    def __init__(self, path: str | Path, *, flush_period: float = 0.5):
        self.path = Path(path)
        self._file = open(self.path, "w", encoding="utf-8", buffering=1 << 16)
        self._file.write(",".join(COLUMNS) + "\n")
        self._rows: deque[tuple] = deque()
        self._flush_period = flush_period
        self._stop = threading.Event()
        self.rows_written = 0
        self.error: str | None = None
        self._thread = threading.Thread(target=self._run, name="sample-log", daemon=True)
        self._thread.start()

    def __enter__(self) -> "SampleLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def append(self, sample, setpoint, effort, segment: str) -> None:
        """Queue one row (cheap: called on the 1 kHz thread). ``setpoint``/``effort`` may be None."""
        self._rows.append((
            sample.seq, sample.tick_us, sample.stamp_ns,
            tuple(sample.position), tuple(sample.velocity),
            _NAN3 if setpoint is None else tuple(setpoint.q),
            _NAN3 if setpoint is None else tuple(setpoint.qd),
            _NAN3 if effort is None else tuple(effort),
            sample.operating_state, segment,
        ))

    def append_batch(self, batch, segment_name, operating_state_names=("DISABLED", "ENABLED", "FAULT")) -> None:
        """Queue one row per record of a core ``SampleBatch`` (the in-core controller's
        setpoint and requested effort where it commanded, NaN elsewhere); ``segment_name(code)``
        names the records' segment codes."""
        commanding = batch.commanding
        has_setpoint = batch.has_setpoint & commanding
        qdes = batch.setpoint_position
        qddes = batch.setpoint_velocity
        effort = batch.requested_effort
        rows = zip(batch.seq.tolist(), batch.tick_us.tolist(), batch.stamp_ns.tolist(), batch.position.tolist(),
                   batch.velocity.tolist(), qdes.tolist(), qddes.tolist(), effort.tolist(), has_setpoint.tolist(),
                   commanding.tolist(), batch.op_state.tolist(), batch.segment.tolist())
        for seq, tick, stamp, q, qd, qd_pos, qd_vel, tau, has_sp, cmd, state, segment in rows:
            self._rows.append((
                seq, tick, stamp, tuple(q), tuple(qd),
                tuple(qd_pos) if has_sp else _NAN3, tuple(qd_vel) if has_sp else _NAN3,
                tuple(tau) if cmd else _NAN3, operating_state_names[state], segment_name(segment),
            ))

    def _drain(self) -> None:
        lines = []
        while self._rows:
            seq, tick, stamp, q, qd, qdes, qddes, effort, state, segment = self._rows.popleft()
            numbers = ",".join(repr(float(v)) for v in (*q, *qd, *qdes, *qddes, *effort))
            lines.append(f"{seq},{tick},{stamp},{numbers},{state},{segment.replace(',', ' ')}\n")
        if lines:
            self._file.write("".join(lines))
            self._file.flush()
            self.rows_written += len(lines)

    def _run(self) -> None:
        while not self._stop.wait(self._flush_period):
            try:
                self._drain()
            except OSError as exc:
                self.error = f"sample log {self.path}: {exc}"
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
            self.error = f"sample log {self.path}: {exc}"
        finally:
            self._file.close()
