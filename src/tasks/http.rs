//! HTTP task: health, readiness, status, SSE events, metrics, reset and the dashboard (product spec §5).
//!
//! The router only ever reads the controller's `watch` snapshot and the atomics of
//! [`Metrics`]; it holds no lock the controller needs, so a slow or hostile client cannot delay
//! a safety decision. The one write is `POST /api/reset`, which queues
//! [`Request::OperatorReset`] on a bounded channel with `try_send` (never waits) and lets the
//! core decide; the controller answers over the request's oneshot with the core's verdict and
//! the state after it, awaited at most [`RESET_REPLY_WAIT`]. Bodies are capped at [`MAX_BODY_BYTES`] and request headers at
//! [`MAX_HEADER_BYTES`].

use std::convert::Infallible;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::extract::{DefaultBodyLimit, Request as HttpRequest, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use futures_util::Stream;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tokio::sync::{mpsc, oneshot, watch};
use tokio_util::sync::CancellationToken;

use crate::metrics::Metrics;
use crate::tasks::controller::{Clock, Request, ResetReply, ResetVerdict};
use crate::tasks::status::{StateEvent, Status};

/// Largest request body accepted (the API takes no real bodies).
pub const MAX_BODY_BYTES: usize = 4 * 1024;
/// Largest total size of request header names and values accepted.
pub const MAX_HEADER_BYTES: usize = 8 * 1024;
/// Interval of the periodic snapshots on `/api/events` (20 Hz, above the spec's 10 Hz floor).
pub const EVENTS_INTERVAL: Duration = Duration::from_millis(50);
/// `/healthz` fails when the controller has not published a snapshot for this long.
pub const LIVENESS_WINDOW: Duration = Duration::from_secs(1);
/// How long `POST /api/reset` waits for the controller's answer before it reports the current
/// snapshot without a verdict (a wedged controller must not hang the request).
pub const RESET_REPLY_WAIT: Duration = Duration::from_millis(500);

/// What the router needs: snapshots to read, metrics to encode, and where to queue a reset.
#[derive(Debug, Clone)]
pub struct HttpState {
    /// The controller's latest snapshot.
    pub status: watch::Receiver<Arc<Status>>,
    /// The registry to encode on `/metrics`.
    pub metrics: Arc<Metrics>,
    /// Operator requests to the controller.
    pub requests: mpsc::Sender<Request>,
    /// Bearer token `POST /api/reset` requires; `None` means no token is configured. A watch so
    /// that a config reload can change it.
    pub reset_token: watch::Receiver<Option<String>>,
    /// The daemon's monotonic clock (for the liveness check).
    pub clock: Clock,
    /// Ends the `/api/events` streams so a graceful shutdown does not wait on them.
    pub shutdown: CancellationToken,
}

/// The router with every route of product spec §5 and the dashboard's assets.
pub fn router(state: HttpState) -> Router {
    Router::new()
        .route("/", get(dashboard_index))
        .route("/app.js", get(dashboard_js))
        .route("/style.css", get(dashboard_css))
        .route("/vendor/uplot.iife.min.js", get(uplot_js))
        .route("/vendor/uplot.min.css", get(uplot_css))
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics))
        .route("/api/status", get(status))
        .route("/api/events", get(events))
        .route("/api/reset", post(reset))
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .layer(middleware::from_fn(limit_request_size))
        .with_state(state)
}

/// Serves `router(state)` on `listener` until `shutdown` is cancelled.
pub async fn run(
    listener: tokio::net::TcpListener,
    state: HttpState,
    shutdown: CancellationToken,
) -> std::io::Result<()> {
    let app = router(state);
    axum::serve(
        listener,
        app.into_make_service_with_connect_info::<SocketAddr>(),
    )
    .with_graceful_shutdown(async move { shutdown.cancelled().await })
    .await
}

async fn limit_request_size(request: HttpRequest, next: Next) -> Response {
    let size: usize = request
        .headers()
        .iter()
        .map(|(name, value)| name.as_str().len() + value.len())
        .sum();
    if size > MAX_HEADER_BYTES {
        return (
            StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE,
            "request headers too large\n",
        )
            .into_response();
    }
    // No route reads a body; refuse large declared bodies before anything buffers them.
    let declared = request
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<usize>().ok());
    if declared.is_some_and(|len| len > MAX_BODY_BYTES) {
        return (StatusCode::PAYLOAD_TOO_LARGE, "request body too large\n").into_response();
    }
    next.run(request).await
}

const INDEX_HTML: &str = include_str!("../dashboard/index.html");
const APP_JS: &str = include_str!("../dashboard/app.js");
const STYLE_CSS: &str = include_str!("../dashboard/style.css");
const UPLOT_JS: &str = include_str!("../dashboard/uplot.iife.min.js");
const UPLOT_CSS: &str = include_str!("../dashboard/uplot.min.css");

fn asset(content_type: &'static str, body: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, content_type),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        body,
    )
        .into_response()
}

async fn dashboard_index() -> Response {
    asset("text/html; charset=utf-8", INDEX_HTML)
}

async fn dashboard_js() -> Response {
    asset("text/javascript; charset=utf-8", APP_JS)
}

async fn dashboard_css() -> Response {
    asset("text/css; charset=utf-8", STYLE_CSS)
}

async fn uplot_js() -> Response {
    asset("text/javascript; charset=utf-8", UPLOT_JS)
}

async fn uplot_css() -> Response {
    asset("text/css; charset=utf-8", UPLOT_CSS)
}

fn json<T: Serialize>(code: StatusCode, value: &T) -> Response {
    match serde_json::to_vec(value) {
        Ok(body) => (
            code,
            [
                (header::CONTENT_TYPE, "application/json"),
                (header::CACHE_CONTROL, "no-store"),
            ],
            body,
        )
            .into_response(),
        Err(_) => StatusCode::INTERNAL_SERVER_ERROR.into_response(),
    }
}

async fn healthz(State(state): State<HttpState>) -> Response {
    let published = state.status.borrow().now_ms;
    let now_ms = state.clock.now().as_nanos() / 1_000_000;
    let age_ms = now_ms.saturating_sub(published);
    let window_ms = u64::try_from(LIVENESS_WINDOW.as_millis()).unwrap_or(u64::MAX);
    if age_ms <= window_ms {
        json(
            StatusCode::OK,
            &serde_json::json!({"status": "pass", "last_cycle_age_ms": age_ms}),
        )
    } else {
        json(
            StatusCode::SERVICE_UNAVAILABLE,
            &serde_json::json!({"status": "fail", "last_cycle_age_ms": age_ms,
                "reason": "control loop has not cycled within the liveness window"}),
        )
    }
}

async fn readyz(State(state): State<HttpState>) -> Response {
    let status = Arc::clone(&state.status.borrow());
    let reasons = status.not_ready_reasons();
    let body = serde_json::json!({
        "ready": reasons.is_empty(),
        "reasons": reasons,
        "state": status.state,
        "cause": status.cause,
    });
    let code = if reasons.is_empty() {
        StatusCode::OK
    } else {
        StatusCode::SERVICE_UNAVAILABLE
    };
    json(code, &body)
}

async fn metrics(State(state): State<HttpState>) -> Response {
    (
        [(header::CONTENT_TYPE, Metrics::CONTENT_TYPE)],
        state.metrics.encode(),
    )
        .into_response()
}

async fn status(State(state): State<HttpState>) -> Response {
    let status = Arc::clone(&state.status.borrow());
    json(StatusCode::OK, &*status)
}

/// `/api/events`: an unnamed (`onmessage`) event with the full status every
/// [`EVENTS_INTERVAL`], and a named `state` event as soon as the state changes.
async fn events(
    State(state): State<HttpState>,
) -> Sse<impl Stream<Item = Result<Event, Infallible>>> {
    struct Feed {
        rx: watch::Receiver<Arc<Status>>,
        tick: tokio::time::Interval,
        last_state: Option<(String, Option<String>)>,
        shutdown: CancellationToken,
    }
    let mut tick = tokio::time::interval(EVENTS_INTERVAL);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut rx = state.status.clone();
    rx.mark_changed();
    let feed = Feed {
        rx,
        tick,
        last_state: None,
        shutdown: state.shutdown.clone(),
    };
    let stream = futures_util::stream::unfold(feed, |mut feed| async move {
        loop {
            tokio::select! {
                () = feed.shutdown.cancelled() => return None,
                _ = feed.tick.tick() => {
                    let status = Arc::clone(&feed.rx.borrow_and_update());
                    let event = Event::default().json_data(&*status).unwrap_or_default();
                    return Some((Ok(event), feed));
                }
                changed = feed.rx.changed() => {
                    if changed.is_err() {
                        return None;
                    }
                    let status = Arc::clone(&feed.rx.borrow_and_update());
                    let key = (status.state.clone(), status.cause.clone());
                    if feed.last_state.as_ref() != Some(&key) {
                        feed.last_state = Some(key);
                        let change = StateEvent {
                            t_ms: status.since_ms,
                            state: status.state.clone(),
                            cause: status.cause.clone(),
                        };
                        let event = Event::default()
                            .event("state")
                            .json_data(&change)
                            .unwrap_or_default();
                        return Some((Ok(event), feed));
                    }
                }
            }
        }
    });
    Sse::new(stream).keep_alive(KeepAlive::default())
}

/// The outcome of `POST /api/reset`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ResetResponse {
    /// The reset was queued for the core.
    pub accepted: bool,
    /// State after the core handled it (or the current state when it was not queued).
    pub state: String,
    /// Cause after the core handled it.
    pub cause: Option<String>,
    /// Why it was refused, when it was.
    pub error: Option<String>,
    /// The core's verdict when it answered within the bound: `accepted` or `refused` (absent
    /// when the reset never reached the core or the controller did not answer in time).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub result: Option<String>,
    /// What an accepted reset released (`kind: cause`, or `operator start`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cleared: Vec<String>,
    /// Why the core refused it (its operator-facing sentence).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
}

/// Why a `POST /api/reset` was refused before it reached the core.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResetRefusal {
    /// `Origin` names another site than the `Host` the request was sent to (a form or script on
    /// another page), or the browser says the request is cross-site.
    CrossOrigin,
    /// The body is not declared `application/json` (an HTML form can only send
    /// `application/x-www-form-urlencoded`, `multipart/form-data` or `text/plain` without a
    /// CORS preflight, which cellguard never grants).
    ContentType,
}

impl ResetRefusal {
    /// The message in the response and the log.
    pub fn message(self) -> &'static str {
        match self {
            ResetRefusal::CrossOrigin => {
                "cross-origin request refused (Origin does not match Host)"
            }
            ResetRefusal::ContentType => "Content-Type must be application/json",
        }
    }
}

/// The browser-side checks of `POST /api/reset` (F9): the request must come from the page it
/// is sent to, and carry a JSON content type. Hazard: any web page open on the cell PC
/// acknowledging a stop with an auto-submitted form. A client that sends no `Origin` (curl, a
/// PLC, a script) passes the origin check; it still needs the content type and the token.
pub fn check_reset_request(
    headers: &HeaderMap,
    uri_authority: Option<&str>,
) -> Result<(), ResetRefusal> {
    // Fetch metadata, when the browser sends it, is the most direct signal.
    if let Some(site) = headers.get("sec-fetch-site") {
        let site = site.to_str().unwrap_or("");
        if !(site.eq_ignore_ascii_case("same-origin") || site.eq_ignore_ascii_case("none")) {
            return Err(ResetRefusal::CrossOrigin);
        }
    }
    if let Some(origin) = headers.get(header::ORIGIN) {
        let host = headers
            .get(header::HOST)
            .and_then(|h| h.to_str().ok())
            .or(uri_authority);
        let matches = match (origin.to_str().ok(), host) {
            (Some(origin), Some(host)) => origin_matches_host(origin, host),
            _ => false,
        };
        if !matches {
            return Err(ResetRefusal::CrossOrigin);
        }
    }
    let json = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .is_some_and(|media| media.trim().eq_ignore_ascii_case("application/json"));
    if !json {
        return Err(ResetRefusal::ContentType);
    }
    Ok(())
}

/// Whether `origin` (`scheme://host[:port]`, as browsers send it) names `host` (the `Host`
/// header, `host[:port]`). Default ports are spelled either way; `null` matches nothing.
fn origin_matches_host(origin: &str, host: &str) -> bool {
    let (scheme, authority) = match origin.split_once("://") {
        Some((scheme, rest)) if !rest.contains('/') => (scheme.to_ascii_lowercase(), rest),
        _ => return false,
    };
    let default_port = match scheme.as_str() {
        "http" => ":80",
        "https" => ":443",
        _ => return false,
    };
    let normalize = |a: &str| {
        let a = a.trim().to_ascii_lowercase();
        match a.strip_suffix(default_port) {
            Some(bare) => bare.to_owned(),
            None => a,
        }
    };
    !authority.is_empty() && normalize(authority) == normalize(host)
}

fn reset_refused(state: &HttpState, code: StatusCode, error: &str) -> Response {
    let status = Arc::clone(&state.status.borrow());
    json(
        code,
        &ResetResponse {
            accepted: false,
            state: status.state.clone(),
            cause: status.cause.clone(),
            error: Some(error.to_owned()),
            result: None,
            cleared: Vec::new(),
            reason: None,
        },
    )
}

async fn reset(State(state): State<HttpState>, request: HttpRequest) -> Response {
    let headers = request.headers();
    // The peer address is the source of the reset in the log (who acknowledged the stop).
    let peer = request
        .extensions()
        .get::<axum::extract::ConnectInfo<SocketAddr>>()
        .map_or_else(|| "unknown".to_owned(), |c| c.0.to_string());
    let origin = headers
        .get(header::ORIGIN)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("none")
        .to_owned();
    if let Err(refusal) =
        check_reset_request(headers, request.uri().authority().map(|a| a.as_str()))
    {
        state.metrics.http_reset("forbidden");
        tracing::warn!(
            audit = %crate::telemetry::audit::RESET, peer = %peer,
            origin = %origin,
            result = "forbidden",
            reason = refusal.message(),
            "operator reset refused over http"
        );
        return reset_refused(&state, StatusCode::FORBIDDEN, refusal.message());
    }
    let expected = state.reset_token.borrow().clone();
    if let Some(expected) = expected {
        let presented = bearer_token(headers);
        let ok = presented.is_some_and(|token| token_matches(token, &expected));
        if !ok {
            state.metrics.reset_rejected.inc();
            state.metrics.http_reset("unauthorized");
            tracing::warn!(
                audit = %crate::telemetry::audit::RESET, peer = %peer,
                result = "unauthorized",
                "operator reset refused over http: missing or wrong bearer token"
            );
            let mut response = reset_refused(
                &state,
                StatusCode::UNAUTHORIZED,
                "missing or wrong bearer token",
            );
            response.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                HeaderValue::from_static("Bearer realm=\"cellguard\""),
            );
            return response;
        }
    }
    let (reply_tx, reply_rx) = oneshot::channel();
    let request = Request::OperatorReset {
        source: format!("http {peer}"),
        reply: Some(reply_tx),
    };
    if state.requests.try_send(request).is_err() {
        state.metrics.http_reset("unavailable");
        tracing::warn!(audit = %crate::telemetry::audit::RESET, peer = %peer, result = "unavailable", "operator reset over http not queued: controller busy or stopped");
        return reset_refused(
            &state,
            StatusCode::SERVICE_UNAVAILABLE,
            "controller busy or stopped",
        );
    }
    state.metrics.http_reset("queued");
    tracing::info!(audit = %crate::telemetry::audit::RESET, peer = %peer, result = "queued", "operator reset requested over http");
    // The controller answers with the core's verdict and the state right after it (it also
    // logs and counts the verdict). Bounded, so a wedged controller cannot hang the request:
    // then the current snapshot is reported, without a verdict.
    let reply = tokio::time::timeout(RESET_REPLY_WAIT, reply_rx)
        .await
        .ok()
        .and_then(Result::ok);
    let response = match reply {
        Some(ResetReply {
            verdict,
            state,
            cause,
        }) => {
            let (result, cleared, reason) = match verdict {
                ResetVerdict::Accepted { cleared } => (Some("accepted"), cleared, None),
                ResetVerdict::Refused { reason } => (Some("refused"), Vec::new(), Some(reason)),
                ResetVerdict::None => (None, Vec::new(), None),
            };
            ResetResponse {
                accepted: true,
                state,
                cause,
                error: None,
                result: result.map(str::to_owned),
                cleared,
                reason,
            }
        }
        None => {
            let status = Arc::clone(&state.status.borrow());
            ResetResponse {
                accepted: true,
                state: status.state.clone(),
                cause: status.cause.clone(),
                error: None,
                result: None,
                cleared: Vec::new(),
                reason: None,
            }
        }
    };
    json(StatusCode::OK, &response)
}

fn bearer_token(headers: &HeaderMap) -> Option<&str> {
    let value = headers.get(header::AUTHORIZATION)?.to_str().ok()?;
    let (scheme, token) = value.split_once(' ')?;
    scheme
        .eq_ignore_ascii_case("bearer")
        .then_some(token.trim())
}

/// Constant-time comparison: both sides are hashed first, so the comparison runs over 32
/// bytes whatever the lengths, and the fold touches every byte.
fn token_matches(presented: &str, expected: &str) -> bool {
    let a = Sha256::digest(presented.as_bytes());
    let b = Sha256::digest(expected.as_bytes());
    let diff = a
        .iter()
        .zip(b.iter())
        .fold(0u8, |acc, (x, y)| acc | (x ^ y));
    diff == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn token_compare_accepts_only_the_exact_token() {
        assert!(token_matches("s3cret", "s3cret"));
        assert!(!token_matches("s3cre", "s3cret"));
        assert!(!token_matches("s3cret ", "s3cret"));
        assert!(!token_matches("", "s3cret"));
    }

    fn headers(pairs: &[(&'static str, &'static str)]) -> HeaderMap {
        let mut map = HeaderMap::new();
        for (k, v) in pairs {
            map.insert(*k, HeaderValue::from_static(v));
        }
        map
    }

    #[test]
    fn origin_must_name_the_host_the_request_was_sent_to() {
        assert!(origin_matches_host(
            "http://127.0.0.1:9100",
            "127.0.0.1:9100"
        ));
        assert!(origin_matches_host("HTTP://Cell-PC:9100", "cell-pc:9100"));
        assert!(origin_matches_host("http://cell-pc", "cell-pc:80"));
        assert!(origin_matches_host("https://cell-pc:443", "cell-pc"));
        assert!(!origin_matches_host(
            "http://127.0.0.1:9101",
            "127.0.0.1:9100"
        ));
        assert!(!origin_matches_host(
            "http://evil.example",
            "127.0.0.1:9100"
        ));
        assert!(!origin_matches_host("null", "127.0.0.1:9100"));
        assert!(!origin_matches_host(
            "http://127.0.0.1:9100/x",
            "127.0.0.1:9100"
        ));
        assert!(!origin_matches_host("file://", ""));
    }

    #[test]
    fn reset_needs_a_json_content_type_and_a_matching_origin() {
        let json = ("content-type", "application/json");
        let host = ("host", "127.0.0.1:9100");
        assert_eq!(check_reset_request(&headers(&[json, host]), None), Ok(()));
        assert_eq!(
            check_reset_request(
                &headers(&[
                    ("content-type", "application/json; charset=utf-8"),
                    host,
                    ("origin", "http://127.0.0.1:9100"),
                    ("sec-fetch-site", "same-origin")
                ]),
                None
            ),
            Ok(())
        );
        assert_eq!(
            check_reset_request(&headers(&[host]), None),
            Err(ResetRefusal::ContentType)
        );
        assert_eq!(
            check_reset_request(
                &headers(&[("content-type", "application/x-www-form-urlencoded"), host]),
                None
            ),
            Err(ResetRefusal::ContentType)
        );
        assert_eq!(
            check_reset_request(
                &headers(&[json, host, ("origin", "http://evil.example")]),
                None
            ),
            Err(ResetRefusal::CrossOrigin)
        );
        assert_eq!(
            check_reset_request(
                &headers(&[json, host, ("sec-fetch-site", "cross-site")]),
                None
            ),
            Err(ResetRefusal::CrossOrigin)
        );
        // No Host header (HTTP/2): the request's authority stands in.
        assert_eq!(
            check_reset_request(
                &headers(&[json, ("origin", "http://127.0.0.1:9100")]),
                Some("127.0.0.1:9100")
            ),
            Ok(())
        );
        assert_eq!(
            check_reset_request(&headers(&[json, ("origin", "http://127.0.0.1:9100")]), None),
            Err(ResetRefusal::CrossOrigin)
        );
    }

    #[test]
    fn bearer_scheme_is_case_insensitive_and_required() {
        let mut headers = HeaderMap::new();
        headers.insert(
            header::AUTHORIZATION,
            HeaderValue::from_static("bearer abc"),
        );
        assert_eq!(bearer_token(&headers), Some("abc"));
        headers.insert(header::AUTHORIZATION, HeaderValue::from_static("Basic abc"));
        assert_eq!(bearer_token(&headers), None);
    }
}
