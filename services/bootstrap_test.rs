//! Shared by each process crate's `tests/bootstrap.rs` (`#[path]`): the process binary on the
//! one bootstrap (`runtime::main`). Each crate having such a test is also what makes `cargo
//! test --workspace` build its binary, which `quadstack up` starts in the workspace's tests.

use std::process::Command;

/// A deployment that cannot be loaded is refused before anything starts: exit status 1, and
/// the error names the file and what failed (loading the deployment).
pub fn refuses_a_missing_deployment(exe: &str) {
    let path = "/nonexistent/quadstack-bootstrap-test.toml";
    let out = Command::new(exe)
        .args([
            "--deployment",
            path,
            "--instance",
            "quadstack-bootstrap-test",
        ])
        .output()
        .unwrap_or_else(|e| panic!("{exe}: {e}"));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{exe}: {err}");
    assert!(
        err.contains("loading the deployment") && err.contains(path),
        "{exe}: the error does not name the deployment: {err}"
    );
}

/// Without `--deployment` the arguments are refused (clap's usage error, status 2), naming
/// the missing argument.
pub fn refuses_missing_arguments(exe: &str) {
    let out = Command::new(exe)
        .output()
        .unwrap_or_else(|e| panic!("{exe}: {e}"));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{exe}: {err}");
    assert!(err.contains("--deployment"), "{exe}: {err}");
}
