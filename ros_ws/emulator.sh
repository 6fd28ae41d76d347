#!/usr/bin/env bash
# The emulated console: python -m arash_driver.emulator with every argument passed through, e.g.
#   ros_ws/emulator.sh --port 7701 --lockstep --truth-log /tmp/truth.csv --event-log /tmp/events.jsonl
# It prints "EMULATOR READY port=<port> mode=<realtime|lockstep>" on stdout once the socket is bound;
# SIGINT/SIGTERM/SIGHUP/SIGQUIT end it cleanly (exit code 0). --help lists the options.
# It places itself where config/realtime.yaml's CPU plan puts the board (its tick thread alone on
# the last CPU) and prints where it went ("placement: ...").
# Interpreter: $ARASH_PYTHON, else .venv/bin/python (built by ros_ws/setup.sh if missing), else python3.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
python="${ARASH_PYTHON:-}"
if [[ -z "$python" ]]; then
  if [[ ! -x "$repo/.venv/bin/python" ]] && command -v python3.12 >/dev/null 2>&1; then
    "$repo/ros_ws/setup.sh"
  fi
  if [[ -x "$repo/.venv/bin/python" ]]; then
    python="$repo/.venv/bin/python"
  else
    python="python3"
  fi
fi
export PYTHONUNBUFFERED=1
exec "$python" -m arash_driver.emulator "$@"
