"""Process supervision for the launcher scripts (they replace `ros2 launch`).

A :class:`Supervisor` starts child processes, each in its own session with its output in a log
file of the run folder, watches them, and stops them in a chosen order. Children get SIGTERM if
the supervisor itself dies (Linux ``PR_SET_PDEATHSIG``), so nothing is left behind even after a
SIGKILL of the launcher.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from arash_dynamics.processes import die_with_parent, stop_process_group


class LaunchError(RuntimeError):
    """A process could not be started, or it died while the console was running."""


@dataclass
class Child:
    """One supervised process."""

    name: str
    cmd: list[str]
    log_path: Path
    stop_timeout: float = 10.0
    critical: bool = True  # its death brings the console down
    proc: subprocess.Popen | None = None
    started_at: float = 0.0
    exit_code: int | None = None
    _log: object | None = field(default=None, repr=False)

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None


class Supervisor:
    """Start, watch and stop the console's processes.

    Use as a context manager: leaving the block stops every child (in ``stop_order``), whatever
    happened inside.
    """

    def __init__(
        self,
        run_dir: Path,
        *,
        env: dict[str, str] | None = None,
        log: Callable[[str], None] | None = None,
    ):
        self.run_dir = run_dir
        self.env = {**os.environ, **(env or {})}
        self.children: dict[str, Child] = {}
        self._log = log or (lambda text: print(text, file=sys.stderr, flush=True))

    def __enter__(self) -> "Supervisor":
        return self

    def __exit__(self, *exc) -> None:
        self.stop_all()

    def say(self, text: str) -> None:
        self._log(f"[launch] {text}")

    def start(
        self,
        name: str,
        cmd: list[str],
        *,
        critical: bool = True,
        stop_timeout: float = 10.0,
    ) -> Child:
        """Start ``cmd`` as child ``name``; stdout and stderr go to ``<run_dir>/<name>.log``.
        The child places itself on its CPUs (the CPU plan, ``config/realtime.yaml``): the
        supervisor pins nothing, so a process gets the same place whoever starts it.

        Raises:
            LaunchError: the program cannot be started.
        """
        log_path = self.run_dir / f"{name}.log"
        child = Child(
            name=name, cmd=cmd, log_path=log_path, critical=critical, stop_timeout=stop_timeout
        )
        child._log = open(log_path, "ab", buffering=0)
        child._log.write(f"# {' '.join(cmd)}\n".encode())
        try:
            child.proc = subprocess.Popen(
                cmd,
                stdin=subprocess.DEVNULL,
                stdout=child._log,
                stderr=subprocess.STDOUT,
                env=self.env,
                start_new_session=True,  # Ctrl-C in the terminal reaches only the launcher
                preexec_fn=die_with_parent,
            )
        except OSError as exc:
            child._log.close()
            raise LaunchError(f"cannot start {name} ({cmd[0]}): {exc}") from exc
        child.started_at = time.monotonic()
        self.children[name] = child
        self.say(f"started {name} (pid {child.proc.pid}), log {log_path}")
        return child

    def wait_for_log(self, name: str, text: str, timeout: float) -> str:
        """Wait until ``text`` appears in the child's log; return the line that holds it.

        Raises:
            LaunchError: the child died or the text did not appear in time.
        """
        child = self.children[name]
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in child.log_path.read_text(errors="replace").splitlines():
                if text in line:
                    return line
            if not child.alive():
                raise LaunchError(
                    f"{name} exited with code {child.proc.returncode} before '{text}'; see {child.log_path}"
                )
            time.sleep(0.05)
        raise LaunchError(
            f"{name} did not print '{text}' within {timeout:.0f} s; see {child.log_path}"
        )

    def signal(self, name: str, signum: int) -> bool:
        """Send ``signum`` to child ``name``; False (nothing sent) if it is not running."""
        child = self.children.get(name)
        if child is None or not child.alive():
            return False
        child.proc.send_signal(signum)
        return True

    def log_contains(self, name: str, text: str) -> bool:
        """Whether the child's log holds ``text`` now (False for a child not started)."""
        child = self.children.get(name)
        if child is None or not child.log_path.exists():
            return False
        return text in child.log_path.read_text(errors="replace")

    def dead_children(self) -> list[Child]:
        """Children that have exited since the last call (each reported once)."""
        dead = []
        for child in self.children.values():
            if (
                child.exit_code is None
                and child.proc is not None
                and child.proc.poll() is not None
            ):
                child.exit_code = child.proc.returncode
                dead.append(child)
        return dead

    def stop(self, name: str) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL the child's process group; return its exit code."""
        child = self.children.get(name)
        if child is None or child.proc is None:
            return None
        stop_process_group(
            child.proc,
            child.stop_timeout,
            on_late=lambda sig, wait: self.say(
                f"{name} still running {wait:.0f} s after {sig.name}"
            ),
        )
        if child._log is not None:
            child._log.close()
            child._log = None
        child.exit_code = child.proc.returncode
        return child.exit_code

    def stop_all(self, order: list[str] | None = None) -> dict[str, int | None]:
        """Stop every child, first those in ``order`` (in that order), then the rest (reverse start)."""
        names = [n for n in (order or []) if n in self.children]
        names += [n for n in reversed(list(self.children)) if n not in names]
        codes = {}
        for name in names:
            child = self.children[name]
            was_alive = child.alive()
            codes[name] = self.stop(name)
            if was_alive:
                self.say(f"stopped {name} (exit code {codes[name]})")
        return codes
