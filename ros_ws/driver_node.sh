#!/usr/bin/env bash
# Start the console driver node (UDP board <-> measured_js / servo_jf / operating_state).
# Usage: ros_ws/driver_node.sh [--ns /arash] [--board HOST:PORT] [--lockstep] [--executor single|multi|events]
#          [--sample-log FILE.csv] [--stats-out FILE.json] [-- ROS_ARGS...]
#   Parameters come from config/driver.yaml (and config/console.yaml, config/mechanism.yaml);
#   arguments after `--` go after --ros-args, e.g. -- -p encoder_scale:=4 -p link_timeout:=0.2
#   Enable the amplifiers with: ros2 service call /arash/enable std_srvs/srv/Trigger
#   It places itself where config/realtime.yaml's CPU plan says (a loopback --board: an emulator
#   on this host keeps the last CPU) and logs where it went ("placement: ...").
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/ros_ws/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$repo/ros_ws/env.sh"

usage() { sed -n '2,9p' "$0" | sed 's/^# \{0,1\}//' >&2; }
ns="/arash"
node_args=()
ros_args=(--params-file "$repo/config/driver.yaml")
while [[ $# -gt 0 ]]; do
  case "$1" in
    --ns) ns="${2:?--ns needs a namespace}"; shift 2 ;;
    --board)
      board="${2:?--board needs HOST:PORT}"
      [[ "$board" == *:* ]] || { echo "driver_node.sh: --board must be HOST:PORT, got '$board'" >&2; exit 2; }
      ros_args+=(-p "board_host:=${board%:*}" -p "board_port:=${board##*:}"); shift 2 ;;
    --lockstep) ros_args+=(-p "lockstep:=true"); shift ;;
    --executor) node_args+=(--executor "${2:?--executor needs single, multi or events}"); shift 2 ;;
    --sample-log) node_args+=(--sample-log "${2:?--sample-log needs a file}"); shift 2 ;;
    --stats-out) node_args+=(--stats-out "${2:?--stats-out needs a file}"); shift 2 ;;
    -h|--help) usage; exit 0 ;;
    --) shift; ros_args+=("$@"); break ;;
    *) echo "driver_node.sh: unknown argument '$1'" >&2; usage; exit 2 ;;
  esac
done
[[ "$ns" == /* ]] || ns="/$ns"
# -P: the repository root must not shadow the installed packages when started from there.
exec python -P -m arash_driver.driver_node "${node_args[@]}" --ros-args -r "__ns:=$ns" "${ros_args[@]}"
