#!/usr/bin/env bash
# Record a trainee session as a rosbag2 bag (mcap by default; readable by `ros2 bag` on Jazzy).
# Usage: ros_ws/record.sh [--output DIR] [--trainee ID] [--trainer ID] [--note TEXT]
#                         [--storage mcap|sqlite3] [--ns /arash] [--sessions-dir DIR] [TOPIC ...]
# Default output: <repo>/sessions/<UTC date-time>_<trainee>/ (ARASH_SESSIONS_DIR overrides).
# Stop with Ctrl-C (SIGINT) or SIGTERM; after a kill, ros_ws/recover_bag.sh DIR.
# It places itself where config/realtime.yaml's CPU plan says and logs where it went.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/ros_ws/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$repo/ros_ws/env.sh"
export ARASH_SESSIONS_DIR="${ARASH_SESSIONS_DIR:-$repo/sessions}"
exec python -P -m arash_control.session.bag_recorder "$@"
