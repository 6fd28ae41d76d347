#!/usr/bin/env bash
# The lint gate, then the whole test suite (sets up .venv first if needed). Extra arguments go to pytest,
# e.g. ros_ws/test.sh -k protocol -x, or ros_ws/test.sh test/native/test_protocol.py (then only those files)
#   ros_ws/test.sh --fast [pytest args]   the fast tier: every test not marked `slow` (the pure and
#                                         lock-step ones), under 2 minutes; the full suite is the CI gate
#   ARASH_TEST_WORKERS=1 ros_ws/test.sh   one process (default: the others one worker per CPU,
#                                         then the `realtime` tests alone: below)
# Each run gets its own ROS_DOMAIN_ID and localhost-only discovery, so parallel runs on one
# machine do not talk to each other.
set -euo pipefail
tier=()
if [[ "${1:-}" == "--fast" ]]; then
  shift
  tier=(-m "not slow")
fi
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$repo/ros_ws/setup.sh"
# shellcheck source=ros_ws/env.sh
source "$repo/ros_ws/env.sh"
if [[ -z "${ROS_DOMAIN_ID:-}" ]]; then
  # 1..101 (0 is the default everybody uses); from the PID so that parallel runs differ.
  export ROS_DOMAIN_ID=$(( ($$ % 101) + 1 ))
fi
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
# The suite starts hundreds of Python processes: with PYTHONDONTWRITEBYTECODE (set in this
# machine's environment) each compiled the project's modules again, 0.4 s of CPU a start. The
# bytecode goes to .venv/pycache instead, never beside the sources.
unset PYTHONDONTWRITEBYTECODE
export PYTHONPYCACHEPREFIX="$repo/.venv/pycache"
# One BLAS thread a process: two pytest workers on two CPUs, each numpy call split over two
# threads that then wait for each other (one lstsq: 0.17 s of CPU against 0.0065 s).
export OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1
export ROS_LOG_DIR="${ROS_LOG_DIR:-$(mktemp -d -t arash-roslog.XXXXXX)}"
echo "test.sh: ROS_DOMAIN_ID=$ROS_DOMAIN_ID, discovery LOCALHOST, logs in $ROS_LOG_DIR" >&2
cd "$repo"
# The lint gate (ruff.toml): the code must be formatted and pass `ruff check` before any test runs.
if ! ruff check --quiet . || ! ruff format --check --quiet .; then
  echo "test.sh: lint failed (above). Fix it with: source ros_ws/env.sh && ruff format . && ruff check --fix ." >&2
  exit 1
fi
# The C++ format gate (.clang-format): arash_driver's native sources and tools as clang-format
# (pinned in requirements.in) writes them.
mapfile -t cxx_sources < <(find arash_driver/native arash_driver/tools -name '*.cpp' -o -name '*.hpp' | LC_ALL=C sort)
if ! clang-format --dry-run --Werror "${cxx_sources[@]}"; then
  echo "test.sh: C++ format check failed (above). Fix it with: source ros_ws/env.sh && find arash_driver/native arash_driver/tools -name '*.cpp' -o -name '*.hpp' | xargs clang-format -i" >&2
  exit 1
fi
# The whole test folder unless the arguments name files or folders of their own.
targets=(test)
for arg in "$@"; do
  if [[ "$arg" != -* && -e "${arg%%::*}" ]]; then
    targets=()
    break
  fi
done
# Two phases (issue 26: the suite's length): every test not marked `realtime`, one pytest worker
# per CPU (pytest-xdist, a test file per worker at a time, each worker in a DDS domain of its
# own: test/conftest.py) and without the right to real-time priority (no CAP_SYS_NICE,
# RLIMIT_RTPRIO 0); then the `realtime` ones alone in one process, placed off the board's CPU.
#   ARASH_TEST_WORKERS=1   one process, everything in it
#   ARASH_TEST_PHASES=at-once   the realtime phase beside the parallel one (at nice -10): faster,
#     but its verdicts then depend on the parallel phase's load (docs/testing.md)
# (nproc without the OMP_ variables: it would answer OMP_NUM_THREADS, set to 1 above)
workers="${ARASH_TEST_WORKERS:-$(env -u OMP_NUM_THREADS -u OMP_THREAD_LIMIT nproc)}"
# A marker expression of the caller's (-m EXPR, -mEXPR) joins the phase's and the tier's, not
# replaces them: pytest keeps only the last -m, and the realtime tests then ran in the parallel
# phase too.
pytest_args=()
caller_marker=""
marker_next=0
for arg in "$@"; do
  if (( marker_next )); then
    caller_marker="$arg"
    marker_next=0
  elif [[ "$arg" == "-m" ]]; then
    marker_next=1
  elif [[ "$arg" == -m?* ]]; then
    caller_marker="${arg#-m}"
  else
    pytest_args+=("$arg")
  fi
done
only="${tier[1]:-}"  # the tier's marker expression, "" for the full suite
[[ -n "$caller_marker" ]] && only="${only:+$only and }($caller_marker)"
expression_for() {  # the phase's marker expression combined with the tier's and the caller's
  local phase="$1"
  local expression="$phase"
  [[ -n "$only" ]] && expression="${expression:+$expression and }$only"
  printf '%s' "$expression"
}
run_phase() {  # run_phase PHASE [prefix command...]: pytest for one phase, its exit status
  local phase="$1"
  shift
  local expression
  expression="$(expression_for "$phase")"
  local marker=()
  [[ -n "$expression" ]] && marker=(-m "$expression")
  local parallel=()
  [[ "$phase" == "not realtime" ]] && parallel=(-n "$workers" --dist loadfile)
  "$@" python -m pytest ${targets[@]+"${targets[@]}"} ${marker[@]+"${marker[@]}"} \
    ${parallel[@]+"${parallel[@]}"} "${pytest_args[@]+"${pytest_args[@]}"}"
}
# The parallel phase without the right to real-time priority: a process with CAP_SYS_NICE (root)
# loses it with setpriv, any other is held to RLIMIT_RTPRIO 0 by prlimit. The realtime phase's
# normal threads (its probes in Python, which read 1 kHz topics) ahead of the parallel phase's:
# nice -10 where the right to it is there, else the parallel phase at nice 10.
no_realtime=(prlimit --rtprio=0 --)
ahead=()   # at once: the realtime phase's prefix
behind=()  # at once: the parallel phase's, before no_realtime
if (( ($(awk '/^CapEff:/ {print "0x" $2}' /proc/self/status) >> 23) & 1 )); then
  no_realtime=(setpriv --inh-caps -sys_nice --bounding-set -sys_nice -- "${no_realtime[@]}")
  ahead=(nice -n -10)
else
  behind=(nice -n 10)
fi
statuses=()
if (( workers <= 1 )); then
  echo "test.sh: one process (ARASH_TEST_WORKERS=$workers)" >&2
  set +e
  run_phase ""
  statuses+=($?)
  set -e
elif [[ "${ARASH_TEST_PHASES:-one-after-the-other}" != "at-once" ]]; then
  for phase in "not realtime" "realtime"; do
    echo "test.sh: phase '$phase'" >&2
    set +e
    if [[ "$phase" == "not realtime" ]]; then run_phase "$phase" "${no_realtime[@]}"; else run_phase "$phase"; fi
    statuses+=($?)
    set -e
  done
else
  parallel_log="$(mktemp -t arash-parallel-phase.XXXXXX.log)"
  echo "test.sh: phase 'not realtime' (-n $workers --dist loadfile, no real-time priority) in the background: its output at the end, meanwhile in $parallel_log" >&2
  # its own process group (job control), so that a Ctrl-C or a TERM reaches it through the trap
  set -m
  run_phase "not realtime" ${behind[@]+"${behind[@]}"} "${no_realtime[@]}" >"$parallel_log" 2>&1 &
  parallel_pid=$!
  set +m
  trap 'kill -INT -- "-$parallel_pid" 2>/dev/null || true' INT TERM
  echo "test.sh: phase 'realtime' (one process${ahead[*]:+, ${ahead[*]}}) beside it" >&2
  set +e
  run_phase "realtime" ${ahead[@]+"${ahead[@]}"}
  statuses+=($?)
  wait "$parallel_pid"
  parallel_status=$?
  set -e
  trap - INT TERM
  echo "test.sh: ---- phase 'not realtime' (exit $parallel_status) ----" >&2
  cat "$parallel_log"
  statuses=("$parallel_status" "${statuses[@]}")
fi
final=0
collected=0
for status in "${statuses[@]}"; do
  [[ $status -eq 5 ]] && continue  # that phase selected nothing (a -k filter, a file of the other kind)
  collected=1
  [[ $status -ne 0 && $final -eq 0 ]] && final=$status
done
if [[ $collected -eq 0 ]]; then
  # pytest: no tests were collected (e.g. a -k filter that matches nothing). Not a failure of the
  # code, but say so loudly.
  echo "test.sh: pytest collected no tests (exit code 5); treating as success" >&2
  exit 0
fi
exit $final
