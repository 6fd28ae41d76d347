#!/usr/bin/env bash
# Latency benchmark of the driver node against the emulator (prints a table, asserts nothing):
# STATE receive -> measured_js publish and servo_jf -> COMMAND send, p50/p99 at 1 kHz, per rclpy
# executor, with and without DDS load. Each run gets its own ROS_DOMAIN_ID, localhost only.
# Usage: ros_ws/benchmark_driver.sh [--duration 10] [--executors single,multi,events]
#          [--flood-hz 0,2000] [--switch-interval 0.005,0.0005] [--priority 0,20] [--plot FILE.png]
set -euo pipefail
"$(dirname "$0")/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$(dirname "$0")/env.sh"
if [[ -z "${ROS_DOMAIN_ID:-}" ]]; then
  export ROS_DOMAIN_ID=$(( ($$ % 101) + 1 ))
fi
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
exec python -P -m arash_driver.benchmark_driver "$@"
