#!/usr/bin/env bash
# The machine's floor under the core's answer time: a real-time thread's wake-up for a loopback
# datagram, with no console running (docs/design/realtime.md). Prints figures, asserts nothing.
# Usage: ros_ws/benchmark_wakeup.sh [--seconds 60] [--json FILE]
set -euo pipefail
"$(dirname "$0")/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$(dirname "$0")/env.sh"
exec python -m arash_driver.wakeup_probe "$@"
