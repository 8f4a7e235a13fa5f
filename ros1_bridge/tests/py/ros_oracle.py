#!/usr/bin/python3
"""Oracle built on Debian's ROS 1 Python stack (genmsg, genpy, rosbag), for ros1_bridge tests.
Run it with /usr/bin/python3 (Debian's ROS modules live there).

Commands (all print JSON on stdout):
  probe                               -> {"ok": true}
  types TYPE [...]                    -> {TYPE: {"md5": ..., "full_text": ...}} of installed types
  genmsg PKG_DIR [...]                -> md5sums genmsg computes for the .msg/.srv files of each
                                         catkin package dir (deps from /usr/share/<pkg>/msg)
  genpy PKG_DIR OUT_DIR              -> generate rospy modules for a catkin message package with
                                         genpy's generators into OUT_DIR (a PYTHONPATH entry);
                                         print the generated classes' md5sums
  dynamic TYPE FULL_TEXT_FILE         -> md5 genpy computes for a class generated from the text
  dump BAG                            -> connections and every message, decoded to plain JSON
  write BAG COMPRESSION DISPATCH_DEF  -> write PoseStamped/Odometry/Dispatch messages with
                                         rosbag.Bag (chunk_threshold 2048); print what was written
"""
import glob
import json
import math
import os
import sys


def _text(v):
    return v.decode() if isinstance(v, bytes) else v


def to_plain(v):
    import genpy

    if isinstance(v, (genpy.Time, genpy.Duration)):
        return {'secs': int(v.secs), 'nsecs': int(v.nsecs)}
    if isinstance(v, genpy.Message):
        return {name: to_plain(getattr(v, name)) for name in v.__slots__}
    if isinstance(v, (list, tuple)):
        return [to_plain(x) for x in v]
    if isinstance(v, bytes):
        return list(v)
    if isinstance(v, float) and not math.isfinite(v):
        return repr(v)
    return v


def cmd_types(names):
    import roslib.message

    out = {}
    for name in names:
        cls = roslib.message.get_message_class(name)
        if cls is None:
            sys.exit(f'message type {name} is not installed')
        out[name] = {'md5': cls._md5sum, 'full_text': cls._full_text}
    json.dump(out, sys.stdout)


def cmd_genmsg(pkg_dirs):
    import genmsg
    import genmsg.msg_loader as loader

    search = {}
    for d in glob.glob('/usr/share/*/msg'):
        search.setdefault(d.split('/')[-2], []).append(d)
    for pkg_dir in pkg_dirs:
        search.setdefault(os.path.basename(pkg_dir.rstrip('/')), []).append(os.path.join(pkg_dir, 'msg'))
    ctx = loader.MsgContext.create_default()
    out = {}
    for pkg_dir in pkg_dirs:
        pkg = os.path.basename(pkg_dir.rstrip('/'))
        for f in sorted(glob.glob(os.path.join(pkg_dir, 'msg', '*.msg'))):
            name = f'{pkg}/{os.path.basename(f)[:-4]}'
            spec = loader.load_msg_from_file(ctx, f, name)
            loader.load_depends(ctx, spec, search)
            out[name] = {'md5': genmsg.compute_md5(ctx, spec),
                         'full_text': genmsg.compute_full_text(ctx, spec)}
        for f in sorted(glob.glob(os.path.join(pkg_dir, 'srv', '*.srv'))):
            name = f'{pkg}/{os.path.basename(f)[:-4]}'
            spec = loader.load_srv_from_file(ctx, f, name)
            loader.load_depends(ctx, spec, search)
            out[name] = {'md5': genmsg.compute_md5(ctx, spec)}
    json.dump(out, sys.stdout)


def cmd_genpy(pkg_dir, out_dir):
    import importlib
    import subprocess

    pkg = os.path.basename(pkg_dir.rstrip('/'))
    includes = [f'-I{pkg}:{os.path.join(pkg_dir, "msg")}']
    for d in sorted(glob.glob('/usr/share/*/msg')):
        includes.append(f'-I{d.split("/")[-2]}:{d}')
    names = {}
    for kind, script in (('msg', 'genmsg_py.py'), ('srv', 'gensrv_py.py')):
        files = sorted(glob.glob(os.path.join(pkg_dir, kind, f'*.{kind}')))
        if not files:
            continue
        out = os.path.join(out_dir, pkg, kind)
        gen = os.path.join('/usr/lib/genpy', script)
        subprocess.run([sys.executable, gen, '-p', pkg, *includes, '-o', out, *files], check=True)
        subprocess.run([sys.executable, gen, '--initpy', '-p', pkg, '-o', out], check=True)
        names[kind] = [os.path.basename(f)[:-4] for f in files]
    open(os.path.join(out_dir, pkg, '__init__.py'), 'w').close()
    sys.path.insert(0, out_dir)
    result = {}
    for kind, types in names.items():
        module = importlib.import_module(f'{pkg}.{kind}')
        for t in types:
            result[f'{pkg}/{t}'] = getattr(module, t)._md5sum
    json.dump(result, sys.stdout)


def dynamic_class(typ, full_text):
    import genpy.dynamic

    return genpy.dynamic.generate_dynamic(typ, full_text)[typ]


def cmd_dump(path):
    import rosbag

    out = {'connections': [], 'messages': []}
    with rosbag.Bag(path) as bag:
        info = bag.get_type_and_topic_info()
        for c in bag._connections.values():
            out['connections'].append({
                'topic': c.topic, 'type': c.datatype, 'md5sum': c.md5sum,
                'count': info.topics[c.topic].message_count,
                'latching': _text(c.header.get('latching', '0')) == '1',
                'callerid': _text(c.header.get('callerid', '')),
            })
        # without raw=True rosbag builds each class from the definition stored in the bag
        for topic, msg, t in bag.read_messages():
            out['messages'].append({'topic': topic, 'type': msg._type,
                                    't_ns': t.to_nsec(), 'msg': to_plain(msg)})
    json.dump(out, sys.stdout)


def cmd_write(path, compression, dispatch_def_file):
    import genpy
    import rosbag
    from geometry_msgs.msg import (Point, Pose, PoseStamped, PoseWithCovariance, Quaternion,
                                   Twist, TwistWithCovariance, Vector3)
    from nav_msgs.msg import Odometry
    from std_msgs.msg import Header

    with open(dispatch_def_file) as f:
        Dispatch = dynamic_class('umbrella_msgs/Dispatch', f.read())
    written = []
    with rosbag.Bag(path, 'w', compression=compression, chunk_threshold=2048) as bag:
        for i in range(45):
            stamp = genpy.Time(1_600_000_000 + i // 5, (i % 5) * 200_000_000 + 3)
            header = Header(seq=i, stamp=stamp, frame_id='map')
            pose = Pose(position=Point(i * 0.25, 3.0 - i, 0.125 * i),
                        orientation=Quaternion(0.0, 0.0, math.sin(i / 7.0), math.cos(i / 7.0)))
            k = i % 3
            if k == 0:
                topic, msg = '/mocap/uav2/pose', PoseStamped(header=header, pose=pose)
            elif k == 1:
                cov = [i + j / 16.0 for j in range(36)]
                msg = Odometry(header=header, child_frame_id='base_link',
                               pose=PoseWithCovariance(pose=pose, covariance=cov),
                               twist=TwistWithCovariance(
                                   twist=Twist(linear=Vector3(0.5, 0.0, float(i)),
                                               angular=Vector3(0.0, 0.0, 0.25)),
                                   covariance=cov[::-1]))
                topic = '/ugv2/odom'
            else:
                topic = '/umbrella/dispatch'
                msg = Dispatch(header=header, robot=f'ugv{i}', plan_id=7, kind=i % 5,
                               target='nest' if i % 2 else '', action='sample',
                               goal=Point(-1.0 * i, 0.5, 2.0),
                               group=['ugv1', 'uav2'][: i % 3], subtask_id=i)
            conn_header = None
            if topic == '/umbrella/dispatch':
                conn_header = {'topic': topic, 'type': msg._type, 'md5sum': msg._md5sum,
                               'message_definition': msg._full_text, 'latching': '1',
                               'callerid': '/umbrella_executor'}
            bag.write(topic, msg, stamp, connection_header=conn_header)
            written.append({'topic': topic, 'type': msg._type, 't_ns': stamp.to_nsec(),
                            'msg': to_plain(msg)})
    json.dump({'messages': written}, sys.stdout)


def main(argv):
    cmd = argv[1] if len(argv) > 1 else ''
    if cmd == 'probe':
        import genmsg  # noqa: F401
        import genpy  # noqa: F401
        import rosbag  # noqa: F401
        from geometry_msgs.msg import PoseStamped  # noqa: F401
        from nav_msgs.msg import Odometry  # noqa: F401
        json.dump({'ok': True}, sys.stdout)
    elif cmd == 'types':
        cmd_types(argv[2:])
    elif cmd == 'genmsg':
        cmd_genmsg(argv[2:])
    elif cmd == 'genpy':
        cmd_genpy(argv[2], argv[3])
    elif cmd == 'dynamic':
        with open(argv[3]) as f:
            cls = dynamic_class(argv[2], f.read())
        json.dump({'md5': cls._md5sum, 'full_text': cls._full_text}, sys.stdout)
    elif cmd == 'dump':
        cmd_dump(argv[2])
    elif cmd == 'write':
        cmd_write(argv[2], argv[3], argv[4])
    else:
        sys.exit(__doc__)


if __name__ == '__main__':
    main(sys.argv)
