#!/usr/bin/env bash
# Start the whole console (emulator unless --board HOST:PORT, driver, dynamics node, controller,
# optionally the recorder) in one namespace. Ctrl-C stops everything it started.
#   ros_ws/console.sh [--ns /arash] [--board HOST:PORT] [--arrangement combined|separate]
#                     [--mode track] [--trajectory tracking] [--enable] [--duration S] [--record] ...
# ros_ws/console.sh --help lists every option.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/ros_ws/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$repo/ros_ws/env.sh"
exec python "$repo/ros_ws/launch_console.py" "$@"
