#!/usr/bin/env python3
"""A Foxglove WebSocket protocol client for the live-view test. It offers the subprotocol
`foxglove.sdk.v1` (the ws-protocol's messages with inline schemas), which the foxglove SDK's
server (0.30) negotiates; it refuses the older name `foxglove.websocket.v1`.

    foxglove_client.py listen URL OUT.json
        Connects, subscribes to every advertised channel, decodes every message until the
        server closes the connection (the run ended), validates the first messages of each
        channel against the channel's JSON schema, and writes what it saw to OUT.json.
    foxglove_client.py check OUT.json RUN.mcap
        Compares what was seen live with the recording (Python `mcap` reader): the same
        topics, schemas and encodings, and every live message byte-identical to a recorded
        one on its topic. Prints a JSON verdict.

Binary frames (little-endian): opcode 1 = message data (u32 subscription id, u64 log time ns,
payload), opcode 2 = time (u64 ns).
"""
import hashlib
import json
import struct
import sys

VALIDATE_PER_TOPIC = 3


def listen(url, out_path):
    import jsonschema
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    server_info = None
    channels = {}  # channel id -> advertised channel
    subscribed = {}  # subscription id -> channel id
    seen = {}  # topic -> {"count", "first_ns", "last_ns", "digests", "validated"}
    times = []
    errors = []
    with connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None,
                 open_timeout=10) as ws:
        if ws.subprotocol != "foxglove.sdk.v1":
            errors.append(f"server chose subprotocol {ws.subprotocol!r}")
        while True:
            try:
                frame = ws.recv(timeout=60)
            except (ConnectionClosed, TimeoutError):
                break
            if isinstance(frame, str):
                msg = json.loads(frame)
                op = msg.get("op")
                if op == "serverInfo":
                    server_info = msg
                elif op == "advertise":
                    new = []
                    for ch in msg["channels"]:
                        channels[ch["id"]] = ch
                        sub = len(subscribed) + 1
                        subscribed[sub] = ch["id"]
                        new.append({"id": sub, "channelId": ch["id"]})
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                continue
            opcode = frame[0]
            if opcode == 2:
                (t,) = struct.unpack_from("<Q", frame, 1)
                times.append(t)
            elif opcode == 1:
                sub, t = struct.unpack_from("<IQ", frame, 1)
                payload = frame[13:]
                ch = channels[subscribed[sub]]
                topic = ch["topic"]
                s = seen.setdefault(topic, {"count": 0, "first_ns": t, "last_ns": t,
                                            "digests": [], "validated": 0})
                s["count"] += 1
                s["last_ns"] = t
                s["digests"].append(hashlib.sha1(payload).hexdigest())
                try:
                    value = json.loads(payload)
                except ValueError as e:
                    errors.append(f"{topic}: message is not JSON: {e}")
                    continue
                if s["validated"] < VALIDATE_PER_TOPIC:
                    try:
                        jsonschema.validate(value, json.loads(ch["schema"]))
                        s["validated"] += 1
                    except jsonschema.ValidationError as e:
                        errors.append(f"{topic}: does not match {ch['schemaName']}: {e.message}")
                if topic == "/robots" and "first_robots" not in s:
                    s["first_robots"] = len(value.get("poses", []))
    rates = {}
    for topic, s in seen.items():
        span = (s["last_ns"] - s["first_ns"]) / 1e9
        rates[topic] = round((s["count"] - 1) / span, 3) if span > 0 else None
    json.dump({
        "server_info": server_info,
        "channels": sorted(
            ({"topic": c["topic"], "encoding": c["encoding"], "schemaName": c["schemaName"],
              "schemaEncoding": c.get("schemaEncoding"), "schema": c["schema"]}
             for c in channels.values()), key=lambda c: c["topic"]),
        "seen": seen,
        "rates_per_mission_s": rates,
        "times": {"count": len(times), "monotonic": all(a <= b for a, b in zip(times, times[1:])),
                  "first": times[0] if times else None, "last": times[-1] if times else None},
        "errors": errors,
    }, open(out_path, "w"))


def check(live_path, mcap_path):
    from mcap.reader import make_reader

    live = json.load(open(live_path))
    recorded = {}  # topic -> set of digests
    schemas = {}
    with open(mcap_path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            recorded.setdefault(channel.topic, set()).add(hashlib.sha1(message.data).hexdigest())
            schemas[channel.topic] = (channel.message_encoding, schema.name, schema.encoding,
                                      schema.data.decode())
    problems = []
    for c in live["channels"]:
        want = schemas.get(c["topic"])
        if want is None:
            continue  # a channel with no recorded message: nothing to compare
        got = (c["encoding"], c["schemaName"], c["schemaEncoding"], c["schema"])
        if got != want:
            problems.append(f"{c['topic']}: live channel {got[:3]} differs from the recording's {want[:3]}")
    not_recorded = 0
    for topic, s in live["seen"].items():
        missing = [d for d in s["digests"] if d not in recorded.get(topic, set())]
        not_recorded += len(missing)
        if missing:
            problems.append(f"{topic}: {len(missing)} of {s['count']} live messages are not in the recording")
    print(json.dumps({
        "live_topics": sorted(live["seen"]),
        "recorded_topics": sorted(recorded),
        "advertised_topics": [c["topic"] for c in live["channels"]],
        "not_recorded": not_recorded,
        "problems": problems,
    }))


if __name__ == "__main__":
    if sys.argv[1] == "listen":
        listen(sys.argv[2], sys.argv[3])
    elif sys.argv[1] == "check":
        check(sys.argv[2], sys.argv[3])
    else:
        sys.exit(f"unknown mode {sys.argv[1]}")
