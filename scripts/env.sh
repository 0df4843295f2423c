# shellcheck shell=bash
# The environment every cage_ros process runs with (the Makefile sources this too).
#
#   source scripts/env.sh        # from the repository root, in bash or zsh
#
# Puts .venv/bin first on PATH (like `activate`), makes the venv prefix an ament prefix
# (so ament_index finds the message packages, cage_ros_interfaces and cage_ros), keeps DDS
# discovery on this machine, and selects Fast DDS, the middleware the wheels ship.
# Safe to source more than once. Set CAGE_ROS_VENV to use another venv.

if [ -n "${BASH_VERSION:-}" ]; then
  _cage_env_file="${BASH_SOURCE[0]}"
elif [ -n "${ZSH_VERSION:-}" ]; then
  eval '_cage_env_file="${(%):-%x}"'
else
  _cage_env_file="${CAGE_ROS_ROOT:-.}/scripts/env.sh"
fi
CAGE_ROS_ROOT="$(cd "$(dirname "$_cage_env_file")/.." && pwd)"
export CAGE_ROS_ROOT
export CAGE_ROS_VENV="${CAGE_ROS_VENV:-$CAGE_ROS_ROOT/.venv}"
unset _cage_env_file

# Prepend a directory to a colon-separated variable unless it is already there.
_cage_prepend() {
  eval "_cage_cur=\"\${$1:-}\""
  case ":${_cage_cur}:" in
    *":$2:"*) ;;
    *) eval "export $1=\"\$2\${_cage_cur:+:\$_cage_cur}\"" ;;
  esac
  unset _cage_cur
}

export VIRTUAL_ENV="$CAGE_ROS_VENV"
_cage_prepend PATH "$CAGE_ROS_VENV/bin"
# ament_index_python / rclpy look packages up under every prefix of AMENT_PREFIX_PATH; the
# wheels and `make setup` install everything (cage_ros_interfaces included) into the venv.
_cage_prepend AMENT_PREFIX_PATH "$CAGE_ROS_VENV"
# The interface libraries live in <venv>/lib. The ros-wheels-bootstrapper .pth re-executes
# each venv interpreter with this set anyway; exporting it also serves non-Python tools.
_cage_prepend LD_LIBRARY_PATH "$CAGE_ROS_VENV/lib"

# DDS discovery stays on this machine (OFF, for single-process tests, is kept).
if [ "${ROS_AUTOMATIC_DISCOVERY_RANGE:-}" != "OFF" ]; then
  export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
fi
# Fast DDS is the middleware the wheels provide; keep another choice only if it is installed.
if [ -z "${RMW_IMPLEMENTATION:-}" ] \
   || [ ! -e "$CAGE_ROS_VENV/share/ament_index/resource_index/packages/${RMW_IMPLEMENTATION}" ]; then
  export RMW_IMPLEMENTATION=rmw_fastrtps_cpp
fi
# ROS_DOMAIN_ID is left as it is (unset: 0); `make test` and test/conftest.py pick a private one.
unset -f _cage_prepend
