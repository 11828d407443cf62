//! `zenoh_bench`: the Zenoh side of `quadstack bench ipc` (zenoh stays out of the root package:
//! `cargo build --release --workspace` puts it next to `quadstack`).
//!
//! - `zenoh_bench relay --listen P --connect Q... --from KEY --to KEY`: re-publish every sample
//!   of `from` on `to`.
//! - `zenoh_bench origin --listen P --connect Q... --out KEY --back KEY --samples N --hops H`:
//!   publish a 136-byte sample at 1 kHz on `out`, wait for it on `back`, and print the round
//!   trips as JSON `{"round_trip_us": [...]}` (one hop = round trip / H for a ring of H hops).
//!
//! Peer mode, TCP on loopback, multicast scouting off: the peers connect to the listed ports.

use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use zenoh::Wait;

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn args_all(args: &[String], name: &str) -> Vec<String> {
    args.windows(2)
        .filter(|w| w[0] == name)
        .map(|w| w[1].clone())
        .collect()
}

fn session(args: &[String]) -> Result<zenoh::Session> {
    let listen = arg(args, "--listen").context("--listen PORT")?;
    let connects: Vec<String> = args_all(args, "--connect")
        .iter()
        .map(|p| format!("\"tcp/127.0.0.1:{p}\""))
        .collect();
    let mut config = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: &str| {
        c.insert_json5(k, v)
            .map_err(|e| anyhow!("zenoh config {k}: {e}"))
    };
    set(&mut config, "mode", "\"peer\"")?;
    set(&mut config, "scouting/multicast/enabled", "false")?;
    set(
        &mut config,
        "listen/endpoints",
        &format!("[\"tcp/127.0.0.1:{listen}\"]"),
    )?;
    set(
        &mut config,
        "connect/endpoints",
        &format!("[{}]", connects.join(",")),
    )?;
    zenoh::open(config)
        .wait()
        .map_err(|e| anyhow!("opening the zenoh session: {e}"))
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    match args.get(1).map(String::as_str) {
        Some("relay") => {
            let s = session(&args)?;
            let from = arg(&args, "--from").context("--from KEY")?;
            let to = arg(&args, "--to").context("--to KEY")?;
            let publisher = s.declare_publisher(to).wait().map_err(|e| anyhow!("{e}"))?;
            let sub = s.declare_subscriber(from).wait().map_err(|e| anyhow!("{e}"))?;
            while let Ok(sample) = sub.recv() {
                publisher.put(sample.payload().clone()).wait().map_err(|e| anyhow!("{e}"))?;
            }
            Ok(())
        }
        Some("origin") => {
            let s = session(&args)?;
            let out = arg(&args, "--out").context("--out KEY")?;
            let back = arg(&args, "--back").context("--back KEY")?;
            let n: usize = arg(&args, "--samples").unwrap_or_else(|| "3000".into()).parse()?;
            let publisher = s.declare_publisher(out).wait().map_err(|e| anyhow!("{e}"))?;
            let sub = s.declare_subscriber(back).wait().map_err(|e| anyhow!("{e}"))?;
            let mut buf = [0u8; 136];
            // Wait until the ring answers.
            let deadline = Instant::now() + Duration::from_secs(20);
            loop {
                publisher.put(buf.to_vec()).wait().map_err(|e| anyhow!("{e}"))?;
                if sub.recv_timeout(Duration::from_millis(100)).map_err(|e| anyhow!("{e}"))?.is_some() {
                    break;
                }
                if Instant::now() > deadline {
                    bail!("the zenoh ring did not answer");
                }
            }
            while sub.try_recv().map_err(|e| anyhow!("{e}"))?.is_some() {}
            let mut rtt = Vec::with_capacity(n);
            let t0 = Instant::now();
            for i in 0..(n + 200) as u64 {
                let due = t0 + Duration::from_millis(i);
                let now = Instant::now();
                if due > now {
                    std::thread::sleep(due - now);
                }
                buf[8..16].copy_from_slice(&i.to_le_bytes());
                let start = Instant::now();
                publisher.put(buf.to_vec()).wait().map_err(|e| anyhow!("{e}"))?;
                loop {
                    let Some(sample) = sub.recv_timeout(Duration::from_secs(1)).map_err(|e| anyhow!("{e}"))? else {
                        bail!("lost sample {i}");
                    };
                    let b = sample.payload().to_bytes();
                    if b.len() >= 16 && u64::from_le_bytes(b[8..16].try_into().unwrap_or([0; 8])) == i {
                        break;
                    }
                }
                if i >= 200 {
                    rtt.push(start.elapsed().as_secs_f64() * 1e6);
                }
            }
            let list: Vec<String> = rtt.iter().map(|x| format!("{x:.3}")).collect();
            println!("{{\"round_trip_us\": [{}]}}", list.join(","));
            Ok(())
        }
        _ => bail!("usage: zenoh_bench relay|origin --listen PORT [--connect PORT]... (see the source header)"),
    }
}
