#!/usr/bin/env python3
"""The simulated lab over real ROS 1 (rospy), for `umbrella bridge ros1`'s end-to-end test.

    ros1_world.py CONFIG_JSON        (ROS_MASTER_URI in the environment)
    ros1_world.py --gen MSG_DIR GEN_DIR      only generate the umbrella_msgs modules

Generates the umbrella_msgs Python modules from the repo's .msg/.srv files with Debian's genpy
(as a rospy user would), joins the graph as /umbrella_world and plays the world of sim_world.py
(beside this file): mocap poses for every mapped body (geometry_msgs/PoseStamped or
nav_msgs/Odometry) stamped t0 + k dt; a step is done when the bridge's /diagnostics carries that
stamp and every dispatch and goal it announced has arrived; each robot flies toward its latest
move_base_simple/goal.

CONFIG_JSON: the world's keys (sim_world.py: scene, first_wait, step_wait (default 2),
retries (default 2), max_steps, and the faults), and:
  msg_dir     ros1_bridge/msg/umbrella_msgs
  gen_dir     where to generate the Python modules
  bodies      [{"topic": str, "type": "pose"|"odometry", "name": robot or target}]
  robots      {"<robot>": {"goal": topic, "dispatch": topic}}
  node        the bridge's node name (/umbrella)
  t0          first stamp, seconds
  calls       [{"at": s, "service": "submit_task"|"cancel_task"|"list_tasks", ...args}]
  topic_msgs  [{"at": s, "topic": str, "data": str}]: std_msgs/String messages to publish
  pose_subscribers  connections each pose publisher waits for (the bridge, a recorder)
  junk_every  every this many steps, connect to the bridge's TCPROS and XML-RPC ports and send
              garbage

Prints JSON lines ("dispatch", "call", "event", "topic_msg", and the world's), then a
"summary", then DONE.
"""

import json
import os
import socket
import subprocess
import sys
import threading
import time
import types

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import sim_world  # noqa: E402
from sim_world import Schedule, out  # noqa: E402


def generate(msg_dir, gen_dir):
    inc = ["-Iumbrella_msgs:%s/msg" % msg_dir, "-Igeometry_msgs:/usr/share/geometry_msgs/msg",
           "-Istd_msgs:/usr/share/std_msgs/msg"]
    pkg = os.path.join(gen_dir, "umbrella_msgs")
    for kind, tool in (("msg", "genmsg_py.py"), ("srv", "gensrv_py.py")):
        files = sorted(os.path.join(msg_dir, kind, f) for f in os.listdir(os.path.join(msg_dir, kind)))
        subprocess.check_call([sys.executable, "/usr/lib/genpy/" + tool, "-p", "umbrella_msgs",
                               "-o", os.path.join(pkg, kind)] + inc + files)
        subprocess.check_call([sys.executable, "/usr/lib/genpy/" + tool, "--initpy", "-p",
                               "umbrella_msgs", "-o", os.path.join(pkg, kind)])
    open(os.path.join(pkg, "__init__.py"), "w").close()
    sys.path.insert(0, gen_dir)


def main():
    if sys.argv[1] == "--gen":
        generate(sys.argv[2], sys.argv[3])
        return
    cfg = json.loads(sys.argv[1])
    generate(cfg["msg_dir"], cfg["gen_dir"])
    import rospy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from std_msgs.msg import String
    from umbrella_msgs.msg import Dispatch, PlanSummary, TaskEvent
    from umbrella_msgs.srv import CancelTask, ListTasks, SubmitTask
    from visualization_msgs.msg import MarkerArray

    lab = sim_world.Lab(cfg, sent="poses", counters=("junk",), step_wait=2.0, retries=2)
    world = lab.world

    rospy.init_node("umbrella_world", anonymous=False, disable_signals=True)
    lock = threading.Condition()
    goals = {name: None for name in world.robots}  # scene frame
    st = {"diag_stamp": None, "dispatches_sent": 0, "goals_sent": 0, "dispatches": 0,
          "goals": 0, "plans": 0, "last_status": None, "markers": 0}

    def on_goal(name):
        def cb(msg):
            p = msg.pose.position  # the mocap frame
            with lock:
                goals[name] = world.from_mocap((p.x, p.y, p.z))
                st["goals"] += 1
                lock.notify_all()
        return cb

    def on_dispatch(topic):
        def cb(d):
            with lock:
                st["dispatches"] += 1
                lock.notify_all()
            out({"ev": "dispatch", "topic": topic, "robot": d.robot, "kind": d.kind,
                 "target": d.target, "action": d.action, "plan_id": d.plan_id,
                 "subtask": d.subtask_id, "group": list(d.group), "frame": d.header.frame_id,
                 "goal": [d.goal.x, d.goal.y, d.goal.z]})
        return cb

    def on_diag(msg):
        with lock:
            st["diag_stamp"] = msg.header.stamp.to_nsec()
            for s in msg.status:
                if s.name.startswith("umbrella: planner"):
                    kv = {v.key: v.value for v in s.values}
                    st["dispatches_sent"] = int(kv.get("dispatches_sent", 0))
                    st["goals_sent"] = int(kv.get("goals_sent", 0))
                    if kv.get("planning", "ok") != "ok":
                        st["holding_statuses"] = st.get("holding_statuses", 0) + 1
                    st["last_status"] = {"values": kv, "bodies": [
                        {"name": b.name, "level": b.level, "message": b.message,
                         "values": {v.key: v.value for v in b.values}}
                        for b in msg.status if b.name.startswith("umbrella: mocap")]}
            lock.notify_all()

    def on_event(e):
        out({"ev": "event", "task_id": e.task_id, "kind": e.kind, "detail": e.detail})

    def on_plan(p):
        with lock:
            st["plans"] += 1

    def on_markers(m):
        with lock:
            st["markers"] += 1
            st["marker_ns"] = sorted({x.ns for x in m.markers})

    subs = []
    for name, t in cfg["robots"].items():
        subs.append(rospy.Subscriber(t["goal"], PoseStamped, on_goal(name)))
        subs.append(rospy.Subscriber(t["dispatch"], Dispatch, on_dispatch(t["dispatch"])))
    subs.append(rospy.Subscriber("/diagnostics", DiagnosticArray, on_diag))
    node = cfg["node"]
    subs.append(rospy.Subscriber(node + "/events", TaskEvent, on_event))
    subs.append(rospy.Subscriber(node + "/plan", PlanSummary, on_plan))
    subs.append(rospy.Subscriber(node + "/markers", MarkerArray, on_markers))
    notes = Schedule(cfg.get("topic_msgs", []))
    note_pubs = {t: rospy.Publisher(t, String, queue_size=10, latch=False)
                 for t in sorted({m["topic"] for m in notes.entries})}
    pubs = []
    for b in cfg["bodies"]:
        cls = Odometry if b["type"] == "odometry" else PoseStamped
        pubs.append((b, cls, rospy.Publisher(b["topic"], cls, queue_size=50)))

    # Everything connected before the first frame (the bridge connects to our publishers when
    # the master tells it about them).
    end = time.monotonic() + cfg.get("first_wait", 60.0)
    while time.monotonic() < end:
        if all(p.get_num_connections() >= cfg.get("pose_subscribers", 1) for _, _, p in pubs) and \
                all(s.get_num_connections() > 0 for s in subs[:2 * len(cfg["robots"]) + 1]) and \
                all(p.get_num_connections() > 0 for p in note_pubs.values()):
            break
        time.sleep(0.05)
    else:
        out({"ev": "error", "what": "connections not made"})

    proxies = {
        "submit_task": rospy.ServiceProxy(node + "/submit_task", SubmitTask),
        "cancel_task": rospy.ServiceProxy(node + "/cancel_task", CancelTask),
        "list_tasks": rospy.ServiceProxy(node + "/list_tasks", ListTasks),
    }

    def stamp_at(t):
        return rospy.Time.from_sec(cfg["t0"]) + rospy.Duration.from_sec(t)

    def pose_msg(b, cls, stamp, frac=1.0):
        p = world.mocap_position(b["name"], frac)
        if p is None:
            raise KeyError("body %r is neither a robot nor a moving target" % b["name"])
        m = cls()
        m.header.stamp = stamp
        m.header.frame_id = "world"
        pose = m.pose.pose if cls is Odometry else m.pose
        pose.position.x, pose.position.y, pose.position.z = p
        pose.orientation.w = 1.0
        return m

    def stream(k, j, ts, frac):
        for b, cls, p in pubs:
            if lab.hidden(b["name"], ts):
                continue
            lab.emit(ts, lambda stamp: pose_msg(b, cls, stamp_at(stamp), frac), p.publish)

    def junk():
        """Garbage to the bridge's slave API and TCPROS server."""
        import xmlrpc.client
        try:
            master = xmlrpc.client.ServerProxy(os.environ["ROS_MASTER_URI"])
            code, _, uri = master.lookupNode("/umbrella_world", node)
            if code != 1:
                return
            host, port = uri.split("//")[1].rstrip("/").split(":")
            slave = xmlrpc.client.ServerProxy(uri)
            code, _, proto = slave.requestTopic("/umbrella_world", node + "/plan", [["TCPROS"]])
            targets = [(host, int(port), b"POST / HTTP/1.1\r\nContent-Length: 12\r\n\r\n<methodCall"),
                       (proto[1], int(proto[2]), bytes(lab.rng.randrange(256) for _ in range(64)))]
            for h, p, data in targets:
                with socket.create_connection((h, p), timeout=1.0) as c:
                    c.sendall(data)
                lab.faults["junk"] += 1
        except Exception as e:  # the bridge may be busy; never fatal for the world
            out({"ev": "junk_error", "error": repr(e)})

    def before_step(k):
        if cfg.get("junk_every") and k > 0 and k % cfg["junk_every"] == 0:
            junk()

    def publish_step(k):
        stamp = stamp_at(k * lab.dt)
        for b, cls, p in pubs:
            if lab.hidden(b["name"], k * lab.dt):
                continue
            p.publish(pose_msg(b, cls, stamp))
        return stamp.to_nsec()

    def wait_step(stamp, seconds):
        end = time.monotonic() + seconds
        with lock:
            while True:
                if st["diag_stamp"] == stamp and st["dispatches"] >= st["dispatches_sent"] \
                        and st["goals"] >= st["goals_sent"]:
                    return True
                left = end - time.monotonic()
                if left <= 0:
                    return False
                lock.wait(left)

    calls = Schedule(cfg.get("calls", []))

    def due(k, t):
        for c in calls.due(t):
            try:
                if c["service"] == "submit_task":
                    r = proxies["submit_task"](c["formula"], c.get("priority", 0))
                    res = {"accepted": r.accepted, "task_id": r.task_id, "error": r.error}
                elif c["service"] == "cancel_task":
                    r = proxies["cancel_task"](c["task_id"])
                    res = {"cancelled": r.cancelled, "error": r.error}
                else:
                    r = proxies["list_tasks"]()
                    res = {"task_ids": list(r.task_ids), "formulas": list(r.formulas),
                           "priorities": list(r.priorities), "states": list(r.states)}
            except Exception as e:  # reported; the Rust side asserts
                res = {"exception": repr(e)}
            out(dict({"ev": "call", "at": t, "service": c["service"]}, **res))
        for m in notes.due(t):
            note_pubs[m["topic"]].publish(String(data=m["data"]))
            out({"ev": "topic_msg", "at": t, "topic": m["topic"], "data": m["data"]})

    def current_goals():
        with lock:
            return dict(goals)

    def summary():
        time.sleep(0.3)  # late messages
        with lock:
            return {"dispatches": st["dispatches"], "goals": st["goals"],
                    "dispatches_sent": st["dispatches_sent"], "goals_sent": st["goals_sent"],
                    "plans": st["plans"], "markers": st["markers"],
                    "marker_ns": st.get("marker_ns"), "calls_made": calls.taken,
                    "last_status": st["last_status"],
                    "holding_statuses": st.get("holding_statuses", 0)}

    lab.run(types.SimpleNamespace(stream=stream, before_step=before_step,
                                  publish_step=publish_step, wait_step=wait_step, due=due,
                                  goals=current_goals, summary=summary))
    rospy.signal_shutdown("done")


if __name__ == "__main__":
    main()
