#!/usr/bin/env python3
"""A simulated lab over real ROS 1 (rospy), for `umbrella bridge ros1`'s end-to-end test.

    ros1_world.py CONFIG_JSON        (ROS_MASTER_URI in the environment)

Generates the umbrella_msgs Python modules from the repo's .msg/.srv files with Debian's genpy
(as a rospy user would), joins the graph as /umbrella_world, publishes mocap poses for every
mapped body (geometry_msgs/PoseStamped or nav_msgs/Odometry) stamped t0 + k dt, waits for the
bridge's /diagnostics stamped with that time (and until every dispatch and goal it announced
has arrived), calls the task services that are due, then moves: each robot flies at its
type's max speed toward its latest move_base_simple/goal, the UGVs drive their loops.

CONFIG_JSON:
  scene       scene TOML path
  msg_dir     ros1_bridge/msg/umbrella_msgs
  gen_dir     where to generate the Python modules
  bodies      [{"topic": str, "type": "pose"|"odometry", "name": robot or target}]
  robots      {"<robot>": {"goal": topic, "dispatch": topic}}
  node        the bridge's node name (/umbrella)
  t0          first stamp, seconds
  calls       [{"at": s, "service": "submit_task"|"cancel_task"|"list_tasks", ...args}]
  topic_msgs  [{"at": s, "topic": str, "data": str}]: std_msgs/String messages to publish
  pose_subscribers  connections each pose publisher waits for (the bridge, a recorder)
  first_wait, step_wait, retries, max_steps

Optional faults, for the hostile-lab soak (seeded by `seed`):
  mocap_hz   poses per second per body (default one per loop step); each step publishes
             the poses from the previous step's time to its own
  drop, duplicate   probability that a pose is not sent / sent twice
  jitter_s   pose stamps move by up to this many seconds either way
  vanish     [{"body": name, "from": s, "to": s}]: no poses for the body in that window
  teleport   [{"target": name, "at": s, "waypoint": i}]: the UGV is carried to waypoint i
  junk_every every this many steps, connect to the bridge's TCPROS and XML-RPC ports and send
             garbage
  pause_at   [s, ...]: print {"ev": "pause", "at": s} and wait until the file
             `resume_file` + ".<i>" exists (the test restarts the master meanwhile)

Prints JSON lines ("dispatch", "call", "event", "summary"), then DONE.
"""

import json
import math
import os
import random
import socket
import subprocess
import sys
import threading
import time
import tomllib


def out(obj):
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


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


class Route:
    def __init__(self, waypoints, speed):
        self.w = [tuple(p) for p in waypoints]
        self.speed = speed
        self.pos = self.w[0]
        self.next = 1 % len(self.w)

    def step(self, dt):
        left = self.speed * dt
        while left > 1e-12 and len(self.w) > 1:
            gx, gy = self.w[self.next]
            dx, dy = gx - self.pos[0], gy - self.pos[1]
            d = math.hypot(dx, dy)
            if d <= left:
                self.pos = (gx, gy)
                left -= d
                self.next = (self.next + 1) % len(self.w)
            else:
                self.pos = (self.pos[0] + dx * left / d, self.pos[1] + dy * left / d)
                left = 0.0


def main():
    if sys.argv[1] == "--gen":  # ros1_world.py --gen MSG_DIR GEN_DIR: only generate
        generate(sys.argv[2], sys.argv[3])
        return
    cfg = json.loads(sys.argv[1])
    generate(cfg["msg_dir"], cfg["gen_dir"])
    import rospy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from umbrella_msgs.msg import Dispatch, PlanSummary, TaskEvent
    from umbrella_msgs.srv import CancelTask, ListTasks, SubmitTask

    with open(cfg["scene"], "rb") as f:
        scene = tomllib.load(f)
    dt = scene["params"]["dt"]
    tx, ty, tz = scene.get("mocap", {}).get("translation", [0.0, 0.0, 0.0])

    def to_mocap(x, y, z):  # the lab scene has no yaw
        return (x - tx, y - ty, z - tz)

    speeds = {t["name"]: t["max_speed"] for t in scene["robot_types"]}
    robots = {}
    for r in scene["robots"]:
        x, y, z = to_mocap(r["position"][0], r["position"][1], 1.0)
        robots[r["name"]] = {"pos": [x, y, z], "speed": speeds[r["type"]], "goal": None}
    routes = {t["name"]: Route(t["motion"]["waypoints"], t["motion"]["speed"])
              for t in scene["targets"] if t["motion"]["model"] in ("piecewise", "smooth")}

    rospy.init_node("umbrella_world", anonymous=False, disable_signals=True)
    lock = threading.Condition()
    st = {"diag_stamp": None, "dispatches_sent": 0, "goals_sent": 0, "dispatches": 0,
          "goals": 0, "events": [], "plans": 0, "last_status": None, "markers": 0}

    def on_goal(name):
        def cb(msg):
            with lock:
                robots[name]["goal"] = (msg.pose.position.x, msg.pose.position.y, msg.pose.position.z)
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
    from visualization_msgs.msg import MarkerArray
    subs.append(rospy.Subscriber(node + "/markers", MarkerArray, on_markers))
    from std_msgs.msg import String
    notes = sorted(cfg.get("topic_msgs", []), key=lambda m: m["at"])
    note_pubs = {t: rospy.Publisher(t, String, queue_size=10, latch=False)
                 for t in sorted({m["topic"] for m in notes})}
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

    prev = {}  # body name -> mocap position at the previous step (poses in between interpolate)

    def position(n):
        if n in robots:
            return tuple(robots[n]["pos"])
        return to_mocap(routes[n].pos[0], routes[n].pos[1], 0.0)

    def pose_msg(b, cls, stamp, frac=1.0):
        n = b["name"]
        x, y, z = position(n)
        if frac < 1.0 and n in prev:
            px, py, pz = prev[n]
            x, y, z = px + (x - px) * frac, py + (y - py) * frac, pz + (z - pz) * frac
        m = cls()
        m.header.stamp = stamp
        m.header.frame_id = "world"
        pose = m.pose.pose if cls is Odometry else m.pose
        pose.position.x, pose.position.y, pose.position.z = x, y, z
        pose.orientation.w = 1.0
        return m

    def publish(k):
        stamp = rospy.Time.from_sec(cfg["t0"]) + rospy.Duration.from_sec(k * dt)
        for b, cls, p in pubs:
            if hidden(b["name"], k * dt):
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

    rng = random.Random(cfg.get("seed", 0))
    per_step = max(1, int(round(cfg.get("mocap_hz", 1.0 / dt) * dt)))
    vanish = cfg.get("vanish", [])
    teleports = sorted(cfg.get("teleport", []), key=lambda e: e["at"])
    pauses = sorted(cfg.get("pause_at", []))
    faults = {"poses": 0, "dropped": 0, "duplicated": 0, "junk": 0, "teleports": 0, "pauses": 0}

    def hidden(name, t):
        return any(v["body"] == name and v["from"] <= t < v["to"] for v in vanish)

    def stream(k):
        """The poses between step k-1 and step k, with their faults."""
        for j in range(1, per_step):
            ts = (k - 1) * dt + j * dt / per_step
            for b, cls, p in pubs:
                n = b["name"]
                if hidden(n, ts):
                    continue
                if rng.random() < cfg.get("drop", 0.0):
                    faults["dropped"] += 1
                    continue
                jitter = rng.uniform(-1.0, 1.0) * cfg.get("jitter_s", 0.0)
                stamp = rospy.Time.from_sec(cfg["t0"]) + rospy.Duration.from_sec(ts + jitter)
                m = pose_msg(b, cls, stamp, j / per_step)
                p.publish(m)
                faults["poses"] += 1
                if rng.random() < cfg.get("duplicate", 0.0):
                    p.publish(m)
                    faults["duplicated"] += 1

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
                       (proto[1], int(proto[2]), bytes(rng.randrange(256) for _ in range(64)))]
            for h, p, data in targets:
                with socket.create_connection((h, p), timeout=1.0) as c:
                    c.sendall(data)
                faults["junk"] += 1
        except Exception as e:  # the bridge may be busy; never fatal for the world
            out({"ev": "junk_error", "error": repr(e)})

    calls = sorted(cfg.get("calls", []), key=lambda c: c["at"])
    made = 0
    k = 0
    ended = False
    while k < cfg.get("max_steps", 100000) and not ended:
        wait = cfg.get("first_wait", 60.0) if k == 0 else cfg.get("step_wait", 2.0)
        if k > 0 and per_step > 1:
            stream(k)
        if cfg.get("junk_every") and k > 0 and k % cfg["junk_every"] == 0:
            junk()
        tries = 0
        while True:
            stamp = publish(k)
            if wait_step(stamp, wait):
                break
            tries += 1
            if tries > (0 if k == 0 else cfg.get("retries", 2)):
                ended = True
                break
        if ended:
            break
        t = k * dt
        while pauses and pauses[0] <= t + 1e-9:
            pauses.pop(0)
            out({"ev": "pause", "at": t})
            resume = "%s.%d" % (cfg["resume_file"], faults["pauses"])
            faults["pauses"] += 1
            end = time.monotonic() + 120.0
            while not os.path.exists(resume) and time.monotonic() < end:
                time.sleep(0.05)
        for b in cfg["bodies"]:
            prev[b["name"]] = position(b["name"])
        while teleports and teleports[0]["at"] <= t + 1e-9:
            e = teleports.pop(0)
            route = routes[e["target"]]
            i = e["waypoint"]
            if i == "farthest":
                i = max(range(len(route.w)), key=lambda j: math.dist(route.w[j], route.pos))
            route.pos = route.w[i % len(route.w)]
            route.next = (i + 1) % len(route.w)
            prev[e["target"]] = to_mocap(route.pos[0], route.pos[1], 0.0)  # carried: a jump
            faults["teleports"] += 1
            out({"ev": "teleport", "at": t, "target": e["target"]})
        while made < len(calls) and calls[made]["at"] <= t + 1e-9:
            c = calls[made]
            made += 1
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
        while notes and notes[0]["at"] <= t + 1e-9:
            m = notes.pop(0)
            note_pubs[m["topic"]].publish(String(data=m["data"]))
            out({"ev": "topic_msg", "at": t, "topic": m["topic"], "data": m["data"]})
        with lock:
            goals = {n: r["goal"] for n, r in robots.items()}
        for n, r in robots.items():
            g = goals[n]
            if g is None:
                continue
            x, y, z = r["pos"]
            d = math.sqrt((g[0] - x) ** 2 + (g[1] - y) ** 2 + (g[2] - z) ** 2)
            step = r["speed"] * dt
            r["pos"] = list(g) if d <= step else [x + (g[0] - x) * step / d,
                                                  y + (g[1] - y) * step / d,
                                                  z + (g[2] - z) * step / d]
        for route in routes.values():
            route.step(dt)
        k += 1
    time.sleep(0.3)
    with lock:
        out({"ev": "summary", "steps": k, "dispatches": st["dispatches"], "goals": st["goals"],
             "dispatches_sent": st["dispatches_sent"], "goals_sent": st["goals_sent"],
             "plans": st["plans"], "markers": st["markers"], "marker_ns": st.get("marker_ns"),
             "calls_made": made, "last_status": st["last_status"], "faults": faults,
             "holding_statuses": st.get("holding_statuses", 0)})
    print("DONE", flush=True)
    rospy.signal_shutdown("done")


if __name__ == "__main__":
    main()
