#!/usr/bin/env python3
"""Misbehaving ROS 1 publishers (Python stdlib only), for the bridge's robustness test.

    ros1_bad_publisher.py MASTER_URI MD5_TOPIC FRAME_TOPIC

Registers /umbrella_bad_publisher with the master as a publisher of both topics
(geometry_msgs/PoseStamped) and answers requestTopic; on MD5_TOPIC it answers the subscriber's
connection header with a wrong md5sum, on FRAME_TOPIC with a correct header followed by a
frame whose length prefix claims 4 GiB. Prints "READY", then one line per connection served.
"""

import socket
import struct
import sys
import threading
import xmlrpc.client
from xmlrpc.server import SimpleXMLRPCServer

POSE_MD5 = "d3812c3cbc69362b77dc0b19b345f8f5"
master, md5_topic, frame_topic = sys.argv[1], sys.argv[2], sys.argv[3]
name = "/umbrella_bad_publisher"


def header(fields):
    body = b"".join(struct.pack("<I", len(f)) + f for f in (("%s=%s" % kv).encode() for kv in fields))
    return struct.pack("<I", len(body)) + body


def read_header(conn):
    n = struct.unpack("<I", conn.recv(4, socket.MSG_WAITALL))[0]
    data = b""
    while len(data) < n:
        chunk = conn.recv(n - len(data))
        if not chunk:
            break
        data += chunk
    fields, i = {}, 0
    while i < len(data):
        ln = struct.unpack("<I", data[i:i + 4])[0]
        k, _, v = data[i + 4:i + 4 + ln].decode().partition("=")
        fields[k] = v
        i += 4 + ln
    return fields


tcp = socket.socket()
tcp.bind(("127.0.0.1", 0))
tcp.listen(8)


def serve():
    while True:
        conn, _ = tcp.accept()
        h = read_header(conn)
        topic = h.get("topic")
        if topic == md5_topic:
            conn.sendall(header([("callerid", name), ("md5sum", "0" * 32),
                                 ("type", "geometry_msgs/PoseStamped")]))
        else:
            conn.sendall(header([("callerid", name), ("md5sum", POSE_MD5),
                                 ("type", "geometry_msgs/PoseStamped")]))
            conn.sendall(struct.pack("<I", 0xFFFFFFF0) + b"garbage")
        print("served", topic, flush=True)


threading.Thread(target=serve, daemon=True).start()
rpc = SimpleXMLRPCServer(("127.0.0.1", 0), logRequests=False, allow_none=True)
rpc.register_function(
    lambda caller, topic, protocols: [1, "ready", ["TCPROS", "127.0.0.1", tcp.getsockname()[1]]],
    "requestTopic")
rpc.register_function(lambda caller: [1, "", 0], "getPid")
uri = "http://127.0.0.1:%d/" % rpc.server_address[1]
threading.Thread(target=rpc.serve_forever, daemon=True).start()
m = xmlrpc.client.ServerProxy(master)
for t in (md5_topic, frame_topic):
    m.registerPublisher(name, t, "geometry_msgs/PoseStamped", uri)
print("READY", flush=True)
threading.Event().wait()
