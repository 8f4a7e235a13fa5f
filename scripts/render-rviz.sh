#!/usr/bin/env bash
# Renders rviz's view of a live `umbrella bridge ros1` run on the lab scene to a PNG (the
# README's figure), outside CI:
#
#   scripts/render-rviz.sh [OUT.png]        (default docs/figures/rviz-lab.png)
#
# Installs Debian rviz, xvfb and imagemagick when missing (apt-get, needs root), then starts a
# rosmaster, Xvfb, rviz with ros1_bridge/msg/umbrella_msgs/rviz/umbrella.rviz, the bridge through
# `roslaunch umbrella_msgs bridge.launch` (mocap clock) and the rospy lab world of the tests
# (tests/py/ros1_world.py), which pauses at mission time $AT s (default 12: the robots on their way, their goals ahead) while the window is
# grabbed. The binary is $UMBRELLA_BIN, else `umbrella` on PATH, else the cargo build's.
# Needs the rospy test peers (scripts/install-test-deps.sh). Look at the PNG before committing.
set -euo pipefail

ROOT=$(cd "$(dirname "$0")/.." && pwd)
OUT=$(realpath -m "${1:-$ROOT/docs/figures/rviz-lab.png}")
AT=${AT:-12}
TARGET=${CARGO_TARGET_DIR:-$ROOT/target}
BIN=${UMBRELLA_BIN:-$(command -v umbrella || true)}
for b in "$TARGET/release/umbrella" "$TARGET/debug/umbrella"; do
  [ -n "$BIN" ] || { [ -x "$b" ] && BIN=$b; } || true
done
[ -x "$BIN" ] || { echo "render-rviz: no umbrella binary: set UMBRELLA_BIN or run cargo build" >&2; exit 2; }

missing=()
for p in rviz xvfb imagemagick libgl1-mesa-dri; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "render-rviz: installing ${missing[*]}" >&2
  apt-get install -y --no-install-recommends "${missing[@]}" >/dev/null
fi

tmp=$(mktemp -d)
pids=()
launch=
cleanup() {
  exec 2>/dev/null  # rviz aborts on SIGINT; bash would report it
  # roslaunch first, as Ctrl-C would (the world still runs, so the bridge reaches its next
  # step and stops); then the rest.
  if [ -n "$launch" ] && kill -INT "$launch" 2>/dev/null; then
    for _ in $(seq 200); do kill -0 "$launch" 2>/dev/null || break; sleep 0.1; done
  fi
  for p in "${pids[@]}"; do kill -INT "$p" 2>/dev/null || true; done
  sleep 1
  for p in "${pids[@]}" $launch; do kill -KILL "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
  rm -rf "$tmp"
}
trap cleanup EXIT

port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
export ROS_HOME=$tmp/ros_home ROS_LOG_DIR=$tmp/ros_home/log ROS_HOSTNAME=127.0.0.1
export ROS_MASTER_URI=http://127.0.0.1:$port/ ROS_PACKAGE_PATH=$ROOT/ros1_bridge/msg
export PYTHONUNBUFFERED=1 LIBGL_ALWAYS_SOFTWARE=1
mkdir -p "$ROS_LOG_DIR" "$(dirname "$OUT")"

/usr/bin/rosmaster --core -p "$port" >"$tmp/master.log" 2>&1 & pids+=($!)
display=:$((port % 1000 + 100))
Xvfb "$display" -screen 0 1100x720x24 -nolisten tcp >"$tmp/xvfb.log" 2>&1 & pids+=($!)
export DISPLAY=$display
for _ in $(seq 100); do
  python3 -c "import xmlrpc.client as x; x.ServerProxy('$ROS_MASTER_URI').getPid('/r')" 2>/dev/null && break
  sleep 0.1
done

/usr/bin/rviz -d "$ROOT/ros1_bridge/msg/umbrella_msgs/rviz/umbrella.rviz" >"$tmp/rviz.log" 2>&1 & pids+=($!)

cat >"$tmp/map.toml" <<'EOF'
convention = "vrpn"
[[body]]
robot = "Ut1"
[[body]]
robot = "Ut2"
[[body]]
robot = "Ui1"
[[body]]
robot = "Ui2"
[[body]]
name = "ugv_a1"
target = "a1"
[[body]]
topic = "/a2_ugv/odom"
type = "odometry"
target = "a2"
EOF
printf 'clock: mocap\niterations: 30\nidle_timeout: 120.0\nout: %s\n' "$tmp/out" >"$tmp/umbrella.yaml"
/usr/bin/roslaunch umbrella_msgs bridge.launch scene:=lab bin:="$BIN" \
  map:="$tmp/map.toml" config:="$tmp/umbrella.yaml" >"$tmp/launch.log" 2>&1 & launch=$!

python3 - "$ROOT" "$tmp" "$AT" >"$tmp/world.json" <<'EOF'
import json, sys, time
root, tmp, at = sys.argv[1], sys.argv[2], float(sys.argv[3])
bodies = [{"topic": "/vrpn_client_node/%s/pose" % n, "type": "pose", "name": n}
          for n in ("Ut1", "Ut2", "Ui1", "Ui2")]
bodies += [{"topic": "/vrpn_client_node/ugv_a1/pose", "type": "pose", "name": "a1"},
           {"topic": "/a2_ugv/odom", "type": "odometry", "name": "a2"}]
robots = {n: {"goal": "/%s/move_base_simple/goal" % n, "dispatch": "/%s/umbrella/dispatch" % n}
          for n in ("Ut1", "Ut2", "Ui1", "Ui2")}
print(json.dumps({
    "scene": root + "/planner/scenes/lab.toml", "msg_dir": root + "/ros1_bridge/msg/umbrella_msgs",
    "gen_dir": tmp + "/py", "bodies": bodies, "robots": robots, "node": "/umbrella",
    "t0": float(int(time.time())), "pose_subscribers": 1, "first_wait": 120.0,
    "step_wait": 2.0, "retries": 2, "max_steps": 100000,
    "pause_at": [at], "resume_file": tmp + "/resume"}))
EOF
# rviz and the bridge subscribed before the world's first pose (getSystemState).
python3 - <<'EOF' || { echo "render-rviz: rviz or the bridge did not subscribe" >&2; tail -5 "$tmp"/*.log >&2; exit 1; }
import os, time, xmlrpc.client
master = xmlrpc.client.ServerProxy(os.environ["ROS_MASTER_URI"])
def subscribers(topic):
    return next((n for t, n in master.getSystemState("/r")[2][1] if t == topic), [])
end = time.time() + 120
while time.time() < end:
    if any(n.startswith("/rviz") for n in subscribers("/umbrella/markers")) and \
            "/umbrella" in subscribers("/vrpn_client_node/Ut1/pose"):
        break
    time.sleep(0.2)
else:
    raise SystemExit(1)
EOF
/usr/bin/python3 "$ROOT/tests/py/ros1_world.py" "$(cat "$tmp/world.json")" >"$tmp/world.log" 2>&1 & pids+=($!)

# Wait for the pause (the world has stepped to $AT s on the bridge's /diagnostics), let rviz
# draw the latched markers and last poses, grab the screen.
for _ in $(seq 1200); do
  grep -q '"ev": "pause"' "$tmp/world.log" && break
  if ! kill -0 "${pids[-1]}" 2>/dev/null; then
    echo "render-rviz: the world ended early" >&2
    tail -20 "$tmp/world.log" "$tmp/launch.log" >&2
    exit 1
  fi
  sleep 0.1
done
grep -q '"ev": "pause"' "$tmp/world.log" || { tail -20 "$tmp/launch.log" >&2; exit 1; }
sleep "${SETTLE:-4}"
import -display "$display" -window root "$tmp/shot.png"
convert "$tmp/shot.png" -strip -colors 128 "PNG8:$OUT"
touch "$tmp/resume.0"
echo "render-rviz: wrote $OUT ($(stat -c %s "$OUT") bytes) at mission time $AT s" >&2
if [ -n "${KEEP_LOGS:-}" ]; then cp -r "$tmp" "$KEEP_LOGS"; fi
