#!/usr/bin/env bash
# Session report of a bag: PNG plots and report.json with the trainee's metrics.
# Usage: ros_ws/report.sh BAG [--out DIR]     (default DIR: BAG/report)
# Exit codes: 0 report written; 1 not a bag / unreadable; 3 the storage file is damaged (named).
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/ros_ws/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$repo/ros_ws/env.sh"
exec python -P -m arash_control.session.session_report "$@"
