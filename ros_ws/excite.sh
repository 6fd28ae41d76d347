#!/usr/bin/env bash
# Record an excitation session for identification: enable the console, track the `excitation`
# trajectory (config/trajectories.yaml: 5 harmonics, 15 s period) for N periods after the
# start-up move with IDC `tuned` and the joint-loss feed-forward, record a session bag into the
# run folder, stop. Then: ros_ws/identify.sh <run folder>/session_bag --output FILE.yaml
#
#   ros_ws/excite.sh [--periods N] [launcher options ...]      (default 1 period; --run-dir DIR,
#   --board HOST:PORT, --emulator-arg=--params --emulator-arg=TRUTH.yaml, ... pass through)
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/ros_ws/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$repo/ros_ws/env.sh"
periods=1
passthrough=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --periods) periods="${2:?--periods needs a number}"; shift 2 ;;
    -h|--help) sed -n '2,8p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) passthrough+=("$1"); shift ;;
  esac
done
if ! [[ "$periods" =~ ^[1-9][0-9]*$ ]]; then
  echo "excite.sh: --periods must be a whole number >= 1, got '$periods'" >&2
  exit 2
fi
# The period from the configuration (one source of truth), plus the start-up move (a few seconds).
# (Not from the repository root, which would shadow the installed packages; the launcher runs
# from the caller's folder, so that relative paths in the options, e.g. --params, are the caller's.)
duration=$(cd "$repo/ros_ws" && python -P -c "
from arash_control.control.trajectories import load_trajectory
print(4.0 + $periods * load_trajectory('excitation').period)")
echo "excite: ${periods} period(s) of the excitation trajectory, ${duration} s enabled" >&2
exec python "$repo/ros_ws/launch_console.py" --enable --duration "$duration" --record \
  --mode track --trajectory excitation \
  --controller-param gain_set:=tuned --controller-param friction_feedforward:=true \
  "${passthrough[@]}"
