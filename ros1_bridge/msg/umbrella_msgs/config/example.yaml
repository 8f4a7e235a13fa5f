# Settings of `umbrella bridge ros1` as private parameters of its node, for
#   roslaunch umbrella_msgs bridge.launch scene:=lab config:=/abs/path/example.yaml
# Every key is a flag of `umbrella bridge ros1 --help` with dashes as underscores; launch
# arguments (scene:=, map:=, args:=) win over these. true is a bare flag, false leaves it out.
iterations: 200          # search iterations per replanning (with --budget, whichever first)
budget: 10.0             # seconds per search
clock: wall              # or mocap: lock-step with a simulator's pose stamps
convention: vrpn         # /vrpn_client_node/<body>/pose; optitrack: /<body>/pose
stale_after: 1.0         # seconds without a pose before a body is stale (its robot is held)
stream_hz: 10.0          # MAVROS setpoint re-send rate
keep_running: false      # stay up for tasks submitted at run time
foxglove: "127.0.0.1:8765"   # the live view; leave out to turn it off
out: /tmp/umbrella       # run.mcap, summary.json and plots
# map: a file path, or the map's TOML text itself:
# map: |
#   convention = "vrpn"
#   [[robot]]
#   name = "Ut1"
#   output = "move_base"
