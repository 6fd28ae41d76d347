#!/usr/bin/env bash
# Report of a dual-user training session bag: report.md, report.json and the PNG plots (both tip
# paths, tip distance, authority, forces, the trainee's tremor, path length, time on task and
# deviation from the trainer's path).
# Usage: ros_ws/training_report.sh BAG [--out DIR]     (default DIR: BAG/report)
# Exit codes: 0 report written; 1 not a (training) bag / unreadable, the missing topic named;
# 2 config/training.yaml's report block malformed; 3 the storage file is damaged (named).
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/ros_ws/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$repo/ros_ws/env.sh"
exec python -P -m arash_control.training.report "$@"
