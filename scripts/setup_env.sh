#!/usr/bin/env bash
# Set up everything cage_ros needs, idempotently; `make setup` (and so `make test`,
# `make demo`) runs this. On a fresh machine it creates .venv/ with Python 3.11, installs
# requirements.lock, builds and installs msg_defs (cage_ros_interfaces) into the venv,
# installs cage_ros editable and registers it in the venv's ament index (copies of package.xml,
# launch/, config/, rviz/ in .venv/share/cage_ros). Each expensive
# step keeps a stamp (a hash of its inputs) in .venv/.cage/stamps/ and is skipped while its
# inputs and outputs are unchanged, so a re-run takes about a second.
#
# Environment: PYTHON (interpreter for a new venv; default python3.11), CAGE_ROS_VENV
# (default .venv), CAGE_BUILD_JOBS (default 2), CAGE_SETUP_FORCE=1 (ignore the stamps).
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${CAGE_ROS_VENV:-$root/.venv}"
state="$venv/.cage"
stamps="$state/stamps"
logs="$state/logs"
steps=6
t_start=$(date +%s)

say() { echo "[setup] $*"; }

# fail STEP NAME REASON [LOG]: say which step failed and why, show the log's tail, exit 1.
fail() {
  echo "[setup] step $1/$steps ($2) failed: $3" >&2
  if [ -n "${4:-}" ] && [ -f "$4" ]; then
    echo "[setup] ---- last lines of $4 ----" >&2
    tail -n 25 "$4" >&2
    echo "[setup] ---- full log: $4 ----" >&2
  fi
  exit 1
}

# apt_install LOG PKG...: as root with apt-get (a fresh CI machine), install Debian packages.
apt_install() {
  local log="$1"; shift
  [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null || return 1
  say "installing Debian packages: $* (log: $log)"
  mkdir -p "$(dirname "$log")"
  { DEBIAN_FRONTEND=noninteractive apt-get update -q \
      && DEBIAN_FRONTEND=noninteractive apt-get install -y -q "$@"; } > "$log" 2>&1
}

hash_files() { (cd "$root" && sha256sum -- "$@") | sha256sum | cut -c1-64; }
stamp_ok() { [ -z "${CAGE_SETUP_FORCE:-}" ] && [ -f "$stamps/$1" ] && [ "$(cat "$stamps/$1")" = "$2" ]; }
stamp_set() { mkdir -p "$stamps"; echo "$2" > "$stamps/$1"; }

# ---- 1. the virtual environment ---------------------------------------------------------
step=1; name="virtual environment"
if [ ! -x "$venv/bin/python" ]; then
  python="${PYTHON:-}"
  if [ -z "$python" ]; then
    for candidate in python3.11 python3; do
      if command -v "$candidate" >/dev/null \
         && "$candidate" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then
        python="$candidate"; break
      fi
    done
  fi
  if [ -z "$python" ] && apt_install "/tmp/cage_ros_apt_python.log" python3.11 python3.11-venv python3.11-dev \
     && command -v python3.11 >/dev/null; then
    python=python3.11
  fi
  [ -n "$python" ] || fail $step "$name" "no Python 3.11 found (the ROS Jazzy wheels are built for CPython 3.11); install it or set PYTHON=/path/to/python3.11"
  say "step $step/$steps: creating $venv with $python"
  mkdir -p "$(dirname "$venv")"
  "$python" -m venv "$venv" || fail $step "$name" "'$python -m venv $venv' failed (Debian: apt-get install python3.11-venv)"
else
  say "step $step/$steps: $venv: present"
fi
"$venv/bin/python" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null \
  || fail $step "$name" "$venv/bin/python is not Python 3.11: remove $venv (make distclean) and run again"
mkdir -p "$stamps" "$logs"

# One set-up at a time per venv (the lead, helpers and CI may share it).
if command -v flock >/dev/null; then
  exec 9>"$state/setup.lock"
  flock 9
fi

# ---- 2. pinned packages -----------------------------------------------------------------
step=2; name="pinned packages"
key="$(hash_files requirements.lock)-$("$venv/bin/python" -c 'import sys; print(sys.version.split()[0])')"
if stamp_ok packages "$key"; then
  say "step $step/$steps: packages from requirements.lock: up to date"
else
  say "step $step/$steps: installing requirements.lock into $venv (log: $logs/packages.log)"
  "$venv/bin/python" -m pip install --no-input --disable-pip-version-check \
      -r "$root/requirements.lock" > "$logs/packages.log" 2>&1 \
    || fail $step "$name" "pip could not install requirements.lock (network, or a pin that this machine cannot satisfy)" "$logs/packages.log"
  stamp_set packages "$key"
  rm -f "$stamps/msg_defs" "$stamps/cage_ros"   # new wheels: rebuild what builds on them
fi

# ---- 3. msg_defs -> cage_ros_interfaces ---------------------------------------------------
step=3; name="building msg_defs"
key="$(hash_files requirements.lock scripts/build_interfaces.sh \
        $(cd "$root" && find msg_defs -type f -not -name '*.pyc' | LC_ALL=C sort))"
site="$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
if stamp_ok msg_defs "$key" && [ -f "$venv/share/cage_ros_interfaces/package.xml" ] \
   && [ -d "$site/cage_ros_interfaces/srv" ]; then
  say "step $step/$steps: cage_ros_interfaces: up to date"
else
  missing=""
  for tool in cmake make cc c++; do command -v "$tool" >/dev/null || missing="$missing $tool"; done
  if [ -n "$missing" ]; then
    apt_install "$logs/apt.log" cmake make gcc g++ \
      || fail $step "$name" "missing build tools:$missing (Debian: apt-get install cmake make gcc g++)" "$logs/apt.log"
  fi
  say "step $step/$steps: building msg_defs into $venv (log: $logs/msg_defs.log)"
  "$root/scripts/build_interfaces.sh" "$venv" > "$logs/msg_defs.log" 2>&1 \
    || fail $step "$name" "CMake/rosidl could not build or install cage_ros_interfaces" "$logs/msg_defs.log"
  stamp_set msg_defs "$key"
fi

# ---- 4. cage_ros, editable ----------------------------------------------------------------
step=4; name="installing cage_ros"
key="$(hash_files requirements.lock setup.py setup.cfg package.xml cage_ros/engine/_kernels.c)"
if stamp_ok cage_ros "$key" && [ -x "$venv/bin/cage-ros" ] && [ -x "$venv/bin/cage_node" ]; then
  say "step $step/$steps: cage_ros (editable): up to date"
else
  say "step $step/$steps: pip install -e . (log: $logs/cage_ros.log)"
  # PEP 660 editable install: pip writes the console scripts to $venv/bin. (The legacy
  # `setup.py develop` path would obey setup.cfg's ROS layout and put them in lib/cage_ros.)
  (cd "$root" && "$venv/bin/python" -m pip install --no-input --disable-pip-version-check \
      --no-deps --no-build-isolation --use-pep517 -e .) > "$logs/cage_ros.log" 2>&1 \
    || fail $step "$name" "pip install -e . failed" "$logs/cage_ros.log"
  for exe in cage-ros cage_node; do
    [ -x "$venv/bin/$exe" ] || fail $step "$name" "console script $venv/bin/$exe is missing after pip install -e ." "$logs/cage_ros.log"
  done
  stamp_set cage_ros "$key"
fi

# ---- 5. the ament index (cheap, always) -----------------------------------------------------
step=5; name="ament index"
# What colcon/setup.py installs as data_files (package.xml, launch/, config/, rviz/), as
# copies: ros2launch finds `ros2 launch cage_ros cage.launch.py` by walking the share folder
# with os.walk, which does not enter linked folders.  The copies are refreshed by every
# `make setup` (and so `make test`, `make demo`): after editing launch/, config/ or rviz/,
# run it again.  A new folder is filled first and then swapped in, so an older layout (linked
# folders) is replaced, never written through.
{
  share="$venv/share"
  dest="$share/cage_ros"
  mkdir -p "$share/ament_index/resource_index/packages"
  cp "$root/resource/cage_ros" "$share/ament_index/resource_index/packages/cage_ros"
  rm -rf "$dest.new"
  mkdir -p "$dest.new"
  cp "$root/package.xml" "$dest.new/package.xml"
  for d in launch config rviz; do
    if [ -d "$root/$d" ]; then cp -RL "$root/$d" "$dest.new/$d"; fi
  done
  find "$dest.new" -name __pycache__ -type d -prune -exec rm -rf {} +
  rm -rf "$dest"
  mv "$dest.new" "$dest"
  # ROS layout of executables (<prefix>/lib/<package>/<exe>), as `ros2 run` and launch_ros
  # expect: copies of the console scripts (they name the venv's interpreter).
  rm -rf "$venv/lib/cage_ros"
  mkdir -p "$venv/lib/cage_ros"
  for exe in cage-ros cage_node; do cp -L "$venv/bin/$exe" "$venv/lib/cage_ros/$exe"; done
} || fail $step "$name" "could not write into $venv/share"
say "step $step/$steps: ament index: cage_ros registered in $venv/share (files copied)"

# ---- 6. check -------------------------------------------------------------------------------
step=6; name="check"
# shellcheck source=scripts/env.sh
CAGE_ROS_VENV="$venv" source "$root/scripts/env.sh"
check_out="$(cd "$root" && ROS_AUTOMATIC_DISCOVERY_RANGE=OFF "$venv/bin/python" - 2>&1 <<'PY'
import importlib
for mod in ("rclpy", "cage_ros_interfaces.msg", "cage_ros_interfaces.srv", "cage_ros"):
    importlib.import_module(mod)
from ament_index_python.packages import get_package_share_directory
for pkg in ("cage_ros", "cage_ros_interfaces"):
    get_package_share_directory(pkg)
PY
)" || {
  rm -f "$stamps/msg_defs" "$stamps/cage_ros"
  echo "$check_out" > "$logs/check.log"
  fail $step "$name" "the installed packages do not import (stamps cleared: run again to rebuild)" "$logs/check.log"
}
say "step $step/$steps: rclpy, cage_ros_interfaces and cage_ros import: ok ($(( $(date +%s) - t_start )) s)"
