//! Sensor ingestion: the skeleton (NDJSON) and depth listeners, per-connection validation
//! against the camera config, and latest-wins delivery of `Input::Camera` /
//! `Input::PointCloud` into the controller's channel.
//!
//! Invariants:
//! - A rejected input never reaches the controller, so it never renews a camera's freshness;
//!   every reject is counted under `{camera, reason}` and logged at most once a second per
//!   pair (with the number of suppressed repeats).
//! - Memory is bounded whatever the peers send: lines are limited to 64 KiB (discarded while
//!   streaming), depth frames to `max_depth_frame_bytes` (refused from the length prefix),
//!   connections to `max_connections`, idle connections are closed, and the hand-over to the
//!   controller is one slot per camera and kind (latest wins), never a queue of frames.
//! - Each connection is its own task, so a peer flooding bad input costs the others only its
//!   share of the runtime; it can neither block nor starve them.
//! - A camera whose accepted frames with people in view repeat bit-identically more than
//!   `max_identical_frames` times in a row is a frozen tracker: its frames are refused as
//!   `frozen` (so it goes stale) until one differs. The run is counted per camera across
//!   connections, so reconnecting does not renew a frozen camera.
//! - Time: every input is stamped with its receive time on the monotonic time line
//!   (`origin.elapsed()`). `t_capture` is the receive time minus the measured capture latency,
//!   clamped to `[0, timeout]`, when the camera's clock is `synchronized`; a capture stamp more
//!   than `FUTURE_TOLERANCE` in our future is refused (`future_timestamp`), so a camera clock
//!   ahead of ours can never make data look fresher than its receipt. With `unsynchronized`,
//!   `t_capture` is the receive time.
//! - Every connection starts a new sequence epoch of its camera's stream (a restarted sender
//!   is judged afresh by the core, not ignored until its `seq` passes the old maximum).

pub mod cloud;
pub mod config;
pub mod stats;

use std::collections::BTreeMap;
use std::net::{IpAddr, SocketAddr};
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use tokio::io::AsyncReadExt;
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{Notify, Semaphore, mpsc};
use tokio::task::JoinSet;
use tokio_util::sync::CancellationToken;
use tracing::{debug, info, warn};

use crate::core::{CameraObservation, Input, PointCloudObservation, Time};
use crate::perception::freeze::{FreezeDetector, FreezeVerdict};
use crate::perception::range_image::RangeImage;
use crate::perception::skeleton::validate_skeleton;
use crate::protocol::sensor::{
    DecodeError, DepthFrame, Line, LineFramer, RejectReason, SensorMessage, decode_depth_frame,
    decode_line,
};

pub use config::{
    CameraConfig, CameraConfigRaw, CaptureClock, DEFAULT_DEPTH_LISTEN, DEFAULT_SKELETON_LISTEN,
    PoseRaw, SensorsConfig, SensorsConfigRaw, SourceNet, validate, validate_cameras, validate_pose,
};
pub use stats::{CameraStatsSnapshot, SensorObserver, SensorStats};

/// The camera label of inputs that named no configured camera.
pub const UNKNOWN_CAMERA: &str = "unknown";

/// Turns a depth frame of a configured camera into world-frame points (cropped, background
/// removed). Implemented by the point-cloud pipeline; `None` configured means depth frames
/// are validated and counted but not delivered.
pub trait DepthProcessor: Send + Sync + std::fmt::Debug {
    /// Points for this frame, or a reject reason.
    fn process(
        &self,
        camera: &CameraConfig,
        frame: &DepthFrame<'_>,
    ) -> Result<Vec<[f32; 3]>, DecodeError>;

    /// The frame's free-space evidence for a camera that may clear ghosts
    /// (`[cameras.depth] clears_ghosts`); `None` by default and for other cameras.
    fn free_space(&self, _camera: &CameraConfig, _frame: &DepthFrame<'_>) -> Option<RangeImage> {
        None
    }
}

/// Everything the sensors task needs.
#[derive(Debug, Clone)]
pub struct SensorsOptions {
    /// `[sensors]`.
    pub sensors: SensorsConfig,
    /// `[[cameras]]`.
    pub cameras: Vec<CameraConfig>,
    /// The origin of the monotonic time line (`Time::ZERO`), shared with the controller.
    pub origin: tokio::time::Instant,
    /// Optional metrics hook.
    pub observer: Option<Arc<dyn SensorObserver>>,
    /// Depth pipeline override; `None` builds the default one from `[sensors.pointcloud]`
    /// (when configured).
    pub depth: Option<Arc<dyn DepthProcessor>>,
}

/// Failures of the sensors task.
#[derive(Debug, thiserror::Error)]
pub enum SensorsError {
    /// A listener could not be bound.
    #[error("cannot listen on {addr}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A background calibration file could not be used.
    #[error("background calibration {path}: {detail}")]
    Background {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// Accepting connections failed for good.
    #[error("accept failed")]
    Accept(#[source] std::io::Error),
}

/// Bound listeners, ready to run.
#[derive(Debug)]
pub struct Sensors {
    skeleton: TcpListener,
    depth: TcpListener,
    shared: Arc<Shared>,
}

/// Changes the camera table of a running sensors task (config reload).
#[derive(Debug, Clone)]
pub struct SensorsReconfigure {
    shared: Arc<Shared>,
}

impl SensorsReconfigure {
    /// Replaces the cameras; connections re-check their camera on the next message.
    pub fn set_cameras(&self, cameras: Vec<CameraConfig>) {
        for c in &cameras {
            self.shared.stats.ensure(&c.id);
        }
        let mut table = self
            .shared
            .cameras
            .write()
            .unwrap_or_else(|p| p.into_inner());
        *table = Arc::new(cameras);
    }
}

#[derive(Debug)]
struct Shared {
    sensors: SensorsConfig,
    cameras: RwLock<Arc<Vec<CameraConfig>>>,
    stats: Arc<SensorStats>,
    origin: tokio::time::Instant,
    depth: Option<Arc<dyn DepthProcessor>>,
    /// Everything the connections share and write, behind one lock (mini-redis's `Db` shape):
    /// every critical section is a map lookup or insert, nothing is awaited while it is held,
    /// and no other lock is taken inside it except the stats' own.
    state: Mutex<State>,
    notify: Notify,
    connections: Arc<Semaphore>,
}

/// The sensors' shared mutable state ([`Shared::state`]).
#[derive(Debug, Default)]
struct State {
    /// Latest-wins slot per (camera, depth stream): receive time and the accepted input.
    slots: BTreeMap<(String, bool), (Time, Input)>,
    /// Reject-log rate limit per (camera, reason): last logged time, suppressed since.
    log_limit: BTreeMap<(String, RejectReason), (Time, u64)>,
    /// Frozen-tracker state per camera (skeleton frames only).
    freeze: BTreeMap<String, FreezeDetector>,
    /// Last sequence epoch handed out per (camera, depth stream).
    epochs: BTreeMap<(String, bool), u64>,
}

impl Sensors {
    /// Binds both listeners (so the daemon reports READY only once they are bound).
    pub async fn bind(options: SensorsOptions) -> Result<Sensors, SensorsError> {
        let bind = |addr: SocketAddr| async move {
            TcpListener::bind(addr)
                .await
                .map_err(|source| SensorsError::Bind { addr, source })
        };
        let depth_processor = match (&options.depth, &options.sensors.pointcloud) {
            (Some(d), _) => Some(d.clone()),
            (None, Some(settings)) => Some(Arc::new(cloud::CloudProcessor::new(
                settings.clone(),
                &options.cameras,
            )?) as Arc<dyn DepthProcessor>),
            (None, None) => None,
        };
        let skeleton = bind(options.sensors.skeleton_listen).await?;
        let depth = bind(options.sensors.depth_listen).await?;
        let stats = Arc::new(SensorStats::new(
            options.cameras.iter().map(|c| c.id.as_str()),
            options.observer.clone(),
        ));
        let shared = Arc::new(Shared {
            connections: Arc::new(Semaphore::new(options.sensors.max_connections)),
            sensors: options.sensors,
            cameras: RwLock::new(Arc::new(options.cameras)),
            stats,
            origin: options.origin,
            depth: depth_processor,
            state: Mutex::new(State::default()),
            notify: Notify::new(),
        });
        Ok(Sensors {
            skeleton,
            depth,
            shared,
        })
    }

    /// The bound skeleton address (useful with port 0).
    pub fn skeleton_addr(&self) -> SocketAddr {
        self.skeleton
            .local_addr()
            .unwrap_or(self.shared.sensors.skeleton_listen)
    }

    /// The bound depth address.
    pub fn depth_addr(&self) -> SocketAddr {
        self.depth
            .local_addr()
            .unwrap_or(self.shared.sensors.depth_listen)
    }

    /// The shared statistics.
    pub fn stats(&self) -> Arc<SensorStats> {
        self.shared.stats.clone()
    }

    /// A handle to swap the camera table at runtime.
    pub fn reconfigure(&self) -> SensorsReconfigure {
        SensorsReconfigure {
            shared: self.shared.clone(),
        }
    }

    /// Runs until `cancel`; delivers `wrap(receive_time, input)` into `tx`, latest wins per
    /// camera. Returns when cancelled or when `tx` is closed.
    pub async fn run<T, F>(
        self,
        tx: mpsc::Sender<T>,
        wrap: F,
        cancel: CancellationToken,
    ) -> Result<(), SensorsError>
    where
        T: Send + 'static,
        F: Fn(Time, Input) -> T + Send + 'static,
    {
        let mut tasks = JoinSet::new();
        let shared = self.shared.clone();
        tasks.spawn(accept_loop(self.skeleton, shared.clone(), false));
        tasks.spawn(accept_loop(self.depth, shared.clone(), true));
        let forward = forward(shared, tx, wrap);
        tokio::select! {
            () = cancel.cancelled() => {}
            () = forward => {}
            Some(done) = tasks.join_next() => {
                if let Ok(Err(e)) = done {
                    tasks.abort_all();
                    return Err(e);
                }
            }
        }
        tasks.abort_all();
        Ok(())
    }
}

impl Shared {
    fn now(&self) -> Time {
        let ns = self.origin.elapsed().as_nanos();
        Time::from_nanos(u64::try_from(ns).unwrap_or(u64::MAX))
    }

    fn cameras(&self) -> Arc<Vec<CameraConfig>> {
        self.cameras
            .read()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    fn allowed_anywhere(&self, ip: IpAddr) -> bool {
        self.cameras().iter().any(|c| c.allows(ip))
    }

    /// Counts and (rate-limited) logs a reject.
    fn reject(&self, camera: &str, error: &DecodeError, peer: SocketAddr) {
        self.stats.rejected(camera, error.reason);
        let label = if self.cameras().iter().any(|c| c.id == camera) {
            camera
        } else {
            UNKNOWN_CAMERA
        };
        let now = self.now();
        let mut state = self.state.lock().unwrap_or_else(|p| p.into_inner());
        let entry = state
            .log_limit
            .entry((label.to_owned(), error.reason))
            .or_insert((Time::ZERO, 0));
        let due = entry.0 == Time::ZERO
            || now.saturating_duration_since(entry.0) >= Duration::from_secs(1);
        if due {
            warn!(
                camera = label,
                reason = error.reason.as_str(),
                %peer,
                suppressed = entry.1,
                "sensor input rejected: {}",
                error.detail
            );
            *entry = (now.max(Time::from_nanos(1)), 0);
        } else {
            entry.1 += 1;
        }
    }

    /// Refuses a skeleton frame of a frozen tracker (see the module docs).
    fn check_frozen(
        &self,
        camera: &CameraConfig,
        bodies: &[crate::core::Body],
    ) -> Result<(), DecodeError> {
        let verdict = self
            .state
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .freeze
            .entry(camera.id.clone())
            .or_default()
            .observe(bodies, camera.max_identical_frames);
        match verdict {
            FreezeVerdict::Changed | FreezeVerdict::Repeated(_) => Ok(()),
            FreezeVerdict::Frozen(n) => Err(reject_error(
                RejectReason::Frozen,
                Some(camera.id.clone()),
                &format!(
                    "{n} consecutive frames with bit-identical joints (max_identical_frames {})",
                    camera.max_identical_frames
                ),
            )),
        }
    }

    /// The next sequence epoch of a camera's skeleton or depth stream (see `Connection::epoch`).
    fn next_epoch(&self, camera: &str, depth: bool) -> u64 {
        let mut state = self.state.lock().unwrap_or_else(|p| p.into_inner());
        let e = state.epochs.entry((camera.to_owned(), depth)).or_insert(0);
        *e += 1;
        *e
    }

    /// Reports the capture stamp's offset from the receipt wall time (synchronised clocks).
    fn clock_offset(&self, camera: &CameraConfig, wall_ns: u64, t_capture_ns: u64) {
        if camera.clock == CaptureClock::Synchronized
            && let Some(o) = &self.stats.observer()
        {
            o.clock_offset(&camera.id, clock_offset_s(wall_ns, t_capture_ns));
        }
    }

    /// Puts an accepted input in its latest-wins slot.
    fn deliver(&self, camera: &str, depth: bool, now: Time, input: Input) {
        let mut state = self.state.lock().unwrap_or_else(|p| p.into_inner());
        if state
            .slots
            .insert((camera.to_owned(), depth), (now, input))
            .is_some()
        {
            self.stats.superseded(camera);
        }
        drop(state);
        self.notify.notify_one();
    }
}

/// Moves the newest input of every slot to the controller, one round at a time.
async fn forward<T, F>(shared: Arc<Shared>, tx: mpsc::Sender<T>, wrap: F)
where
    F: Fn(Time, Input) -> T,
{
    loop {
        shared.notify.notified().await;
        loop {
            let taken = {
                let mut state = shared.state.lock().unwrap_or_else(|p| p.into_inner());
                state.slots.pop_first()
            };
            let Some((_, (time, input))) = taken else {
                break;
            };
            if tx.send(wrap(time, input)).await.is_err() {
                return;
            }
        }
    }
}

async fn accept_loop(
    listener: TcpListener,
    shared: Arc<Shared>,
    depth: bool,
) -> Result<(), SensorsError> {
    let mut connections = JoinSet::new();
    loop {
        // Reap finished connection tasks so the set stays bounded.
        while connections.try_join_next().is_some() {}
        let (stream, peer) = match listener.accept().await {
            Ok(x) => x,
            Err(e) => {
                // Per-connection failures (e.g. a reset before accept) are not fatal; back off
                // briefly so a persistent error (fd exhaustion) does not spin.
                warn!(error = %e, "sensor accept failed");
                tokio::time::sleep(Duration::from_millis(50)).await;
                continue;
            }
        };
        if !shared.allowed_anywhere(peer.ip()) {
            let error = reject_error(RejectReason::SourceNotAllowed, None, "no camera allows it");
            shared.reject(UNKNOWN_CAMERA, &error, peer);
            continue;
        }
        let Ok(permit) = shared.connections.clone().try_acquire_owned() else {
            let error = reject_error(RejectReason::TooManyConnections, None, "limit reached");
            shared.reject(UNKNOWN_CAMERA, &error, peer);
            continue;
        };
        let shared = shared.clone();
        connections.spawn(async move {
            let _permit = permit;
            let mut conn = Connection::new(shared, peer);
            if depth {
                conn.run_depth(stream).await;
            } else {
                conn.run_skeleton(stream).await;
            }
            conn.close();
        });
    }
}

fn reject_error(reason: RejectReason, camera_id: Option<String>, detail: &str) -> DecodeError {
    DecodeError {
        reason,
        camera_id,
        detail: detail.to_owned(),
    }
}

/// Per-connection state.
struct Connection {
    shared: Arc<Shared>,
    peer: SocketAddr,
    /// The camera named by `hello` (or by the first accepted message).
    camera: Option<String>,
    authenticated: bool,
    last_seq: BTreeMap<String, u64>,
    /// This connection's sequence epoch, taken at its first frame.
    epoch: Option<u64>,
    close_now: bool,
}

impl Connection {
    fn new(shared: Arc<Shared>, peer: SocketAddr) -> Self {
        let authenticated = shared.sensors.token.is_none();
        Connection {
            shared,
            peer,
            camera: None,
            authenticated,
            last_seq: BTreeMap::new(),
            epoch: None,
            close_now: false,
        }
    }

    fn close(&self) {
        if let Some(c) = &self.camera {
            self.shared.stats.connection(c, false);
            debug!(camera = %c, peer = %self.peer, "sensor connection closed");
        }
    }

    fn label_for(&self, named: Option<&str>) -> String {
        let cameras = self.shared.cameras();
        named
            .filter(|n| cameras.iter().any(|c| c.id == *n))
            .or(self.camera.as_deref())
            .unwrap_or(UNKNOWN_CAMERA)
            .to_owned()
    }

    fn reject(&self, error: &DecodeError) {
        let label = self.label_for(error.camera_id.as_deref());
        self.shared.reject(&label, error, self.peer);
    }

    async fn read_some(&self, stream: &mut TcpStream, buf: &mut Vec<u8>) -> Option<usize> {
        let idle = self.shared.sensors.idle_timeout;
        match tokio::time::timeout(idle, stream.read_buf(buf)).await {
            Ok(Ok(0)) | Ok(Err(_)) => None,
            Ok(Ok(n)) => Some(n),
            Err(_) => {
                debug!(peer = %self.peer, "idle sensor connection closed");
                None
            }
        }
    }

    async fn run_skeleton(&mut self, mut stream: TcpStream) {
        let mut framer = LineFramer::new();
        let mut buf = Vec::with_capacity(16 * 1024);
        let mut lines = Vec::new();
        while !self.close_now {
            buf.clear();
            if self.read_some(&mut stream, &mut buf).await.is_none() {
                return;
            }
            let now = self.shared.now();
            let wall = wall_clock_ns();
            framer.push(&buf, &mut lines);
            for line in lines.drain(..) {
                if self.close_now {
                    break;
                }
                match line {
                    Line::TooLong => self.reject(&reject_error(
                        RejectReason::LineTooLong,
                        None,
                        "line over 64 KiB",
                    )),
                    Line::Complete(bytes) => match decode_line(&bytes) {
                        Err(e) => self.reject(&e),
                        Ok(msg) => {
                            if let Err(e) = self.handle_message(msg, now, wall) {
                                self.reject(&e);
                            }
                        }
                    },
                }
            }
        }
    }

    /// Checks that a message's camera is configured, allowed from this peer, consistent with
    /// the connection, and that the connection is authenticated.
    fn admit(&mut self, camera_id: &str) -> Result<CameraConfig, DecodeError> {
        let named = Some(camera_id.to_owned());
        let cameras = self.shared.cameras();
        let Some(camera) = cameras.iter().find(|c| c.id == camera_id) else {
            return Err(reject_error(
                RejectReason::UnknownCamera,
                named,
                "not configured",
            ));
        };
        if !self.authenticated {
            return Err(reject_error(
                RejectReason::Unauthenticated,
                named,
                "a token is configured: send hello with it first",
            ));
        }
        if !camera.allows(self.peer.ip()) {
            return Err(reject_error(
                RejectReason::SourceNotAllowed,
                named,
                "peer not in allowed_sources",
            ));
        }
        match &self.camera {
            Some(c) if c != camera_id => {
                return Err(reject_error(
                    RejectReason::CameraMismatch,
                    named,
                    &format!("connection speaks for {c}"),
                ));
            }
            Some(_) => {}
            None => {
                self.camera = Some(camera_id.to_owned());
                self.shared.stats.connection(camera_id, true);
            }
        }
        Ok(camera.clone())
    }

    fn check_token(&mut self, camera_id: &str, token: Option<&str>) -> Result<(), DecodeError> {
        if let Some(want) = &self.shared.sensors.token {
            if token != Some(want.as_str()) {
                // A wrong token ends the connection: the peer is not who it claims to be.
                self.close_now = true;
                return Err(reject_error(
                    RejectReason::BadToken,
                    Some(camera_id.to_owned()),
                    "wrong or missing token",
                ));
            }
            self.authenticated = true;
        }
        Ok(())
    }

    fn check_seq(&mut self, camera_id: &str, seq: u64) -> Result<u64, DecodeError> {
        let gap = match self.last_seq.get(camera_id) {
            Some(&last) if seq <= last => {
                return Err(reject_error(
                    RejectReason::SeqNotIncreasing,
                    Some(camera_id.to_owned()),
                    &format!("seq {seq} after {last}"),
                ));
            }
            Some(&last) => seq - last - 1,
            None => 0,
        };
        self.last_seq.insert(camera_id.to_owned(), seq);
        Ok(gap)
    }

    /// The sequence epoch of this connection's frames. Every connection (a sender that
    /// restarted sends its hello on a new one) starts a new epoch, so the core judges its `seq`
    /// afresh instead of ignoring it until it passes the old sender's maximum; frames of an
    /// older connection of the same camera then count as out of order.
    fn epoch(&mut self, camera: &str, depth: bool) -> u64 {
        *self
            .epoch
            .get_or_insert_with(|| self.shared.next_epoch(camera, depth))
    }

    fn handle_message(
        &mut self,
        msg: SensorMessage,
        now: Time,
        wall_ns: u64,
    ) -> Result<(), DecodeError> {
        match msg {
            SensorMessage::Hello(hello) => {
                self.check_token(&hello.camera_id, hello.token.as_deref())?;
                let camera = self.admit(&hello.camera_id)?;
                if let Some(js) = &hello.joint_set
                    && crate::perception::joints::parse_joint_set(js) != Some(camera.joint_set())
                {
                    return Err(reject_error(
                        RejectReason::JointSetMismatch,
                        Some(hello.camera_id.clone()),
                        &format!("hello joint_set {js:?}"),
                    ));
                }
                info!(
                    camera = %hello.camera_id,
                    peer = %self.peer,
                    sender = hello.sender.as_deref().unwrap_or("-"),
                    "sensor hello"
                );
                Ok(())
            }
            SensorMessage::Heartbeat(hb) => {
                self.admit(&hb.camera_id)?;
                self.shared.stats.heartbeat(&hb.camera_id);
                Ok(())
            }
            SensorMessage::Skeleton(frame) => {
                let camera = self.admit(&frame.camera_id)?;
                let bodies = validate_skeleton(&frame, &camera.spec)?;
                self.shared
                    .clock_offset(&camera, wall_ns, frame.t_capture_ns);
                let (t_capture, latency) = capture_time(&camera, now, wall_ns, frame.t_capture_ns)?;
                let gap = self.check_seq(&frame.camera_id, frame.seq)?;
                self.shared.check_frozen(&camera, &bodies)?;
                self.shared
                    .stats
                    .accepted(&camera.id, false, now, latency, gap);
                let epoch = self.epoch(&camera.id, false);
                let input = Input::Camera(CameraObservation {
                    camera_id: camera.id.clone(),
                    epoch,
                    seq: frame.seq,
                    t_capture,
                    joint_set: camera.joint_set(),
                    bodies,
                });
                self.shared.deliver(&camera.id, false, now, input);
                Ok(())
            }
        }
    }

    async fn run_depth(&mut self, mut stream: TcpStream) {
        let max = self.shared.sensors.max_depth_frame_bytes;
        let mut buf: Vec<u8> = Vec::with_capacity(64 * 1024);
        let mut start = 0usize;
        while !self.close_now {
            if start > 0 {
                buf.drain(..start);
                start = 0;
            }
            if self.read_some(&mut stream, &mut buf).await.is_none() {
                return;
            }
            let now = self.shared.now();
            let wall = wall_clock_ns();
            loop {
                match decode_depth_frame(&buf[start..], max) {
                    Ok(None) => break,
                    Ok(Some((frame, used))) => {
                        start += used;
                        if let Err(e) = self.handle_depth(&frame, now, wall) {
                            self.reject(&e);
                        }
                        if self.close_now {
                            return;
                        }
                    }
                    Err(e) => {
                        self.reject(&e.error);
                        match e.consumed {
                            Some(used) => start += used,
                            // The length prefix cannot be trusted: nothing after it can be
                            // framed, so the connection ends.
                            None => return,
                        }
                    }
                }
            }
        }
    }

    fn handle_depth(
        &mut self,
        frame: &DepthFrame<'_>,
        now: Time,
        wall_ns: u64,
    ) -> Result<(), DecodeError> {
        let header = &frame.header;
        if header.kind == "hello" {
            self.check_token(&header.camera_id, header.token.as_deref())?;
            self.admit(&header.camera_id)?;
            return Ok(());
        }
        let camera = self.admit(&header.camera_id)?;
        self.shared
            .clock_offset(&camera, wall_ns, header.t_capture_ns);
        let (t_capture, latency) = capture_time(&camera, now, wall_ns, header.t_capture_ns)?;
        let Some(processor) = &self.shared.depth else {
            // Depth is validated and counted, but without a configured pipeline it is not an
            // observation: the skeleton stream alone decides this camera's freshness.
            let gap = self.check_seq(&header.camera_id, header.seq)?;
            self.shared
                .stats
                .accepted(&camera.id, true, now, latency, gap);
            return Ok(());
        };
        let points = processor.process(&camera, frame)?;
        let free_space = if camera.depth.clears_ghosts {
            processor.free_space(&camera, frame).map(Box::new)
        } else {
            None
        };
        let gap = self.check_seq(&header.camera_id, header.seq)?;
        self.shared
            .stats
            .accepted(&camera.id, true, now, latency, gap);
        let epoch = self.epoch(&camera.id, true);
        let input = Input::PointCloud(PointCloudObservation {
            camera_id: camera.id.clone(),
            epoch,
            seq: header.seq,
            t_capture,
            points,
            free_space,
        });
        self.shared.deliver(&camera.id, true, now, input);
        Ok(())
    }
}

fn wall_clock_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// How far a synchronised camera's capture stamp may lie in our future before the frame is
/// refused (`future_timestamp`). Chrony keeps LAN hosts within a millisecond; more than this
/// means the camera clock is ahead, and then its latency (the age of its data) is unknowable.
pub const FUTURE_TOLERANCE: Duration = Duration::from_millis(10);

/// Capture stamp minus receipt wall time, seconds: negative by the capture latency when the
/// clocks agree, positive when the camera clock is ahead (`cellguard_camera_clock_offset_seconds`).
fn clock_offset_s(wall_ns: u64, t_capture_ns: u64) -> f64 {
    (i128::from(t_capture_ns) - i128::from(wall_ns)) as f64 * 1e-9
}

/// Maps a sender's capture time onto the monotonic time line (see the module docs).
fn capture_time(
    camera: &CameraConfig,
    now: Time,
    wall_ns: u64,
    t_capture_ns: u64,
) -> Result<(Time, Option<Duration>), DecodeError> {
    match camera.clock {
        CaptureClock::Unsynchronized => Ok((now, None)),
        CaptureClock::Synchronized => {
            // Hazard: a camera clock ahead of ours hides the age of its data (a buffered
            // tracker's frame would read as captured at receipt). Beyond the tolerance the
            // frame is refused; within it, it counts as zero latency.
            let ahead = Duration::from_nanos(t_capture_ns.saturating_sub(wall_ns));
            if ahead > FUTURE_TOLERANCE {
                return Err(reject_error(
                    RejectReason::FutureTimestamp,
                    Some(camera.id.clone()),
                    &format!(
                        "captured {} ms after receipt (camera clock ahead), tolerance {} ms",
                        ahead.as_millis(),
                        FUTURE_TOLERANCE.as_millis()
                    ),
                ));
            }
            let latency = Duration::from_nanos(wall_ns.saturating_sub(t_capture_ns));
            if latency > camera.timeout {
                return Err(reject_error(
                    RejectReason::TooOld,
                    Some(camera.id.clone()),
                    &format!(
                        "captured {} ms before receipt, timeout {} ms",
                        latency.as_millis(),
                        camera.timeout.as_millis()
                    ),
                ));
            }
            let t = Time::from_nanos(
                now.as_nanos()
                    .saturating_sub(u64::try_from(latency.as_nanos()).unwrap_or(u64::MAX)),
            );
            Ok((t, Some(latency)))
        }
    }
}
