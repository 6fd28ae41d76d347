# Source this file (bash) to use the project's environment in a shell:  source ros_ws/env.sh
# It activates .venv and exports what ROS 2 tools expect. It does not build anything: run
# ros_ws/setup.sh first (demo.sh and test.sh do that for you).
# With an apt install of ROS 2 Jazzy instead, see README.md ("Using an installed ROS 2 Jazzy").
_arash_repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if [[ ! -x "$_arash_repo/.venv/bin/python" ]]; then
  echo "env.sh: $_arash_repo/.venv is missing: run ros_ws/setup.sh" >&2
  return 1 2>/dev/null || exit 1
fi
export VIRTUAL_ENV="$_arash_repo/.venv"
case ":$PATH:" in *":$VIRTUAL_ENV/bin:"*) ;; *) export PATH="$VIRTUAL_ENV/bin:$PATH" ;; esac
export ARASH_REPO="$_arash_repo"
export ROS_DISTRO=jazzy
export ROS_VERSION=2
export ROS_PYTHON_VERSION=3
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
# The wheels install their ament index under the venv's share/: ament_index_python finds it here.
case ":${AMENT_PREFIX_PATH:-}:" in
  *":$VIRTUAL_ENV:"*) ;;
  *) export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;
esac
export PYTHONUNBUFFERED=1
unset _arash_repo
