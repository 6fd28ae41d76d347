#!/usr/bin/env bash
# The lint gate, then the whole test suite (sets up .venv first if needed). Extra arguments go to pytest,
# e.g. ros_ws/test.sh -k protocol -x, or ros_ws/test.sh test/native/test_protocol.py (then only those files)
#   ros_ws/test.sh --fast [pytest args]   the fast tier: every test not marked `slow` (the pure and
#                                         lock-step ones), under 2 minutes; the full suite is the CI gate
#   ARASH_TEST_WORKERS=1 ros_ws/test.sh   one process (default: the `realtime` tests alone after the
#                                         others, one worker per CPU)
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
# Two phases (issue 26: the suite's length): every test not marked `realtime` first, one pytest
# worker per CPU (pytest-xdist, a test file per worker at a time, each worker in a DDS domain of
# its own: test/conftest.py), then the `realtime` ones in one process, placed off the board's CPU,
# with nothing of the suite beside them. ARASH_TEST_WORKERS=1 runs it all in one process.
workers="${ARASH_TEST_WORKERS:-$(nproc)}"
only="${tier[1]:-}"  # the tier's marker expression, "" for the full suite
if (( workers > 1 )); then
  phases=("not realtime" "realtime")
else
  phases=("")
fi
final=0
collected=0
for phase in "${phases[@]}"; do
  expression="$phase"
  [[ -n "$only" ]] && expression="${expression:+$expression and }$only"
  marker=()
  [[ -n "$expression" ]] && marker=(-m "$expression")
  parallel=()
  if [[ "$phase" == "not realtime" ]]; then
    parallel=(-n "$workers" --dist loadfile)
  fi
  echo "test.sh: phase '${phase:-all}'${parallel[*]:+ (${parallel[*]})}" >&2
  set +e
  python -m pytest ${targets[@]+"${targets[@]}"} ${marker[@]+"${marker[@]}"} ${parallel[@]+"${parallel[@]}"} "$@"
  status=$?
  set -e
  if [[ $status -eq 5 ]]; then
    continue  # this phase selected nothing (a -k filter, a file of the other kind)
  fi
  collected=1
  [[ $status -ne 0 ]] && final=$status
done
if [[ $collected -eq 0 ]]; then
  # pytest: no tests were collected (e.g. a -k filter that matches nothing). Not a failure of the
  # code, but say so loudly.
  echo "test.sh: pytest collected no tests (exit code 5); treating as success" >&2
  exit 0
fi
exit $final
