#!/usr/bin/env python3
"""An independent reader of a quadstack flight log: the PyPI `mcap` package (Foxglove's own
reader) opens the MCAP file and prints, as JSON on stdout, what the tests compare with what
was published: per channel its schema (name, encoding), message encoding and message count;
the metadata records; the attachments; and the values of /state (seq, position) and
/actuator (seq, thrust).

    python3 read_flight.py FLIGHT.mcap
"""
import json
import sys

from mcap.reader import make_reader


def main(path):
    out = {"channels": {}, "metadata": {}, "attachments": [], "state": [], "actuator": []}
    with open(path, "rb") as f:
        reader = make_reader(f)
        out["profile"] = reader.get_header().profile
        summary = reader.get_summary()
        counts = summary.statistics.channel_message_counts
        for cid, ch in summary.channels.items():
            schema = summary.schemas.get(ch.schema_id)
            out["channels"][ch.topic] = {
                "schema": schema.name if schema else None,
                "schema_encoding": schema.encoding if schema else None,
                "schema_is_json": bool(schema) and isinstance(json.loads(schema.data), dict),
                "message_encoding": ch.message_encoding,
                "count": counts.get(cid, 0),
            }
        for m in reader.iter_metadata():
            out["metadata"][m.name] = dict(m.metadata)
        for a in reader.iter_attachments():
            out["attachments"].append({"name": a.name, "media_type": a.media_type, "size": len(a.data)})
        for _schema, channel, message in reader.iter_messages(topics=["/state", "/actuator"]):
            v = json.loads(message.data)
            if channel.topic == "/state":
                assert message.log_time == v["timestamp_ns"], "log time is the message's timestamp"
                out["state"].append([v["seq"]] + v["p_ned_m"])
            else:
                out["actuator"].append([v["seq"], v["thrust_n"]])
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1])
