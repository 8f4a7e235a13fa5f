"""The simulated lab of the bridges' end-to-end and soak tests, without a bus.

tests/py/ros1_world.py (rospy) and lcm_bridge/tests/py/lcm_world.py (the official `lcm`) play
the same world against `umbrella bridge ... --clock mocap`; this module is that world, and the
two scripts keep only their transport: encoding, publishing and subscribing. Both put this
file's directory on sys.path from their own `__file__`, so they run from any directory.

The world (`World`) holds a scene's robots and moving targets in the scene frame: each robot
moves at its type's max speed toward the goal its bus last gave it (a 2-D goal keeps its
altitude), each UGV target drives its waypoint loop at its nominal speed. Bodies are published
in the scene's mocap frame (`[mocap]` translation and yaw).

The lock-step (`Lab.run`), for step k (mission time t = k dt):
  1. k > 0 and `mocap_hz` above one pose per step: the stream between step k-1 and step k,
     with its faults (`drop`, `duplicate`, `jitter_s`, `vanish`);
  2. the bus's own extras (junk connections, garbage datagrams);
  3. the step's mocap, re-sent until the bridge says the step is done (`first_wait` seconds for
     the first, `step_wait` for later ones, `retries` re-sends), else the run ends;
  4. a pause at each `pause_at` time: {"ev": "pause", "at": t} is printed and the world holds
     until the file `resume_file` + ".<i>" exists (at most 120 s);
  5. the targets due in `teleport` are carried to a waypoint ({"ev": "teleport", ...});
  6. the bus's scripted events due at t (service calls, task requests, failures, notes);
  7. the robots move toward their goals and the targets drive on, for dt.
Then the bus's summary fields, with "steps" and "faults", are printed as {"ev": "summary"},
and DONE.

Configuration keys read here (the rest belong to the bus):
  scene      scene TOML path
  first_wait, step_wait, retries, max_steps
  seed       seeds every fault below
  mocap_hz   poses per second per body (default one per loop step)
  drop, duplicate   probability that a stream message is not sent / sent twice
  jitter_s   stream stamps move by up to this many seconds either way
  vanish     [{"body": name, "from": s, "to": s}]: the body is left out in that window
  teleport   [{"target": name, "at": s, "waypoint": i or "farthest"}]: the UGV is carried to
             waypoint i of its loop (a jump, not fast motion) and drives on from there
  pause_at   [s, ...] and resume_file, as in step 4
"""

import json
import math
import os
import random
import sys
import time
import tomllib

# Robots fly at this height of the scene frame; the UGV targets drive at 0.
ROBOT_Z = 1.0


def out(obj):
    """One JSON line on stdout, flushed (the Rust tests read it as it comes)."""
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


class Route:
    """Piecewise-linear loop through waypoints at constant speed."""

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

    def carry(self, waypoint):
        """Puts the vehicle on waypoint `waypoint` (an index, or "farthest" from where it is)."""
        i = waypoint
        if i == "farthest":
            i = max(range(len(self.w)), key=lambda j: math.dist(self.w[j], self.pos))
        self.pos = self.w[i % len(self.w)]
        self.next = (i + 1) % len(self.w)


class Robot:
    def __init__(self, pos, speed):
        self.pos = pos  # (x, y, z), scene frame
        self.speed = speed
        self.failed = False


def toward(pos, goal, step):
    """`pos` moved by at most `step` toward `goal` (x, y) or (x, y, z); a 2-D goal keeps z."""
    n = len(goal)
    d = math.dist(pos[:n], goal)
    if d <= step:
        head = tuple(goal)
    else:
        head = tuple(p + (g - p) * step / d for p, g in zip(pos, goal))
    return head + tuple(pos[n:])


class World:
    """A scene's robots and moving targets, in the scene frame."""

    def __init__(self, scene_path):
        with open(scene_path, "rb") as f:
            scene = tomllib.load(f)
        self.dt = scene["params"]["dt"]
        mocap = scene.get("mocap", {})
        self.t = mocap.get("translation", [0.0, 0.0, 0.0])
        yaw = math.radians(mocap.get("yaw_deg", 0.0))
        self.c, self.s = math.cos(yaw), math.sin(yaw)
        speeds = {t["name"]: t["max_speed"] for t in scene["robot_types"]}
        self.robots = {r["name"]: Robot((r["position"][0], r["position"][1], ROBOT_Z),
                                        speeds[r["type"]])
                       for r in scene["robots"]}
        self.routes = {t["name"]: Route(t["motion"]["waypoints"], t["motion"]["speed"])
                       for t in scene["targets"]
                       if t["motion"]["model"] in ("piecewise", "smooth")}
        self.prev = {}  # name -> scene position at the previous step

    def to_mocap(self, p):
        # scene = R(yaw) mocap + t  =>  mocap = R(yaw)^T (scene - t)
        x, y, z = p[0] - self.t[0], p[1] - self.t[1], p[2] - self.t[2]
        return (self.c * x + self.s * y, -self.s * x + self.c * y, z)

    def from_mocap(self, p):
        x, y, z = p
        return (self.c * x - self.s * y + self.t[0], self.s * x + self.c * y + self.t[1],
                z + self.t[2])

    def position(self, name):
        """Scene position of robot or target `name`; None for neither."""
        if name in self.robots:
            return self.robots[name].pos
        if name in self.routes:
            x, y = self.routes[name].pos
            return (x, y, 0.0)
        return None

    def mocap_position(self, name, frac=1.0):
        """Mocap position of `name` a fraction `frac` of the way from the previous step to now;
        None for a name that is neither robot nor target."""
        p = self.position(name)
        if p is None:
            return None
        if frac < 1.0 and name in self.prev:
            q = self.prev[name]
            p = tuple(a + (b - a) * frac for a, b in zip(q, p))
        return self.to_mocap(p)

    def mark(self):
        """Remembers where everything is (the stream to the next step interpolates from it)."""
        for name in list(self.robots) + list(self.routes):
            self.prev[name] = self.position(name)

    def carry(self, target, waypoint):
        """Carries UGV `target` to a waypoint: a jump, also for the stream that follows."""
        self.routes[target].carry(waypoint)
        self.prev[target] = self.position(target)

    def fail(self, robot):
        """The robot stops where it is, for good."""
        self.robots[robot].failed = True

    def advance(self, goals):
        """One step: each robot that has a goal in `goals` (name -> goal or None) and has not
        failed moves toward it; the targets drive on."""
        for name, r in self.robots.items():
            g = goals.get(name)
            if r.failed or g is None:
                continue
            r.pos = toward(r.pos, g, r.speed * self.dt)
        for route in self.routes.values():
            route.step(self.dt)


class Schedule:
    """Entries with an "at" (mission seconds), each handed out once when its time comes."""

    def __init__(self, entries):
        self.entries = sorted(entries, key=lambda e: e["at"])
        self.taken = 0

    def due(self, t):
        while self.taken < len(self.entries) and self.entries[self.taken]["at"] <= t + 1e-9:
            self.taken += 1
            yield self.entries[self.taken - 1]


class Lab:
    """The world, its faults and the lock-step with the bridge, for one bus.

    `sent` names the fault counter of stream messages sent ("poses", "frames"); `counters` are
    the bus's own (all start at 0 in `faults`). `step_wait` and `retries` are the defaults of
    the configuration keys of the same names.
    """

    def __init__(self, cfg, sent, counters=(), step_wait=2.0, retries=2):
        self.cfg = cfg
        self.world = World(cfg["scene"])
        self.dt = self.world.dt
        self.rng = random.Random(cfg.get("seed", 0))
        self.per_step = max(1, int(round(cfg.get("mocap_hz", 1.0 / self.dt) * self.dt)))
        self.vanish = cfg.get("vanish", [])
        self.teleports = Schedule(cfg.get("teleport", []))
        self.pauses = sorted(cfg.get("pause_at", []))
        self.step_wait = cfg.get("step_wait", step_wait)
        self.retries = cfg.get("retries", retries)
        self.sent = sent
        self.faults = dict.fromkeys((sent, "dropped", "duplicated", "teleports", "pauses")
                                    + tuple(counters), 0)

    def hidden(self, name, t):
        """Whether body `name` is out of sight at mission time t (`vanish`)."""
        return any(v["body"] == name and v["from"] <= t < v["to"] for v in self.vanish)

    def emit(self, ts, build, publish):
        """One stream message for mission time `ts`, with the faults: dropped with probability
        `drop`, else `build(stamp)` (stamp: `ts` jittered by up to `jitter_s`) is published,
        and published again with probability `duplicate`."""
        if self.rng.random() < self.cfg.get("drop", 0.0):
            self.faults["dropped"] += 1
            return
        jitter = self.rng.uniform(-1.0, 1.0) * self.cfg.get("jitter_s", 0.0)
        m = build(ts + jitter)
        publish(m)
        self.faults[self.sent] += 1
        if self.rng.random() < self.cfg.get("duplicate", 0.0):
            publish(m)
            self.faults["duplicated"] += 1

    def run(self, bus):
        """Plays the world against the bridge through `bus` until `max_steps`, or until the
        bridge stops answering; returns the number of steps done. `bus` has:

          stream(k, j, ts, frac)  stream sample j (1 .. per_step-1) between steps k-1 and k,
                                  at mission time ts, bodies a fraction frac of the way (send
                                  each message through `emit`)
          before_step(k)          the bus's extras before step k's mocap
          publish_step(k)         step k's mocap (stamped t0 + k dt); returns what
          wait_step(token, s)     waits for, at most s seconds: True once the bridge has done it
          due(k, t)               the bus's scripted events due at t
          goals()                 {robot: goal (scene frame, 2-D or 3-D) or None}
          summary()               the bus's summary fields, after letting late messages in
        """
        cfg = self.cfg
        k = 0
        while k < cfg.get("max_steps", 100000):
            if k > 0 and self.per_step > 1:
                for j in range(1, self.per_step):
                    ts = (k - 1) * self.dt + j * self.dt / self.per_step
                    bus.stream(k, j, ts, j / self.per_step)
            bus.before_step(k)
            if not self.lockstep(bus, k):
                break
            t = k * self.dt
            self.pause(t)
            self.world.mark()
            for e in self.teleports.due(t):
                self.world.carry(e["target"], e["waypoint"])
                self.faults["teleports"] += 1
                out({"ev": "teleport", "at": t, "target": e["target"]})
            bus.due(k, t)
            self.world.advance(bus.goals())
            k += 1
        out(dict({"ev": "summary", "steps": k}, **bus.summary(), faults=self.faults))
        print("DONE", flush=True)
        return k

    def lockstep(self, bus, k):
        """Publishes step k until the bridge has done it; False once it is given up."""
        wait = self.cfg.get("first_wait", 60.0) if k == 0 else self.step_wait
        tries = 0
        while True:
            if bus.wait_step(bus.publish_step(k), wait):
                return True
            tries += 1
            if tries > (0 if k == 0 else self.retries):
                return False

    def pause(self, t):
        while self.pauses and self.pauses[0] <= t + 1e-9:
            self.pauses.pop(0)
            out({"ev": "pause", "at": t})
            resume = "%s.%d" % (self.cfg["resume_file"], self.faults["pauses"])
            self.faults["pauses"] += 1
            end = time.monotonic() + 120.0
            while not os.path.exists(resume) and time.monotonic() < end:
                time.sleep(0.05)
