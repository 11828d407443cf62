//! A deployment's `[scheduling]` (Linux): CPU affinity and SCHED_FIFO priority per process.
//!
//! `quadstack up` checks every entry against this machine before it starts anything
//! ([`check`]); each process applies its own entry first thing ([`apply`]), before it opens
//! iceoryx2 or a link, so every thread it starts later inherits it.

use anyhow::{bail, Result};
use flight::deployment::{Deployment, Sched};

/// The CPUs this process may run on.
pub fn available_cpus() -> Result<Vec<usize>> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; the call writes at most its size.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    let r = unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) };
    if r != 0 {
        bail!("sched_getaffinity: {}", std::io::Error::last_os_error());
    }
    Ok((0..libc::CPU_SETSIZE as usize)
        // SAFETY: i < CPU_SETSIZE.
        .filter(|&i| unsafe { libc::CPU_ISSET(i, &set) })
        .collect())
}

/// Whether this process may use SCHED_FIFO at `priority`, found by trying it on a thread
/// started for the purpose (and ended at once): whatever grants or denies it (root,
/// CAP_SYS_NICE, RLIMIT_RTPRIO, a container without the capability, no real-time budget in
/// the cgroup) answers for itself. The error is the kernel's reason.
pub fn try_fifo(priority: u8) -> std::result::Result<(), std::io::Error> {
    std::thread::spawn(move || set_fifo(priority))
        .join()
        .unwrap_or_else(|_| Err(std::io::Error::other("the probe thread panicked")))
}

/// SCHED_FIFO at `priority` for the calling thread.
fn set_fifo(priority: u8) -> std::result::Result<(), std::io::Error> {
    let param = libc::sched_param {
        sched_priority: priority as libc::c_int,
    };
    // SAFETY: a valid sched_param; pid 0 is the calling thread.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// [`try_fifo`] as a yes or no.
pub fn fifo_permitted(priority: u8) -> bool {
    try_fifo(priority).is_ok()
}

/// Check a deployment's scheduling against this machine, before anything starts; the error
/// names the file and the field.
pub fn check(d: &Deployment, file: &std::path::Path) -> Result<()> {
    if d.scheduling.is_empty() {
        return Ok(());
    }
    let file = file.display();
    let cpus = available_cpus()?;
    for (p, s) in &d.scheduling {
        for (i, c) in s.cpus.iter().enumerate() {
            if !cpus.contains(c) {
                bail!(
                    "{file}: scheduling.{p}.cpus[{i}]: CPU {c} is not available here (available: {cpus:?})"
                );
            }
        }
        if let Some(prio) = s.fifo_priority {
            if let Err(e) = try_fifo(prio) {
                bail!(
                    "{file}: scheduling.{p}.fifo_priority: SCHED_FIFO priority {prio} is not permitted here ({e}): run as root, grant CAP_SYS_NICE, raise rtprio in /etc/security/limits.conf, or remove fifo_priority"
                );
            }
        }
    }
    Ok(())
}

/// Apply one process's entry to the calling thread (threads started later inherit it).
pub fn apply(process: &str, s: &Sched) -> Result<()> {
    if !s.cpus.is_empty() {
        // SAFETY: a zeroed cpu_set_t is a valid empty set.
        let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        for &c in &s.cpus {
            if c > flight::deployment::MAX_CPU {
                bail!(
                    "scheduling.{process}.cpus: CPU {c} is out of range [0, {}]",
                    flight::deployment::MAX_CPU
                );
            }
            // SAFETY: c < CPU_SETSIZE (checked above), set is a valid cpu_set_t.
            unsafe { libc::CPU_SET(c, &mut set) };
        }
        let r = unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) };
        if r != 0 {
            bail!(
                "scheduling.{process}.cpus {:?}: sched_setaffinity: {}",
                s.cpus,
                std::io::Error::last_os_error()
            );
        }
    }
    if let Some(prio) = s.fifo_priority {
        if let Err(e) = set_fifo(prio) {
            bail!("scheduling.{process}.fifo_priority {prio}: sched_setscheduler(SCHED_FIFO): {e}");
        }
    }
    Ok(())
}

/// The policy, priority and allowed CPUs of a running process (for tests and `status`).
pub fn of_pid(pid: i32) -> Result<(i32, i32, String)> {
    // SAFETY: plain queries about another process.
    let policy = unsafe { libc::sched_getscheduler(pid) };
    if policy < 0 {
        bail!(
            "sched_getscheduler({pid}): {}",
            std::io::Error::last_os_error()
        );
    }
    let mut param = libc::sched_param { sched_priority: 0 };
    if unsafe { libc::sched_getparam(pid, &mut param) } != 0 {
        bail!("sched_getparam({pid}): {}", std::io::Error::last_os_error());
    }
    let status = std::fs::read_to_string(format!("/proc/{pid}/status"))?;
    let cpus = status
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
        .map(|s| s.trim().to_string())
        .unwrap_or_default();
    Ok((policy, param.sched_priority, cpus))
}

/// `fifo 30 cpu 1`, `other cpu 0-1`: a running process's scheduling, for `status`.
pub fn describe(pid: i32) -> String {
    match of_pid(pid) {
        Ok((policy, prio, cpus)) => {
            let p = match policy {
                libc::SCHED_FIFO => format!("fifo {prio}"),
                libc::SCHED_RR => format!("rr {prio}"),
                _ => "other".to_string(),
            };
            format!("{p} cpu {cpus}")
        }
        Err(_) => "?".to_string(),
    }
}
