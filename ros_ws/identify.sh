#!/usr/bin/env bash
# Identify the console's dynamics from excitation-session bags and write a parameter file.
# Usage: ros_ws/identify.sh BAG [BAG...] --output FILE.yaml [--validate BAG] [--report DIR]
#        (python -m arash_control.identification.identify --help: every option)
# Then: ros_ws/console.sh --model-params FILE.yaml ...   (or the controller's model_params:=FILE.yaml)
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/ros_ws/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$repo/ros_ws/env.sh"
exec python -P -m arash_control.identification.identify "$@"
