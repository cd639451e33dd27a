#!/usr/bin/env python3
"""Checks an edgeslam2 recording with the official `mcap` reader: lists its channels with their
schema and message count, validates every JSON message against its channel's JSON schema, and
prints the file size per minute of recorded time. Exit status 1 on any invalid message or a
missing channel.

    python3 scripts/check_recording.py out/run.mcap
    python3 scripts/check_recording.py --sync out/run.mcap   (a run with --edge: /edgeslam2/sync too)

Needs `pip install mcap jsonschema` (scripts/test.sh's environment has them).
"""

import json
import os
import sys
from collections import Counter

import jsonschema
from mcap.reader import make_reader

EXPECTED = [
    "/edgeslam2/sequence",
    "/camera/calibration",
    "/edgeslam2/frame_input",
    "/camera/image",
    "/camera/pose",
    "/tf",
    "/edgeslam2/frame",
    "/map/keyframes",
    "/map/points",
]


def main(path, expected):
    counts = Counter()
    schemas = {}
    validators = {}
    invalid = 0
    first_ns = last_ns = None
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            topic = channel.topic
            counts[topic] += 1
            if schema is None or schema.encoding != "jsonschema":
                print(f"{topic}: no JSON schema")
                invalid += 1
                continue
            schemas[topic] = schema.name
            validator = validators.get(schema.id)
            if validator is None:
                spec = json.loads(schema.data)
                validator = jsonschema.Draft7Validator(spec)
                validators[schema.id] = validator
            errors = list(validator.iter_errors(json.loads(message.data)))
            if errors:
                invalid += 1
                if invalid <= 10:
                    print(f"{topic} message {counts[topic]}: {errors[0].message}")
            if topic == "/edgeslam2/frame_input":
                first_ns = message.log_time if first_ns is None else first_ns
                last_ns = message.log_time
    print(f"{'topic':<26} {'schema':<28} messages")
    for topic in sorted(counts):
        print(f"{topic:<26} {schemas.get(topic, '?'):<28} {counts[topic]}")
    size = os.path.getsize(path)
    if first_ns is not None and last_ns > first_ns:
        minutes = (last_ns - first_ns) / 1e9 / 60
        print(f"{size / 1e6:.1f} MB over {minutes * 60:.1f} s of frames: {size / 1e6 / minutes:.0f} MB per minute")
    missing = [t for t in expected if counts[t] == 0]
    if missing:
        print("missing channels:", ", ".join(missing))
    print(f"{sum(counts.values())} messages, {invalid} invalid")
    return 1 if invalid or missing else 0


if __name__ == "__main__":
    args = sys.argv[1:]
    expected = list(EXPECTED)
    if args[:1] == ["--sync"]:
        expected.append("/edgeslam2/sync")
        args = args[1:]
    if len(args) != 1:
        sys.exit(__doc__)
    sys.exit(main(args[0], expected))
