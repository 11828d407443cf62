"""Timing, not a test: a campaign on this machine against the same campaign as a Slurm array
of shards on a one-node Slurm cluster started here (tests/cluster/slurm.py; root and Debian's
slurmctld, slurmd, slurm-client and munge, as .ci/run installs them).

    python3 bench/slurm_sweep.py [--flights 10000] [--shards 2,4,8]

The campaign is configs/campaigns/envelope.toml with draws_per_law raised to FLIGHTS over its
laws. Prints one JSON object:

- single: `quadstack sweep` on every core — wall [s], its max RSS [MiB];
- per array of N shards (deploy/slurm/submit.sh, one core per shard, as many shards at a time
  as the node has cores): the makespan from submission to the merged report [s] and its ratio
  to the single run's wall; the shards' wall p50 / p99 [s]; the scheduler's overhead per
  shard — the cores' idle time between submission and the last shard's end, over N
  (cores x (last end - submission) - sum of the shards' walls) / N [s]; the merge's wall [s]
  (`sweep merge` of the N files, timed on its own); the merged report equal to the single run's;
- memory: max RSS of one shard at two sizes (one thread each) and the difference per flight
  [KiB] — the histograms stream, so it stays flat;
- sizes: a shard file and the merged sweep.json per 10^4 flights [KiB].

On a real cluster the shards run on as many cores as it gives: the makespan is then about the
shards' wall at N cores plus the per-shard overhead and the merge.
"""

import argparse
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests", "cluster"))
import common  # noqa: E402
import slurm  # noqa: E402


def max_rss_mib(argv, env=None):
    """Run argv to its end; its own max RSS [MiB] (wait4's rusage of that child alone)."""
    p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    _, status, ru = os.wait4(p.pid, 0)
    if status != 0:
        sys.exit(f"bench: {' '.join(argv)}: exit status {status}: {p.stderr.read().decode()}")
    return ru.ru_maxrss / 1024.0


def pct(xs, q):
    xs = sorted(xs)
    return xs[round((len(xs) - 1) * q)]


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--flights", type=int, default=10000)
    p.add_argument("--shards", default="2,4,8")
    p.add_argument("--bin", default=os.path.join(ROOT, "target", "release"))
    a = p.parse_args()
    why = slurm.missing()
    if why:
        sys.exit("bench: cannot start the test cluster: " + "; ".join(why))
    quadstack = os.path.join(os.path.abspath(a.bin), "quadstack")
    tmp = tempfile.mkdtemp(prefix="quadstack-slurmbench-")
    try:
        with open(os.path.join(ROOT, "configs", "campaigns", "envelope.toml")) as f:
            text = f.read()
        o = subprocess.run([quadstack, "sweep", "--campaign",
                            os.path.join(ROOT, "configs", "campaigns", "envelope.toml"), "--check"],
                           capture_output=True, text=True, check=True)
        laws = int(re.search(r"x (\d+) laws", o.stdout).group(1))
        per_law = math.ceil(a.flights / laws)
        campaign = os.path.join(tmp, "envelope.toml")
        with open(campaign, "w") as f:
            f.write(re.sub(r"draws_per_law = \d+", f"draws_per_law = {per_law}", text))
        flights = per_law * laws

        t0 = time.monotonic()
        one_json = os.path.join(tmp, "one.json")
        rss_single = max_rss_mib([quadstack, "sweep", "--campaign", campaign, "--json", one_json])
        single_wall = time.monotonic() - t0
        with open(one_json) as f:
            one = json.load(f)

        arrays = []
        with slurm.LocalSlurm(os.path.join(tmp, "cluster")) as cluster:
            for n in [int(x) for x in a.shards.split(",")]:
                out = os.path.join(tmp, f"out-{n}")
                t_sub = time.time()
                o = subprocess.run(["bash", os.path.join(ROOT, "deploy", "slurm", "submit.sh"),
                                    campaign, str(n), out, quadstack], capture_output=True,
                                   text=True, env=cluster.env)
                if o.returncode != 0:
                    sys.exit(f"bench: submit.sh: {o.stderr}")
                m = re.search(r"array (\d+) \(\d+ shards\), merge (\d+)", o.stdout)
                array, merge = int(m.group(1)), int(m.group(2))
                if set(cluster.wait_done(array, 3600)) != {"COMPLETED"}:
                    sys.exit(f"bench: array {array} failed")
                if cluster.wait_done(merge, 600) != ["COMPLETED"]:
                    sys.exit(f"bench: merge {merge} failed")
                makespan = time.time() - t_sub
                with open(os.path.join(out, "sweep.json")) as f:
                    merged = json.load(f)
                diff = common.same_flights(merged, one)
                walls = [s["wall_s"] for s in merged["shards"]]
                last_end = max(s["started_unix_s"] + s["wall_s"] for s in merged["shards"])
                idle = cluster.cpus * (last_end - t_sub) - sum(walls)
                files = [os.path.join(out, f"shard-{i}-of-{n}.json") for i in range(1, n + 1)]
                t0 = time.monotonic()
                subprocess.run([quadstack, "sweep", "merge", "--campaign", campaign,
                                "--json", os.path.join(tmp, f"m{n}.json"), *files],
                               check=True, capture_output=True)
                merge_wall = time.monotonic() - t0
                arrays.append({
                    "shards": n,
                    "makespan_s": makespan,
                    "makespan_over_single": makespan / single_wall,
                    "shard_wall_s": {"p50": pct(walls, 0.5), "p99": pct(walls, 0.99)},
                    "overhead_per_shard_s": idle / n,
                    "merge_wall_s": merge_wall,
                    "merged_equals_single": diff is None,
                    "shard_file_kib": os.path.getsize(files[0]) / 1024,
                })

        # Memory: one shard at two sizes, one thread each.
        env1 = dict(os.environ, RAYON_NUM_THREADS="1")
        small, large = 16, 4
        rss = {}
        for k in (small, large):
            rss[k] = max_rss_mib([quadstack, "sweep", "--campaign", campaign, "--shard", f"1/{k}",
                                  "--shard-out", os.path.join(tmp, f"mem-{k}.json")], env1)
        per_flight_kib = (rss[large] - rss[small]) * 1024 / (flights / large - flights / small)
        merged_kib = os.path.getsize(os.path.join(tmp, f"m{arrays[-1]['shards']}.json")) / 1024
        print(json.dumps({
            "campaign": f"envelope, {per_law} draws per law x {laws} laws = {flights} flights of "
                        f"{one['duration_s']} s",
            "cores": os.cpu_count(),
            "single": {"wall_s": single_wall, "max_rss_mib": rss_single},
            "arrays": arrays,
            "memory": {f"shard_1_of_{small}_max_rss_mib": rss[small],
                       f"shard_1_of_{large}_max_rss_mib": rss[large],
                       "per_flight_kib": per_flight_kib},
            "sizes_per_1e4_flights_kib": {
                "shard_file_all_shards": sum(x["shard_file_kib"] * x["shards"] for x in arrays[-1:])
                                         * 1e4 / flights,
                "merged_sweep_json": merged_kib * 1e4 / flights,
            },
        }, indent=1))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
