//! Helpers shared by the integration test modules: the repository root, per-test temporary
//! directories, a tiny blocking HTTP/1.1 client, an in-process daemon with its simulated
//! camera and a loopback TCP proxy that can cut its connections.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;

use cellguard::app::{Daemon, DaemonOptions};
use cellguard::config::Config;
use cellguard::sim::camera::{Scenario, SimCamera, SimCameraHandle, SimCameraOptions};
use cellguard::telemetry::LogHandle;

/// The repository root (where `Cargo.toml`, `config/` and `docs/` are).
pub(crate) fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A fresh directory under the system temp dir, unique per test tag and per process.
pub(crate) fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cellguard-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("create temp dir");
    dir
}

/// One HTTP/1.1 request with `Connection: close` and an empty body; returns the status code
/// (0 when the reply is not HTTP) and the body. Blocking: call it off the async runtime.
pub(crate) fn http(
    addr: SocketAddr,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
) -> (u16, String) {
    let mut stream = TcpStream::connect(addr).expect("connect http");
    stream
        .set_read_timeout(Some(Duration::from_secs(10)))
        .expect("timeout");
    let mut request = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Length: 0\r\n"
    );
    for (k, v) in headers {
        request.push_str(&format!("{k}: {v}\r\n"));
    }
    request.push_str("\r\n");
    stream.write_all(request.as_bytes()).expect("write request");
    let mut response = String::new();
    stream.read_to_string(&mut response).expect("read response");
    let code = response
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = response
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_owned())
        .unwrap_or_default();
    (code, body)
}

/// Starts the daemon in-process from a config text (logs discarded, no systemd watchdog) and a
/// simulated camera playing `scenario` into its skeleton port, with the config's token.
pub(crate) async fn start_daemon_with_camera(
    text: &str,
    scenario: Scenario,
) -> (Daemon, SimCameraHandle) {
    // Boxed: the daemon start is a large future, and every caller awaits this one.
    Box::pin(start_daemon_with_camera_at(text, scenario, None)).await
}

/// [`start_daemon_with_camera`] with the config file's path, so the daemon watches it for
/// reloads (the file must hold `text`).
pub(crate) async fn start_daemon_with_camera_at(
    text: &str,
    scenario: Scenario,
    config_path: Option<std::path::PathBuf>,
) -> (Daemon, SimCameraHandle) {
    let config =
        Config::from_toml_str(text).unwrap_or_else(|e| panic!("{}", e.problem_lines().join("\n")));
    let token = config.sensors.token.clone();
    let daemon = Daemon::start(DaemonOptions {
        config,
        config_path,
        http_listen: None,
        log: LogHandle::inert(),
        systemd_watchdog: false,
    })
    .await
    .expect("daemon starts");
    let camera = SimCamera::start(SimCameraOptions {
        scenario,
        connect: daemon.skeleton_addr,
        depth: None,
        camera_id: None,
        token,
    })
    .expect("sim camera starts");
    (daemon, camera)
}

/// A loopback TCP proxy that can cut every connection (a pulled cable) and restore service.
pub(crate) struct Proxy {
    /// Where clients connect instead of the target.
    pub(crate) addr: SocketAddr,
    up: Arc<AtomicBool>,
    cut: watch::Sender<u64>,
    cancel: CancellationToken,
}

impl Proxy {
    /// Listens on a free loopback port and forwards every connection to `target`.
    pub(crate) async fn start(target: SocketAddr) -> Proxy {
        let listener = TcpListener::bind("127.0.0.1:0").await.expect("proxy bind");
        let addr = listener.local_addr().expect("proxy addr");
        let up = Arc::new(AtomicBool::new(true));
        let (cut, cut_rx) = watch::channel(0u64);
        let cancel = CancellationToken::new();
        let (up2, cancel2) = (Arc::clone(&up), cancel.clone());
        tokio::spawn(async move {
            loop {
                let accepted = tokio::select! {
                    () = cancel2.cancelled() => return,
                    a = listener.accept() => a,
                };
                let Ok((mut inbound, _)) = accepted else {
                    continue;
                };
                if !up2.load(Ordering::SeqCst) {
                    drop(inbound);
                    continue;
                }
                let mut cut_rx = cut_rx.clone();
                cut_rx.borrow_and_update();
                tokio::spawn(async move {
                    let Ok(mut outbound) = tokio::net::TcpStream::connect(target).await else {
                        return;
                    };
                    tokio::select! {
                        _ = tokio::io::copy_bidirectional(&mut inbound, &mut outbound) => {}
                        _ = cut_rx.changed() => {}
                    }
                });
            }
        });
        Proxy {
            addr,
            up,
            cut,
            cancel,
        }
    }

    /// Cuts every open connection and refuses new ones until [`Proxy::restore`].
    pub(crate) fn cut(&self) {
        self.up.store(false, Ordering::SeqCst);
        self.cut.send_modify(|n| *n += 1);
    }

    /// Forwards new connections again.
    pub(crate) fn restore(&self) {
        self.up.store(true, Ordering::SeqCst);
    }
}

impl Drop for Proxy {
    fn drop(&mut self) {
        self.cancel.cancel();
    }
}
