#!/usr/bin/env bash
# The main job: on the emulated console, enable, track the paper's trajectory (Sec. V-B) for 30 s
# after the start-up move, stop everything, and leave a run folder with summary.json, plots like
# the paper's Figs. 8-10, the node logs and a printed summary table. Sets up .venv if needed.
#
#   ros_ws/demo.sh [--seconds S] [--run-dir DIR] [--record] [launcher options ...]
#
# Launcher options pass through to ros_ws/launch_console.py (see ros_ws/console.sh --help), e.g.
#   --arrangement separate   --controller-param control_law:=slotine_li   --ns /arash2
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/ros_ws/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$repo/ros_ws/env.sh"

seconds=30
run_dir="$repo/runs/demo_$(date +%Y-%m-%dT%H-%M-%S)"
passthrough=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --seconds) seconds="$2"; shift 2 ;;
    --run-dir) run_dir="$2"; shift 2 ;;
    -h|--help) sed -n '2,10p' "$0"; exit 0 ;;
    *) passthrough+=("$1"); shift ;;
  esac
done
if ! [[ "$seconds" =~ ^[0-9]+([.][0-9]+)?$ ]]; then
  echo "demo.sh: --seconds must be a number of seconds, got '$seconds'" >&2
  exit 2
fi
mkdir -p "$run_dir"
# The start-up move (from wherever the console rests to the trajectory's start) takes a few
# seconds: run that much longer; the summary counts only the samples on the trajectory.
total=$(python -c "print(float('$seconds') + 6.0)")
echo "demo: tracking the paper's trajectory for ${seconds} s on the emulated console; run folder $run_dir" >&2
set +e
python "$repo/ros_ws/launch_console.py" --enable --duration "$total" --run-dir "$run_dir" \
  --mode track --trajectory tracking \
  --controller-param gain_set:=tuned --controller-param friction_feedforward:=true \
  "${passthrough[@]}"
launch_status=$?
set -e
python -m arash_control.run_summary "$run_dir" || { echo "demo: no summary (see the logs in $run_dir)" >&2; exit 1; }
echo "demo: plots $run_dir/tracking.png $run_dir/tip_error.png $run_dir/control_effort.png" >&2
exit $launch_status
