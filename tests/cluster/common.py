"""What the cluster tests share: a campaign flown on this machine in one run, and the merged
report compared with it to the last bit."""

import json
import subprocess


def single_run(quadstack, campaign, json_path):
    subprocess.run([quadstack, "sweep", "--campaign", campaign, "--json", json_path],
                   check=True, capture_output=True, text=True, timeout=900)
    with open(json_path) as f:
        return json.load(f)


def comparable(report):
    """A report without what differs between runs of the same flights: wall time, throughput,
    the shards' provenance, and where the worst draws' scenario files were written (a run
    with --out names them)."""
    r = json.loads(json.dumps(report))
    for k in ["wall_s", "vehicle_s_per_s", "shards"]:
        r.pop(k, None)
    for law in r.get("laws", []):
        for w in law.get("worst", []):
            w.pop("scenario_file", None)
    return r


def first_difference(a, b, path=""):
    """The path of the first value that differs, and the two values."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if a.get(k) != b.get(k):
                return first_difference(a.get(k), b.get(k), f"{path}.{k}")
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            if x != y:
                return first_difference(x, y, f"{path}[{i}]")
    return f"{path}: {json.dumps(a)[:200]} against {json.dumps(b)[:200]}"


def same_flights(merged, one):
    """None when the merged report is the single run's to the last bit (every float parsed
    from the same shortest round-trip text), else the first key that differs."""
    a, b = comparable(merged), comparable(one)
    if a == b:
        return None
    return "merged against one run at " + first_difference(a, b)
