#!/usr/bin/env bash
# Start the controller node (measured_js -> servo_jf, setpoint_js).
# Usage: ros_ws/controller_node.sh [--ns /arash] [--mode MODE] [--trajectory NAME] [--omega W]
#          [--law idc|slotine_li] [--gains SET] [--model cad|identified|FILE] [--feedforward]
#          [--sample-log FILE.csv]
#   MODE: disabled | gravity | hold | track | follow; switch at run time with
#   `ros2 param set /arash/controller mode track`. Arguments after `--` go after --ros-args.
#   It places itself where config/realtime.yaml's CPU plan says and logs where it went.
set -euo pipefail
"$(dirname "$0")/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$(dirname "$0")/env.sh"

usage() { sed -n '2,8p' "$0" | sed 's/^# \{0,1\}//' >&2; }
ns="/arash"
node_args=()
ros_args=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --ns) ns="${2:?--ns needs a namespace}"; shift 2 ;;
    --mode) ros_args+=(-p "mode:=${2:?--mode needs a mode}"); shift 2 ;;
    --trajectory) ros_args+=(-p "trajectory:=${2:?--trajectory needs a name}"); shift 2 ;;
    --omega) ros_args+=(-p "trajectory_omega:=${2:?--omega needs rad/s}"); shift 2 ;;
    --law) ros_args+=(-p "control_law:=${2:?--law needs idc or slotine_li}"); shift 2 ;;
    --gains) ros_args+=(-p "gain_set:=${2:?--gains needs a gain set}"); shift 2 ;;
    --model) ros_args+=(-p "model_params:=${2:?--model needs a parameter set}"); shift 2 ;;
    --feedforward) ros_args+=(-p "friction_feedforward:=true"); shift ;;
    --sample-log) node_args+=(--sample-log "${2:?--sample-log needs a file}"); shift 2 ;;
    -h|--help) usage; exit 0 ;;
    --) shift; ros_args+=("$@"); break ;;
    *) echo "controller_node.sh: unknown argument '$1'" >&2; usage; exit 2 ;;
  esac
done
[[ "$ns" == /* ]] || ns="/$ns"
# -P: the repository root must not shadow the installed packages when started from there.
exec python -P -m arash_control.controller_node "${node_args[@]}" --ros-args -r "__ns:=$ns" "${ros_args[@]}"
