#!/usr/bin/env python3
"""A ground station in a few lines, with the PyPI `eclipse-zenoh` package (1.10, the crate's
minor): watch a vehicle's telemetry and set a gain.

    python3 ground_station.py --connect tcp/127.0.0.1:7447 --vehicle sim-realtime --law PID --set kp=6

Exits 0 when telemetry arrived and the gain change was applied (the reply comes after
position_control applied it), 1 otherwise, printing why."""
import argparse
import json
import sys
import threading

import zenoh


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", default="tcp/127.0.0.1:7447")
    ap.add_argument("--vehicle", default="sim-realtime")
    ap.add_argument("--law", default="PID")
    ap.add_argument("--set", default="kp=6", help="NAME=VALUE")
    ap.add_argument("--samples", type=int, default=10, help="telemetry samples to wait for")
    ap.add_argument("--timeout", type=float, default=10.0)
    a = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([a.connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    base = f"quadstack/{a.vehicle}"
    got = []
    enough = threading.Event()

    def on_state(sample):
        if str(sample.encoding).startswith("application/json"):
            got.append(json.loads(sample.payload.to_string()))
        else:
            got.append(sample.payload.to_bytes())
        if len(got) >= a.samples:
            enough.set()

    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(f"{base}/telemetry/state", on_state)
        if not enough.wait(a.timeout):
            print(f"only {len(got)} telemetry samples in {a.timeout} s", file=sys.stderr)
            return 1
        print(f"telemetry: {len(got)} samples, last {got[-1]}")

        def ask(key, body=None):
            replies = session.get(key, payload=None if body is None else json.dumps(body),
                                  timeout=a.timeout)
            for r in replies:
                if r.ok is not None:
                    return json.loads(r.ok.payload.to_string())
                return json.loads(r.err.payload.to_string())
            return {"ok": False, "error": "no reply"}

        before = ask(f"{base}/gains/{a.law}")
        name, value = a.set.split("=", 1)
        reply = ask(f"{base}/gains/{a.law}/set", {name: float(value)})
        print(f"set {name}={value}: {reply}")
        if not reply.get("ok"):
            print(f"refused: {reply.get('error')}", file=sys.stderr)
            return 1
        if reply["applied"][name] != float(value) or reply["version"] <= before["version"]:
            print(f"not applied as asked: before {before}, reply {reply}", file=sys.stderr)
            return 1
        bad = ask(f"{base}/gains/{a.law}/set", {name: -1.0})
        if bad.get("ok"):
            print(f"a negative gain was accepted: {bad}", file=sys.stderr)
            return 1
        sub.undeclare()
    return 0


if __name__ == "__main__":
    sys.exit(main())
