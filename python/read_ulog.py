#!/usr/bin/env python3
"""An independent reader of a ULog export: PyPI `pyulog` (what PX4's Flight Review uses)
opens the file and prints, as JSON, each topic's sample count, field names, first and last
sample (every field, `timestamp` included) and first and last timestamps.

    python3 read_ulog.py FLIGHT.ulg
"""
import json
import sys

from pyulog import ULog


def sample(d, fields, i):
    """Sample `i` of a topic's data, every field as a float."""
    return {k: float(d.data[k][i]) for k in fields}


def main(path):
    log = ULog(path)
    out = {"topics": {}, "info": {k: str(v) for k, v in log.msg_info_dict.items()}}
    for d in log.data_list:
        fields = [f.field_name for f in d.field_data]
        n = len(d.data["timestamp"])
        out["topics"][d.name] = {
            "count": n,
            "fields": fields,
            "first": sample(d, fields, 0) if n else {},
            "last": sample(d, fields, -1) if n else {},
            "first_timestamp_us": int(d.data["timestamp"][0]) if n else None,
            "last_timestamp_us": int(d.data["timestamp"][-1]) if n else None,
        }
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1])
