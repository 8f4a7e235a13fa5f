#!/usr/bin/python3
"""rospy publisher for ros1_bridge's live `rosbag record` test (run with /usr/bin/python3, with
ROS_MASTER_URI set and umbrella_msgs' genpy modules on PYTHONPATH).

  ros_publisher.py COUNT   -> waits for a subscriber on each topic, publishes COUNT PoseStamped
                              on /mocap/uav3/pose and COUNT Dispatch on /umbrella/dispatch, and
                              prints what it published as JSON (same layout as ros_oracle.py dump)
"""
import json
import sys
import time

sys.dont_write_bytecode = True  # keep the source tree clean
sys.path.insert(0, __file__.rsplit('/', 1)[0])
from ros_oracle import to_plain  # noqa: E402


def main(count):
    import rospy
    from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion
    from std_msgs.msg import Header
    from umbrella_msgs.msg import Dispatch

    rospy.init_node('umbrella_test_publisher', anonymous=True, disable_signals=True)
    pose_pub = rospy.Publisher('/mocap/uav3/pose', PoseStamped, queue_size=count)
    disp_pub = rospy.Publisher('/umbrella/dispatch', Dispatch, queue_size=count)
    deadline = time.time() + 20
    while pose_pub.get_num_connections() == 0 or disp_pub.get_num_connections() == 0:
        if time.time() > deadline:
            sys.exit('no subscriber connected within 20 s')
        time.sleep(0.05)
    published = []
    for i in range(count):
        stamp = rospy.Time(1_234_567_890 + i, 1000 * i)
        pose = PoseStamped(header=Header(seq=i, stamp=stamp, frame_id='world'),
                           pose=Pose(position=Point(0.5 * i, 1.0, -2.0 * i),
                                     orientation=Quaternion(0.0, 0.0, 0.0, 1.0)))
        disp = Dispatch(header=Header(seq=i, stamp=stamp, frame_id='world'), robot='uav3',
                        plan_id=i, kind=Dispatch.PERFORM, target='t9', action='photo',
                        goal=Point(1.0, 2.0, 3.0), group=['uav3', 'uav4'], subtask_id=i)
        pose_pub.publish(pose)
        disp_pub.publish(disp)
        published.append({'topic': '/mocap/uav3/pose', 'type': pose._type, 'msg': to_plain(pose)})
        published.append({'topic': '/umbrella/dispatch', 'type': disp._type, 'msg': to_plain(disp)})
        time.sleep(0.01)
    time.sleep(0.3)
    json.dump({'messages': published}, sys.stdout)


if __name__ == '__main__':
    main(int(sys.argv[1]))
