#!/usr/bin/env bash
# Build msg_defs/ (the cage_ros_interfaces package) with CMake against the ROS wheels of a
# venv and install it into that venv's prefix, so that `import cage_ros_interfaces.srv`
# works from <venv>/bin/python (with AMENT_PREFIX_PATH containing <venv>).
#
# Usage: scripts/build_interfaces.sh [VENV] [BUILD_DIR]
#   VENV       default: .venv
#   BUILD_DIR  default: VENV/.cage/build/msg_defs (wiped first: a build takes ~15 s)
# CAGE_BUILD_JOBS sets the parallel compile jobs (default 2).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$(cd "${1:-$root/.venv}" && pwd)"
build="${2:-$venv/.cage/build/msg_defs}"
manifest="$venv/.cage/msg_defs_install_manifest.txt"
py="$venv/bin/python"

for tool in cmake make cc c++; do
  command -v "$tool" >/dev/null || { echo "[interfaces] '$tool' not found: install cmake, make, gcc and g++ (Debian: apt-get install cmake build-essential)" >&2; exit 1; }
done

rm -rf "$build"
mkdir -p "$build"
# Build against the venv's wheels only, even from a shell that has sourced another ROS.
export AMENT_PREFIX_PATH="$venv" CMAKE_PREFIX_PATH="$venv"
unset PYTHONPATH
cmake -S "$root/msg_defs" -B "$build" \
  -DCMAKE_BUILD_TYPE=Release \
  -DCMAKE_PREFIX_PATH="$venv" \
  -DCMAKE_INSTALL_PREFIX="$venv" \
  -DPython3_EXECUTABLE="$py" \
  -DBUILD_TESTING=OFF
cmake --build "$build" --parallel "${CAGE_BUILD_JOBS:-2}"
# The new build is good: remove what the previous one installed (a deleted .msg must not
# linger in the venv), then install.
if [ -f "$manifest" ]; then
  while IFS= read -r f; do
    case "$f" in "$venv"/*) rm -f -- "$f" ;; esac
  done < "$manifest"
  rm -f "$manifest"
fi
cmake --install "$build"
cp "$build/install_manifest.txt" "$manifest"
echo "[interfaces] installed cage_ros_interfaces into $venv"
