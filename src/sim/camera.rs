//! Simulated cameras playing scenario files in the sensor protocol (`cellguard sim-camera`),
//! startable in-process for the demo and the tests ([`SimCamera::start`]).
//!
//! Each scenario camera is one task with its own TCP connection (and one for depth when
//! asked), exactly as a real tracker bridge would be: hello first, then frames at the camera
//! rate. It reconnects when the daemon is not there yet or goes away. Sequence numbers keep
//! increasing across loops and reconnects, and capture times are wall-clock ns as the
//! protocol asks.

pub mod render;
pub mod scenario;

use std::io::Write;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use tokio::io::AsyncWriteExt;
use tokio::net::TcpStream;
use tokio::task::JoinSet;
use tokio_util::sync::CancellationToken;
use tracing::{debug, info};

use crate::cli::{Outcome, SimCameraArgs};
use crate::perception::joints::joint_set_name;
use crate::protocol::sensor::{
    DepthEncoding, DepthHeader, Hello, SensorMessage, Skeleton, encode_depth_frame, encode_line,
};

use scenario::{BadFrame, EventKind, SimCameraSpec, wire_body};
pub use scenario::{Scenario, ScenarioError};

/// How to run simulated cameras.
#[derive(Debug, Clone)]
pub struct SimCameraOptions {
    /// The scenario to play.
    pub scenario: Scenario,
    /// The daemon's skeleton address.
    pub connect: SocketAddr,
    /// The daemon's depth address; rendered depth frames are sent when set.
    pub depth: Option<SocketAddr>,
    /// Play only this camera of the scenario (default: all).
    pub camera_id: Option<String>,
    /// Token for the `hello`, when the daemon has one.
    pub token: Option<String>,
}

/// Running simulated cameras.
#[derive(Debug)]
pub struct SimCameraHandle {
    cancel: CancellationToken,
    tasks: JoinSet<()>,
    frames_sent: Arc<AtomicU64>,
    depth_frames_sent: Arc<AtomicU64>,
}

/// Entry point of the in-process API.
#[derive(Debug)]
pub struct SimCamera;

impl SimCamera {
    /// Starts one task per camera on the current tokio runtime.
    pub fn start(options: SimCameraOptions) -> Result<SimCameraHandle, ScenarioError> {
        let cancel = CancellationToken::new();
        let frames_sent = Arc::new(AtomicU64::new(0));
        let depth_frames_sent = Arc::new(AtomicU64::new(0));
        let mut tasks = JoinSet::new();
        let scenario = Arc::new(options.scenario);
        let cameras: Vec<_> = scenario
            .cameras
            .iter()
            .filter(|c| options.camera_id.as_ref().is_none_or(|id| *id == c.id))
            .cloned()
            .collect();
        if cameras.is_empty() {
            return Err(ScenarioError::Invalid(vec![format!(
                "camera {:?} is not in the scenario",
                options.camera_id.unwrap_or_default()
            )]));
        }
        let start = tokio::time::Instant::now();
        for camera in cameras {
            let player = Player {
                scenario: scenario.clone(),
                camera: Arc::new(camera),
                token: options.token.clone(),
                start,
                cancel: cancel.clone(),
            };
            tasks.spawn(
                player
                    .clone()
                    .skeleton_loop(options.connect, frames_sent.clone()),
            );
            if let Some(depth) = options.depth {
                tasks.spawn(player.depth_loop(depth, depth_frames_sent.clone()));
            }
        }
        Ok(SimCameraHandle {
            cancel,
            tasks,
            frames_sent,
            depth_frames_sent,
        })
    }
}

impl SimCameraHandle {
    /// Skeleton frames written so far (good and bad).
    pub fn frames_sent(&self) -> u64 {
        self.frames_sent.load(Ordering::Relaxed)
    }

    /// Depth frames written so far.
    pub fn depth_frames_sent(&self) -> u64 {
        self.depth_frames_sent.load(Ordering::Relaxed)
    }

    /// Stops every camera and waits for the tasks to end.
    pub async fn stop(mut self) {
        self.cancel.cancel();
        while self.tasks.join_next().await.is_some() {}
    }

    /// Waits until every camera finished (a non-looped scenario), or forever when looped.
    pub async fn finished(&mut self) {
        while self.tasks.join_next().await.is_some() {}
    }
}

impl Drop for SimCameraHandle {
    fn drop(&mut self) {
        self.cancel.cancel();
    }
}

#[derive(Debug, Clone)]
struct Player {
    scenario: Arc<Scenario>,
    camera: Arc<SimCameraSpec>,
    token: Option<String>,
    start: tokio::time::Instant,
    cancel: CancellationToken,
}

/// What to do with one tick.
enum Tick {
    Send(Vec<u8>),
    Skip,
    Disconnect,
    Finished,
}

impl Player {
    fn elapsed_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    fn active_event(
        &self,
        t: f64,
        kind: impl Fn(EventKind) -> bool,
    ) -> Option<scenario::CameraEvent> {
        self.camera
            .events
            .iter()
            .copied()
            .find(|e| kind(e.kind) && t >= e.from_s && t < e.to_s)
    }

    async fn connect(&self, addr: SocketAddr) -> Option<TcpStream> {
        loop {
            if self.cancel.is_cancelled() {
                return None;
            }
            let t = self.scenario.scenario_time(self.elapsed_s());
            let disconnected = self
                .active_event(t, |k| k == EventKind::Disconnect)
                .is_some();
            if !disconnected && let Ok(stream) = TcpStream::connect(addr).await {
                let _ = stream.set_nodelay(true);
                return Some(stream);
            }
            tokio::select! {
                () = self.cancel.cancelled() => return None,
                () = tokio::time::sleep(Duration::from_millis(200)) => {}
            }
        }
    }

    async fn skeleton_loop(self, addr: SocketAddr, sent: Arc<AtomicU64>) {
        let mut seq: u64 = 0;
        let period = Duration::from_secs_f64(1.0 / self.camera.rate_hz);
        'connection: loop {
            let Some(mut stream) = self.connect(addr).await else {
                return;
            };
            info!(camera = %self.camera.id, %addr, "sim camera connected");
            let hello = SensorMessage::Hello(Hello {
                v: 1,
                camera_id: self.camera.id.clone(),
                sender: Some(format!(
                    "cellguard-sim-camera {}",
                    env!("CARGO_PKG_VERSION")
                )),
                joint_set: Some(joint_set_name(self.camera.joint_set).to_owned()),
                token: self.token.clone(),
            });
            if stream.write_all(&encode_line(&hello)).await.is_err() {
                continue;
            }
            let mut ticker = tokio::time::interval(period);
            ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
            loop {
                tokio::select! {
                    () = self.cancel.cancelled() => return,
                    _ = ticker.tick() => {}
                }
                seq += 1;
                match self.skeleton_tick(seq) {
                    Tick::Finished => return,
                    Tick::Skip => {}
                    Tick::Disconnect => {
                        debug!(camera = %self.camera.id, "sim camera disconnects");
                        drop(stream);
                        continue 'connection;
                    }
                    Tick::Send(bytes) => {
                        if stream.write_all(&bytes).await.is_err() {
                            continue 'connection;
                        }
                        sent.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        }
    }

    fn skeleton_tick(&self, seq: u64) -> Tick {
        let elapsed = self.elapsed_s();
        if !self.scenario.looped && elapsed > self.scenario.duration_s {
            return Tick::Finished;
        }
        let t = self.scenario.scenario_time(elapsed);
        if self
            .active_event(t, |k| k == EventKind::Disconnect)
            .is_some()
        {
            return Tick::Disconnect;
        }
        if self.active_event(t, |k| k == EventKind::Silence).is_some() {
            return Tick::Skip;
        }
        if let Some(e) = self.active_event(t, |k| k == EventKind::Drop)
            && seq.is_multiple_of(u64::from(e.every_n))
        {
            return Tick::Skip;
        }
        // A frozen tracker keeps reporting the scene as it was when it froze.
        let scene_t = self
            .active_event(t, |k| k == EventKind::Freeze)
            .map_or(t, |e| e.from_s);
        let mut frame = skeleton_frame(&self.scenario, &self.camera, scene_t, seq, wall_ns());
        if self
            .active_event(t, |k| k == EventKind::LosePeople)
            .is_some()
        {
            frame.bodies.clear();
        }
        if let Some(e) = self.active_event(t, |k| matches!(k, EventKind::BadFrames(_)))
            && seq.is_multiple_of(u64::from(e.every_n))
            && let EventKind::BadFrames(bad) = e.kind
        {
            return Tick::Send(bad_frame(bad, frame));
        }
        Tick::Send(encode_line(&SensorMessage::Skeleton(frame)))
    }

    async fn depth_loop(self, addr: SocketAddr, sent: Arc<AtomicU64>) {
        let period = Duration::from_secs_f64(1.0 / self.camera.rate_hz);
        let renderer = render::DepthRenderer::new(&self.camera);
        let mut seq: u64 = 0;
        let mut bytes = Vec::new();
        'connection: loop {
            let Some(mut stream) = self.connect(addr).await else {
                return;
            };
            bytes.clear();
            let hello = DepthHeader {
                v: 1,
                kind: "hello".into(),
                camera_id: self.camera.id.clone(),
                seq: 0,
                t_capture_ns: 0,
                width: 0,
                height: 0,
                encoding: None,
                intrinsics: None,
                token: self.token.clone(),
            };
            encode_depth_frame(&hello, &[], &mut bytes);
            if stream.write_all(&bytes).await.is_err() {
                continue;
            }
            let mut ticker = tokio::time::interval(period);
            ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
            loop {
                tokio::select! {
                    () = self.cancel.cancelled() => return,
                    _ = ticker.tick() => {}
                }
                seq += 1;
                let elapsed = self.elapsed_s();
                if !self.scenario.looped && elapsed > self.scenario.duration_s {
                    return;
                }
                let t = self.scenario.scenario_time(elapsed);
                if self
                    .active_event(t, |k| k == EventKind::Disconnect)
                    .is_some()
                {
                    continue 'connection;
                }
                if self
                    .active_event(t, |k| k == EventKind::Silence || k == EventKind::Drop)
                    .is_some()
                {
                    continue;
                }
                let scene_t = self
                    .active_event(t, |k| k == EventKind::Freeze)
                    .map_or(t, |e| e.from_s);
                let depth = renderer.render(&self.scenario, scene_t);
                let (w, h) = self.camera.depth_size;
                let header = DepthHeader {
                    v: 1,
                    kind: "depth".into(),
                    camera_id: self.camera.id.clone(),
                    seq,
                    t_capture_ns: wall_ns(),
                    width: w,
                    height: h,
                    encoding: Some(DepthEncoding::U16leMm),
                    intrinsics: Some(self.camera.intrinsics),
                    token: None,
                };
                let payload: Vec<u8> = depth.iter().flat_map(|d| d.to_le_bytes()).collect();
                bytes.clear();
                encode_depth_frame(&header, &payload, &mut bytes);
                if stream.write_all(&bytes).await.is_err() {
                    continue 'connection;
                }
                sent.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

/// The skeleton frame a scenario camera sends at scenario time `t`, with the tracker jitter
/// of [`scenario::jitter_m`] (so a frozen scene, sent at the same `t`, repeats bit-identically
/// while a person standing still does not).
pub fn skeleton_frame(
    scenario: &Scenario,
    camera: &SimCameraSpec,
    t: f64,
    seq: u64,
    t_capture_ns: u64,
) -> Skeleton {
    let scale = if camera.millimetres { 1000.0 } else { 1.0 };
    let bodies = scenario
        .people_at(t)
        .iter()
        .map(|(id, landmarks)| {
            wire_body(
                *id,
                &scenario::jittered(t, *id, landmarks),
                camera.joint_set,
                |p| {
                    if camera.camera_frame {
                        camera.pose.to_camera(p)
                    } else {
                        p
                    }
                },
                scale,
            )
        })
        .collect();
    Skeleton {
        v: 1,
        camera_id: camera.id.clone(),
        seq,
        t_capture_ns,
        t_sent_ns: Some(t_capture_ns),
        frame_id: if camera.camera_frame {
            "camera"
        } else {
            "world"
        }
        .into(),
        units: if camera.millimetres { "mm" } else { "m" }.into(),
        joint_set: joint_set_name(camera.joint_set).into(),
        bodies,
    }
}

fn bad_frame(bad: BadFrame, mut frame: Skeleton) -> Vec<u8> {
    match bad {
        BadFrame::MalformedJson => b"{\"v\":1,\"type\":\"skeleton\",\"camera_id\":"
            .to_vec()
            .into_iter()
            .chain(format!("\"{}\",\"seq\":[}}\n", frame.camera_id).into_bytes())
            .collect(),
        BadFrame::WrongJointCount => {
            for b in &mut frame.bodies {
                b.joints.pop();
            }
            if frame.bodies.is_empty() {
                frame.bodies.push(crate::protocol::sensor::WireBody {
                    id: 99,
                    joints: vec![None; 3],
                });
            }
            encode_line(&SensorMessage::Skeleton(frame))
        }
        BadFrame::Absurd => {
            for b in &mut frame.bodies {
                if let Some(Some(j)) = b.joints.first_mut() {
                    j[0] = 1000.0 * if frame.units == "mm" { 1000.0 } else { 1.0 };
                }
            }
            if frame.bodies.is_empty() {
                frame.bodies.push(crate::protocol::sensor::WireBody {
                    id: 99,
                    joints: Vec::new(),
                });
            }
            encode_line(&SensorMessage::Skeleton(frame))
        }
        BadFrame::UnknownCamera => {
            frame.camera_id = "intruder".into();
            encode_line(&SensorMessage::Skeleton(frame))
        }
        BadFrame::Overlong => {
            let mut line = vec![b' '; crate::protocol::sensor::MAX_LINE_BYTES + 10];
            line.push(b'\n');
            line
        }
    }
}

fn wall_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// `cellguard sim-camera`.
pub fn run_cli(args: &SimCameraArgs) -> anyhow::Result<Outcome> {
    let scenario = match Scenario::by_name_or_path(&args.scenario.to_string_lossy()) {
        Ok(s) => s,
        Err(e) => return Ok(Outcome::Usage(format!("{e}"))),
    };
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let mut handle = match SimCamera::start(SimCameraOptions {
            scenario,
            connect: args.connect,
            depth: args.depth,
            camera_id: args.camera_id.clone(),
            token: std::env::var("CELLGUARD_SENSOR_TOKEN").ok(),
        }) {
            Ok(h) => h,
            Err(e) => return Ok(Outcome::Usage(format!("{e}"))),
        };
        let _ = writeln!(
            std::io::stdout().lock(),
            "sim-camera: streaming to {}{}",
            args.connect,
            args.depth
                .map(|d| format!(" (depth {d})"))
                .unwrap_or_default()
        );
        tokio::select! {
            () = handle.finished() => {}
            r = tokio::signal::ctrl_c() => { r?; }
        }
        handle.stop().await;
        Ok(Outcome::Ok)
    })
}

/// Options of [`scenario_recording`].
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioRecordingOptions {
    /// Seconds of scenario to render (one pass by default).
    pub duration_s: Option<f64>,
    /// Joint angles of a stationary robot whose status is added at `robot_rate_hz`.
    pub robot_q: [f64; 6],
    /// Robot status rate, Hz.
    pub robot_rate_hz: f64,
}

impl Default for ScenarioRecordingOptions {
    fn default() -> Self {
        ScenarioRecordingOptions {
            duration_s: None,
            robot_q: [
                0.0,
                -std::f64::consts::FRAC_PI_2,
                0.0,
                -std::f64::consts::FRAC_PI_2,
                0.0,
                0.0,
            ],
            robot_rate_hz: 125.0,
        }
    }
}

/// Renders a scenario into a recording without any clock or socket: every camera's frames at
/// its rate (faults applied: drops, freezes, silences and disconnects skip or repeat frames;
/// bad frames are left out, as ingestion would refuse them), plus a stationary robot. The
/// result replays deterministically, which makes scenarios usable as core regression tests.
pub fn scenario_recording(
    scenario: &Scenario,
    config_text: &str,
    options: &ScenarioRecordingOptions,
) -> Result<crate::recording::Recording, crate::recording::RecordingError> {
    use crate::core::{CameraObservation, Input, RobotStatus, Time};
    use crate::perception::extrinsics::Extrinsics;
    use crate::perception::skeleton::{SkeletonSpec, validate_skeleton};
    use crate::recording::{RecordedEvent, Recording, RecordingHeader};

    let config = crate::config::Config::from_toml_str(config_text)
        .map_err(|e| crate::recording::RecordingError::Config(e.problem_lines().join("; ")))?;
    let duration = options.duration_s.unwrap_or(scenario.duration_s);
    let t0: u64 = 1_000_000_000;
    let at = |s: f64| t0 + (s * 1e9).round() as u64;
    let mut events = Vec::new();
    for camera in &scenario.cameras {
        let spec = SkeletonSpec {
            joint_set: camera.joint_set,
            units: None,
            extrinsics: Extrinsics::identity(),
        };
        let n = (duration * camera.rate_hz).floor() as u64;
        for k in 0..=n {
            let elapsed = k as f64 / camera.rate_hz;
            let t = scenario.scenario_time(elapsed);
            let active = |kind: fn(EventKind) -> bool| {
                camera
                    .events
                    .iter()
                    .find(|e| kind(e.kind) && t >= e.from_s && t < e.to_s)
                    .copied()
            };
            let seq = k + 1;
            if active(|k| {
                matches!(
                    k,
                    EventKind::Disconnect | EventKind::Silence | EventKind::BadFrames(_)
                )
            })
            .is_some()
                || active(|k| k == EventKind::Drop)
                    .is_some_and(|e| seq.is_multiple_of(u64::from(e.every_n)))
            {
                continue;
            }
            let scene_t = active(|k| k == EventKind::Freeze).map_or(t, |e| e.from_s);
            let mut world_camera = camera.clone();
            world_camera.camera_frame = false;
            world_camera.millimetres = false;
            let mut frame = skeleton_frame(scenario, &world_camera, scene_t, seq, 0);
            if active(|k| k == EventKind::LosePeople).is_some() {
                frame.bodies.clear();
            }
            let bodies = validate_skeleton(&frame, &spec).map_err(|e| {
                crate::recording::RecordingError::Config(format!("scenario frame: {e}"))
            })?;
            let t_ns = at(elapsed);
            events.push(RecordedEvent::Input {
                t_ns,
                input: Input::Camera(CameraObservation {
                    camera_id: camera.id.clone(),
                    epoch: 0,
                    seq,
                    t_capture: Time::from_nanos(t_ns),
                    joint_set: camera.joint_set,
                    bodies,
                }),
            });
        }
    }
    let q = options.robot_q;
    let tcp_pose = crate::kinematics::pose_to_ur(&config.core.robot.fk_flange(&q));
    events.push(RecordedEvent::Input {
        t_ns: t0 - 1,
        input: Input::RobotLinkUp,
    });
    let n = (duration * options.robot_rate_hz).floor() as u64;
    for k in 0..=n {
        let s = k as f64 / options.robot_rate_hz;
        events.push(RecordedEvent::Input {
            t_ns: at(s),
            input: Input::RobotStatus(RobotStatus::at_rest(q, tcp_pose, s)),
        });
    }
    events.sort_by_key(RecordedEvent::time);
    Ok(Recording {
        header: RecordingHeader {
            kind: "recording_header".into(),
            v: crate::recording::RECORDING_VERSION,
            created: String::new(),
            daemon_version: env!("CARGO_PKG_VERSION").to_owned(),
            reason: format!("scenario:{}", scenario.name),
            config_sha256: crate::config::sha256_hex(config_text.as_bytes()),
            latches: Vec::new(),
            config: config_text.to_owned(),
        },
        events,
    })
}
