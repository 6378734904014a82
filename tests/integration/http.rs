//! The HTTP router, driven with `oneshot` (no socket): every route of product spec §5, the
//! readiness reasons, the reset token, the request size limits and the SSE stream.

use std::sync::Arc;
use std::time::Duration;

use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use futures_util::StreamExt;
use tokio::sync::{mpsc, watch};
use tokio_util::sync::CancellationToken;
use tower::ServiceExt;

use cellguard::metrics::Metrics;
use cellguard::tasks::controller::{Clock, Request as ControlRequest, ResetReply, ResetVerdict};
use cellguard::tasks::http::{HttpState, ResetResponse, router};
use cellguard::tasks::status::{CameraStatus, ConfigStatus, Status, ZonesStatus};

struct Harness {
    state: HttpState,
    status_tx: watch::Sender<Arc<Status>>,
    requests_rx: mpsc::Receiver<ControlRequest>,
    token_tx: watch::Sender<Option<String>>,
    clock: Clock,
}

fn camera(id: &str, fresh: bool) -> CameraStatus {
    CameraStatus {
        id: id.to_owned(),
        required: true,
        connected: true,
        fresh,
        age_ms: Some(12.0),
        bodies: 1,
        fps: 30.0,
        rejects_total: 0,
        superseded_total: 0,
    }
}

fn ready_status(clock: &Clock) -> Status {
    let mut status = Status::initial(
        ConfigStatus {
            sha256: "ab".repeat(32),
            loaded_at: "2026-12-13T19:00:00.000Z".to_owned(),
            path: "/etc/cellguard/cellguard.toml".to_owned(),
            last_reload_successful: true,
            last_reload_problems: Vec::new(),
            restart_required: Vec::new(),
        },
        ZonesStatus {
            law: "zones".to_owned(),
            stop_distance_m: Some(0.5),
            slow_distance_m: Some(1.5),
            resume_hysteresis_m: Some(0.1),
        },
    );
    status.state = "normal".to_owned();
    status.cause = None;
    status.now_ms = clock.now().as_nanos() / 1_000_000;
    status.speed_fraction = 1.0;
    status.robot.connected = true;
    status.cameras = vec![camera("cam0", true), camera("cam1", true)];
    status
}

fn harness_with_clock(clock: Clock) -> Harness {
    let (status_tx, status_rx) = watch::channel(Arc::new(ready_status(&clock)));
    let (requests_tx, requests_rx) = mpsc::channel(4);
    let (token_tx, token_rx) = watch::channel(None);
    let state = HttpState {
        status: status_rx,
        metrics: Arc::new(Metrics::new()),
        requests: requests_tx,
        reset_token: token_rx,
        clock,
        shutdown: CancellationToken::new(),
    };
    Harness {
        state,
        status_tx,
        requests_rx,
        token_tx,
        clock,
    }
}

fn harness() -> Harness {
    harness_with_clock(Clock::start())
}

async fn get(h: &Harness, uri: &str) -> (StatusCode, String, Option<String>) {
    let response = router(h.state.clone())
        .oneshot(Request::get(uri).body(Body::empty()).expect("request"))
        .await
        .expect("infallible");
    let code = response.status();
    let content_type = response
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .map(str::to_owned);
    let body = axum::body::to_bytes(response.into_body(), 1 << 20)
        .await
        .expect("body");
    (
        code,
        String::from_utf8_lossy(&body).into_owned(),
        content_type,
    )
}

async fn post_reset(h: &Harness, auth: Option<&str>) -> (StatusCode, ResetResponse) {
    let mut headers = vec![
        (header::CONTENT_TYPE, "application/json"),
        (header::HOST, "127.0.0.1:9100"),
    ];
    if let Some(auth) = auth {
        headers.push((header::AUTHORIZATION, auth));
    }
    post_reset_with(h, &headers, "{}").await
}

async fn post_reset_with(
    h: &Harness,
    headers: &[(header::HeaderName, &str)],
    body: &'static str,
) -> (StatusCode, ResetResponse) {
    let mut request = Request::post("/api/reset");
    for (name, value) in headers {
        request = request.header(name, *value);
    }
    let response = router(h.state.clone())
        .oneshot(request.body(Body::from(body)).expect("request"))
        .await
        .expect("infallible");
    let code = response.status();
    let body = axum::body::to_bytes(response.into_body(), 1 << 20)
        .await
        .expect("body");
    let parsed: ResetResponse = serde_json::from_slice(&body).expect("reset response is json");
    (code, parsed)
}

#[tokio::test]
async fn healthz_passes_while_the_controller_publishes() {
    let h = harness();
    let (code, body, _) = get(&h, "/healthz").await;
    assert_eq!(code, StatusCode::OK, "{body}");
}

#[tokio::test]
async fn healthz_fails_when_the_last_snapshot_is_old() {
    // A clock started ten seconds ago, and a snapshot published at its origin.
    let origin = tokio::time::Instant::now()
        .checked_sub(Duration::from_secs(10))
        .expect("the machine has been up for ten seconds");
    let h = harness_with_clock(Clock::with_origin(origin));
    let mut old = (**h.state.status.borrow()).clone();
    old.now_ms = 0;
    h.status_tx.send_replace(Arc::new(old));
    let (code, body, _) = get(&h, "/healthz").await;
    assert_eq!(code, StatusCode::SERVICE_UNAVAILABLE, "{body}");
}

#[tokio::test]
async fn readyz_flips_with_the_snapshot_and_names_its_reasons() {
    let h = harness();
    let (code, body, _) = get(&h, "/readyz").await;
    assert_eq!(code, StatusCode::OK, "{body}");

    let mut status = (**h.state.status.borrow()).clone();
    status.robot.connected = false;
    status.cameras[1].fresh = false;
    h.status_tx.send_replace(Arc::new(status));
    let (code, body, content_type) = get(&h, "/readyz").await;
    assert_eq!(code, StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(content_type.as_deref(), Some("application/json"));
    let json: serde_json::Value = serde_json::from_str(&body).expect("json");
    let reasons: Vec<&str> = json["reasons"]
        .as_array()
        .expect("reasons array")
        .iter()
        .filter_map(|r| r.as_str())
        .collect();
    assert_eq!(reasons, vec!["robot link down", "camera cam1 stale"]);
    assert_eq!(json["ready"], false);
}

#[tokio::test]
async fn readyz_ignores_optional_cameras() {
    let h = harness();
    let mut status = (**h.state.status.borrow()).clone();
    status.cameras[1].required = false;
    status.cameras[1].fresh = false;
    h.status_tx.send_replace(Arc::new(status));
    let (code, body, _) = get(&h, "/readyz").await;
    assert_eq!(code, StatusCode::OK, "{body}");
}

#[tokio::test]
async fn status_carries_the_spec_fields() {
    let h = harness();
    let (code, body, content_type) = get(&h, "/api/status").await;
    assert_eq!(code, StatusCode::OK);
    assert_eq!(content_type.as_deref(), Some("application/json"));
    let json: serde_json::Value = serde_json::from_str(&body).expect("json");
    for key in [
        "state",
        "cause",
        "since_ms",
        "speed_fraction",
        "min_separation_m",
        "protective_separation_m",
        "closest",
        "cameras",
        "robot",
        "config",
        "geometry",
        "zones",
        "events",
    ] {
        assert!(json.get(key).is_some(), "missing {key} in {body}");
    }
    for key in [
        "id",
        "connected",
        "fresh",
        "age_ms",
        "bodies",
        "fps",
        "rejects_total",
        "superseded_total",
    ] {
        assert!(
            json["cameras"][0].get(key).is_some(),
            "missing cameras[].{key}"
        );
    }
    for key in [
        "connected",
        "q",
        "tcp_pose",
        "speed_scaling",
        "target_speed_fraction",
        "robot_mode",
        "safety_mode",
        "runtime_state",
    ] {
        assert!(json["robot"].get(key).is_some(), "missing robot.{key}");
    }
    assert_eq!(json["config"]["sha256"].as_str().map(str::len), Some(64));
    assert!(json["config"]["loaded_at"].is_string());
    let parsed: Status = serde_json::from_str(&body).expect("status round-trips");
    assert_eq!(parsed, **h.state.status.borrow());
}

#[tokio::test]
async fn metrics_is_prometheus_text_with_the_spec_names() {
    let h = harness();
    h.state.metrics.declare_camera("cam0");
    let (code, body, content_type) = get(&h, "/metrics").await;
    assert_eq!(code, StatusCode::OK);
    assert!(
        content_type
            .as_deref()
            .is_some_and(|t| t.starts_with("text/plain; version=0.0.4")),
        "{content_type:?}"
    );
    for name in [
        "cellguard_state",
        "cellguard_speed_fraction",
        "cellguard_min_separation_meters",
        "cellguard_protective_separation_meters",
        "cellguard_frames_total",
        "cellguard_camera_frame_age_seconds",
        "cellguard_decision_latency_seconds",
        "cellguard_capture_latency_seconds",
        "cellguard_robot_connected",
        "cellguard_robot_state_age_seconds",
        "cellguard_config_reloads_total",
        "cellguard_config_last_reload_successful",
    ] {
        assert!(
            body.contains(&format!("# TYPE {name} ")),
            "missing TYPE line for {name}:\n{body}"
        );
    }
}

#[tokio::test]
async fn reset_without_a_configured_token_is_queued_for_the_core() {
    let mut h = harness();
    let (code, response) = post_reset(&h, None).await;
    assert_eq!(code, StatusCode::OK);
    assert!(response.accepted);
    assert!(matches!(
        h.requests_rx.try_recv(),
        Ok(ControlRequest::OperatorReset { .. })
    ));
}

/// The response carries the controller's answer (the core's verdict and the state right after
/// it), not whatever snapshot happens to be current; without an answer it says so.
#[tokio::test]
async fn reset_reports_the_verdict_the_controller_answers() {
    let mut h = harness();
    let mut requests_rx = std::mem::replace(&mut h.requests_rx, mpsc::channel(1).1);
    let controller = tokio::spawn(async move {
        let mut sources = Vec::new();
        for verdict in [
            ResetVerdict::Refused {
                reason: "a hand is still raised".to_owned(),
            },
            ResetVerdict::Accepted {
                cleared: vec!["pose: pose_stop".to_owned()],
            },
        ] {
            let Some(ControlRequest::OperatorReset { source, reply }) = requests_rx.recv().await
            else {
                panic!("no reset request");
            };
            sources.push(source);
            let refused = matches!(verdict, ResetVerdict::Refused { .. });
            reply
                .expect("the router waits for an answer")
                .send(ResetReply {
                    verdict,
                    state: if refused { "pose_stop" } else { "startup" }.to_owned(),
                    cause: refused.then(|| "pose_stop".to_owned()),
                })
                .expect("the router is still waiting");
        }
        // The third request is dropped unanswered (a controller that is gone).
        let third = requests_rx.recv().await;
        assert!(matches!(third, Some(ControlRequest::OperatorReset { .. })));
        drop(third);
        sources
    });

    let (code, response) = post_reset(&h, None).await;
    assert_eq!(code, StatusCode::OK);
    assert!(response.accepted);
    assert_eq!(response.result.as_deref(), Some("refused"));
    assert_eq!(response.reason.as_deref(), Some("a hand is still raised"));
    // The controller's state, not the router's snapshot ("normal").
    assert_eq!(response.state, "pose_stop");
    assert_eq!(response.cause.as_deref(), Some("pose_stop"));

    let (code, response) = post_reset(&h, None).await;
    assert_eq!(code, StatusCode::OK);
    assert_eq!(response.result.as_deref(), Some("accepted"));
    assert_eq!(response.cleared, vec!["pose: pose_stop".to_owned()]);
    assert_eq!(response.reason, None);
    assert_eq!(response.state, "startup");

    let (code, response) = post_reset(&h, None).await;
    assert_eq!(code, StatusCode::OK);
    assert!(response.accepted);
    assert_eq!(response.result, None, "no verdict without an answer");
    assert_eq!(
        response.state, "normal",
        "the current snapshot without an answer"
    );

    let sources = controller.await.expect("fake controller");
    assert!(
        sources.iter().all(|s| s.starts_with("http ")),
        "{sources:?}"
    );
}

#[tokio::test]
async fn reset_with_a_configured_token_needs_exactly_that_bearer_token() {
    let mut h = harness();
    h.token_tx
        .send_replace(Some("correct-horse-battery".to_owned()));

    let (code, response) = post_reset(&h, None).await;
    assert_eq!(code, StatusCode::UNAUTHORIZED);
    assert!(!response.accepted);
    let (code, _) = post_reset(&h, Some("Bearer correct-horse-batter")).await;
    assert_eq!(code, StatusCode::UNAUTHORIZED);
    let (code, _) = post_reset(&h, Some("Basic correct-horse-battery")).await;
    assert_eq!(code, StatusCode::UNAUTHORIZED);
    assert!(
        h.requests_rx.try_recv().is_err(),
        "a refused reset reached the core"
    );
    assert_eq!(h.state.metrics.reset_rejected.get(), 3);

    let (code, response) = post_reset(&h, Some("Bearer correct-horse-battery")).await;
    assert_eq!(code, StatusCode::OK);
    assert!(response.accepted);
    assert!(matches!(
        h.requests_rx.try_recv(),
        Ok(ControlRequest::OperatorReset { .. })
    ));
}

/// What an auto-submitted HTML form on another site sends (a "simple" request: no preflight).
#[tokio::test]
async fn a_cross_origin_form_post_is_forbidden_and_never_reaches_the_core() {
    let mut h = harness();
    let form = [
        (header::CONTENT_TYPE, "application/x-www-form-urlencoded"),
        (header::HOST, "127.0.0.1:9100"),
        (header::ORIGIN, "http://attacker.example"),
    ];
    let (code, response) = post_reset_with(&h, &form, "a=1").await;
    assert_eq!(code, StatusCode::FORBIDDEN);
    assert!(!response.accepted);
    // The same form with a JSON content type is still another origin.
    let json_elsewhere = [
        (header::CONTENT_TYPE, "application/json"),
        (header::HOST, "127.0.0.1:9100"),
        (header::ORIGIN, "http://attacker.example"),
    ];
    let (code, _) = post_reset_with(&h, &json_elsewhere, "{}").await;
    assert_eq!(code, StatusCode::FORBIDDEN);
    // text/plain from this origin (what a form with enctype=text/plain sends).
    let text_plain = [
        (header::CONTENT_TYPE, "text/plain"),
        (header::HOST, "127.0.0.1:9100"),
        (header::ORIGIN, "http://127.0.0.1:9100"),
    ];
    let (code, response) = post_reset_with(&h, &text_plain, "{}").await;
    assert_eq!(code, StatusCode::FORBIDDEN);
    assert_eq!(
        response.error.as_deref(),
        Some("Content-Type must be application/json")
    );
    // No content type at all (a bare `curl -X POST`).
    let (code, _) = post_reset_with(&h, &[(header::HOST, "127.0.0.1:9100")], "").await;
    assert_eq!(code, StatusCode::FORBIDDEN);
    assert!(
        h.requests_rx.try_recv().is_err(),
        "a forbidden reset reached the core"
    );
    let text = h.state.metrics.encode();
    assert!(
        text.contains("cellguard_http_reset_requests_total{result=\"forbidden\"} 4"),
        "{text}"
    );
    // The dashboard's own request: same origin, JSON.
    let dashboard = [
        (header::CONTENT_TYPE, "application/json"),
        (header::HOST, "127.0.0.1:9100"),
        (header::ORIGIN, "http://127.0.0.1:9100"),
        (
            header::HeaderName::from_static("sec-fetch-site"),
            "same-origin",
        ),
    ];
    let (code, response) = post_reset_with(&h, &dashboard, "{}").await;
    assert_eq!(code, StatusCode::OK);
    assert!(response.accepted);
    assert!(matches!(
        h.requests_rx.try_recv(),
        Ok(ControlRequest::OperatorReset { .. })
    ));
    // The core's answer (accepted or refused) is counted by the controller task; the router
    // counted only the four refusals above.
    let text = h.state.metrics.encode();
    assert!(
        text.contains("cellguard_http_reset_requests_total{result=\"forbidden\"} 4"),
        "{text}"
    );
}

#[tokio::test]
async fn reset_is_post_only() {
    let h = harness();
    let (code, _, _) = get(&h, "/api/reset").await;
    assert_eq!(code, StatusCode::METHOD_NOT_ALLOWED);
}

#[tokio::test]
async fn oversized_headers_and_bodies_are_refused() {
    let h = harness();
    let response = router(h.state.clone())
        .oneshot(
            Request::get("/api/status")
                .header("x-filler", "a".repeat(9 * 1024))
                .body(Body::empty())
                .expect("request"),
        )
        .await
        .expect("infallible");
    assert_eq!(
        response.status(),
        StatusCode::REQUEST_HEADER_FIELDS_TOO_LARGE
    );

    let response = router(h.state.clone())
        .oneshot(
            Request::post("/api/reset")
                .header(header::CONTENT_LENGTH, "100000")
                .body(Body::from(vec![b'x'; 100_000]))
                .expect("request"),
        )
        .await
        .expect("infallible");
    assert_eq!(response.status(), StatusCode::PAYLOAD_TOO_LARGE);
}

#[tokio::test]
async fn dashboard_and_assets_are_served() {
    let h = harness();
    for (uri, kind) in [
        ("/", "text/html"),
        ("/app.js", "text/javascript"),
        ("/style.css", "text/css"),
        ("/vendor/uplot.iife.min.js", "text/javascript"),
        ("/vendor/uplot.min.css", "text/css"),
    ] {
        let (code, body, content_type) = get(&h, uri).await;
        assert_eq!(code, StatusCode::OK, "{uri}");
        assert!(!body.is_empty(), "{uri} is empty");
        assert!(
            content_type.as_deref().is_some_and(|t| t.starts_with(kind)),
            "{uri}: {content_type:?}"
        );
    }
    let (code, _, _) = get(&h, "/nope").await;
    assert_eq!(code, StatusCode::NOT_FOUND);
}

/// Reads SSE text from `body` until `done` says the collected text is enough.
async fn read_sse_until(body: Body, done: impl Fn(&str) -> bool) -> String {
    let mut stream = body.into_data_stream();
    let mut text = String::new();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    while !done(&text) {
        let chunk = tokio::time::timeout_at(deadline, stream.next())
            .await
            .expect("sse stream produced the expected events in time")
            .expect("sse stream ended early")
            .expect("sse chunk");
        text.push_str(&String::from_utf8_lossy(&chunk));
    }
    text
}

#[tokio::test]
async fn events_stream_snapshots_and_state_changes() {
    let h = harness();
    let response = router(h.state.clone())
        .oneshot(
            Request::get("/api/events")
                .body(Body::empty())
                .expect("request"),
        )
        .await
        .expect("infallible");
    assert_eq!(response.status(), StatusCode::OK);
    assert!(
        response
            .headers()
            .get(header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .is_some_and(|t| t.starts_with("text/event-stream"))
    );
    let status_tx = h.status_tx.clone();
    let clock = h.clock;
    let publisher = tokio::spawn(async move {
        // Publish a state change once the stream is running.
        tokio::time::sleep(Duration::from_millis(100)).await;
        let mut stopped = ready_status(&clock);
        stopped.state = "monitored_stop".to_owned();
        stopped.cause = Some("person_in_stop_zone".to_owned());
        status_tx.send_replace(Arc::new(stopped));
    });
    let text = read_sse_until(response.into_body(), |text| {
        text.matches("\ndata: {\"state\":").count()
            + usize::from(text.starts_with("data: {\"state\":"))
            >= 3
            && text.contains("event: state\ndata: {\"t_ms\":0,\"state\":\"monitored_stop\"")
    })
    .await;
    publisher.await.expect("publisher");
    assert!(text.contains("\"cause\":\"person_in_stop_zone\""), "{text}");
    h.state.shutdown.cancel();
}
