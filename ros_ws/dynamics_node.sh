#!/usr/bin/env bash
# Start the dynamics node (g, M, C, J and the tip pose of the latest measured_js).
# Usage: ros_ws/dynamics_node.sh [--ns /arash] [--params cad|identified|FILE] [--rate HZ] [--frame-id ID]
#   --rate 0 publishes once per measured_js sample (from the subscription callback).
# Any arguments after `--` are passed on after --ros-args (e.g. -- --log-level debug).
# It places itself where config/realtime.yaml's CPU plan says and logs where it went.
set -euo pipefail
"$(dirname "$0")/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$(dirname "$0")/env.sh"

usage() { sed -n '2,6p' "$0" | sed 's/^# \{0,1\}//' >&2; }
ns="/arash"
ros_args=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --ns) ns="${2:?--ns needs a namespace}"; shift 2 ;;
    --params) ros_args+=(-p "params:=${2:?--params needs a set name or file}"); shift 2 ;;
    --rate) ros_args+=(-p "rate_hz:=${2:?--rate needs a number (Hz)}"); shift 2 ;;
    --frame-id) ros_args+=(-p "frame_id:=${2:?--frame-id needs a frame name}"); shift 2 ;;
    -h|--help) usage; exit 0 ;;
    --) shift; ros_args+=("$@"); break ;;
    *) echo "dynamics_node.sh: unknown argument '$1'" >&2; usage; exit 2 ;;
  esac
done
[[ "$ns" == /* ]] || ns="/$ns"
exec python -m arash_dynamics.dynamics_node --ros-args -r "__ns:=$ns" "${ros_args[@]}"
