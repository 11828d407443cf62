"""The shipped Kubernetes indexed Job (deploy/k8s/sweep-job.yaml): validated against the
Kubernetes schemas (kubernetes-validate, strict: an unknown field is an error), checked for
what the schemas cannot see (an Indexed Job whose completions equal the SHARDS its pods are
told, both Jobs on the same volume and campaign), and its commands run here with the
environment the Job gives (JOB_COMPLETION_INDEX 0..completions-1, the container's env, the
volumes' paths mapped to directories here): the merge Job's report equals the single-machine
run's to the bit. Run by tests/cluster.rs; exits non-zero naming the first check that failed.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile

import kubernetes_validate
import yaml

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import common  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
JOB = os.path.join(ROOT, "deploy", "k8s", "sweep-job.yaml")


def fail(what):
    print(f"FAILED: {what}")
    sys.exit(1)


def container(job):
    spec = job["spec"]["template"]["spec"]
    (c,) = spec["containers"]
    return spec, c, {e["name"]: e["value"] for e in c.get("env", [])}


def local_env(env, spec, c, paths, quadstack):
    """The container's environment with each volume's mount path replaced by its directory
    here, and the binary's path by this build's."""
    volumes = {v["name"]: v for v in spec["volumes"]}
    out = dict(os.environ)
    for k, v in env.items():
        for m in c.get("volumeMounts", []):
            kind = "configMap" if "configMap" in volumes[m["name"]] else "persistentVolumeClaim"
            if v == m["mountPath"] or v.startswith(m["mountPath"] + "/"):
                v = paths[kind] + v[len(m["mountPath"]):]
        out[k] = v
    out["QUADSTACK"] = quadstack
    return out


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--bin", required=True)
    p.add_argument("--campaign", required=True)
    a = p.parse_args()
    quadstack = os.path.join(os.path.abspath(a.bin), "quadstack")
    with open(JOB) as f:
        docs = [d for d in yaml.safe_load_all(f) if d]

    # Schemas (strict: unknown fields refused).
    for d in docs:
        try:
            kubernetes_validate.validate(d, kubernetes_validate.latest_version(), strict=True)
        except kubernetes_validate.ValidationError as e:
            fail(f"{d['kind']}/{d['metadata']['name']}: {e}")
    kinds = [(d["kind"], d["metadata"]["name"]) for d in docs]
    print(f"1. {JOB}: {kinds} valid against the Kubernetes {kubernetes_validate.latest_version()} schemas (strict)")

    # What the schemas cannot see.
    jobs = [d for d in docs if d["kind"] == "Job"]
    shard_job = next((j for j in jobs if j["spec"].get("completionMode") == "Indexed"), None)
    merge_job = next((j for j in jobs if j is not shard_job), None)
    if shard_job is None or merge_job is None:
        fail(f"expected an Indexed Job and a merge Job, got {kinds}")
    n = shard_job["spec"]["completions"]
    s_spec, s_c, s_env = container(shard_job)
    m_spec, m_c, m_env = container(merge_job)
    if int(s_env["SHARDS"]) != n or int(m_env["SHARDS"]) != n:
        fail(f"completions {n}, SHARDS {s_env['SHARDS']} (shards) and {m_env['SHARDS']} (merge)")
    if s_spec["volumes"] != m_spec["volumes"] or s_env["CAMPAIGN"] != m_env["CAMPAIGN"] \
            or s_env["OUT"] != m_env["OUT"]:
        fail("the two Jobs do not share the campaign and the results volume")
    if s_spec.get("restartPolicy") != "Never" or "backoffLimitPerIndex" not in shard_job["spec"]:
        fail("the indexed Job should retry a failed index on its own (backoffLimitPerIndex)")
    req = s_c["resources"]["requests"]
    if s_env.get("RAYON_NUM_THREADS") != str(req["cpu"]):
        fail(f"RAYON_NUM_THREADS {s_env.get('RAYON_NUM_THREADS')} against {req['cpu']} cpu requested")
    print(f"2. indexed Job of {n} completions, SHARDS = {n} in both Jobs, one volume, "
          f"{req['cpu']} cpu / {req['memory']} per pod, threads = cpus")

    # The commands, run here as the Job runs them.
    tmp = tempfile.mkdtemp(prefix="quadstack-k8s-")
    try:
        cfg, out = os.path.join(tmp, "cfg"), os.path.join(tmp, "out")
        os.makedirs(cfg)
        os.makedirs(out)
        # The ConfigMap's key is the file name under its mount (campaign.toml).
        name = os.path.basename(s_env["CAMPAIGN"])
        shutil.copy(a.campaign, os.path.join(cfg, name))
        paths = {"configMap": cfg, "persistentVolumeClaim": out}
        env = local_env(s_env, s_spec, s_c, paths, quadstack)
        for k in range(n):
            e = dict(env, JOB_COMPLETION_INDEX=str(k))
            o = subprocess.run(s_c["command"], env=e, capture_output=True, text=True)
            if o.returncode != 0:
                fail(f"pod {k}'s command: {o.stderr}")
        # An index retried after it finished (backoffLimitPerIndex, a node lost): skipped.
        o = subprocess.run(s_c["command"], env=dict(env, JOB_COMPLETION_INDEX="0"),
                           capture_output=True, text=True)
        if o.returncode != 0 or "already done" not in o.stdout:
            fail(f"pod 0 run again: {o.stdout} {o.stderr}")
        menv = dict(local_env(m_env, m_spec, m_c, paths, quadstack), POLL_S="0.1")
        o = subprocess.run(m_c["command"], env=menv, capture_output=True, text=True, timeout=300)
        if o.returncode != 0:
            fail(f"the merge Job's command: {o.stderr}")
        with open(os.path.join(out, "sweep.json")) as f:
            merged = json.load(f)
        one = common.single_run(quadstack, a.campaign, os.path.join(tmp, "one.json"))
        diff = common.same_flights(merged, one)
        if diff:
            fail(f"the merged report is not the single run's: {diff}")
        print(f"3. the {n} pods' command (JOB_COMPLETION_INDEX 0..{n - 1}) and the merge Job's, "
              f"run here: {sum(s['flights'] for s in merged['shards'])} flights, merged equal "
              f"to the single run; an index run again skipped")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print("all checks passed")


if __name__ == "__main__":
    main()
