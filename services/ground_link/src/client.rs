//! A ground station's side of Zenoh, for `gcs` and the tests that play one: the client's
//! configuration, opening the session, a query, a subscription. Plain functions compiled once
//! here: zenoh's builders are generic over their handlers, and a release build compiles a
//! generic again in every binary and test that spells it out (the flood test alone took a
//! minute of CPU to build).

use std::path::Path;
use std::time::Duration;

use anyhow::{anyhow, Result};
use serde_json::{json, Value};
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
    let credentials = match user {
        Some(u) => {
            let pw = std::env::var("QUADSTACK_GCS_PASSWORD")
                .map_err(|_| anyhow!("--user {u}: set the password in QUADSTACK_GCS_PASSWORD"))?;
            Some((u.to_string(), pw))
        }
        None => None,
    };
    client_config_as(
        endpoint,
        credentials.as_ref().map(|(u, p)| (u.as_str(), p.as_str())),
        ca,
    )
}

/// [`client_config`] with the credentials (user, password) given: `gcs web` opens one
/// session per page with the credentials the page's operator typed.
pub fn client_config_as(
    endpoint: &str,
    credentials: Option<(&str, &str)>,
    ca: Option<&Path>,
) -> Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    if let Some(ca) = ca {
        configure(
            &mut c,
            &[("transport/link/tls/root_ca_certificate", json!(ca))],
        )?;
    }
    if let Some((u, pw)) = credentials {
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

/// A query of `key`, replies accepted for `timeout`, with a command's QoS when `command`:
/// reliable (congestion control Block), express, at priority InteractiveHigh, above telemetry
/// (the ground link's reply carries the query's QoS). `gcs` waits on it, `gcs web` awaits it.
pub fn get<'a>(
    session: &'a Session,
    key: &'a str,
    timeout: Duration,
    command: bool,
) -> zenoh::session::SessionGetBuilder<'a, 'a, zenoh::handlers::DefaultHandler> {
    let g = session.get(key).timeout(timeout);
    if command {
        g.congestion_control(CongestionControl::Block)
            .priority(Priority::InteractiveHigh)
            .express(true)
    } else {
        g
    }
}

/// Query `key` with `payload`, replies accepted for `timeout`, with a command's QoS when
/// `command` ([`get`]).
pub fn query(
    session: &Session,
    key: &str,
    payload: Option<Vec<u8>>,
    timeout: Duration,
    command: bool,
) -> Result<Replies> {
    let mut g = get(session, key, timeout, command);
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

/// A telemetry sample as JSON, whichever encoding it came in: JSON as is, the wire codec
/// decoded by its key (`state` VehicleState, `tracking` Tracking, `control` ControlSummary,
/// `thrust_setpoint` ThrustVectorSetpoint, `rate_setpoint` RateThrustSetpoint,
/// `health` one process's Health, returned as a one-element array like the JSON form).
pub fn sample_json(s: &zenoh::sample::Sample) -> Option<Value> {
    let bytes = s.payload().to_bytes();
    if s.encoding().to_string().starts_with("application/json") {
        return serde_json::from_slice(&bytes).ok();
    }
    use shared_types::wire::decode;
    let key = s.key_expr().as_str();
    let what = key.rsplit('/').next()?;
    Some(match what {
        "state" => crate::state_json(&decode(&bytes).ok()?),
        "tracking" => crate::tracking_json(&decode(&bytes).ok()?),
        "control" => {
            let m: shared_types::ControlSummary = decode(&bytes).ok()?;
            let gains: serde_json::Map<String, Value> = m.gains
                [..(m.count as usize).min(m.gains.len())]
                .iter()
                .map(|g| (shared_types::text(&g.name), json!(g.value)))
                .collect();
            json!({"law": runtime::convert::law_of(m.law).map(|l| l.name()), "gains": gains,
                   "version": m.version})
        }
        "thrust_setpoint" => crate::thrust_json(&decode(&bytes).ok()?),
        "rate_setpoint" => crate::rates_json(&decode(&bytes).ok()?),
        "health" => json!([crate::health_fields(&decode(&bytes).ok()?)]),
        _ => return None,
    })
}
