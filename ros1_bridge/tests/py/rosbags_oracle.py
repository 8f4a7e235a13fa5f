#!/usr/bin/env python3
"""Oracle built on PyPI `rosbags` (pure Python), used by ros1_bridge's interop tests.

Commands (all print JSON on stdout):
  probe                          -> {"ok": true, "version": ...}
  md5 MSG_FILE TYPE [...]        -> {TYPE: md5} for .msg files (deps from the ROS1 Noetic store)
  dump BAG                       -> connections and every message decoded to plain JSON
  write BAG DISPATCH_MSG_FILE    -> write a bag of PoseStamped/Odometry/Dispatch messages with
                                    rosbags.rosbag1.Writer (small chunks); print what was written
"""
import dataclasses
import json
import math
import sys
from pathlib import Path


def store_with(msg_files):
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    types = {}
    for path, name in msg_files:
        pkg, base = name.split('/')
        types.update(get_types_from_msg(Path(path).read_text(), f'{pkg}/msg/{base}'))
    store.register(types)
    return store


def to_plain(v, store):
    """Message -> JSON-able value (fields only, no constants); time as {"secs","nsecs"}."""
    typ = getattr(v, '__msgtype__', None)
    if typ in ('builtin_interfaces/msg/Time', 'builtin_interfaces/msg/Duration'):
        return {'secs': int(v.sec), 'nsecs': int(v.nanosec)}
    if dataclasses.is_dataclass(v):
        names = [name for name, _ in store.fielddefs[typ][1]]
        return {n: to_plain(getattr(v, n), store) for n in names}
    if hasattr(v, 'tolist'):  # numpy arrays and scalars
        return to_plain(v.tolist(), store)
    if isinstance(v, (list, tuple)):
        return [to_plain(x, store) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return repr(v)
    return v


def ros1_name(msgtype):
    return msgtype.replace('/msg/', '/')


def cmd_dump(bag):
    from rosbags.rosbag1 import Reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    out = {'connections': [], 'messages': []}
    with Reader(bag) as reader:
        for c in reader.connections:
            if c.msgtype not in store.types:
                # full definition: top type, then "MSG: pkg/Type" sections
                store.register(get_types_from_msg(c.msgdef.data, c.msgtype))
            out['connections'].append({
                'topic': c.topic,
                'type': ros1_name(c.msgtype),
                'md5sum': c.digest,
                'count': c.msgcount,
                'latching': bool(getattr(c.ext, 'latching', 0)),
            })
        for c, t, raw in reader.messages():
            msg = store.deserialize_ros1(raw, c.msgtype)
            out['messages'].append({
                'topic': c.topic,
                'type': ros1_name(c.msgtype),
                't_ns': t,
                'msg': to_plain(msg, store),
            })
    json.dump(out, sys.stdout)


def cmd_write(bag, dispatch_msg):
    import numpy as np
    from rosbags.rosbag1 import Writer

    store = store_with([(dispatch_msg, 'umbrella_msgs/Dispatch')])
    T = store.types
    Time = T['builtin_interfaces/msg/Time']
    Header = T['std_msgs/msg/Header']
    Point = T['geometry_msgs/msg/Point']
    Quat = T['geometry_msgs/msg/Quaternion']
    Pose = T['geometry_msgs/msg/Pose']
    written = []
    writer = Writer(bag)
    writer.chunk_threshold = 2048  # several chunks
    with writer:
        conns = {
            '/vrpn_client_node/uav1/pose': writer.add_connection(
                '/vrpn_client_node/uav1/pose', 'geometry_msgs/msg/PoseStamped', typestore=store),
            '/ugv1/odom': writer.add_connection('/ugv1/odom', 'nav_msgs/msg/Odometry', typestore=store),
            '/umbrella/dispatch': writer.add_connection(
                '/umbrella/dispatch', 'umbrella_msgs/msg/Dispatch', typestore=store, latching=1),
        }
        for i in range(60):
            sec, nsec = 1_700_000_000 + i // 4, (i % 4) * 250_000_000 + 17
            header = Header(seq=i, stamp=Time(sec=sec, nanosec=nsec), frame_id='world')
            pose = Pose(position=Point(x=i * 0.5, y=-1.25 * i, z=1.0 + i / 8.0),
                        orientation=Quat(x=0.0, y=0.0, z=math.sin(i / 10.0), w=math.cos(i / 10.0)))
            k = i % 3
            if k == 0:
                topic, typ = '/vrpn_client_node/uav1/pose', 'geometry_msgs/msg/PoseStamped'
                msg = T[typ](header=header, pose=pose)
            elif k == 1:
                topic, typ = '/ugv1/odom', 'nav_msgs/msg/Odometry'
                cov = np.array([j * 0.01 + i for j in range(36)], dtype=np.float64)
                twist = T['geometry_msgs/msg/Twist'](
                    linear=T['geometry_msgs/msg/Vector3'](x=1.0, y=2.0, z=float(i)),
                    angular=T['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=-0.5))
                msg = T[typ](
                    header=header, child_frame_id='ugv1/base_link',
                    pose=T['geometry_msgs/msg/PoseWithCovariance'](pose=pose, covariance=cov),
                    twist=T['geometry_msgs/msg/TwistWithCovariance'](twist=twist, covariance=cov[::-1].copy()))
            else:
                topic, typ = '/umbrella/dispatch', 'umbrella_msgs/msg/Dispatch'
                msg = T[typ](header=header, robot=f'uav{i % 5}', plan_id=i // 3, kind=i % 5,
                             target=f't{i}', action='photo' if i % 2 else '',
                             goal=Point(x=float(i), y=2.5, z=-3.0),
                             group=[f'uav{j}' for j in range(i % 4)], subtask_id=1000 + i)
            t_ns = sec * 1_000_000_000 + nsec
            writer.write(conns[topic], t_ns, store.serialize_ros1(msg, typ))
            written.append({'topic': topic, 'type': ros1_name(typ), 't_ns': t_ns, 'msg': to_plain(msg, store)})
    json.dump({'messages': written}, sys.stdout)


def main(argv):
    cmd = argv[1] if len(argv) > 1 else ''
    if cmd == 'probe':
        import rosbags  # noqa: F401
        from importlib.metadata import version
        json.dump({'ok': True, 'version': version('rosbags')}, sys.stdout)
    elif cmd == 'md5':
        args = argv[2:]
        pairs = list(zip(args[0::2], args[1::2]))
        store = store_with(pairs)
        json.dump({name: store.generate_msgdef(
            name.split('/')[0] + '/msg/' + name.split('/')[1])[1] for _, name in pairs}, sys.stdout)
    elif cmd == 'dump':
        cmd_dump(argv[2])
    elif cmd == 'write':
        cmd_write(argv[2], argv[3])
    else:
        sys.exit(__doc__)


if __name__ == '__main__':
    main(sys.argv)
