#!/usr/bin/env python3
"""Copies an `umbrella run` recording, changing one thing a replay must notice.

Usage: tamper_mcap.py IN.mcap OUT.mcap [--as-version-1 | --foreign-argv]

The copy's first `replanned` event claims 7 more tree nodes than the search explored; every
other record is copied unchanged (metadata included), with the official Python `mcap` writer.

With --as-version-1 no message changes: the copy's run metadata loses its `config` (the
resolved options), as recordings of version 1 had only the arguments (`argv`), and the
arguments lose `--no-transpositions`, `--no-polish`, `--sampling disc` and `--rollout
uniform`, flags version 1 did not have (it always searched, sampled and rolled out that way):
the copy of a run made with those flags is what version 1 recorded for the same run.

With --foreign-argv no message changes either: the recorded arguments become ones no version
of the command line accepts, as if a flag had been renamed since the recording.
"""

import json
import sys

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer


def main():
    src, dst = sys.argv[1], sys.argv[2]
    as_v1 = "--as-version-1" in sys.argv[3:]
    foreign = "--foreign-argv" in sys.argv[3:]
    edit_metadata = as_v1 or foreign
    with open(src, "rb") as f, open(dst, "wb") as out:
        reader = make_reader(f)
        writer = Writer(out, compression=CompressionType.NONE)
        writer.start(profile="", library="tamper_mcap.py")
        for m in reader.iter_metadata():
            metadata = dict(m.metadata)
            if edit_metadata and m.name == "umbrella.run":
                if "config" not in metadata or "argv" not in metadata:
                    print("FAIL: no config/argv metadata to edit", file=sys.stderr)
                    sys.exit(1)
                if as_v1:
                    del metadata["config"]
                    argv = json.loads(metadata["argv"])
                    kept = []
                    skip = False
                    for a in argv:
                        if skip:
                            skip = False
                        elif a in ("--sampling", "--rollout"):
                            skip = True
                        elif a not in ("--no-transpositions", "--no-polish"):
                            kept.append(a)
                    metadata["argv"] = json.dumps(kept)
                else:
                    metadata["argv"] = json.dumps(["run", "--a-flag-renamed-since", "1"])
            writer.add_metadata(m.name, metadata)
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
            if not edit_metadata and not changed and channel.topic == "/umbrella/event":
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
    if not edit_metadata and not changed:
        print("FAIL: no replanned event to tamper with", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
