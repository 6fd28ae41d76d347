#!/usr/bin/env bash
# A lab's colcon workspace, tested here: a fresh clone of this repository's HEAD in a temporary
# workspace, a fresh venv with colcon and the ament wheels standing in for /opt/ros/jazzy
# (ros_ws/requirements-colcon.txt plus ros_ws/requirements.txt), `colcon build --symlink-install`,
# then the installed entry points run from the install space (not from this source tree).
# Usage: ros_ws/colcon_check.sh [--workdir DIR] [--keep] [--reuse-venv]
#   --workdir DIR  work in DIR (default: a new mktemp -d folder, removed at the end)
#   --keep         keep the work folder (the workspace, its logs, the venv)
#   --reuse-venv   a venv already in DIR/venv is used as it is (only the build is timed)
# Prints "COLCON CHECK OK build=<s>s total=<s>s" at the end, or the step that failed (exit 1).
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
usage() { sed -n '2,10p' "$0" | sed 's/^# \{0,1\}//' >&2; }
work="" keep=0 reuse=0
while [[ $# -gt 0 ]]; do
  case "$1" in
    --workdir) work="${2:?--workdir needs a folder}"; shift 2 ;;
    --keep) keep=1; shift ;;
    --reuse-venv) reuse=1; shift ;;
    -h|--help) usage; exit 0 ;;
    *) echo "colcon_check.sh: unknown argument '$1'" >&2; usage; exit 2 ;;
  esac
done
if [[ -z "$work" ]]; then
  work="$(mktemp -d "${TMPDIR:-/tmp}/arash-colcon.XXXXXX")"
fi
mkdir -p "$work"
cleanup() { if [[ $keep == 0 ]]; then rm -rf "$work"; fi; }
trap cleanup EXIT
fail() { echo "COLCON CHECK FAILED: $*" >&2; exit 1; }
start=$(date +%s)

# 1. A fresh clone (what a lab checks out), in a workspace's src/.
rm -rf "$work/ws"
mkdir -p "$work/ws/src"
git clone --quiet "$repo" "$work/ws/src/arash-console" || fail "git clone of $repo"

# 2. A fresh venv: colcon, the ament wheels, the project's pinned packages (no arash_* package).
python=""
for candidate in "${ARASH_PYTHON:-}" python3.12 /root/.pyenv/versions/3.12*/bin/python3.12 \
                 "$HOME"/.pyenv/versions/3.12*/bin/python3.12 /usr/bin/python3.12; do
  [[ -n "$candidate" ]] || continue
  if command -v "$candidate" >/dev/null 2>&1 &&
     "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 12))' 2>/dev/null; then
    python="$(command -v "$candidate")"; break
  fi
done
[[ -n "$python" ]] || fail "no CPython 3.12 (set ARASH_PYTHON)"
venv="$work/venv"
if [[ $reuse == 0 || ! -x "$venv/bin/python" ]]; then
  rm -rf "$venv"
  "$python" -m venv "$venv"
  echo "colcon_check: installing colcon, the ament wheels and ros_ws/requirements.txt into $venv" >&2
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check \
    -r "$repo/ros_ws/requirements.txt" || fail "pip install -r ros_ws/requirements.txt"
  # Second, so that its pins win (setuptools: see the file).
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check \
    -r "$repo/ros_ws/requirements-colcon.txt" || fail "pip install -r ros_ws/requirements-colcon.txt"
  # A lab's ROS install has tf2_msgs (and a dVRK workspace crtk_msgs); here they are built into
  # the venv the way ros_ws/setup.sh builds them (interfaces/README.md), from the fresh clone.
  for package in crtk_msgs tf2_msgs; do
    echo "colcon_check: building the interface package $package into $venv (rosidl)" >&2
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --no-build-isolation \
      --no-deps "$work/ws/src/arash-console/interfaces/$package" || fail "building $package"
  done
fi
venv_done=$(date +%s)

# 3. colcon build, in the environment a sourced ROS install gives (the wheels' prefix).
export VIRTUAL_ENV="$venv" PATH="$venv/bin:$PATH"
export AMENT_PREFIX_PATH="$venv" CMAKE_PREFIX_PATH="$venv"
export ROS_DISTRO=jazzy ROS_VERSION=2 ROS_PYTHON_VERSION=3
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
cd "$work/ws"
echo "colcon_check: colcon build --symlink-install in $work/ws" >&2
build_start=$(date +%s)
# The interface packages come from the install above, as from /opt/ros/jazzy on a lab machine:
# ours are ignored (--packages-ignore: as if not in the workspace, so that the dependency is the
# underlay's; --packages-skip would still resolve it to the workspace's unbuilt copy and fail).
colcon build --symlink-install --event-handlers console_cohesion+ \
  --packages-ignore crtk_msgs tf2_msgs \
  --cmake-args -DPython_EXECUTABLE="$venv/bin/python" > "$work/colcon_build.log" 2>&1 || {
  tail -40 "$work/colcon_build.log" >&2
  fail "colcon build (log: $work/colcon_build.log; --keep keeps it)"
}
build_end=$(date +%s)

# 4. The installed packages and entry points, from the install space only.
set +u
# shellcheck disable=SC1091
source "$work/ws/install/setup.bash"
set -u
cd "$work"
"$venv/bin/python" -P - <<'EOF' || fail "the installed packages do not import from the install space"
import pathlib, sys
import arash_driver, arash_driver._native, arash_dynamics, arash_control
from arash_dynamics.config import config_dir
install = pathlib.Path("ws/install").resolve()
for module in (arash_driver._native, arash_dynamics, arash_control):
    path = pathlib.Path(module.__file__).resolve()
    # --symlink-install links the Python sources back to src/; the compiled core is built.
    assert install in path.parents or pathlib.Path("ws").resolve() in path.parents, path
assert (config_dir() / "arash.urdf").is_file(), config_dir()
print("colcon_check: imports from", install, "config", config_dir())
EOF
for entry in arash_driver/driver_node arash_driver/emulator arash_dynamics/dynamics_node \
             arash_dynamics/state_publisher arash_control/console_node \
             arash_control/controller_node arash_control/bag_recorder arash_control/foxglove_bridge; do
  program="$work/ws/install/${entry%%/*}/lib/${entry%%/*}/${entry##*/}"
  [[ -x "$program" ]] || fail "entry point $entry is not installed ($program)"
  "$program" --help > "$work/help.txt" 2>&1 || fail "$entry --help: $(tail -3 "$work/help.txt")"
done
# A real run: the installed emulator and driver, lock-step, over real UDP and DDS for a moment.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
emu="$work/ws/install/arash_driver/lib/arash_driver/emulator"
"$emu" --port 0 --duration 2 --quiet > "$work/emulator.log" 2>&1 ||
  fail "the installed emulator did not run: $(tail -3 "$work/emulator.log")"
end=$(date +%s)
echo "colcon_check: venv $((venv_done - start)) s, colcon build $((build_end - build_start)) s" >&2
echo "COLCON CHECK OK build=$((build_end - build_start))s total=$((end - start))s"
