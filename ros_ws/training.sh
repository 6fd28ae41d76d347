#!/usr/bin/env bash
# Dual-user training: the trainer's and the trainee's consoles (emulated unless
# --trainer-board / --trainee-board HOST:PORT), coupled with an authority a in [0, 1].
#   ros_ws/training.sh [--authority A] [--scenario NAME|FILE] [--seconds S] [--record] [--run-dir D]
# ros_ws/training.sh --help lists every option; docs/training.md explains them.
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/ros_ws/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$repo/ros_ws/env.sh"
exec python "$repo/ros_ws/launch_training.py" "$@"
