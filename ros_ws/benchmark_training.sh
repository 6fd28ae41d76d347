#!/usr/bin/env bash
# The dual-user training figures (who follows whom, how closely, the coupling's delay), each a
# real run of ros_ws/training.sh with a scenario; prints a table, writes benchmark.json.
#   ros_ws/benchmark_training.sh [--seconds 30] [--cases a1,a0,a1_two_process] [--run-dir DIR]
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/ros_ws/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$repo/ros_ws/env.sh"
exec python -m arash_control.training.benchmark "$@"
