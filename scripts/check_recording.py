#!/usr/bin/env python3
"""Checks a WayFASTER recording with the official `mcap` reader (and mcap-protobuf-support).

It opens the file, reads the summary, decodes every message of every channel (protobuf through
its FileDescriptorSet, JSON through json.loads and then validated against the channel's own
JSON Schema with the `jsonschema` package), and prints one JSON line:
{"file", "channels": {topic: count}, "messages", "duration_s", "metadata", "attachments"}.
It exits non-zero when the file does not open, a message does not decode or does not follow
its channel's schema, or a topic named with --require has no message.

Usage: check_recording.py FILE [--require TOPIC ...] [--no-schemas]
"""

import argparse
import json
import sys

import jsonschema
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("file")
    ap.add_argument("--require", nargs="*", default=[], help="topics that must have messages")
    ap.add_argument(
        "--no-schemas",
        action="store_true",
        help="decode JSON without validating it (for files of placeholder payloads)",
    )
    args = ap.parse_args()

    factory = DecoderFactory()
    decoders = {}
    validators = {}
    counts = {}
    errors = []
    first = last = None
    with open(args.file, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            errors.append("no summary section")
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            first = message.log_time if first is None else min(first, message.log_time)
            last = message.log_time if last is None else max(last, message.log_time)
            try:
                if channel.message_encoding == "json":
                    value = json.loads(message.data)
                    checked = schema is not None and schema.encoding == "jsonschema"
                    if checked and schema.data and not args.no_schemas:
                        if channel.id not in validators:
                            doc = json.loads(schema.data)
                            cls = jsonschema.validators.validator_for(doc)
                            cls.check_schema(doc)
                            validators[channel.id] = cls(doc)
                        validators[channel.id].validate(value)
                else:
                    key = channel.id
                    if key not in decoders:
                        decoders[key] = factory.decoder_for(channel.message_encoding, schema)
                    if decoders[key] is None:
                        raise ValueError(f"no decoder for {channel.message_encoding}")
                    decoders[key](message.data)
            except jsonschema.ValidationError as e:
                if len(errors) < 20:
                    where = "/".join(str(p) for p in e.absolute_path) or "the message"
                    errors.append(f"{channel.topic} @ {message.log_time}: {where}: {e.message}")
            except Exception as e:  # noqa: BLE001 - every failure is reported, none hidden
                if len(errors) < 20:
                    errors.append(f"{channel.topic} @ {message.log_time}: {e}")
        metadata = sorted({m.name for m in reader.iter_metadata()})
        attachments = sorted({a.name for a in reader.iter_attachments()})
        if summary is not None:
            listed = {c.topic for c in summary.channels.values()}
            for topic in listed - set(counts):
                counts[topic] = 0
    missing = [t for t in args.require if counts.get(t, 0) == 0]
    out = {
        "file": args.file,
        "channels": dict(sorted(counts.items())),
        "messages": sum(counts.values()),
        "duration_s": (last - first) / 1e9 if first is not None else 0.0,
        "first_log_s": first / 1e9 if first is not None else None,
        "last_log_s": last / 1e9 if last is not None else None,
        "metadata": metadata,
        "attachments": attachments,
        "missing": missing,
        "errors": errors,
    }
    print(json.dumps(out))
    return 1 if errors or missing else 0


if __name__ == "__main__":
    sys.exit(main())
