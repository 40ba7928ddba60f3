#!/usr/bin/env bash
# Set up everything politof_node needs on a Debian 12 machine, idempotently:
#   1. Debian's ROS 1 packages (apt), once;
#   2. a virtual environment from Debian's python3 that also sees those packages;
#   3. a catkin workspace in .ws/ whose src/ links to this checkout, built with that venv.
# Each step leaves a stamp and is skipped when its inputs have not changed, so a second run
# takes about a second.  Override locations with POLITOF_VENV / POLITOF_WS.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${POLITOF_VENV:-$here/.venv}"
ws="${POLITOF_WS:-$here/.ws}"
stamp_dir="$here/.setup-stamps"
mkdir -p "$stamp_dir"

log() { printf '[setup] %s\n' "$*" >&2; }
sudo_() { if [ "$(id -u)" -eq 0 ]; then "$@"; else sudo "$@"; fi; }

apt_packages=(
  ros-core catkin python3-catkin-pkg ros-message-generation ros-message-runtime
  python3-rospy python3-rosbag python3-roslaunch python3-rostopic python3-rostest
  python3-genpy python3-genmsg ros-std-msgs ros-sensor-msgs ros-geometry-msgs
  libstd-msgs-dev libsensor-msgs-dev python3-std-msgs python3-sensor-msgs
  python3-geometry-msgs python3-tf2-ros python3-diagnostic-msgs python3-diagnostic-updater
  python3-yaml libusb-1.0-0 libgl1 libgomp1 ros-diagnostic-msgs python3-rosservice
  python3-tf2-msgs ros-tf2-msgs python3-rosgraph python3-rosnode
  python3-dynamic-reconfigure libdynamic-reconfigure-config-init-mutex-dev
  rviz xvfb xauth x11-apps imagemagick libvulkan1 mesa-vulkan-drivers
)
apt_key="$(printf '%s\n' "${apt_packages[@]}" | sha1sum | cut -c1-12)"
if [ ! -f "$stamp_dir/apt-$apt_key" ] || ! command -v roscore >/dev/null; then
  missing=()
  for p in "${apt_packages[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || missing+=("$p")
  done
  if [ "${#missing[@]}" -gt 0 ]; then
    log "apt: installing ${#missing[@]} Debian packages"
    export DEBIAN_FRONTEND=noninteractive
    sudo_ apt-get update -qq
    sudo_ apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  fi
  touch "$stamp_dir/apt-$apt_key"
fi

# requirements.txt, then requirements-test.txt (third-party clients the tests run against)
req="$here/requirements.txt"
req_test="$here/requirements-test.txt"
req_key="$(cat "$req" "$req_test" | sha1sum | cut -c1-12)"
if [ ! -x "$venv/bin/python" ] || [ ! -f "$stamp_dir/pip-$req_key" ]; then
  if [ ! -x "$venv/bin/python" ]; then
    log "venv: creating $venv from Debian's /usr/bin/python3"
    /usr/bin/python3 -m venv --system-site-packages "$venv"
  fi
  log "pip: installing requirements.txt and requirements-test.txt"
  "$venv/bin/python" -m pip install -q --disable-pip-version-check -r "$req" -r "$req_test"
  touch "$stamp_dir/pip-$req_key"
fi

# The repo on the venv's path (a .pth, not pip install -e: setup.py belongs to catkin) and
# the `politof` command in the venv's bin/.
site="$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
echo "$here" > "$site/politof_node_repo.pth"
cat > "$venv/bin/politof" <<WRAP
#!$venv/bin/python
import sys
from politof_node.cli import main
sys.exit(main())
WRAP
chmod +x "$venv/bin/politof"

# catkin workspace: rebuilt when package metadata, messages, services, the dynamic_reconfigure
# cfg/ or scripts change.
build_key="$(cd "$here" && find package.xml CMakeLists.txt setup.py msg srv cfg scripts -type f \
  2>/dev/null | sort | xargs cat | sha1sum | cut -c1-12)"
if [ ! -f "$ws/devel/setup.bash" ] || [ ! -f "$stamp_dir/catkin-$build_key" ]; then
  log "catkin: building workspace $ws"
  mkdir -p "$ws/src"
  ln -sfn "$here" "$ws/src/politof_node"
  # --force-cmake: the globs over msg/, srv/ and scripts/ are evaluated at configure time
  ( cd "$ws" && catkin_make --force-cmake -DPYTHON_EXECUTABLE="$venv/bin/python" -DCMAKE_BUILD_TYPE=Release \
      >"$stamp_dir/catkin.log" 2>&1 ) || { tail -40 "$stamp_dir/catkin.log" >&2; exit 1; }
  rm -f "$stamp_dir"/catkin-*
  touch "$stamp_dir/catkin-$build_key"
fi
log "ready: venv $venv, workspace $ws"
