//! The echo peer of `bench ipc` (`quadstack bench ipc-peer`, started by the benchmark) and the
//! guard that stops it.

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use ipc::{Bus, Received};
use shared_types::{Topic, VehicleState};

use super::BenchPeerArgs;

fn topic(name: &str) -> Result<Topic> {
    Ok(match name {
        "ping" => Topic::BenchPing,
        "hop" => Topic::BenchHop,
        "pong" => Topic::BenchPong,
        other => bail!("unknown bench topic `{other}`"),
    })
}

pub(super) fn msg(i: u64) -> VehicleState {
    VehicleState {
        timestamp_ns: i,
        seq: i,
        ..Default::default()
    }
}

pub(super) fn as_bytes(m: &VehicleState) -> [u8; std::mem::size_of::<VehicleState>()] {
    let mut b = [0u8; std::mem::size_of::<VehicleState>()];
    b[..8].copy_from_slice(&m.timestamp_ns.to_le_bytes());
    b[8..16].copy_from_slice(&m.seq.to_le_bytes());
    b
}

/// Run the echo peer until stopped.
pub fn peer(a: &BenchPeerArgs) -> Result<()> {
    ipc::install_signal_handlers()?;
    match a.transport.as_str() {
        "iceoryx2" => {
            let bus = Bus::open(&a.instance, &format!("bench-peer-{}", a.from))?;
            let mut out = bus.outbox::<VehicleState>(topic(&a.to)?)?;
            let mut inbox = bus
                .inbox::<VehicleState>(topic(&a.from)?)?
                .with_spin(Duration::from_micros(a.poll_us));
            loop {
                match inbox.wait_next(Duration::from_secs(5))? {
                    Received::Message(m) => {
                        out.send(m)?;
                    }
                    Received::Timeout => continue,
                    Received::Stop => return Ok(()),
                }
            }
        }
        "udp" => {
            let sock = UdpSocket::bind(("127.0.0.1", a.port))?;
            sock.set_read_timeout(Some(Duration::from_millis(200)))?;
            let mut buf = [0u8; 256];
            loop {
                if ipc::stop_requested() {
                    return Ok(());
                }
                if let Ok((n, from)) = sock.recv_from(&mut buf) {
                    match a.forward {
                        Some(port) => sock.send_to(&buf[..n], ("127.0.0.1", port))?,
                        None => sock.send_to(&buf[..n], from)?,
                    };
                }
            }
        }
        other => bail!("--transport: unknown `{other}` (iceoryx2, udp)"),
    }
}

pub(super) struct PeerGuard(pub(super) std::process::Child);
impl Drop for PeerGuard {
    fn drop(&mut self) {
        unsafe {
            libc::kill(self.0.id() as i32, libc::SIGTERM);
        }
        let deadline = Instant::now() + Duration::from_secs(2);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

pub(super) fn spawn_peer(args: &[&str]) -> Result<PeerGuard> {
    let exe = std::env::current_exe()?;
    let c = std::process::Command::new(exe)
        .args(["bench", "ipc-peer"])
        .args(args)
        .spawn()
        .context("starting the benchmark peer")?;
    Ok(PeerGuard(c))
}
