#!/usr/bin/env bash
# Rebuild a readable bag from a recording that was killed (no metadata.yaml, no mcap summary).
# Usage: ros_ws/recover_bag.sh DIR
# Keeps the original storage file in DIR as <name>.mcap.orig (or .db3.orig). Also rebuilds a
# complete bag whose storage file is damaged from its intact chunks.
# Exit codes: 0 recovered (at most an incomplete last record, as a kill leaves); 3 recovered,
# but corrupted parts were skipped (each named, with the messages lost); 1 error, nothing changed.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/ros_ws/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$repo/ros_ws/env.sh"
exec python -P -m arash_control.session.bag_recovery "$@"
