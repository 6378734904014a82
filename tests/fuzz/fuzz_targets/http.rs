//! Fuzz target: HTTP requests with arbitrary methods, paths, headers and bodies through the
//! daemon's router (every route of the product spec and the dashboard's assets), on a
//! current-thread runtime. The input is read as `METHOD PATH\nName: value\n...\n\nbody`;
//! requests the `http` crate refuses to build are skipped (hyper would refuse them on the
//! wire). A handler may answer anything (503 from /readyz: this fixture is not ready) but must
//! not panic or answer 500.
#![no_main]

use std::sync::{Arc, OnceLock};

use axum::body::Body;
use axum::http::{Method, Request, StatusCode};
use cellguard::metrics::Metrics;
use cellguard::tasks::controller::Clock;
use cellguard::tasks::http::{HttpState, router};
use cellguard::tasks::status::{ConfigStatus, Status, ZonesStatus};
use libfuzzer_sys::fuzz_target;
use tokio::sync::{mpsc, watch};
use tokio_util::sync::CancellationToken;
use tower::ServiceExt;

struct Fixture {
    runtime: tokio::runtime::Runtime,
    state: HttpState,
    // Kept so that the channels stay open (a closed one is a different, also valid, path).
    _status: watch::Sender<Arc<Status>>,
    _token: watch::Sender<Option<String>>,
    _requests: std::sync::Mutex<mpsc::Receiver<cellguard::tasks::controller::Request>>,
}

fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .expect("runtime");
        let status = Status::initial(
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
        let (status_tx, status_rx) = watch::channel(Arc::new(status));
        let (requests_tx, requests_rx) = mpsc::channel(1024);
        let (token_tx, token_rx) = watch::channel(Some("fuzz-token-0123456789abcdef".to_owned()));
        let shutdown = CancellationToken::new();
        // Cancelled from the start: an /api/events stream then ends instead of waiting.
        shutdown.cancel();
        let state = HttpState {
            status: status_rx,
            metrics: Arc::new(Metrics::new()),
            requests: requests_tx,
            reset_token: token_rx,
            clock: Clock::start(),
            shutdown,
        };
        Fixture {
            runtime,
            state,
            _status: status_tx,
            _token: token_tx,
            _requests: std::sync::Mutex::new(requests_rx),
        }
    })
}

fn request(data: &[u8]) -> Option<Request<Body>> {
    let (head, body) = match data.windows(2).position(|w| w == b"\n\n") {
        Some(i) => (&data[..i], &data[i + 2..]),
        None => (data, &[][..]),
    };
    let mut lines = head.split(|&b| b == b'\n');
    let first = lines.next()?;
    let mut parts = first.splitn(2, |&b| b == b' ');
    let method = Method::from_bytes(parts.next()?).ok()?;
    let path = std::str::from_utf8(parts.next().unwrap_or(b"/")).ok()?;
    let mut builder = Request::builder().method(method).uri(path);
    for line in lines {
        let Some(colon) = line.iter().position(|&b| b == b':') else {
            continue;
        };
        let value = line[colon + 1..].strip_prefix(b" ").unwrap_or(&line[colon + 1..]);
        builder = builder.header(&line[..colon], value);
    }
    builder.body(Body::from(body.to_vec())).ok()
}

fuzz_target!(|data: &[u8]| {
    let Some(request) = request(data) else {
        return;
    };
    let f = fixture();
    // Drain queued reset requests so the bounded channel never fills up.
    if let Ok(mut rx) = f._requests.lock() {
        while rx.try_recv().is_ok() {}
    }
    f.runtime.block_on(async {
        let Ok(response) = router(f.state.clone()).oneshot(request).await;
        let code = response.status();
        let _ = axum::body::to_bytes(response.into_body(), 4 << 20).await;
        assert_ne!(code, StatusCode::INTERNAL_SERVER_ERROR, "internal error");
    });
});
