#!/usr/bin/python3
"""rospy mocap publisher for tests/ros1_bags_cli.rs (run with /usr/bin/python3 and
ROS_MASTER_URI set): plays a vrpn_client_ros-style mocap system.

  vrpn_publisher.py SECONDS RATE_HZ BODY...

BODY is TOPIC=x,y,vx,vy[,odom]: a body starting at (x, y) (metres, mocap frame) moving at
(vx, vy) m/s, published as geometry_msgs/PoseStamped on TOPIC (nav_msgs/Odometry with the
`odom` flag), stamped with rospy.Time.now(). Waits until every topic has a subscriber, then
publishes for SECONDS and prints {"counts": {topic: n}} as JSON.
"""
import json
import sys
import time


def main(seconds, rate, specs):
    import rospy
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry

    rospy.init_node('umbrella_vrpn_test', anonymous=True, disable_signals=True)
    bodies = []
    for spec in specs:
        topic, values = spec.split('=', 1)
        parts = values.split(',')
        odom = len(parts) > 4 and parts[4] == 'odom'
        x, y, vx, vy = (float(v) for v in parts[:4])
        pub = rospy.Publisher(topic, Odometry if odom else PoseStamped, queue_size=1000)
        bodies.append((topic, pub, odom, x, y, vx, vy))
    deadline = time.time() + 20
    while any(b[1].get_num_connections() == 0 for b in bodies):
        if time.time() > deadline:
            sys.exit('no subscriber connected within 20 s')
        time.sleep(0.05)
    counts = {b[0]: 0 for b in bodies}
    start = time.time()
    seq = 0
    while time.time() - start < seconds:
        now = rospy.Time.now()
        dt = time.time() - start
        for topic, pub, odom, x, y, vx, vy in bodies:
            msg = Odometry() if odom else PoseStamped()
            msg.header.seq = seq
            msg.header.stamp = now
            msg.header.frame_id = 'world'
            pose = msg.pose.pose if odom else msg.pose
            pose.position.x = x + vx * dt
            pose.position.y = y + vy * dt
            pose.position.z = 0.0
            pose.orientation.w = 1.0
            if odom:
                msg.child_frame_id = topic
                msg.twist.twist.linear.x = vx
                msg.twist.twist.linear.y = vy
            pub.publish(msg)
            counts[topic] += 1
        seq += 1
        time.sleep(1.0 / rate)
    time.sleep(0.5)  # let the recorder write the last messages
    json.dump({'counts': counts}, sys.stdout)


if __name__ == '__main__':
    main(float(sys.argv[1]), float(sys.argv[2]), sys.argv[3:])
