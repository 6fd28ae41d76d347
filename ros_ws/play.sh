#!/usr/bin/env bash
# Replay a session bag like `ros2 bag play`.
# Usage: ros_ws/play.sh BAG [--rate R] [--topics T ...] [--remap FROM:=TO ...] [--loop]
#                       [--order header|receive] [--delay S] [--wait-subscribers N]
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/ros_ws/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$repo/ros_ws/env.sh"
exec python -P -m arash_control.session.bag_player "$@"
