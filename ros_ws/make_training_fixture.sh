#!/usr/bin/env bash
# Regenerate test/data/bags/training_session: a short dual-user session on two emulated consoles
# (the hand-over scenario with its steps early: a = 1, 0.5 at 1.5 s, 0 at 3 s), recorded by the
# session recorder through DDS with the training metadata. The session report's replay test
# (test_training_report.py) reads it. A previous bag is replaced only when the new one recorded.
# Usage: ros_ws/make_training_fixture.sh [--seconds 4]
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/ros_ws/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$repo/ros_ws/env.sh"
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( ($$ % 101) + 110 ))}"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
seconds=4
if [[ "${1:-}" == "--seconds" ]]; then seconds="${2:?--seconds needs a number}"; fi
run="$(mktemp -d "${TMPDIR:-/tmp}/arash-training-fixture.XXXXXX")"
python "$repo/ros_ws/launch_training.py" --scenario handover --schedule 1.5:0.5,3:0 \
  --seconds "$seconds" --record --trainer fixture-trainer --trainee fixture-trainee --run-dir "$run"
target="$repo/test/data/bags/training_session"
rm -rf "$target.new" && cp -r "$run/session_bag" "$target.new"
rm -rf "$target" && mv "$target.new" "$target"
echo "make_training_fixture: wrote $target ($(du -sh "$target" | cut -f1)); logs in $run"
