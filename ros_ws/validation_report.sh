#!/usr/bin/env bash
# Validation report of the model on the paper's validation trajectory (Sec. IV-D, Fig. 6):
# CSV, PNG and JSON summary per parameter set.
# Usage: ros_ws/validation_report.sh [--out DIR] [--params cad identified] [--samples N] [--no-plot]
#   (default --out: runs/validation in the repository)
set -euo pipefail
"$(dirname "$0")/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$(dirname "$0")/env.sh"
args=("$@")
case " $* " in
  *" --out "*|*" --out="*|*" -h "*|*" --help "*) ;;
  *) args+=(--out "$ARASH_REPO/runs/validation") ;;
esac
exec python -m arash_dynamics.validation "${args[@]}"
