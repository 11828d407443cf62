//! The commit this binary is built from, as `QUADSTACK_COMMIT` (`unknown` outside a git
//! checkout): a campaign's shards record it, and `sweep merge` refuses shards of another
//! binary. This script also lets the root package declare, as build-dependencies, the
//! features the workspace build turns on in crates built for the host (build scripts and proc
//! macros): see the feature-alignment block in Cargo.toml.

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let o = Command::new("git").args(args).output().ok()?;
    o.status
        .success()
        .then(|| String::from_utf8_lossy(&o.stdout).trim().to_string())
}

fn main() {
    println!("cargo::rerun-if-changed=build.rs");
    let commit = git(&["rev-parse", "--short=12", "HEAD"]).unwrap_or_else(|| "unknown".into());
    println!("cargo::rustc-env=QUADSTACK_COMMIT={commit}");
    // Built again when HEAD moves (a commit, a checkout).
    for path in ["HEAD", "logs/HEAD"] {
        if let Some(p) = git(&["rev-parse", "--git-path", path]) {
            println!("cargo::rerun-if-changed={p}");
        }
    }
}
