#!/usr/bin/env python3
"""Copies an `umbrella run` recording, changing one thing a replay must notice.

Usage: tamper_mcap.py IN.mcap OUT.mcap

The copy's first `replanned` event claims 7 more tree nodes than the search explored; every
other record is copied unchanged (metadata included), with the official Python `mcap` writer.
"""

import json
import sys

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer


def main():
    src, dst = sys.argv[1], sys.argv[2]
    with open(src, "rb") as f, open(dst, "wb") as out:
        reader = make_reader(f)
        writer = Writer(out, compression=CompressionType.NONE)
        writer.start(profile="", library="tamper_mcap.py")
        for m in reader.iter_metadata():
            writer.add_metadata(m.name, m.metadata)
        schema_ids, channel_ids = {}, {}
        info = reader.get_summary()
        for sid, s in info.schemas.items():
            schema_ids[sid] = writer.register_schema(s.name, s.encoding, s.data)
        for cid, c in info.channels.items():
            channel_ids[cid] = writer.register_channel(
                c.topic, c.message_encoding, schema_ids[c.schema_id], c.metadata
            )
        changed = False
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            data = message.data
            if not changed and channel.topic == "/umbrella/event":
                value = json.loads(data)
                if value["kind"] == "replanned":
                    value["nodes"] += 7
                    data = json.dumps(value).encode()
                    changed = True
            writer.add_message(
                channel_ids[channel.id], message.log_time, data, message.publish_time,
                message.sequence,
            )
        writer.finish()
    if not changed:
        print("FAIL: no replanned event to tamper with", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
