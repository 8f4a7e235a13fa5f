#!/usr/bin/env bash
# Installs the real peers ros1_bridge's interop tests compare against (they FAIL under CI=true
# when a peer is missing, and print "skipped: ..." otherwise):
#   * Debian ROS 1: rosbag CLI + Python API, genmsg/genpy, geometry_msgs and nav_msgs for
#     /usr/bin/python3 (md5sums, full definitions, reading and writing bags);
#   * PyPI rosbags for the `python3` on PATH (independent bag reader/writer and md5 oracle).
# Idempotent: does nothing when everything is present. Needs root (apt-get) and the registries.
set -euo pipefail

need_apt=()
/usr/bin/python3 -c 'import rosbag, genpy, genmsg' 2>/dev/null || need_apt+=(ros-core python3-rosbag python3-genpy python3-genmsg)
/usr/bin/python3 -c 'import geometry_msgs.msg, nav_msgs.msg' 2>/dev/null || need_apt+=(python3-geometry-msgs python3-nav-msgs)
command -v rosbag >/dev/null || need_apt+=(python3-rosbag ros-core)
if ((${#need_apt[@]})); then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${need_apt[@]}" >/dev/null
fi

PY=${ROSBAGS_PYTHON:-python3}
if ! "$PY" -c 'import rosbags.rosbag1, rosbags.typesys' 2>/dev/null; then
  "$PY" -m pip install --quiet 'rosbags>=0.10,<0.12'
fi
echo "ros1_bridge test peers ready"
