#!/usr/bin/env bash
# Build the project's environment: a virtual environment at .venv/ in the repository root with the
# pinned packages of ros_ws/requirements.txt, the interface packages of interfaces/ (crtk_msgs,
# tf2_msgs: built with rosidl from the wheels) and the three arash_* packages installed editable.
# Idempotent: it does nothing when .venv is up to date with requirements.txt (a stamp file says so).
# Usage: ros_ws/setup.sh [--force]
set -euo pipefail
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$repo/.venv"
stamp="$venv/.arash-setup-stamp"
# The interface packages: each is built by CMake (rosidl) through scikit-build-core.
interface_packages=(crtk_msgs tf2_msgs)
# The stamp covers what the environment is built from, the native core's and the interface
# packages' sources included (their build folders are not sources).
want="$(cat "$repo/ros_ws/requirements.txt" "$repo/ros_ws/setup.sh" "$repo"/arash_dynamics/setup.py \
  "$repo"/arash_control/setup.py "$repo"/arash_driver/pyproject.toml "$repo"/arash_driver/CMakeLists.txt \
  $(find "$repo/arash_driver/native" "$repo/arash_driver/tools" "$repo/arash_driver/cmake" -type f | LC_ALL=C sort) \
  $(find "$repo/interfaces" -path '*/build' -prune -o -type f -print | LC_ALL=C sort) | sha256sum | cut -d' ' -f1)"

# One set-up at a time: scripts that tests start call this too, and two builds of one package
# into one venv at once break each other. The lock is released when this script exits.
exec 9>"$repo/.setup.lock"
flock 9
if [[ "${1:-}" != "--force" && -f "$stamp" && "$(cat "$stamp")" == "$want" ]]; then
  exit 0
fi

# ROS 2 Jazzy's wheels are built for CPython 3.12 (Ubuntu 24.04's Python).
find_python() {
  local candidate
  for candidate in "${ARASH_PYTHON:-}" python3.12 /root/.pyenv/versions/3.12*/bin/python3.12 \
                   "$HOME"/.pyenv/versions/3.12*/bin/python3.12 /usr/bin/python3.12; do
    [[ -n "$candidate" ]] || continue
    if command -v "$candidate" >/dev/null 2>&1 &&
       "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 12))' 2>/dev/null; then
      command -v "$candidate"
      return 0
    fi
  done
  return 1
}

if [[ ! -x "$venv/bin/python" ]]; then
  python="$(find_python)" || {
    echo "setup: no CPython 3.12 found (ROS 2 Jazzy wheels need it); set ARASH_PYTHON=/path/to/python3.12" >&2
    exit 1
  }
  echo "setup: creating $venv with $python" >&2
  "$python" -m venv "$venv"
fi

# The native core (arash_driver/native) is C++17: a compiler and CMake must be there.
missing=()
command -v c++ >/dev/null 2>&1 || command -v g++ >/dev/null 2>&1 || missing+=("a C++17 compiler (g++ or clang++; Debian/Ubuntu: apt install g++)")
command -v cmake >/dev/null 2>&1 || missing+=("CMake >= 3.18 (Debian/Ubuntu: apt install cmake, or pip install cmake)")
if [[ ${#missing[@]} -gt 0 ]]; then
  printf 'setup: cannot build the native core of arash_driver: missing %s\n' "${missing[@]}" >&2
  exit 1
fi

echo "setup: installing pinned packages (ros_ws/requirements.txt) into .venv" >&2
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$repo/ros_ws/requirements.txt"
echo "setup: installing arash_dynamics, arash_control (editable)" >&2
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check --no-build-isolation --no-deps --config-settings editable_mode=compat \
  -e "$repo/arash_dynamics" -e "$repo/arash_control"
# scikit-build-core compiles the native core (about a minute the first time; later runs rebuild
# only what changed, in arash_driver/build/).
echo "setup: building and installing arash_driver with its native core (editable)" >&2
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check --no-build-isolation --no-deps \
  -e "$repo/arash_driver" || {
  echo "setup: building arash_driver's native core failed; see the compiler messages above" >&2
  exit 1
}
[[ -x "$venv/bin/arash_floor_host" ]] || {
  echo "setup: the benchmark's floor host ($venv/bin/arash_floor_host) was not built; see the messages above" >&2
  exit 1
}
# rosidl generates each interface package's C type support and Python package from its
# definitions (the C++ ones are left out here: interfaces/cmake/ros_wheels.cmake); the wheel
# installs them into the venv's prefix beside the ROS 2 wheels. Rebuilt incrementally in
# interfaces/<pkg>/build/ (about 2 minutes each the first time).
for package in "${interface_packages[@]}"; do
  echo "setup: building and installing the interface package $package (rosidl)" >&2
  "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --no-build-isolation --no-deps \
    "$repo/interfaces/$package" || {
    echo "setup: building the interface package $package failed; see the messages above" >&2
    exit 1
  }
done
"$venv/bin/python" -c 'import rclpy, pinocchio, rosbags, arash_dynamics, arash_driver, arash_driver._native, arash_control, crtk_msgs.msg, tf2_msgs.msg' || {
  echo "setup: the environment does not import; see the messages above" >&2
  exit 1
}
echo "$want" > "$stamp"
echo "setup: done ($venv)" >&2
