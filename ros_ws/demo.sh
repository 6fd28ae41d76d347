#!/usr/bin/env bash
# The main job: on the emulated console, enable, track the paper's trajectory (Sec. V-B) for 30 s
# after the start-up move, stop everything, and leave a run folder with summary.json, plots like
# the paper's Figs. 8-10, the node logs and a printed summary table. Sets up .venv if needed.
#
#   ros_ws/demo.sh [--seconds S] [--run-dir DIR] [--record] [--model-params FILE] [launcher options ...]
#
# Launcher options pass through to ros_ws/launch_console.py (see ros_ws/console.sh --help), e.g.
#   --arrangement separate   --controller-param control_law:=slotine_li   --ns /arash2
# --model-params FILE (e.g. a file from ros_ws/identify.sh): two runs on the same trajectory and
# the same console, the nominal model (cad) in DIR/nominal, then FILE in DIR/identified, and a
# table of both; e.g. against a perturbed emulated console: --emulator-arg=--params --emulator-arg=TRUTH.yaml
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/ros_ws/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$repo/ros_ws/env.sh"

seconds=30
run_dir="$repo/runs/demo_$(date +%Y-%m-%dT%H-%M-%S)"
model_params=""
passthrough=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --seconds) seconds="$2"; shift 2 ;;
    --run-dir) run_dir="$2"; shift 2 ;;
    --model-params) model_params="${2:?--model-params needs a file}"; shift 2 ;;
    -h|--help) sed -n '2,13p' "$0"; exit 0 ;;
    *) passthrough+=("$1"); shift ;;
  esac
done
if ! [[ "$seconds" =~ ^[0-9]+([.][0-9]+)?$ ]]; then
  echo "demo.sh: --seconds must be a number of seconds, got '$seconds'" >&2
  exit 2
fi
if [[ -n "$model_params" && ! -f "$model_params" ]]; then
  echo "demo.sh: --model-params: no file '$model_params'" >&2
  exit 2
fi
mkdir -p "$run_dir"
# The start-up move (from wherever the console rests to the trajectory's start) takes a few
# seconds: run that much longer; the summary counts only the samples on the trajectory.
total=$(python -c "print(float('$seconds') + 6.0)")

run_once() {  # run_once DIR [launcher options...]
  local dir="$1"; shift
  mkdir -p "$dir"
  set +e
  python "$repo/ros_ws/launch_console.py" --enable --duration "$total" --run-dir "$dir" \
    --mode track --trajectory tracking \
    --controller-param gain_set:=tuned --controller-param friction_feedforward:=true \
    "$@" "${passthrough[@]}"
  local status=$?
  set -e
  python -m arash_control.tools.run_summary "$dir" || { echo "demo: no summary (see the logs in $dir)" >&2; return 1; }
  echo "demo: plots $dir/tracking.png $dir/tip_error.png $dir/control_effort.png" >&2
  return $status
}

if [[ -z "$model_params" ]]; then
  echo "demo: tracking the paper's trajectory for ${seconds} s on the emulated console; run folder $run_dir" >&2
  run_once "$run_dir"
  exit $?
fi
model_params="$(cd "$(dirname "$model_params")" && pwd)/$(basename "$model_params")"
echo "demo: nominal (cad) then $model_params, ${seconds} s each on the same console; run folder $run_dir" >&2
status=0
run_once "$run_dir/nominal" --model-params cad || status=$?
run_once "$run_dir/identified" --model-params "$model_params" || status=$?
python - "$run_dir" "$model_params" <<'PY'
import json, sys
from pathlib import Path
run, params = Path(sys.argv[1]), sys.argv[2]
rows = []
for name, model in (("nominal", "cad"), ("identified", params)):
    path = run / name / "summary.json"
    if not path.is_file():
        rows.append((name, model, None, None))
        continue
    tip = json.loads(path.read_text())["tip_error_um"]
    rows.append((name, model, tip["max"], tip["rms"]))
print("\nmodel comparison (same trajectory, same console):")
print(f"  {'run':10s} {'max tip error [um]':>19s} {'RMS [um]':>9s}  model")
for name, model, peak, rms in rows:
    print(f"  {name:10s} {peak if peak is None else f'{peak:19.2f}'} {rms if rms is None else f'{rms:9.2f}'}  {model}")
if all(r[2] is not None for r in rows):
    print(f"  identified / nominal max: {rows[1][2] / rows[0][2]:.2f}")
    (run / "comparison.json").write_text(json.dumps(
        {name: {"model": model, "max_um": peak, "rms_um": rms} for name, model, peak, rms in rows}, indent=2))
PY
exit $status
