//! `gcs web`: the browser ground station. One small HTTP server on the ground side (never on
//! the vehicle) serves the page built from `web/` (its files embedded in the binary) and bridges
//! it to the ground link over Zenoh.
//!
//! Why a bridge of our own (axum on tokio) and not Zenoh's remote-API plugin with its TypeScript
//! client: the plugin runs inside `zenohd`, which this project does not build (docs: the fleet's
//! router is a session in router mode), and would put every page straight on the Zenoh network
//! with its own credentials handling. Here each page logs in with the ground link's own
//! credentials and gets a Zenoh client session of its own, opened with them exactly as `gcs`
//! opens one: the vehicle's access control judges the page's requests as it judges `gcs`'s, so
//! nothing of the page can reach a vehicle that `gcs` with the same credentials could not. The
//! requests are the ground link's queries (`keys`), forwarded as they are; the vehicle's answer
//! (or its refusal, with the rule book's reason) is returned as it is.
//!
//! HTTP API (JSON; the session is an HttpOnly, SameSite=Strict cookie set by the login):
//! - `POST /api/login {"user", "password"}` (or `{}` for a link without access control) → opens
//!   the page's Zenoh session; a session the link refuses is a 401 with Zenoh's reason.
//! - `POST /api/logout`.
//! - `GET /api/events`: Server-Sent Events, one `sample` event per telemetry sample of every
//!   vehicle seen (`{"vehicle", "what", "value", "published_unix_ms", "forwarded_unix_ms"}`:
//!   when the ground link published it and when this bridge passed it on; the value decoded as
//!   `gcs watch --raw` prints it), and `applied` events for each applied gain change.
//! - `POST /api/vehicle/<id>/<request>`: the query `quadstack/<id>/<request>` with the body
//!   as its payload (empty: none) — `gains/<LAW>`, `gains/<LAW>/set`, `gains/<LAW>/check`,
//!   `control/law`, `control/vehicle`, `setpoint/trajectory`; anything else refused here.
//! - `GET /api/stats`: pages, requests forwarded, refusals by reason, telemetry dropped.
//!
//! Per page at most [`REQUESTS_PER_S`] requests a second (a burst of [`REQUEST_BURST`]); more
//! are refused with 429, counted, and not sent: one page's flood never reaches the vehicle
//! and the server goes on serving the others.

use std::collections::HashMap;
use std::convert::Infallible;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{anyhow, Result};
use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, Path, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::serve::ListenerExt;
use axum::{Json, Router};
use futures_util::stream::Stream;
use serde_json::{json, Value};

use crate::client::{client_config_as, sample_json};
use crate::{keys, requests};

/// Requests a page may send per second, on average.
pub const REQUESTS_PER_S: f64 = 10.0;
/// Requests a page may send at once.
pub const REQUEST_BURST: f64 = 20.0;
/// How long a forwarded request waits for the vehicle's answer: the longest the ground link
/// takes to answer or give up (a PX4 command's 5 s), plus the network.
pub const ANSWER_WAIT: Duration = crate::LONGEST_ANSWER.saturating_add(Duration::from_millis(500));
/// Pages logged in at once at most, by default (`--max-pages`).
pub const MAX_PAGES: usize = 64;
/// How long a page with no telemetry stream open (its tab closed) stays logged in.
pub const PAGE_IDLE: Duration = Duration::from_secs(600);
/// Logins this server accepts per second, in bursts of [`LOGIN_BURST`] (a password guessed
/// by a script is slowed as much as the ground link's own users would not notice).
pub const LOGINS_PER_S: f64 = 2.0;
pub const LOGIN_BURST: f64 = 10.0;
/// Telemetry samples queued per page before the newest are dropped (a page that falls behind
/// never slows the server or another page: Zenoh's congestion control Drop, one step on).
pub const PAGE_QUEUE: usize = 1024;
/// The largest request body the server reads [bytes]: twice the ground link's limit, so the
/// vehicle's own refusal ("exceeds 65536") is what a page sees up to it.
pub const MAX_BODY: usize = 2 * requests::MAX_PAYLOAD;

const COOKIE: &str = "quadstack_session";

/// The files of the page, built from `web/` by `npm run build` (CI rebuilds them and fails when
/// they differ from these).
const INDEX_HTML: &str = include_str!("../web/dist/index.html");
const APP_JS: &str = include_str!("../web/dist/app.js");
const APP_CSS: &str = include_str!("../web/dist/app.css");

/// What `gcs web` is started with.
#[derive(Debug, Clone)]
pub struct WebOptions {
    /// The HTTP address to serve on.
    pub listen: SocketAddr,
    /// The ground link (or router) every page's session connects to.
    pub connect: String,
    /// The CA for a `tls/` ground link.
    pub ca: Option<PathBuf>,
    /// HTTPS for the page: the certificate chain and its private key (PEM).
    pub tls: Option<(PathBuf, PathBuf)>,
    /// Pages logged in at once at most.
    pub max_pages: usize,
}

/// Counters, as `GET /api/stats` returns them.
#[derive(Default)]
struct Stats {
    logins: AtomicU64,
    logins_refused: AtomicU64,
    /// Refused before asking the ground link: past the login budget or the page cap.
    logins_throttled: AtomicU64,
    logins_over_cap: AtomicU64,
    /// Pages logged out by [`PAGE_IDLE`].
    pages_expired: AtomicU64,
    requests_forwarded: AtomicU64,
    answers: AtomicU64,
    no_answer: AtomicU64,
    refused_rate: AtomicU64,
    refused_request: AtomicU64,
    refused_unauthenticated: AtomicU64,
    refused_too_large: AtomicU64,
    telemetry_sent: AtomicU64,
    telemetry_dropped: AtomicU64,
}

/// One logged-in page: its own Zenoh session (with its operator's credentials) and its
/// request budget.
struct Page {
    session: zenoh::Session,
    user: Option<String>,
    bucket: Mutex<Bucket>,
    /// Its telemetry streams open now (a page open in a browser has one).
    streams: AtomicU64,
    /// Its last request, or when its last stream closed.
    seen: Mutex<Instant>,
}

impl Page {
    fn touch(&self) {
        if let Ok(mut t) = self.seen.lock() {
            *t = Instant::now();
        }
    }

    /// Logged out by [`PAGE_IDLE`] ([`idle_expired`]).
    fn expired(&self, now: Instant) -> bool {
        self.seen
            .lock()
            .is_ok_and(|t| idle_expired(self.streams.load(Ordering::Relaxed), *t, now))
    }
}

/// A page expires with no telemetry stream open and nothing heard for [`PAGE_IDLE`]: a page
/// open in a browser keeps its stream, however long the operator only watches.
fn idle_expired(streams: u64, seen: Instant, now: Instant) -> bool {
    streams == 0 && now.saturating_duration_since(seen) >= PAGE_IDLE
}

/// An open telemetry stream of a page: counted while it lives (dropped when the browser
/// closes the connection).
struct StreamOpen(Arc<Page>);

impl StreamOpen {
    fn new(page: Arc<Page>) -> Self {
        page.streams.fetch_add(1, Ordering::Relaxed);
        StreamOpen(page)
    }
}

impl Drop for StreamOpen {
    fn drop(&mut self) {
        // Seen first: the reaper never finds the page without a stream and seen long ago.
        self.0.touch();
        self.0.streams.fetch_sub(1, Ordering::Relaxed);
    }
}

/// A token bucket: `burst` tokens, refilled at `per_s`.
struct Bucket {
    tokens: f64,
    at: Instant,
    per_s: f64,
    burst: f64,
}

impl Bucket {
    fn new() -> Self {
        Self::with(REQUESTS_PER_S, REQUEST_BURST)
    }
    fn with(per_s: f64, burst: f64) -> Self {
        Bucket {
            tokens: burst,
            at: Instant::now(),
            per_s,
            burst,
        }
    }
    fn take(&mut self, now: Instant) -> bool {
        let dt = now.saturating_duration_since(self.at).as_secs_f64();
        self.at = now;
        self.tokens = (self.tokens + dt * self.per_s).min(self.burst);
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

struct Shared {
    options: WebOptions,
    /// Served over HTTPS: the session cookie is `Secure`.
    https: bool,
    pages: Mutex<HashMap<String, Arc<Page>>>,
    /// Every login's budget ([`LOGINS_PER_S`]).
    logins: Mutex<Bucket>,
    stats: Stats,
}

/// Every [`PAGE_IDLE`] / 10: close the pages that expired (their sessions too).
async fn reap(app: App) {
    let mut tick = tokio::time::interval(PAGE_IDLE / 10);
    loop {
        tick.tick().await;
        let now = Instant::now();
        let gone: Vec<Arc<Page>> = match app.pages.lock() {
            Ok(mut pages) => {
                let expired: Vec<String> = pages
                    .iter()
                    .filter(|(_, p)| p.expired(now))
                    .map(|(t, _)| t.clone())
                    .collect();
                expired.iter().filter_map(|t| pages.remove(t)).collect()
            }
            Err(_) => Vec::new(),
        };
        for p in gone {
            app.stats.pages_expired.fetch_add(1, Ordering::Relaxed);
            let _ = p.session.close().await;
        }
    }
}

type App = Arc<Shared>;

/// Serve the page until the process is stopped.
pub fn serve(options: WebOptions) -> Result<()> {
    // Read before anything listens: a missing or bad file is refused naming it.
    let tls = match &options.tls {
        Some((cert, key)) => Some(tls_acceptor(cert, key)?),
        None => None,
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    rt.block_on(async move {
        let listener = tokio::net::TcpListener::bind(options.listen)
            .await
            .map_err(|e| anyhow!("listening on {}: {e}", options.listen))?;
        let addr = listener.local_addr()?;
        eprintln!(
            "gcs web: serving {}://{addr}/ (the ground link: {})",
            if tls.is_some() { "https" } else { "http" },
            options.connect
        );
        let shared = Arc::new(Shared {
            https: tls.is_some(),
            options,
            pages: Mutex::new(HashMap::new()),
            logins: Mutex::new(Bucket::with(LOGINS_PER_S, LOGIN_BURST)),
            stats: Stats::default(),
        });
        tokio::spawn(reap(shared.clone()));
        let app = router(shared);
        match tls {
            Some(acceptor) => axum::serve(TlsListener::new(listener, acceptor), app)
                .await
                .map_err(|e| anyhow!("serving: {e}")),
            // Each telemetry event is a small write: without TCP_NODELAY, Nagle's algorithm
            // holds it back for the peer's delayed ACK (tens of ms).
            None => axum::serve(
                listener.tap_io(|tcp| {
                    if let Err(e) = tcp.set_nodelay(true) {
                        eprintln!("gcs web: TCP_NODELAY not set on a connection: {e}");
                    }
                }),
                app,
            )
            .await
            .map_err(|e| anyhow!("serving: {e}")),
        }
    })
}

/// The page's TLS: the certificate chain and the key from PEM files, rustls with ring.
fn tls_acceptor(
    cert: &std::path::Path,
    key: &std::path::Path,
) -> Result<tokio_rustls::TlsAcceptor> {
    use tokio_rustls::rustls;
    use tokio_rustls::rustls::pki_types::pem::PemObject;
    use tokio_rustls::rustls::pki_types::{CertificateDer, PrivateKeyDer};
    let certs = CertificateDer::pem_file_iter(cert)
        .and_then(|i| i.collect::<Result<Vec<_>, _>>())
        .map_err(|e| anyhow!("--tls-certificate {}: {e}", cert.display()))?;
    if certs.is_empty() {
        return Err(anyhow!(
            "--tls-certificate {}: no certificate in it",
            cert.display()
        ));
    }
    let key = PrivateKeyDer::from_pem_file(key)
        .map_err(|e| anyhow!("--tls-private-key {}: {e}", key.display()))?;
    // ring, as zenoh's TLS link uses it (rustls marks its provider deprecated for lacking
    // post-quantum key exchange; the other provider, aws-lc-rs, is a C and CMake build).
    #[allow(deprecated)]
    let provider = rustls::crypto::ring::default_provider();
    let config = rustls::ServerConfig::builder_with_provider(Arc::new(provider))
        .with_safe_default_protocol_versions()?
        .with_no_client_auth()
        .with_single_cert(certs, key)
        .map_err(|e| anyhow!("--tls-certificate and --tls-private-key: {e}"))?;
    Ok(tokio_rustls::TlsAcceptor::from(Arc::new(config)))
}

/// HTTPS connections, each handshake in a task of its own (at most [`HANDSHAKE_TIMEOUT`]), so
/// a client that connects and stalls keeps no one else waiting.
struct TlsListener {
    ready: tokio::sync::mpsc::Receiver<(
        tokio_rustls::server::TlsStream<tokio::net::TcpStream>,
        SocketAddr,
    )>,
    addr: SocketAddr,
}

/// How long a TLS handshake may take.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(5);

impl TlsListener {
    fn new(tcp: tokio::net::TcpListener, acceptor: tokio_rustls::TlsAcceptor) -> Self {
        let addr = tcp
            .local_addr()
            .unwrap_or_else(|_| SocketAddr::from(([0, 0, 0, 0], 0)));
        let (tx, ready) = tokio::sync::mpsc::channel(64);
        tokio::spawn(async move {
            loop {
                let (stream, peer) = match tcp.accept().await {
                    Ok(c) => c,
                    Err(e) => {
                        eprintln!("gcs web: accept: {e}");
                        tokio::time::sleep(Duration::from_millis(100)).await;
                        continue;
                    }
                };
                let _ = stream.set_nodelay(true);
                let (acceptor, tx) = (acceptor.clone(), tx.clone());
                tokio::spawn(async move {
                    match tokio::time::timeout(HANDSHAKE_TIMEOUT, acceptor.accept(stream)).await {
                        Ok(Ok(tls)) => {
                            let _ = tx.send((tls, peer)).await;
                        }
                        Ok(Err(e)) => eprintln!("gcs web: TLS handshake with {peer}: {e}"),
                        Err(_) => eprintln!(
                            "gcs web: TLS handshake with {peer}: none within {HANDSHAKE_TIMEOUT:?}"
                        ),
                    }
                });
            }
        });
        TlsListener { ready, addr }
    }
}

impl axum::serve::Listener for TlsListener {
    type Io = tokio_rustls::server::TlsStream<tokio::net::TcpStream>;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        loop {
            if let Some(c) = self.ready.recv().await {
                return c;
            }
            // The accepting task ended (it never does): nothing more will come.
            std::future::pending::<()>().await;
        }
    }

    fn local_addr(&self) -> std::io::Result<Self::Addr> {
        Ok(self.addr)
    }
}

fn router(app: App) -> Router {
    Router::new()
        .route(
            "/",
            get(|| async { file("text/html; charset=utf-8", INDEX_HTML) }),
        )
        .route(
            "/app.js",
            get(|| async { file("text/javascript; charset=utf-8", APP_JS) }),
        )
        .route(
            "/app.css",
            get(|| async { file("text/css; charset=utf-8", APP_CSS) }),
        )
        .route("/api/login", post(login))
        .route("/api/logout", post(logout))
        .route("/api/events", get(events))
        .route("/api/stats", get(stats))
        .route("/api/vehicle/{id}/{*request}", post(request))
        .layer(DefaultBodyLimit::max(MAX_BODY))
        .with_state(app)
}

fn file(kind: &'static str, body: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, kind),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        body,
    )
        .into_response()
}

/// A refusal: `{"ok": false, "error": ...}` with its status.
fn refuse(status: StatusCode, error: impl std::fmt::Display) -> Response {
    (
        status,
        Json(json!({"ok": false, "error": error.to_string()})),
    )
        .into_response()
}

fn token() -> String {
    use rand::RngCore;
    let mut b = [0u8; 16];
    rand::thread_rng().fill_bytes(&mut b);
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// The page of a request's cookie, if it is logged in.
fn page_of(app: &Shared, headers: &HeaderMap) -> Option<Arc<Page>> {
    let cookies = headers.get(header::COOKIE)?.to_str().ok()?;
    let t = cookies
        .split(';')
        .filter_map(|c| c.trim().split_once('='))
        .find(|(k, _)| *k == COOKIE)?
        .1;
    let page = app.pages.lock().ok()?.get(t).cloned()?;
    page.touch();
    Some(page)
}

async fn login(State(app): State<App>, headers: HeaderMap, body: Bytes) -> Response {
    let creds: Value = match serde_json::from_slice(&body) {
        Ok(v @ Value::Object(_)) => v,
        Ok(_) => return refuse(StatusCode::BAD_REQUEST, "login: expected a JSON object"),
        Err(e) => return refuse(StatusCode::BAD_REQUEST, format!("login: not JSON: {e}")),
    };
    for k in creds.as_object().into_iter().flat_map(|m| m.keys()) {
        if k != "user" && k != "password" {
            return refuse(
                StatusCode::BAD_REQUEST,
                format!("login: unknown key `{k}` (expected user, password)"),
            );
        }
    }
    let text = |k: &str| -> Result<Option<String>, Response> {
        match creds.get(k) {
            None | Some(Value::Null) => Ok(None),
            Some(Value::String(s)) if s.is_empty() => Ok(None),
            Some(Value::String(s)) => Ok(Some(s.clone())),
            Some(_) => Err(refuse(
                StatusCode::BAD_REQUEST,
                format!("login: {k}: expected a string"),
            )),
        }
    };
    let (user, password) = match (text("user"), text("password")) {
        (Ok(u), Ok(p)) => (u, p),
        (Err(r), _) | (_, Err(r)) => return r,
    };
    let credentials = match (&user, &password) {
        (Some(u), Some(p)) => Some((u.as_str(), p.as_str())),
        (None, None) => None,
        (Some(_), None) => return refuse(StatusCode::BAD_REQUEST, "login: password missing"),
        (None, Some(_)) => return refuse(StatusCode::BAD_REQUEST, "login: user missing"),
    };
    if !app.logins.lock().is_ok_and(|mut b| b.take(Instant::now())) {
        app.stats.logins_throttled.fetch_add(1, Ordering::Relaxed);
        return refuse(
            StatusCode::TOO_MANY_REQUESTS,
            format!("login: more than {LOGINS_PER_S} logins a second (bursts of {LOGIN_BURST}): try again in a moment"),
        );
    }
    // The page logging in again (a reload) does not count against the cap: its old session
    // is closed below.
    let again = page_of(&app, &headers).is_some();
    let open = app.pages.lock().map(|p| p.len()).unwrap_or(0);
    if !again && open >= app.options.max_pages {
        app.stats.logins_over_cap.fetch_add(1, Ordering::Relaxed);
        return refuse(
            StatusCode::SERVICE_UNAVAILABLE,
            format!(
                "login: {open} pages are logged in, the most this gcs web serves (--max-pages {}): log one out, or close it and wait {} min",
                app.options.max_pages,
                PAGE_IDLE.as_secs() / 60
            ),
        );
    }
    let config =
        match client_config_as(&app.options.connect, credentials, app.options.ca.as_deref()) {
            Ok(c) => c,
            Err(e) => return refuse(StatusCode::BAD_REQUEST, format!("login: {e}")),
        };
    let session = match zenoh::open(config).await {
        Ok(s) => s,
        Err(e) => {
            app.stats.logins_refused.fetch_add(1, Ordering::Relaxed);
            return refuse(
                StatusCode::UNAUTHORIZED,
                format!(
                    "the ground link at {} gave no session (a wrong user or password, or not reachable): {e}",
                    app.options.connect
                ),
            );
        }
    };
    app.stats.logins.fetch_add(1, Ordering::Relaxed);
    // A page that logs in again (a reload) gives up its old session: closed, not left open.
    if let Some(old) = page_of(&app, &headers) {
        if let Ok(mut pages) = app.pages.lock() {
            pages.retain(|_, p| !Arc::ptr_eq(p, &old));
        }
        let _ = old.session.close().await;
    }
    let t = token();
    let page = Arc::new(Page {
        session,
        user: user.clone(),
        bucket: Mutex::new(Bucket::new()),
        streams: AtomicU64::new(0),
        seen: Mutex::new(Instant::now()),
    });
    // The cap again, under the lock: logins that passed it together while their sessions
    // opened do not take it past.
    let admitted = match app.pages.lock() {
        Ok(mut pages) if again || pages.len() < app.options.max_pages => {
            pages.insert(t.clone(), page.clone());
            true
        }
        _ => false,
    };
    if !admitted {
        app.stats.logins_over_cap.fetch_add(1, Ordering::Relaxed);
        let _ = page.session.close().await;
        return refuse(
            StatusCode::SERVICE_UNAVAILABLE,
            format!(
                "login: the most pages this gcs web serves are logged in (--max-pages {})",
                app.options.max_pages
            ),
        );
    }
    let secure = if app.https { "; Secure" } else { "" };
    let cookie = format!("{COOKIE}={t}; HttpOnly; SameSite=Strict; Path=/{secure}");
    let mut r =
        Json(json!({"ok": true, "user": user, "connect": app.options.connect})).into_response();
    if let Ok(v) = HeaderValue::from_str(&cookie) {
        r.headers_mut().insert(header::SET_COOKIE, v);
    }
    r
}

async fn logout(State(app): State<App>, headers: HeaderMap) -> Response {
    let Some(page) = page_of(&app, &headers) else {
        return refuse(StatusCode::UNAUTHORIZED, "not logged in");
    };
    if let Ok(mut pages) = app.pages.lock() {
        pages.retain(|_, p| !Arc::ptr_eq(p, &page));
    }
    let _ = page.session.close().await;
    Json(json!({"ok": true})).into_response()
}

async fn stats(State(app): State<App>) -> Response {
    let s = &app.stats;
    let n = |a: &AtomicU64| a.load(Ordering::Relaxed);
    let pages = app.pages.lock().map(|p| p.len()).unwrap_or(0);
    Json(json!({
        "pages": pages,
        "logins": n(&s.logins),
        "logins_refused": n(&s.logins_refused),
        "logins_throttled": n(&s.logins_throttled),
        "logins_over_cap": n(&s.logins_over_cap),
        "pages_expired": n(&s.pages_expired),
        "requests_forwarded": n(&s.requests_forwarded),
        "answers": n(&s.answers),
        "no_answer": n(&s.no_answer),
        "refused": {
            "rate": n(&s.refused_rate),
            "request": n(&s.refused_request),
            "unauthenticated": n(&s.refused_unauthenticated),
            "too_large": n(&s.refused_too_large),
        },
        "telemetry_sent": n(&s.telemetry_sent),
        "telemetry_dropped": n(&s.telemetry_dropped),
    }))
    .into_response()
}

/// A request path the ground link serves, or why not: `gains/<LAW>[/set|/check]`,
/// `control/law`, `control/vehicle`, `setpoint/trajectory`.
pub fn check_request(request: &str) -> Result<(), String> {
    let law_ok =
        |l: &str| !l.is_empty() && l.len() <= 16 && l.bytes().all(|b| b.is_ascii_alphanumeric());
    let ok = match request.split('/').collect::<Vec<_>>().as_slice() {
        ["gains", law] => law_ok(law),
        ["gains", law, "set" | "check"] => law_ok(law),
        ["control", "law" | "vehicle"] | ["setpoint", "trajectory"] => true,
        _ => false,
    };
    if ok {
        Ok(())
    } else {
        Err(format!(
            "unknown request `{request}` (expected gains/<LAW>, gains/<LAW>/set, gains/<LAW>/check, control/law, control/vehicle or setpoint/trajectory)"
        ))
    }
}

/// A vehicle id as a key chunk: 1-64 of letters, digits, `-`, `_`, `.`.
pub fn check_vehicle(id: &str) -> Result<(), String> {
    if !id.is_empty()
        && id.len() <= 64
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"-_.".contains(&b))
    {
        Ok(())
    } else {
        Err(format!(
            "vehicle `{id}`: expected 1-64 letters, digits, '-', '_' or '.'"
        ))
    }
}

async fn request(
    State(app): State<App>,
    headers: HeaderMap,
    Path((id, req)): Path<(String, String)>,
    body: Bytes,
) -> Response {
    let s = &app.stats;
    let Some(page) = page_of(&app, &headers) else {
        s.refused_unauthenticated.fetch_add(1, Ordering::Relaxed);
        return refuse(StatusCode::UNAUTHORIZED, "not logged in");
    };
    let allowed = page
        .bucket
        .lock()
        .map(|mut b| b.take(Instant::now()))
        .unwrap_or(false);
    if !allowed {
        let n = s.refused_rate.fetch_add(1, Ordering::Relaxed) + 1;
        return refuse(
            StatusCode::TOO_MANY_REQUESTS,
            format!(
                "too many requests from this page: at most {REQUESTS_PER_S} a second (a burst of {REQUEST_BURST}); not sent ({n} refused so far)"
            ),
        );
    }
    if let Err(e) = check_vehicle(&id).and_then(|_| check_request(&req)) {
        s.refused_request.fetch_add(1, Ordering::Relaxed);
        return refuse(StatusCode::BAD_REQUEST, e);
    }
    let key = keys::key(&id, &req);
    // A command's QoS, as `gcs` sends it.
    let mut get = crate::client::get(&page.session, &key, ANSWER_WAIT, true);
    if !body.is_empty() {
        get = get.payload(body.to_vec());
    }
    s.requests_forwarded.fetch_add(1, Ordering::Relaxed);
    let replies = match get.await {
        Ok(r) => r,
        Err(e) => return refuse(StatusCode::BAD_GATEWAY, format!("query {key}: {e}")),
    };
    let Ok(reply) = replies.recv_async().await else {
        s.no_answer.fetch_add(1, Ordering::Relaxed);
        return refuse(
            StatusCode::GATEWAY_TIMEOUT,
            format!(
                "no answer from vehicle `{id}` on {req} within {ANSWER_WAIT:?}: the vehicle's access control denies {} this request, or the vehicle is not reachable",
                page.user.as_deref().map(|u| format!("user `{u}`")).unwrap_or_else(|| "a session without credentials".into())
            ),
        );
    };
    let bytes = match reply.result() {
        Ok(s) => s.payload().to_bytes().to_vec(),
        Err(e) => e.payload().to_bytes().to_vec(),
    };
    s.answers.fetch_add(1, Ordering::Relaxed);
    match serde_json::from_slice::<Value>(&bytes) {
        Ok(v) => Json(v).into_response(),
        Err(e) => refuse(
            StatusCode::BAD_GATEWAY,
            format!("vehicle `{id}`: the answer is not JSON: {e}"),
        ),
    }
}

async fn events(
    State(app): State<App>,
    headers: HeaderMap,
) -> Result<Sse<impl Stream<Item = Result<Event, Infallible>>>, Response> {
    let Some(page) = page_of(&app, &headers) else {
        app.stats
            .refused_unauthenticated
            .fetch_add(1, Ordering::Relaxed);
        return Err(refuse(StatusCode::UNAUTHORIZED, "not logged in"));
    };
    let (tx, rx) = tokio::sync::mpsc::channel::<Event>(PAGE_QUEUE);
    let mut subs = Vec::new();
    for key in [
        keys::key("*", keys::TELEMETRY),
        keys::key("*", &keys::gains_applied("*")),
    ] {
        match page.session.declare_subscriber(&key).await {
            Ok(s) => subs.push(s),
            Err(e) => {
                return Err(refuse(
                    StatusCode::BAD_GATEWAY,
                    format!("subscribing to {key}: {e}"),
                ))
            }
        }
    }
    for sub in subs {
        let (tx, app) = (tx.clone(), app.clone());
        tokio::spawn(async move {
            while let Ok(sample) = sub.recv_async().await {
                let k = sample.key_expr().as_str().to_string();
                let parts: Vec<&str> = k.split('/').collect();
                let (Some(vehicle), Some(what)) = (parts.get(1), parts.get(3)) else {
                    continue;
                };
                // When the ground link published the sample (its Zenoh timestamp) and when gcs
                // web passed it on (Unix ms): `bench/web_ground_station.py` takes published →
                // drawn and forwarded → drawn from them.
                let unix_ms = |t: std::time::SystemTime| {
                    t.duration_since(std::time::UNIX_EPOCH)
                        .map_or(0.0, |d| d.as_secs_f64() * 1e3)
                };
                let forwarded = unix_ms(std::time::SystemTime::now());
                let published = sample
                    .timestamp()
                    .map(|t| unix_ms(t.get_time().to_system_time()));
                let event = if parts.get(2) == Some(&"gains") {
                    let v = serde_json::from_slice::<Value>(&sample.payload().to_bytes())
                        .unwrap_or(Value::Null);
                    Event::default().event("applied").data(
                        json!({"vehicle": vehicle, "value": v, "forwarded_unix_ms": forwarded,
                               "published_unix_ms": published})
                        .to_string(),
                    )
                } else {
                    let Some(v) = sample_json(&sample) else {
                        continue;
                    };
                    Event::default().event("sample").data(
                        json!({"vehicle": vehicle, "what": what, "value": v,
                                   "published_unix_ms": published,
                                   "forwarded_unix_ms": forwarded})
                        .to_string(),
                    )
                };
                match tx.try_send(event) {
                    Ok(()) => {
                        app.stats.telemetry_sent.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(tokio::sync::mpsc::error::TrySendError::Full(_)) => {
                        app.stats.telemetry_dropped.fetch_add(1, Ordering::Relaxed);
                    }
                    // The page went away: the subscriber is undeclared on drop.
                    Err(tokio::sync::mpsc::error::TrySendError::Closed(_)) => break,
                }
            }
        });
    }
    // The stream counts as the page's open while it lives (a page open never expires).
    let open = StreamOpen::new(page.clone());
    let stream = futures_util::stream::unfold((rx, open), |(mut rx, open)| async move {
        rx.recv().await.map(|e| (Ok(e), (rx, open)))
    });
    Ok(Sse::new(stream).keep_alive(KeepAlive::new().interval(Duration::from_secs(5))))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_page_expires_only_closed_and_idle_and_logins_have_a_budget() {
        let t0 = Instant::now();
        assert!(!idle_expired(0, t0, t0 + PAGE_IDLE / 2));
        assert!(idle_expired(0, t0, t0 + PAGE_IDLE));
        // A page open (its stream) never expires, however long it only watches.
        assert!(!idle_expired(1, t0, t0 + PAGE_IDLE * 100));
        let mut b = Bucket::with(LOGINS_PER_S, LOGIN_BURST);
        let now = b.at;
        let burst = (0..100).take_while(|_| b.take(now)).count();
        assert_eq!(burst as f64, LOGIN_BURST);
        assert!(!b.take(now));
        // Refilled at LOGINS_PER_S: one more after 1/LOGINS_PER_S.
        let later = now + Duration::from_secs_f64(1.0 / LOGINS_PER_S);
        assert!(b.take(later));
        assert!(!b.take(later));
    }

    #[test]
    fn only_the_ground_links_requests_are_forwarded() {
        for ok in [
            "gains/PID",
            "gains/PID/set",
            "gains/STSM/check",
            "control/law",
            "control/vehicle",
            "setpoint/trajectory",
        ] {
            assert_eq!(check_request(ok), Ok(()), "{ok}");
        }
        for bad in [
            "",
            "gains",
            "gains/*/set",
            "gains/PID/applied",
            "gains/P I D/set",
            "telemetry/state",
            "control/**",
            "setpoint/trajectory/x",
            "../gains/PID",
        ] {
            let e = check_request(bad).unwrap_err();
            assert!(e.contains(&format!("`{bad}`")), "{e}");
        }
        assert!(check_vehicle("t1").is_ok());
        assert!(check_vehicle("drone-2.a_b").is_ok());
        for bad in ["", "*", "a/b", "**", "$x", &"v".repeat(65)] {
            assert!(check_vehicle(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_page_gets_a_burst_then_its_rate() {
        let mut b = Bucket::new();
        let t0 = b.at;
        let burst = (0..100).filter(|_| b.take(t0)).count();
        assert_eq!(burst, REQUEST_BURST as usize);
        // One second later: REQUESTS_PER_S more, not a new burst.
        let t1 = t0 + Duration::from_secs(1);
        let more = (0..100).filter(|_| b.take(t1)).count();
        assert_eq!(more, REQUESTS_PER_S as usize);
    }
}
