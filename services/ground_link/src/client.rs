//! A ground station's side of Zenoh, for `gcs` and the tests that play one: the client's
//! configuration, opening the session, a query, a subscription. Plain functions compiled once
//! here: zenoh's builders are generic over their handlers, and a release build compiles a
//! generic again in every binary and test that spells it out (the flood test alone took a
//! minute of CPU to build).

use std::path::Path;
use std::time::Duration;

use anyhow::{anyhow, Result};
use serde_json::json;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::Reply;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use crate::configure;

/// The replies of one query, in arrival order.
pub type Replies = FifoChannelHandler<Reply>;
/// A subscription whose samples queue until read.
pub type Subscription = Subscriber<FifoChannelHandler<Sample>>;

/// A Zenoh client connecting to `endpoint` only (multicast scouting off), authenticated as
/// `user` when given (password from QUADSTACK_GCS_PASSWORD), trusting the CA `ca` for TLS.
pub fn client_config(
    endpoint: &str,
    user: Option<&str>,
    ca: Option<&Path>,
) -> Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    if let Some(ca) = ca {
        configure(
            &mut c,
            &[("transport/link/tls/root_ca_certificate", json!(ca))],
        )?;
    }
    if let Some(u) = user {
        let pw = std::env::var("QUADSTACK_GCS_PASSWORD")
            .map_err(|_| anyhow!("--user {u}: set the password in QUADSTACK_GCS_PASSWORD"))?;
        configure(
            &mut c,
            &[
                ("transport/auth/usrpwd/user", json!(u)),
                ("transport/auth/usrpwd/password", json!(pw)),
            ],
        )?;
    }
    configure(
        &mut c,
        &[
            ("mode", json!("client")),
            ("scouting/multicast/enabled", json!(false)),
            ("connect/endpoints", json!([endpoint])),
        ],
    )?;
    Ok(c)
}

/// Open a session with `config` (a client's, or a router's).
pub fn open(config: zenoh::Config) -> Result<Session> {
    zenoh::open(config).wait().map_err(|e| anyhow!("{e}"))
}

/// Query `key` with `payload`, replies accepted for `timeout`. `command`: with a command's
/// QoS — reliable (congestion control Block), express, at priority InteractiveHigh, above
/// telemetry (the ground link's reply carries the query's QoS).
pub fn query(
    session: &Session,
    key: &str,
    payload: Option<Vec<u8>>,
    timeout: Duration,
    command: bool,
) -> Result<Replies> {
    let mut g = session.get(key).timeout(timeout);
    if command {
        g = g
            .congestion_control(CongestionControl::Block)
            .priority(Priority::InteractiveHigh)
            .express(true);
    }
    if let Some(p) = payload {
        g = g.payload(p);
    }
    g.wait().map_err(|e| anyhow!("query {key}: {e}"))
}

/// Subscribe to `key` (a key expression: `quadstack/*/telemetry/**`).
pub fn subscribe(session: &Session, key: &str) -> Result<Subscription> {
    session
        .declare_subscriber(key)
        .wait()
        .map_err(|e| anyhow!("subscribing to {key}: {e}"))
}
