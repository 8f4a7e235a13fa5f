#!/usr/bin/env bash
# Installs, idempotently, what the test suite talks to: the real peers (ROS 1 master and rospy,
# official LCM tools, Mesa lavapipe for wgpu, lbt as an LTL oracle) and the Python readers
# (lcm, mcap, rosbags), websocket clients for the Foxglove live view (Python, and the official
# JavaScript one under node) and GNU parallel for the sharded sweep. Safe to run again: already-present packages are skipped.
set -euo pipefail

APT_PACKAGES=(
  ros-core python3-rosbag python3-rospy python3-rostopic  # ROS 1: rosmaster, rospy, rostopic, rosbag
  python3-genpy python3-genmsg python3-geometry-msgs python3-nav-msgs ros-geometry-msgs ros-nav-msgs ros-std-msgs
  python3-visualization-msgs python3-diagnostic-msgs                  # rospy peer of bridge ros1 (markers, /diagnostics)
  python3-actionlib python3-move-base-msgs                            # rospy move_base action server (bridge ros1 outputs)
  python3-roslaunch                                                   # roslaunch of the catkin package's bridge.launch
  liblcm-bin                                              # official LCM: lcm-gen, lcm-logger
  mesa-vulkan-drivers libvulkan1                          # lavapipe Vulkan device for wgpu
  lbt                                                     # LTL -> Büchi translator, test oracle
  cmake libclang-dev                                      # build HiGHS for the MILP baseline (--features milp)
  parallel                                                # GNU parallel: the README's sharded sweep, tested
)
PIP_PACKAGES=(lcm mcap mcap-ros1-support rosbags jsonschema websockets)

missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "installing Debian packages: ${missing[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

pip_missing=()
for p in "${PIP_PACKAGES[@]}"; do
  python3 -m pip show -q "$p" >/dev/null 2>&1 || pip_missing+=("$p")
done
if [ ${#pip_missing[@]} -gt 0 ]; then
  echo "installing Python packages: ${pip_missing[*]}"
  python3 -m pip install -q --disable-pip-version-check "${pip_missing[@]}"
fi
# The official JavaScript client of the Foxglove WebSocket protocol, pinned by tests/js's lock
# file (the live view's `foxglove.websocket.v1` test). Reinstalled only when the lock changes.
# node and npm come with these machines; Debian's packages stand in where they are missing.
if ! command -v npm >/dev/null 2>&1; then
  echo "installing Debian packages: nodejs npm"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends nodejs npm >/dev/null
fi
js_dir="$(dirname "$0")/../tests/js"
if ! cmp -s "$js_dir/package-lock.json" "$js_dir/node_modules/.installed-lock.json" 2>/dev/null; then
  echo "installing npm packages of tests/js"
  (cd "$js_dir" && npm ci --no-audit --no-fund --silent && cp package-lock.json node_modules/.installed-lock.json)
fi
# ROS 1 message modules for /usr/bin/python3 and rosbags (the ros1_bridge md5/bag oracles).
bash "$(dirname "$0")/../ros1_bridge/scripts/install-test-peers.sh"
echo "test dependencies present"
