#!/usr/bin/env bash
# The 1 kHz path as the board sees it (freshness and watchdog trips counted at the emulated
# board, its own stalls reported), with the recorder, a topic-echo subscriber and optional CPU
# burners running beside it. Prints the figures against issue 10's targets.
#   ros_ws/benchmark_realtime.sh [--seconds 600] [--arrangement combined|separate] [--burners N]
#                                [--no-record] [--no-echo] [--run-dir DIR] [launcher options ...]
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/ros_ws/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$repo/ros_ws/env.sh"
exec python -m arash_control.tools.realtime_benchmark "$@"
