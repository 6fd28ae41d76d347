#!/usr/bin/env bash
# Benchmark of the model's hot paths (M + C + g, inverse dynamics, FK + Jacobian, forward
# dynamics) and of the independent test implementation; prints figures, asserts nothing.
# Usage: ros_ws/benchmark_dynamics.sh [--params cad] [--calls 5000] [--rounds 5] [--json FILE]
set -euo pipefail
"$(dirname "$0")/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$(dirname "$0")/env.sh"
exec python -m arash_dynamics.benchmark "$@"
