#!/usr/bin/env bash
# A Foxglove WebSocket server (foxglove.sdk.v1, the foxglove-sdk package) carrying the console's
# topics, /tf, /tf_static and robot_description: in Foxglove, "Open connection" -> ws://HOST:PORT.
# Usage: ros_ws/foxglove.sh [--port 8765] [--host 127.0.0.1] [--ns /arash] [TOPIC ...]
#   TOPIC: carry only these (relative names are taken in --ns); default: every topic.
# Stop with Ctrl-C (SIGINT) or SIGTERM; it prints what it forwarded per topic.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/ros_ws/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$repo/ros_ws/env.sh"
exec python -P -m arash_control.foxglove_bridge "$@"
