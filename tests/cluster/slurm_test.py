"""A campaign through a real Slurm: a one-node cluster (slurm.py) started for the test, the
shipped deploy/slurm/submit.sh submitting the array of shards and the dependent merge. Run by
tests/cluster.rs; exits non-zero naming the first check that failed.

Checks, in order:
  1. the array's shards and the merge finish; the merged report equals the single-machine
     run's to the bit, and records each shard's file, host and wall time;
  2. re-submitted, every shard is skipped (already done: the files untouched) and the merge
     gives the same report;
  3. a shard lost with a half-written file beside it (what a killed task leaves: only the
     temporary name) is flown again by a re-submission, the others skipped; the same report;
  4. bad input, each refused naming what is wrong, and nothing submitted: N = 0, a campaign
     that does not load (the file and the field named); and at the merge, shards of two
     campaigns and a truncated shard file (each named);
  5. `quadstack tune --shards 2 --runner slurm`: every evaluation a Slurm array of two
     (deploy/slurm/tune-eval.sbatch); the report equals the local run's to the bit.
"""

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import common  # noqa: E402
import slurm  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SUBMIT = os.path.join(ROOT, "deploy", "slurm", "submit.sh")


def fail(what, cluster=None):
    print(f"FAILED: {what}")
    if cluster:
        for n in ["slurmctld", "slurmd"]:
            print(f"--- {n} ---\n{cluster.log(n)}")
    sys.exit(1)


def submit(cluster, campaign, n, out, quadstack, *extra):
    o = subprocess.run(["bash", SUBMIT, campaign, str(n), out, quadstack, *extra],
                       capture_output=True, text=True, env=cluster.env)
    if o.returncode != 0:
        return None, o
    m = re.search(r"array (\d+) \((\d+) shards\), merge (\d+)", o.stdout)
    if not m:
        fail(f"submit.sh printed no job ids: {o.stdout} {o.stderr}")
    return (int(m.group(1)), int(m.group(3))), o


def run(cluster, campaign, n, out, quadstack):
    ids, o = submit(cluster, campaign, n, out, quadstack)
    if ids is None:
        fail(f"submit.sh refused a good campaign: {o.stderr}", cluster)
    array, merge = ids
    states = cluster.wait_done(array, 600)
    if set(states) != {"COMPLETED"}:
        fail(f"array {array}: {states}: {shard_logs(out)}", cluster)
    states = cluster.wait_done(merge, 120)
    if states != ["COMPLETED"]:
        fail(f"merge {merge}: {states}: {merge_log(out, merge)}", cluster)
    with open(os.path.join(out, "sweep.json")) as f:
        return array, merge, json.load(f)


def shard_logs(out):
    logs = sorted(f for f in os.listdir(out) if f.startswith("slurm-") and "merge" not in f)
    return {f: open(os.path.join(out, f)).read() for f in logs}


def merge_log(out, merge):
    p = os.path.join(out, f"slurm-merge-{merge}.out")
    return open(p).read() if os.path.exists(p) else "(no log)"


def array_logs(out, array, n):
    return [open(os.path.join(out, f"slurm-{array}_{i}.out")).read() for i in range(1, n + 1)]


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--bin", required=True, help="the directory of the quadstack binary")
    p.add_argument("--campaign", required=True)
    p.add_argument("--shards", type=int, default=3)
    a = p.parse_args()
    quadstack = os.path.join(os.path.abspath(a.bin), "quadstack")
    campaign = os.path.abspath(a.campaign)
    n = a.shards
    tmp = tempfile.mkdtemp(prefix="quadstack-slurm-")
    try:
        with slurm.LocalSlurm(os.path.join(tmp, "cluster")) as cluster:
            one = common.single_run(quadstack, campaign, os.path.join(tmp, "one.json"))
            out = os.path.join(tmp, "out")

            # 1. the array and the merge
            array, merge, merged = run(cluster, campaign, n, out, quadstack)
            diff = common.same_flights(merged, one)
            if diff:
                fail(f"the merged report is not the single run's: {diff}")
            shards = merged.get("shards", [])
            if sorted(s["shard"] for s in shards) != sorted(f"{i}/{n}" for i in range(1, n + 1)):
                fail(f"the merged report's shards: {shards}")
            if any(s["host"].split(".")[0] != cluster.host or s["wall_s"] <= 0 for s in shards):
                fail(f"the shards' hosts and wall times: {shards}")
            flights = sum(s["flights"] for s in shards)
            print(f"1. array {array} of {n} shards and merge {merge}: {flights} flights on "
                  f"{cluster.host}, merged equal to the single run (every law's figures)")

            # 2. re-submitted: every shard skipped, the same report
            files = {f: os.stat(os.path.join(out, f)).st_mtime_ns
                     for f in os.listdir(out) if f.startswith("shard-")}
            if len(files) != n:
                fail(f"shard files: {sorted(files)}")
            array, merge, again = run(cluster, campaign, n, out, quadstack)
            logs = array_logs(out, array, n)
            if not all("already done" in l for l in logs):
                fail(f"a re-submitted shard was flown again: {logs}")
            if any(os.stat(os.path.join(out, f)).st_mtime_ns != t for f, t in files.items()):
                fail("a re-submission rewrote a finished shard")
            if common.same_flights(again, one):
                fail(f"the re-merged report differs: {common.same_flights(again, one)}")
            print(f"2. re-submitted (array {array}): all {n} shards skipped, the same report")

            # 3. a shard lost mid-write: only its temporary file is there
            lost = os.path.join(out, f"shard-2-of-{n}.json")
            os.remove(lost)
            with open(os.path.join(out, f".shard-2-of-{n}.json.partial-99999"), "w") as f:
                f.write('{"campaign": "smoke", "seed": 2, "lau')
            array, merge, third = run(cluster, campaign, n, out, quadstack)
            logs = array_logs(out, array, n)
            flown = [i + 1 for i, l in enumerate(logs) if "already done" not in l]
            if flown != [2]:
                fail(f"after losing shard 2, the re-submission flew {flown}: {logs}")
            if common.same_flights(third, one):
                fail(f"the report after re-flying shard 2 differs: {common.same_flights(third, one)}")
            print(f"3. shard 2 lost (a partial file beside it): re-submitted, only shard 2 flew; "
                  f"the same report")

            # 4. bad input
            before = subprocess.run(["squeue", "-h"], capture_output=True, text=True,
                                    env=cluster.env).stdout
            ids, o = submit(cluster, campaign, 0, os.path.join(tmp, "bad0"), quadstack)
            if ids is not None or "N must be" not in o.stderr:
                fail(f"N = 0: {o.stdout} {o.stderr}")
            print(f"4. N = 0: {o.stderr.strip()}")
            bad = os.path.join(tmp, "bad.toml")
            with open(campaign) as f:
                text = f.read()
            with open(bad, "w") as f:
                f.write(re.sub(r"draws_per_law = \d+", "draws_per_law = 0", text))
            ids, o = submit(cluster, bad, n, os.path.join(tmp, "bad1"), quadstack)
            if ids is not None or "bad.toml" not in o.stderr or "draws_per_law" not in o.stderr:
                fail(f"a campaign that does not load: {o.stdout} {o.stderr}")
            print(f"4. a campaign that does not load: {o.stderr.strip().splitlines()[-1]}")
            after = subprocess.run(["squeue", "-h"], capture_output=True, text=True,
                                   env=cluster.env).stdout
            if os.path.exists(os.path.join(tmp, "bad1")) or after != before:
                fail("a refused submission submitted or created something")
            # Shards of two campaigns: another seed's shard 2 among this one's.
            other = os.path.join(tmp, "other.toml")
            with open(other, "w") as f:
                f.write(re.sub(r"seed = \d+", "seed = 99", text))
            oshard = os.path.join(tmp, f"other-2-of-{n}.json")
            subprocess.run([quadstack, "sweep", "--campaign", other, "--shard", f"2/{n}",
                            "--shard-out", oshard], check=True, capture_output=True)
            given = [os.path.join(out, f"shard-{i}-of-{n}.json") for i in (1, 3)] + [oshard]
            o = subprocess.run([quadstack, "sweep", "merge", "--campaign", campaign, *given],
                               capture_output=True, text=True)
            if o.returncode == 0 or oshard not in o.stderr or "seed 99" not in o.stderr:
                fail(f"shards of two campaigns merged: {o.stderr}")
            print(f"4. shards of two campaigns: {o.stderr.strip().splitlines()[-1]}")
            trunc = os.path.join(tmp, f"truncated-2-of-{n}.json")
            with open(os.path.join(out, f"shard-2-of-{n}.json")) as f:
                whole = f.read()
            with open(trunc, "w") as f:
                f.write(whole[: len(whole) // 2])
            given = given[:2] + [trunc]
            o = subprocess.run([quadstack, "sweep", "merge", "--campaign", campaign, *given],
                               capture_output=True, text=True)
            if o.returncode == 0 or trunc not in o.stderr:
                fail(f"a truncated shard merged: {o.stderr}")
            print(f"4. a truncated shard: {o.stderr.strip().splitlines()[0]}")

            # 5. tuning with its evaluations on Slurm
            tune = [quadstack, "tune", "--law", "PID", "--campaign", campaign, "--train", "4",
                    "--validate", "4", "--iters", "3"]
            local = os.path.join(tmp, "tune-local.json")
            subprocess.run(tune + ["--json", local], check=True, capture_output=True, timeout=900)
            work = os.path.join(tmp, "tune-work")
            sl = os.path.join(tmp, "tune-slurm.json")
            o = subprocess.run(tune + ["--json", sl, "--shards", "2", "--runner", "slurm",
                                       "--workdir", work, "--slurm-script",
                                       os.path.join(ROOT, "deploy", "slurm", "tune-eval.sbatch")],
                               capture_output=True, text=True, env=cluster.env, timeout=900)
            if o.returncode != 0:
                fail(f"tune on Slurm: {o.stderr}", cluster)
            with open(local) as f:
                lr = json.load(f)
            with open(sl) as f:
                sr = json.load(f)
            if lr != sr:
                fail(f"tune on Slurm differs from the local run: {sr} against {lr}")
            arrays = len(os.listdir(work))
            print(f"5. tune --shards 2 --runner slurm: {arrays} evaluations, each a Slurm array "
                  f"of 2; the report equals the local run's ({lr['cost_evaluations']} cost evaluations)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print("all checks passed")


if __name__ == "__main__":
    main()
