#!/usr/bin/env python3
"""A ROS 1 publisher whose connections close (Python stdlib only), for the redial test.

    ros1_flaky_publisher.py MASTER_URI TOPIC

Registers /umbrella_flaky_publisher with the master as a publisher of TOPIC (std_msgs/String)
and answers requestTopic. Each subscriber connection k (1, 2, ...) gets a correct connection
header and one message "conn-k", then the publisher closes it, staying registered with the
master. Prints "READY", then "served k" per connection.
"""

import socket
import struct
import sys
import threading
import xmlrpc.client
from xmlrpc.server import SimpleXMLRPCServer

STRING_MD5 = "992ce8a1687cec8c8bd883ec73ca41d1"
master, topic = sys.argv[1], sys.argv[2]
name = "/umbrella_flaky_publisher"


def field_block(fields):
    body = b"".join(struct.pack("<I", len(f)) + f for f in (("%s=%s" % kv).encode() for kv in fields))
    return struct.pack("<I", len(body)) + body


def skip_header(conn):
    n = struct.unpack("<I", conn.recv(4, socket.MSG_WAITALL))[0]
    conn.recv(n, socket.MSG_WAITALL)


tcp = socket.socket()
tcp.bind(("127.0.0.1", 0))
tcp.listen(8)


def serve():
    k = 0
    while True:
        conn, _ = tcp.accept()
        k += 1
        skip_header(conn)
        conn.sendall(field_block([("callerid", name), ("md5sum", STRING_MD5),
                                  ("type", "std_msgs/String"), ("topic", topic)]))
        text = ("conn-%d" % k).encode()
        message = struct.pack("<I", len(text)) + text
        conn.sendall(struct.pack("<I", len(message)) + message)
        conn.shutdown(socket.SHUT_RDWR)
        conn.close()
        print("served", k, flush=True)


threading.Thread(target=serve, daemon=True).start()
rpc = SimpleXMLRPCServer(("127.0.0.1", 0), logRequests=False, allow_none=True)
rpc.register_function(
    lambda caller, t, protocols: [1, "ready", ["TCPROS", "127.0.0.1", tcp.getsockname()[1]]],
    "requestTopic")
rpc.register_function(lambda caller: [1, "", 0], "getPid")
uri = "http://127.0.0.1:%d/" % rpc.server_address[1]
threading.Thread(target=rpc.serve_forever, daemon=True).start()
xmlrpc.client.ServerProxy(master).registerPublisher(name, topic, "std_msgs/String", uri)
print("READY", flush=True)
threading.Event().wait()
