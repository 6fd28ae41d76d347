#!/usr/bin/env bash
# A trainee's record on the virtual eye: the task scores over sessions, per task, with the
# trainer's scores as reference (text table; a PNG with --plot), from the lab's session index.
# Usage: ros_ws/progress.sh --trainee T-017 [--index PATH] [--plot out.png] [--add BAG ...]
#                           [--rebuild DIR]
# Default index: config/eye.yaml's index.path under $ARASH_SESSIONS_DIR (default <repo>/sessions);
# --rebuild DIR re-scores every bag under DIR (the bags are the source of truth).
# Exit codes: 0 printed; 1 the index or a bag unreadable; 2 config malformed; 3 no index, or no
# session of the trainee in it.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/ros_ws/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$repo/ros_ws/env.sh"
export ARASH_SESSIONS_DIR="${ARASH_SESSIONS_DIR:-$repo/sessions}"
exec python -P -m arash_control.eye.progress "$@"
