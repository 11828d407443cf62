//! Campaigns past one machine, run for real: the shipped Slurm scripts (`deploy/slurm/`) on a
//! one-node Slurm cluster started for the test (tests/cluster/slurm_test.py), and the shipped
//! Kubernetes indexed Job (`deploy/k8s/sweep-job.yaml`) validated against the Kubernetes
//! schemas with its commands run here as the Job runs them (tests/cluster/k8s_test.py). Each
//! merged report must equal the single-machine run's to the bit. A machine without Slurm, or
//! without the Python packages, says `NOT RUN`.

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// target/release (or debug): where the test binary's `quadstack` is.
fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    exe.parent().unwrap().parent().unwrap().to_path_buf()
}

fn not_run(test: &str, why: &str) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr().lock(), "NOT RUN: {test}: {why}");
}

/// Run one of the cluster scripts; its output on failure.
fn script(python: &std::ffi::OsStr, name: &str, args: &[&str]) {
    let o = Command::new(python)
        .arg(root().join("tests/cluster").join(name))
        .args(["--bin", bin_dir().to_str().unwrap()])
        .args([
            "--campaign",
            root()
                .join("configs/campaigns/smoke.toml")
                .to_str()
                .unwrap(),
        ])
        .args(args)
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    eprintln!("{out}");
    assert!(
        o.status.success() && out.contains("all checks passed"),
        "{name} failed:\n{out}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// `deploy/slurm/submit.sh` on a real Slurm: the array's shards and the dependent merge give
/// the single run's report; a re-submission skips finished shards and re-flies a lost one;
/// N = 0 and a campaign that does not load are refused before anything is submitted; shards
/// of two campaigns and a truncated shard are refused at the merge, naming the file.
#[test]
fn a_slurm_array_flies_a_campaign_and_its_merge_equals_one_run() {
    let test = "a_slurm_array_flies_a_campaign_and_its_merge_equals_one_run";
    let missing: Vec<&str> = [
        "/usr/sbin/slurmctld",
        "/usr/sbin/slurmd",
        "/usr/sbin/munged",
        "/usr/bin/sbatch",
    ]
    .into_iter()
    .filter(|p| !Path::new(p).exists())
    .collect();
    if !missing.is_empty() {
        return not_run(
            test,
            &format!("{} not installed (.ci/run installs Debian's slurmctld, slurmd, slurm-client and munge)", missing.join(", ")),
        );
    }
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return not_run(
            test,
            "not root: the test cluster's daemons run as SlurmUser=root",
        );
    }
    script(
        std::ffi::OsStr::new("python3"),
        "slurm_test.py",
        &["--shards", "3"],
    );
}

/// `deploy/k8s/sweep-job.yaml`: valid against the Kubernetes schemas (strict), an indexed Job
/// whose completions are the shards its pods are told, and its pods' and merge Job's commands,
/// run here with the Job's environment, merge to the single run's report.
#[test]
fn the_kubernetes_indexed_job_validates_and_its_commands_merge_to_one_run() {
    let test = "the_kubernetes_indexed_job_validates_and_its_commands_merge_to_one_run";
    let Some(python) = std::env::var_os("QUADSTACK_PYTHON") else {
        return not_run(
            test,
            "QUADSTACK_PYTHON is not set (.ci/run sets it, with kubernetes-validate)",
        );
    };
    let has = Command::new(&python)
        .args(["-c", "import kubernetes_validate, yaml"])
        .status()
        .is_ok_and(|s| s.success());
    if !has {
        return not_run(
            test,
            "kubernetes-validate is not installed in QUADSTACK_PYTHON's environment",
        );
    }
    script(&python, "k8s_test.py", &[]);
}
