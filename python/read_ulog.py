#!/usr/bin/env python3
"""An independent reader of a ULog export: PyPI `pyulog` (what PX4's Flight Review uses)
opens the file and prints, as JSON, each topic's sample count, field names and first sample.

    python3 read_ulog.py FLIGHT.ulg
"""
import json
import sys

from pyulog import ULog


def main(path):
    log = ULog(path)
    out = {"topics": {}, "info": {k: str(v) for k, v in log.msg_info_dict.items()}}
    for d in log.data_list:
        fields = [f.field_name for f in d.field_data]
        first = {k: float(d.data[k][0]) for k in fields} if len(d.data["timestamp"]) else {}
        out["topics"][d.name] = {"count": len(d.data["timestamp"]), "fields": fields, "first": first,
                                 "last_timestamp_us": int(d.data["timestamp"][-1]) if len(d.data["timestamp"]) else None}
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1])
