#!/usr/bin/env python3
"""Independent check of an `umbrella run` recording with the official Python `mcap` reader.

Usage: check_mcap.py RUN.mcap SUMMARY.json

Reads every channel twice (indexed reader, and a plain stream of records), decodes every
message as JSON against its channel's encoding, validates it against its jsonschema when the
`jsonschema` package is present, and checks the counts against the run's summary: per-topic
message counts, and the replans, completions, failures and steps the summary reports.
Exits non-zero with a message on the first mismatch; prints `ok: ...` on success.
"""

import collections
import json
import sys

from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader

try:
    import jsonschema
except ImportError:  # optional: the structure checks below run regardless
    jsonschema = None


def fail(msg):
    print(f"FAIL: {msg}", file=sys.stderr)
    sys.exit(1)


def main():
    path, summary_path = sys.argv[1], sys.argv[2]
    with open(summary_path) as f:
        summary = json.load(f)

    counts = collections.Counter()
    kinds = collections.Counter()
    validators = {}
    decoded = 0
    with open(path, "rb") as f:
        reader = make_reader(f)
        info = reader.get_summary()
        if info is None:
            fail("no summary section: the file was not finished")
        topics = {c.topic for c in info.channels.values()}
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding != "json" or schema.encoding != "jsonschema":
                fail(f"{channel.topic}: encoding {channel.message_encoding}/{schema.encoding}")
            value = json.loads(message.data)
            decoded += 1
            schema_json = json.loads(schema.data)
            if schema_json.get("title") != schema.name:
                fail(f"{channel.topic}: schema {schema.name} is titled {schema_json.get('title')}")
            if jsonschema is not None:
                v = validators.get(schema.id)
                if v is None:
                    v = validators[schema.id] = jsonschema.Draft7Validator(schema_json)
                errors = list(v.iter_errors(value))
                if errors:
                    fail(f"{channel.topic} message {message.sequence}: {errors[0].message}")
            counts[channel.topic] += 1
            if channel.topic == "/umbrella/event":
                kinds[value["kind"]] += 1
            if channel.topic in ("/robots", "/targets"):
                for p in value["poses"]:
                    float(p["position"]["x"]) + float(p["position"]["y"])
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}

    # The same file as a plain stream of records (no index), as a crash-recovery reader sees it.
    with open(path, "rb") as f:
        streamed = sum(1 for r in StreamReader(f).records if isinstance(r, Message))
    if streamed != decoded:
        fail(f"indexed read found {decoded} messages, streaming read {streamed}")

    run = metadata.get("umbrella.run")
    if run is None:
        fail("no umbrella.run metadata")
    for key in ("seed", "argv", "scene", "scene_toml", "search_seed"):
        if key not in run:
            fail(f"metadata lacks {key}")
    json.loads(run["argv"])

    expected = summary["recording"]["messages"]
    if set(expected) != topics:
        fail(f"summary lists channels {sorted(expected)}, file has {sorted(topics)}")
    for topic in topics:
        if counts[topic] != expected[topic]:
            fail(f"{topic}: {counts[topic]} messages in the file, {expected[topic]} in the summary")
    if sum(counts.values()) != summary["recording"]["total"]:
        fail("total message count differs from the summary")

    steps = counts["/umbrella/observation"]
    for topic in ("/robots", "/targets", "/scene", "/umbrella/dispatch"):
        if counts[topic] != steps:
            fail(f"{topic}: {counts[topic]} messages for {steps} steps")
    checks = [
        ("replans", kinds["replanned"], len(summary["replans"])),
        ("plans", counts["/umbrella/plan"], len(summary["replans"])),
        ("forecasts", counts["/umbrella/forecast"], len(summary["replans"])),
        ("completions", kinds["completed"], summary["subtasks_completed"]),
        ("starts", kinds["started"], summary["subtasks_completed"]),
        ("failures", kinds["failed"], len(summary["failures"])),
        ("steps", steps, int(round(summary["end_time"] / summary.get("dt", 1.0))) + 1),
        ("final report", counts["/umbrella/report"], 1),
        ("map", counts["/map"], 1),
    ]
    for what, got, want in checks:
        if got != want:
            fail(f"{what}: {got} in the recording, {want} per the summary")

    note = "" if jsonschema is not None else " (jsonschema not installed: schemas not validated)"
    print(f"ok: {decoded} messages on {len(topics)} channels decoded{note}")


if __name__ == "__main__":
    main()
