#!/usr/bin/env python3
"""Stand-ins for the robot stacks behind the bridge's ROS 1 outputs: a rospy move_base action
server that reaches every goal, one that aborts every goal (a robot stuck behind a door), and a
MAVROS-style listener on a setpoint topic. Prints one JSON line per event on stdout.

Usage: ros1_outputs_world.py REACHING_NS ABORTING_NS SETPOINT_TOPIC
"""
import json
import sys
import threading

import actionlib
import rospy
from geometry_msgs.msg import PoseStamped
from move_base_msgs.msg import MoveBaseAction, MoveBaseResult

LOCK = threading.Lock()


def say(**event):
    with LOCK:
        print(json.dumps(event), flush=True)


def serve(ns, reach):
    def execute(goal):
        p = goal.target_pose.pose.position
        say(event="goal", ns=ns, x=p.x, y=p.y, frame=goal.target_pose.header.frame_id)
        if reach:
            server.set_succeeded(MoveBaseResult(), "reached")
        else:
            server.set_aborted(MoveBaseResult(), "blocked by a door")

    server = actionlib.SimpleActionServer(ns, MoveBaseAction, execute_cb=execute, auto_start=False)
    server.start()
    return server


def main():
    reaching, aborting, setpoints = sys.argv[1:4]
    rospy.init_node("outputs_world", disable_signals=True)
    servers = [serve(reaching, True), serve(aborting, False)]
    count = [0]

    def setpoint(msg):
        count[0] += 1
        if count[0] in (1, 10):
            say(event="setpoint", n=count[0], x=msg.pose.position.x, z=msg.pose.position.z)

    rospy.Subscriber(setpoints, PoseStamped, setpoint)
    say(event="ready", servers=len(servers))
    rospy.spin()


if __name__ == "__main__":
    main()
