//! Sensor ingestion over real loopback sockets: the simulated camera end to end, and the
//! bad-input matrix of product spec §4 (one test per row: the reject reason is counted and
//! the camera's freshness is not renewed, i.e. nothing reaches the controller).

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use cellguard::core::{Input, JointSet, Time};
use cellguard::protocol::sensor::RejectReason;
use cellguard::sim::camera::{Scenario, SimCamera, SimCameraOptions};
use cellguard::tasks::sensors::{
    CameraConfigRaw, PoseRaw, Sensors, SensorsConfigRaw, SensorsOptions, validate, validate_cameras,
};
use tokio::io::AsyncWriteExt;
use tokio::net::TcpStream;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

/// The demo scenario's camera pose (config/scenarios/*.toml).
fn demo_pose() -> PoseRaw {
    PoseRaw {
        x_m: Some(2.5),
        y_m: Some(1.0),
        z_m: Some(2.2),
        alpha_deg: Some(113.429),
        beta_deg: Some(-37.403),
        gamma_deg: Some(-165.254),
        quaternion_wxyz: None,
    }
}

fn camera(id: &str, joint_set: &str) -> CameraConfigRaw {
    CameraConfigRaw {
        id: Some(id.into()),
        joint_set: Some(joint_set.into()),
        timeout_ms: Some(500),
        pose: Some(demo_pose()),
        ..Default::default()
    }
}

struct Harness {
    skeleton: SocketAddr,
    depth: SocketAddr,
    stats: Arc<cellguard::tasks::sensors::SensorStats>,
    rx: mpsc::Receiver<(Time, Input)>,
    cancel: CancellationToken,
}

/// Sensors with the depth pipeline on: the cell volume the sim Kinect scenes fit in, 3 cm
/// voxels with the outlier guard, the robot self-filter at 5 cm.
fn pointcloud_sensors() -> SensorsConfigRaw {
    // The crop starts 5 cm above the floor, so the floor never reaches the voxel grid.
    pointcloud_sensors_cropped_from(0.05)
}

/// [`pointcloud_sensors`] with the crop's lower bound at `crop_min_z_m`.
fn pointcloud_sensors_cropped_from(crop_min_z_m: f64) -> SensorsConfigRaw {
    use cellguard::tasks::sensors::config::PointCloudRaw;
    SensorsConfigRaw {
        pointcloud: Some(PointCloudRaw {
            crop_min_m: Some([-3.0, -3.0, crop_min_z_m]),
            crop_max_m: Some([3.0, 3.0, 2.5]),
            voxel_m: Some(0.03),
            min_neighbors: Some(8),
            self_filter_margin_m: Some(0.05),
            ..Default::default()
        }),
        ..Default::default()
    }
}

async fn start(sensors: SensorsConfigRaw, cameras: Vec<CameraConfigRaw>) -> Harness {
    let mut problems = Vec::new();
    let sensors_raw = SensorsConfigRaw {
        skeleton_listen: Some("127.0.0.1:0".into()),
        depth_listen: Some("127.0.0.1:0".into()),
        ..sensors
    };
    let sensors = validate(&sensors_raw, "sensors", &mut problems).unwrap();
    let cameras = validate_cameras(&cameras, "cameras", &mut problems).unwrap();
    assert!(problems.is_empty(), "{problems:?}");
    let task = Sensors::bind(SensorsOptions {
        sensors,
        cameras,
        origin: tokio::time::Instant::now(),
        observer: None,
        depth: None,
    })
    .await
    .unwrap();
    let (tx, rx) = mpsc::channel(8);
    let cancel = CancellationToken::new();
    let harness = Harness {
        skeleton: task.skeleton_addr(),
        depth: task.depth_addr(),
        stats: task.stats(),
        rx,
        cancel: cancel.clone(),
    };
    tokio::spawn(task.run(tx, |t, i| (t, i), cancel));
    harness
}

impl Harness {
    async fn next_input(&mut self) -> (Time, Input) {
        tokio::time::timeout(Duration::from_secs(10), self.rx.recv())
            .await
            .expect("an input within 10 s")
            .expect("channel open")
    }

    /// Waits until `camera` has counted `reason` at least `n` times.
    async fn wait_rejects(&self, camera: &str, reason: RejectReason, n: u64) {
        let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
        while self.stats.rejected_count(camera, reason) < n {
            assert!(
                tokio::time::Instant::now() < deadline,
                "{camera}/{reason} never reached {n}: {:?}",
                self.stats.snapshot(Time::ZERO)
            );
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }
}

#[tokio::test]
async fn sim_camera_frames_arrive_in_the_world_frame() {
    let mut h = start(
        SensorsConfigRaw::default(),
        vec![camera("cam0", "kinect_v2_25")],
    )
    .await;
    let scenario = Scenario::builtin("hand_raise").unwrap();
    let sim = SimCamera::start(SimCameraOptions {
        scenario,
        connect: h.skeleton,
        depth: None,
        camera_id: None,
        token: None,
    })
    .unwrap();
    let (t, input) = h.next_input().await;
    let Input::Camera(obs) = input else {
        panic!("expected a camera observation, got {input:?}");
    };
    assert_eq!(obs.camera_id, "cam0");
    assert_eq!(obs.joint_set, JointSet::KinectV2_25);
    assert!(obs.t_capture <= t, "capture time after receipt");
    let body = &obs.bodies[0];
    assert_eq!(body.joints.len(), 25);
    // The person stands at (0, -2.5) and is 1.75 m tall: spine base at 0.53 * 1.75 m.
    let pelvis = body.joints[0].unwrap().position;
    assert!((pelvis[0] - 0.0).abs() < 1e-3, "{pelvis:?}");
    assert!((pelvis[1] + 2.5).abs() < 1e-3, "{pelvis:?}");
    assert!((pelvis[2] - 0.9275).abs() < 1e-3, "{pelvis:?}");
    let snap = h.stats.camera("cam0", t).unwrap();
    assert!(snap.frames_total >= 1);
    assert_eq!(snap.rejects_total, 0);
    sim.stop().await;
    h.cancel.cancel();
}

fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

fn joints(n: usize) -> String {
    let j: Vec<String> = (0..n).map(|i| format!("[0.{i},0.5,2.0,0.9]")).collect();
    format!("[{}]", j.join(","))
}

/// A valid skeleton line for a `kinect_v2_25` camera.
fn good(camera: &str, seq: u64) -> String {
    skeleton(
        camera,
        seq,
        wall_ns(),
        "m",
        "camera",
        "kinect_v2_25",
        &joints(25),
    )
}

fn skeleton(
    camera: &str,
    seq: u64,
    t: u64,
    units: &str,
    frame: &str,
    set: &str,
    joints: &str,
) -> String {
    format!(
        r#"{{"v":1,"type":"skeleton","camera_id":"{camera}","seq":{seq},"t_capture_ns":{t},"frame_id":"{frame}","units":"{units}","joint_set":"{set}","bodies":[{{"id":1,"joints":{joints}}}]}}"#
    ) + "\n"
}

/// One row of the bad-input matrix: on one connection, a good frame, the bad input, and a
/// good frame again. The reject must be counted under `(label, reason)`, the good frames must
/// both be accepted, and the bad one must not have been (frames_total stays 2).
async fn row(bad: &[u8], label: &str, reason: RejectReason) {
    row_with(SensorsConfigRaw::default(), bad, label, reason).await;
}

async fn row_with(sensors: SensorsConfigRaw, bad: &[u8], label: &str, reason: RejectReason) {
    let mut h = start(
        sensors,
        vec![camera("cam0", "kinect_v2_25"), {
            let mut c = camera("remote", "kinect_v2_25");
            c.allowed_sources = Some(vec!["10.9.9.9".into()]);
            c
        }],
    )
    .await;
    let mut s = TcpStream::connect(h.skeleton).await.unwrap();
    s.write_all(good("cam0", 1).as_bytes()).await.unwrap();
    let (_, first) = h.next_input().await;
    assert!(
        matches!(&first, Input::Camera(o) if o.seq == 1),
        "{first:?}"
    );
    s.write_all(bad).await.unwrap();
    h.wait_rejects(label, reason, 1).await;
    s.write_all(good("cam0", 1000).as_bytes()).await.unwrap();
    let (_, next) = h.next_input().await;
    assert!(
        matches!(&next, Input::Camera(o) if o.seq == 1000),
        "{next:?}"
    );
    let snap = h.stats.camera("cam0", Time::ZERO).unwrap();
    assert_eq!(snap.frames_total, 2, "the bad input was accepted: {snap:?}");
    h.cancel.cancel();
}

#[tokio::test]
async fn rejects_malformed_json() {
    row(
        b"{\"v\":1,\"type\":\"skeleton\",\"camera_id\":\"cam0\",\n",
        "cam0",
        RejectReason::MalformedJson,
    )
    .await;
}

#[tokio::test]
async fn rejects_non_finite_coordinates() {
    // JSON has no NaN or infinity: such numbers can only arrive as invalid JSON.
    let line = good("cam0", 2).replace("[0.1,0.5,2.0,0.9]", "[NaN,0.5,2.0,0.9]");
    row(line.as_bytes(), "cam0", RejectReason::MalformedJson).await;
    let line = good("cam0", 2).replace("[0.1,0.5,2.0,0.9]", "[1e999,0.5,2.0,0.9]");
    row(line.as_bytes(), "cam0", RejectReason::MalformedJson).await;
}

#[tokio::test]
async fn rejects_absurd_coordinates() {
    let line = good("cam0", 2).replace("[0.1,0.5,2.0,0.9]", "[0.1,0.5,2000.0,0.9]");
    row(
        line.as_bytes(),
        "cam0",
        RejectReason::ImplausibleCoordinates,
    )
    .await;
}

#[tokio::test]
async fn rejects_unknown_camera() {
    // Labelled with the camera the connection speaks for (cam0), so the label set stays
    // bounded by the config whatever ids the network invents.
    row(
        good("cam7", 2).as_bytes(),
        "cam0",
        RejectReason::UnknownCamera,
    )
    .await;
}

#[tokio::test]
async fn rejects_wrong_joint_count() {
    let line = skeleton(
        "cam0",
        2,
        wall_ns(),
        "m",
        "camera",
        "kinect_v2_25",
        &joints(24),
    );
    row(line.as_bytes(), "cam0", RejectReason::WrongJointCount).await;
}

#[tokio::test]
async fn rejects_joint_set_mismatch() {
    let line = skeleton("cam0", 2, wall_ns(), "m", "camera", "k4abt_32", &joints(32));
    row(line.as_bytes(), "cam0", RejectReason::JointSetMismatch).await;
}

#[tokio::test]
async fn rejects_bad_units_and_frame() {
    let line = skeleton(
        "cam0",
        2,
        wall_ns(),
        "cm",
        "camera",
        "kinect_v2_25",
        &joints(25),
    );
    row(line.as_bytes(), "cam0", RejectReason::BadUnits).await;
    let line = skeleton(
        "cam0",
        2,
        wall_ns(),
        "m",
        "base",
        "kinect_v2_25",
        &joints(25),
    );
    row(line.as_bytes(), "cam0", RejectReason::BadFrameId).await;
}

#[tokio::test]
async fn rejects_bad_confidence() {
    let line = good("cam0", 2).replace("[0.1,0.5,2.0,0.9]", "[0.1,0.5,2.0,1.9]");
    row(line.as_bytes(), "cam0", RejectReason::BadConfidence).await;
}

#[tokio::test]
async fn rejects_unsupported_version_and_type() {
    let line = good("cam0", 2).replace("\"v\":1", "\"v\":2");
    row(line.as_bytes(), "cam0", RejectReason::UnsupportedVersion).await;
    let line = good("cam0", 2).replace("skeleton", "pointcloud");
    row(line.as_bytes(), "cam0", RejectReason::UnknownType).await;
}

#[tokio::test]
async fn rejects_over_long_line() {
    let mut line = vec![b'x'; 70 * 1024];
    line.push(b'\n');
    row(&line, "cam0", RejectReason::LineTooLong).await;
}

#[tokio::test]
async fn rejects_replayed_sequence_numbers() {
    row(
        good("cam0", 1).as_bytes(),
        "cam0",
        RejectReason::SeqNotIncreasing,
    )
    .await;
}

#[tokio::test]
async fn rejects_frames_captured_longer_ago_than_the_timeout() {
    let old = wall_ns() - 5_000_000_000;
    let line = skeleton("cam0", 2, old, "m", "camera", "kinect_v2_25", &joints(25));
    row(line.as_bytes(), "cam0", RejectReason::TooOld).await;
}

#[tokio::test]
async fn rejects_a_camera_switch_on_one_connection() {
    // "remote" is configured but not allowed from loopback; the connection speaks for cam0.
    row(
        good("remote", 2).as_bytes(),
        "remote",
        RejectReason::SourceNotAllowed,
    )
    .await;
}

fn depth_frame(camera: &str, seq: u64, width: u32, height: u32, payload: &[u8]) -> Vec<u8> {
    use cellguard::protocol::sensor::{DepthEncoding, DepthHeader, Intrinsics, encode_depth_frame};
    let header = DepthHeader {
        v: 1,
        kind: "depth".into(),
        camera_id: camera.into(),
        seq,
        t_capture_ns: wall_ns(),
        width,
        height,
        encoding: Some(DepthEncoding::U16leMm),
        intrinsics: Some(Intrinsics {
            fx: 365.0,
            fy: 365.0,
            cx: 2.0,
            cy: 2.0,
        }),
        token: None,
    };
    let mut out = Vec::new();
    encode_depth_frame(&header, payload, &mut out);
    out
}

async fn depth_count(h: &Harness, n: u64) {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    while h
        .stats
        .camera("cam0", Time::ZERO)
        .unwrap()
        .depth_frames_total
        < n
    {
        assert!(
            tokio::time::Instant::now() < deadline,
            "depth frames not counted"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

#[tokio::test]
async fn rejects_bad_depth_payload_and_keeps_reading() {
    let h = start(
        SensorsConfigRaw::default(),
        vec![camera("cam0", "kinect_v2_25")],
    )
    .await;
    let mut s = TcpStream::connect(h.depth).await.unwrap();
    s.write_all(&depth_frame("cam0", 1, 4, 4, &[0; 32]))
        .await
        .unwrap();
    depth_count(&h, 1).await;
    s.write_all(&depth_frame("cam0", 2, 4, 4, &[0; 30]))
        .await
        .unwrap();
    h.wait_rejects("cam0", RejectReason::BadDepthPayload, 1)
        .await;
    s.write_all(&depth_frame("cam0", 3, 4, 4, &[0; 32]))
        .await
        .unwrap();
    depth_count(&h, 2).await;
    h.cancel.cancel();
}

#[tokio::test]
async fn rejects_oversized_depth_frame_and_closes() {
    let h = start(
        SensorsConfigRaw {
            max_depth_frame_bytes: Some(64 * 1024),
            ..Default::default()
        },
        vec![camera("cam0", "kinect_v2_25")],
    )
    .await;
    let mut s = TcpStream::connect(h.depth).await.unwrap();
    // 256 x 256 x 2 bytes is over the 64 KiB limit: refused from the length prefix alone.
    let big = depth_frame("cam0", 1, 256, 256, &vec![0; 256 * 256 * 2]);
    let _ = s.write_all(&big[..1024]).await;
    h.wait_rejects("unknown", RejectReason::FrameTooLarge, 1)
        .await;
    let snap = h.stats.camera("cam0", Time::ZERO).unwrap();
    assert_eq!(snap.depth_frames_total, 0);
    h.cancel.cancel();
}

#[tokio::test]
async fn sim_camera_depth_becomes_a_point_cloud_of_the_person() {
    let sensors = pointcloud_sensors();
    let mut h = start(sensors, vec![camera("cam0", "kinect_v2_25")]).await;
    let sim = SimCamera::start(SimCameraOptions {
        scenario: Scenario::builtin("hand_raise").unwrap(),
        connect: h.skeleton,
        depth: Some(h.depth),
        camera_id: None,
        token: None,
    })
    .unwrap();
    let cloud = loop {
        if let (_, Input::PointCloud(pc)) = h.next_input().await {
            break pc;
        }
    };
    assert_eq!(cloud.camera_id, "cam0");
    assert!(cloud.points.len() > 50, "{} points", cloud.points.len());
    // The floor is cropped away; what remains is the person standing at (0, -2.5).
    for p in &cloud.points {
        assert!(p[0].abs() < 0.6 && (p[1] + 2.5).abs() < 0.6, "{p:?}");
        assert!(p[2] > 0.04 && p[2] < 2.3, "{p:?}");
    }
    sim.stop().await;
    h.cancel.cancel();
}

fn hello(camera: &str, token: &str) -> String {
    format!(r#"{{"v":1,"type":"hello","camera_id":"{camera}","token":"{token}"}}"#) + "\n"
}

#[tokio::test]
async fn with_a_token_frames_need_a_hello_and_a_wrong_token_closes_the_connection() {
    let sensors = SensorsConfigRaw {
        token: Some("s3cret".into()),
        ..Default::default()
    };
    let mut h = start(sensors, vec![camera("cam0", "kinect_v2_25")]).await;
    let mut s = TcpStream::connect(h.skeleton).await.unwrap();
    s.write_all(good("cam0", 1).as_bytes()).await.unwrap();
    h.wait_rejects("cam0", RejectReason::Unauthenticated, 1)
        .await;
    s.write_all(hello("cam0", "s3cret").as_bytes())
        .await
        .unwrap();
    s.write_all(good("cam0", 2).as_bytes()).await.unwrap();
    let (_, input) = h.next_input().await;
    assert!(
        matches!(&input, Input::Camera(o) if o.seq == 2),
        "{input:?}"
    );

    let mut bad = TcpStream::connect(h.skeleton).await.unwrap();
    bad.write_all(hello("cam0", "guess").as_bytes())
        .await
        .unwrap();
    h.wait_rejects("cam0", RejectReason::BadToken, 1).await;
    // The server closed the connection: reading reaches end of stream.
    let mut buf = [0u8; 16];
    let n = tokio::time::timeout(
        Duration::from_secs(10),
        tokio::io::AsyncReadExt::read(&mut bad, &mut buf),
    )
    .await
    .unwrap()
    .unwrap_or(0);
    assert_eq!(n, 0);
    let snap = h.stats.camera("cam0", Time::ZERO).unwrap();
    assert_eq!(snap.frames_total, 1);
    h.cancel.cancel();
}

#[tokio::test]
async fn connections_from_sources_no_camera_allows_are_refused() {
    let mut remote = camera("remote", "kinect_v2_25");
    remote.allowed_sources = Some(vec!["10.9.9.0/24".into()]);
    let h = start(SensorsConfigRaw::default(), vec![remote]).await;
    let mut s = TcpStream::connect(h.skeleton).await.unwrap();
    let _ = s.write_all(good("remote", 1).as_bytes()).await;
    h.wait_rejects("unknown", RejectReason::SourceNotAllowed, 1)
        .await;
    assert_eq!(
        h.stats.camera("remote", Time::ZERO).unwrap().frames_total,
        0
    );
    h.cancel.cancel();
}

#[tokio::test]
async fn connections_over_the_limit_are_refused() {
    let sensors = SensorsConfigRaw {
        max_connections: Some(1),
        ..Default::default()
    };
    let mut h = start(sensors, vec![camera("cam0", "kinect_v2_25")]).await;
    let mut first = TcpStream::connect(h.skeleton).await.unwrap();
    first.write_all(good("cam0", 1).as_bytes()).await.unwrap();
    let _ = h.next_input().await;
    let _second = TcpStream::connect(h.skeleton).await.unwrap();
    h.wait_rejects("unknown", RejectReason::TooManyConnections, 1)
        .await;
    first.write_all(good("cam0", 2).as_bytes()).await.unwrap();
    let (_, input) = h.next_input().await;
    assert!(
        matches!(&input, Input::Camera(o) if o.seq == 2),
        "{input:?}"
    );
    h.cancel.cancel();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flood_of_bad_input_does_not_starve_the_good_stream() {
    let h = start(
        SensorsConfigRaw::default(),
        vec![camera("cam0", "kinect_v2_25")],
    )
    .await;
    let Harness {
        skeleton,
        stats,
        mut rx,
        cancel,
        ..
    } = h;
    // The controller side keeps draining, as the real one does.
    tokio::spawn(async move { while rx.recv().await.is_some() {} });
    let sim = SimCamera::start(SimCameraOptions {
        scenario: Scenario::builtin("hand_raise").unwrap(),
        connect: skeleton,
        depth: None,
        camera_id: None,
        token: None,
    })
    .unwrap();
    let frames = |stats: &cellguard::tasks::sensors::SensorStats| {
        stats.camera("cam0", Time::ZERO).unwrap().frames_total
    };
    let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
    while frames(&stats) == 0 {
        assert!(
            tokio::time::Instant::now() < deadline,
            "no good frame at all"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let stop = CancellationToken::new();
    let mut flooders = Vec::new();
    for i in 0..4 {
        let stop = stop.clone();
        flooders.push(tokio::spawn(async move {
            let mut s = TcpStream::connect(skeleton).await.unwrap();
            let junk = if i % 2 == 0 {
                b"{\"v\":1,\"type\":\"skeleton\",\"camera_id\":\"cam0\",\"seq\":[\n".repeat(200)
            } else {
                let mut long = vec![b'x'; 100 * 1024];
                long.push(b'\n');
                long
            };
            while !stop.is_cancelled() {
                if s.write_all(&junk).await.is_err() {
                    break;
                }
            }
        }));
    }
    let before = frames(&stats);
    // While the flood runs, at least 10 more good frames get through and the flood is
    // counted; a starved stream would hit the deadline instead.
    loop {
        let rejected = stats.rejected_count("unknown", RejectReason::MalformedJson)
            + stats.rejected_count("cam0", RejectReason::MalformedJson);
        if frames(&stats) >= before + 10 && rejected >= 10_000 {
            break;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "good frames {} -> {}, rejects {rejected}",
            before,
            frames(&stats)
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    stop.cancel();
    for f in flooders {
        let _ = f.await;
    }
    sim.stop().await;
    cancel.cancel();
}

#[tokio::test]
async fn a_background_calibration_file_removes_the_empty_cell() {
    use cellguard::protocol::sensor::{DepthEncoding, DepthHeader, encode_depth_frame};
    use cellguard::sim::camera::render::DepthRenderer;
    use cellguard::tasks::sensors::config::CameraDepthRaw;
    // Calibration: two frames of the scenario's empty cell (floor only), as a depth-port capture.
    let scenario = Scenario::builtin("hand_raise").unwrap();
    let cam = &scenario.cameras[0];
    let mut empty = scenario.clone();
    empty.people.clear();
    let depth = DepthRenderer::new(cam).render(&empty, 0.0);
    let payload: Vec<u8> = depth.iter().flat_map(|d| d.to_le_bytes()).collect();
    let header = DepthHeader {
        v: 1,
        kind: "depth".into(),
        camera_id: "cam0".into(),
        seq: 1,
        t_capture_ns: 0,
        width: cam.depth_size.0,
        height: cam.depth_size.1,
        encoding: Some(DepthEncoding::U16leMm),
        intrinsics: Some(cam.intrinsics),
        token: None,
    };
    let mut file = Vec::new();
    encode_depth_frame(&header, &payload, &mut file);
    encode_depth_frame(&header, &payload, &mut file);
    let path = std::env::temp_dir().join(format!("cellguard-bg-{}.frames", std::process::id()));
    std::fs::write(&path, &file).unwrap();

    // The crop keeps the floor: only the background calibration may remove it.
    let sensors = pointcloud_sensors_cropped_from(-0.5);
    let mut cam0 = camera("cam0", "kinect_v2_25");
    cam0.depth = Some(CameraDepthRaw {
        background_file: Some(path.clone()),
        background_tolerance_mm: Some(40),
        pixel_centre: None,
        clears_ghosts: None,
    });
    let mut h = start(sensors, vec![cam0]).await;
    let sim = SimCamera::start(SimCameraOptions {
        scenario,
        connect: h.skeleton,
        depth: Some(h.depth),
        camera_id: None,
        token: None,
    })
    .unwrap();
    let cloud = loop {
        if let (_, Input::PointCloud(pc)) = h.next_input().await {
            break pc;
        }
    };
    assert!(cloud.points.len() > 50, "{} points", cloud.points.len());
    assert!(
        cloud.free_space.is_none(),
        "a camera not clearing ghosts sends no range image"
    );
    for p in &cloud.points {
        // Nothing of the floor (it fills the whole view) survives; the person at (0, -2.5)
        // does, down to the feet.
        assert!(p[0].abs() < 0.6 && (p[1] + 2.5).abs() < 0.6, "{p:?}");
    }
    sim.stop().await;
    h.cancel.cancel();
    let _ = std::fs::remove_file(path);
}

/// `[cameras.depth] clears_ghosts`: the simulated Kinect's depth frames reach the core with
/// their range image, in which the person blocks the region where they stand and the floor
/// blocks nothing (the core's ghost rule, `core::free_space`, reads it).
#[tokio::test]
async fn a_camera_that_clears_ghosts_sends_the_range_image_of_its_depth() {
    use cellguard::core::free_space::sees_ball_free;
    use cellguard::perception::range_image::{ONLY_FLOOR, UNKNOWN};
    use cellguard::tasks::sensors::config::CameraDepthRaw;
    let scenario = Scenario::builtin("hand_raise").unwrap();
    let sensors = pointcloud_sensors();
    let mut cam0 = camera("cam0", "kinect_v2_25");
    cam0.depth = Some(CameraDepthRaw {
        clears_ghosts: Some(true),
        ..Default::default()
    });
    let mut h = start(sensors, vec![cam0]).await;
    let sim = SimCamera::start(SimCameraOptions {
        scenario,
        connect: h.skeleton,
        depth: Some(h.depth),
        camera_id: None,
        token: None,
    })
    .unwrap();
    let cloud = loop {
        if let (_, Input::PointCloud(pc)) = h.next_input().await {
            break pc;
        }
    };
    let img = cloud.free_space.expect("a range image");
    assert_eq!((img.cols, img.rows), (32, 26));
    assert!(
        img.nearest_mm.contains(&ONLY_FLOOR),
        "the floor blocks nothing"
    );
    assert!(
        img.nearest_mm
            .iter()
            .any(|&n| n != ONLY_FLOOR && n != UNKNOWN)
    );
    // The person stands at (0, -2.5): a region there is not free. A ball between the camera
    // and the person, whose rays go on to the floor, is.
    assert!(!sees_ball_free(&img, [0.0, -2.5, 1.0], 0.3));
    assert!(sees_ball_free(&img, [1.25, -0.5, 0.6], 0.2));
    sim.stop().await;
    h.cancel.cancel();
}

#[tokio::test]
async fn heartbeats_are_counted_but_never_renew_freshness() {
    let mut h = start(
        SensorsConfigRaw::default(),
        vec![camera("cam0", "kinect_v2_25")],
    )
    .await;
    let mut s = TcpStream::connect(h.skeleton).await.unwrap();
    for seq in 0..5 {
        let hb = format!(r#"{{"v":1,"type":"heartbeat","camera_id":"cam0","seq":{seq}}}"#) + "\n";
        s.write_all(hb.as_bytes()).await.unwrap();
    }
    // A frame after the heartbeats is the first (and only) input the controller sees.
    s.write_all(good("cam0", 9).as_bytes()).await.unwrap();
    let (_, input) = h.next_input().await;
    assert!(
        matches!(&input, Input::Camera(o) if o.seq == 9),
        "{input:?}"
    );
    let snap = h.stats.camera("cam0", Time::ZERO).unwrap();
    assert_eq!(snap.heartbeats_total, 5);
    assert_eq!(snap.frames_total, 1);
    assert!(h.rx.try_recv().is_err());
    h.cancel.cancel();
}

/// A skeleton line whose one body stands at `x` (every joint offset from it), fresh capture.
fn at_x(camera: &str, seq: u64, x: f64) -> String {
    let j: Vec<String> = (0..25).map(|i| format!("[{x},0.{i},2.0,0.9]")).collect();
    skeleton(
        camera,
        seq,
        wall_ns(),
        "m",
        "camera",
        "kinect_v2_25",
        &format!("[{}]", j.join(",")),
    )
}

fn frames_total(h: &Harness) -> u64 {
    h.stats.camera("cam0", Time::ZERO).unwrap().frames_total
}

/// A camera allowing `max` bit-identical repeats.
fn freeze_camera(max: u64) -> CameraConfigRaw {
    let mut c = camera("cam0", "kinect_v2_25");
    c.max_identical_frames = Some(max);
    c
}

#[tokio::test]
async fn a_frozen_tracker_is_refused_after_the_limit_until_a_frame_differs() {
    let mut h = start(SensorsConfigRaw::default(), vec![freeze_camera(3)]).await;
    let mut s = TcpStream::connect(h.skeleton).await.unwrap();
    // The same scene with new sequence numbers and fresh capture times: the first frame and
    // its first 3 repeats are accepted, the 16 after them are refused as frozen.
    for seq in 1..=20 {
        s.write_all(good("cam0", seq).as_bytes()).await.unwrap();
    }
    h.wait_rejects("cam0", RejectReason::Frozen, 16).await;
    assert_eq!(frames_total(&h), 4);
    // Every delivered input predates the freeze verdict (latest wins, so some may have been
    // superseded): nothing after seq 4 reached the controller.
    while let Ok((_, input)) = h.rx.try_recv() {
        assert!(
            matches!(&input, Input::Camera(o) if o.seq <= 4),
            "{input:?}"
        );
    }
    // A frame that differs ends the freeze at once.
    s.write_all(at_x("cam0", 21, 0.5).as_bytes()).await.unwrap();
    let (_, input) = h.next_input().await;
    assert!(
        matches!(&input, Input::Camera(o) if o.seq == 21),
        "{input:?}"
    );
    assert_eq!(frames_total(&h), 5);
    // Freezing again takes a fresh run of repeats (the 4th repeat is refused).
    for seq in 22..=25 {
        s.write_all(at_x("cam0", seq, 0.5).as_bytes())
            .await
            .unwrap();
    }
    h.wait_rejects("cam0", RejectReason::Frozen, 17).await;
    assert_eq!(frames_total(&h), 8);
    // A reconnect does not renew a frozen camera: the run is per camera.
    drop(s);
    let mut s = TcpStream::connect(h.skeleton).await.unwrap();
    s.write_all(at_x("cam0", 1, 0.5).as_bytes()).await.unwrap();
    h.wait_rejects("cam0", RejectReason::Frozen, 18).await;
    assert_eq!(frames_total(&h), 8);
    h.cancel.cancel();
}

#[tokio::test]
async fn a_moving_person_and_an_empty_cell_are_never_frozen() {
    let mut h = start(SensorsConfigRaw::default(), vec![freeze_camera(2)]).await;
    let mut s = TcpStream::connect(h.skeleton).await.unwrap();
    // Someone moving by a tenth of a millimetre a frame.
    for seq in 1..=20 {
        let x = 0.5 + seq as f64 * 1e-4;
        s.write_all(at_x("cam0", seq, x).as_bytes()).await.unwrap();
    }
    // The empty cell, identical frame after frame.
    for seq in 21..=40 {
        let empty = format!(
            r#"{{"v":1,"type":"skeleton","camera_id":"cam0","seq":{seq},"t_capture_ns":{},"frame_id":"camera","units":"m","joint_set":"kinect_v2_25","bodies":[]}}"#,
            wall_ns()
        ) + "\n";
        s.write_all(empty.as_bytes()).await.unwrap();
    }
    // The last input is the last empty frame: every one was accepted.
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    loop {
        let (_, input) = h.next_input().await;
        if matches!(&input, Input::Camera(o) if o.seq == 40 && o.bodies.is_empty()) {
            break;
        }
        assert!(tokio::time::Instant::now() < deadline, "{input:?}");
    }
    assert_eq!(frames_total(&h), 40);
    assert_eq!(h.stats.rejected_count("cam0", RejectReason::Frozen), 0);
    h.cancel.cancel();
}

#[tokio::test]
async fn max_identical_frames_is_validated_with_its_key_path() {
    let mut problems = Vec::new();
    let cameras = vec![freeze_camera(1), {
        let mut c = freeze_camera(2);
        c.id = Some("cam1".into());
        c
    }];
    assert!(validate_cameras(&cameras, "cameras", &mut problems).is_none());
    let keys: Vec<_> = problems.iter().map(|p| p.key_path.as_str()).collect();
    assert_eq!(keys, ["cameras[0].max_identical_frames"], "{problems:?}");
    let mut problems = Vec::new();
    let ok = validate_cameras(&[camera("cam0", "kinect_v2_25")], "cameras", &mut problems).unwrap();
    assert_eq!(ok[0].max_identical_frames, 10);
}

#[tokio::test]
async fn a_sim_camera_freeze_is_refused_as_frozen_while_a_still_person_is_not() {
    // The person stands still throughout; the tracker freezes from 1.0 s to 2.5 s.
    let scenario = Scenario::from_toml_str(
        r#"
        duration_s = 4
        [[cameras]]
        id = "cam0"
        rate_hz = 30
        joint_set = "kinect_v2_25"
        pose = { x_m = 2.5, y_m = 1.0, z_m = 2.2, alpha_deg = 113.429, beta_deg = -37.403, gamma_deg = -165.254 }
        events = [{ kind = "freeze", from_s = 1.0, to_s = 2.5 }]
        [[people]]
        id = 1
        waypoints = [{ x_m = 0, y_m = -2.5, t_s = 0 }]
        "#,
        "still",
    )
    .unwrap();
    let h = start(
        SensorsConfigRaw::default(),
        vec![camera("cam0", "kinect_v2_25")],
    )
    .await;
    let Harness {
        skeleton,
        stats,
        mut rx,
        cancel,
        ..
    } = h;
    tokio::spawn(async move { while rx.recv().await.is_some() {} });
    let sim = SimCamera::start(SimCameraOptions {
        scenario,
        connect: skeleton,
        depth: None,
        camera_id: None,
        token: None,
    })
    .unwrap();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
    let frozen = || stats.rejected_count("cam0", RejectReason::Frozen);
    while frozen() == 0 {
        assert!(
            tokio::time::Instant::now() < deadline,
            "freeze never detected"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    // Only the frozen frame and its 10 allowed repeats come from the freeze: more accepted
    // frames mean the still person before it was not taken for a frozen tracker.
    let accepted_at_detection = stats.camera("cam0", Time::ZERO).unwrap().frames_total;
    assert!(accepted_at_detection > 11, "{accepted_at_detection}");
    // After the freeze the (still) person is accepted again: without the simulated tracker
    // jitter every frame would repeat the frozen one and stay refused.
    while stats.camera("cam0", Time::ZERO).unwrap().frames_total < accepted_at_detection + 10 {
        assert!(
            tokio::time::Instant::now() < deadline,
            "not accepted after the freeze"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    // 1.5 s at 30 Hz is 45 frames, 11 of them accepted (the frozen one and 10 repeats); a
    // loaded machine may send fewer, but the freeze is refused repeatedly.
    let refused = frozen();
    assert!(refused >= 5, "{refused} frozen");
    sim.stop().await;
    cancel.cancel();
}

#[tokio::test]
async fn rejects_capture_stamps_from_the_future() {
    // A camera clock 1 s ahead of ours: its latency (the age of its data) is unknowable.
    let ahead = wall_ns() + 1_000_000_000;
    let line = skeleton("cam0", 2, ahead, "m", "camera", "kinect_v2_25", &joints(25));
    row(line.as_bytes(), "cam0", RejectReason::FutureTimestamp).await;
}

#[tokio::test]
async fn a_capture_stamp_within_the_clock_tolerance_counts_as_zero_latency() {
    let mut h = start(
        SensorsConfigRaw::default(),
        vec![camera("cam0", "kinect_v2_25")],
    )
    .await;
    let mut s = TcpStream::connect(h.skeleton).await.unwrap();
    let line = skeleton(
        "cam0",
        1,
        wall_ns() + 2_000_000,
        "m",
        "camera",
        "kinect_v2_25",
        &joints(25),
    );
    s.write_all(line.as_bytes()).await.unwrap();
    let (t, input) = h.next_input().await;
    let Input::Camera(obs) = input else {
        panic!("expected a camera observation, got {input:?}");
    };
    assert_eq!(obs.t_capture, t, "a stamp slightly ahead is zero latency");
    assert_eq!(
        h.stats
            .rejected_count("cam0", RejectReason::FutureTimestamp),
        0
    );
    h.cancel.cancel();
}

#[tokio::test]
async fn every_connection_starts_a_new_sequence_epoch() {
    let mut h = start(
        SensorsConfigRaw::default(),
        vec![camera("cam0", "kinect_v2_25")],
    )
    .await;
    let mut first = TcpStream::connect(h.skeleton).await.unwrap();
    first.write_all(good("cam0", 500).as_bytes()).await.unwrap();
    let (_, a) = h.next_input().await;
    let Input::Camera(a) = a else { panic!("{a:?}") };
    drop(first);
    // The restarted sender begins again at seq 0 with a hello.
    let mut second = TcpStream::connect(h.skeleton).await.unwrap();
    second
        .write_all(b"{\"v\":1,\"type\":\"hello\",\"camera_id\":\"cam0\"}\n")
        .await
        .unwrap();
    second.write_all(good("cam0", 0).as_bytes()).await.unwrap();
    let (_, b) = h.next_input().await;
    let Input::Camera(b) = b else { panic!("{b:?}") };
    assert_eq!((a.seq, b.seq), (500, 0));
    assert!(b.epoch > a.epoch, "epochs {} then {}", a.epoch, b.epoch);
    h.cancel.cancel();
}

#[tokio::test]
async fn the_clock_offset_gauge_follows_the_capture_stamps() {
    let mut problems = Vec::new();
    let sensors = validate(
        &SensorsConfigRaw {
            skeleton_listen: Some("127.0.0.1:0".into()),
            depth_listen: Some("127.0.0.1:0".into()),
            ..SensorsConfigRaw::default()
        },
        "sensors",
        &mut problems,
    )
    .unwrap();
    let cameras =
        validate_cameras(&[camera("cam0", "kinect_v2_25")], "cameras", &mut problems).unwrap();
    let metrics = Arc::new(cellguard::metrics::Metrics::new());
    let task = Sensors::bind(SensorsOptions {
        sensors,
        cameras,
        origin: tokio::time::Instant::now(),
        observer: Some(metrics.clone()),
        depth: None,
    })
    .await
    .unwrap();
    let addr = task.skeleton_addr();
    let (tx, mut rx) = mpsc::channel(8);
    let cancel = CancellationToken::new();
    tokio::spawn(task.run(tx, |t, i| (t, i), cancel.clone()));
    let mut s = TcpStream::connect(addr).await.unwrap();
    // Captured 300 ms before sending: the offset reads about -0.3 s.
    let line = skeleton(
        "cam0",
        1,
        wall_ns() - 300_000_000,
        "m",
        "camera",
        "kinect_v2_25",
        &joints(25),
    );
    s.write_all(line.as_bytes()).await.unwrap();
    tokio::time::timeout(Duration::from_secs(10), rx.recv())
        .await
        .unwrap()
        .unwrap();
    let offset = metrics
        .camera_clock_offset_seconds
        .get_or_create(&cellguard::metrics::CameraLabels {
            camera: "cam0".into(),
        })
        .get();
    assert!((-0.5..=-0.3).contains(&offset), "offset {offset}");
    assert!(
        metrics
            .encode()
            .contains("cellguard_camera_clock_offset_seconds{camera=\"cam0\"}")
    );
    cancel.cancel();
}

/// Ghost rule (c) over real sockets, the simulated Kinect's skeleton and depth streams through
/// the sensors task into the core's ghost rules: the tracker loses the person at 1 s (the sim
/// camera's `lose_people`). Where the depth still shows them, their ghost stays; where they
/// are gone from the depth as well (they vanish out of view 0.1 s after the loss: a phantom),
/// the first depth frame that sees their region free drops it. The camera looks steeply down
/// from (0, 1, 4) m at the person at (0, -1.5): every ray through the region goes on to the
/// floor (which blocks nothing) within the sim's 8 m range.
#[tokio::test]
async fn the_sim_kinects_depth_drops_a_vanished_persons_ghost_and_keeps_a_present_ones() {
    for vanishes in [true, false] {
        let (made, dropped, depth_frames) = lose_a_person(vanishes).await;
        assert_eq!(made, 1, "vanishes {vanishes}: one ghost");
        // The present person's ghost had its chances: ten depth frames.
        let least = if vanishes { 1 } else { 10 };
        assert!(
            depth_frames >= least,
            "vanishes {vanishes}: {depth_frames} depth frames"
        );
        assert_eq!(
            dropped,
            u64::from(vanishes),
            "vanishes {vanishes}: seen free"
        );
    }
}

/// Runs the chain until the ghost is seen free or, with the person present, for ten depth
/// frames after the loss; returns ghosts made, ghosts seen free, and depth frames with a range
/// image after the loss. The reach grows
/// at 0.2 m/s here, not 1.6, so that the region still fits the view however late a loaded
/// machine renders the first frame after the vanishing (the rule does not depend on the
/// speed; the scenario transcripts and unit tests use 1.6).
async fn lose_a_person(vanishes: bool) -> (u64, u64, usize) {
    use cellguard::core::config::Persistence;
    use cellguard::core::free_space::on_free_space;
    use cellguard::core::ghosts::Ghosts;
    use cellguard::geometry::{HumanModel, body_capsules};
    use cellguard::tasks::sensors::config::CameraDepthRaw;
    // Looking along (0, -2.5, -3.1): intrinsic XYZ Euler (180 - atan(2.5 / 3.1), 0, 180) deg.
    let alpha = 180.0 - (2.5f64 / 3.1).atan().to_degrees();
    let waypoints = if vanishes {
        "[{ x_m = 0.0, y_m = -1.5, t_s = 0.0 }, { x_m = 0.0, y_m = -1.5, t_s = 1.05 }, \
         { x_m = 0.0, y_m = -9.0, t_s = 1.1 }]"
    } else {
        "[{ x_m = 0.0, y_m = -1.5, t_s = 0.0 }]"
    };
    let text = format!(
        r#"
name = "lost_below"
description = "test"
duration_s = 60.0
loop = false

[[cameras]]
id = "cam0"
rate_hz = 30
joint_set = "kinect_v2_25"
pose = {{ x_m = 0.0, y_m = 1.0, z_m = 4.0, alpha_deg = {alpha}, beta_deg = 0.0, gamma_deg = 180.0 }}
events = [{{ kind = "lose_people", from_s = 1.0, to_s = 60.0 }}]

[[people]]
id = 1
height_m = 1.75
waypoints = {waypoints}
"#
    );
    let scenario = Scenario::from_toml_str(&text, "lost_below").unwrap();
    let sensors = pointcloud_sensors();
    let mut cam0 = camera("cam0", "kinect_v2_25");
    cam0.pose = Some(PoseRaw {
        x_m: Some(0.0),
        y_m: Some(1.0),
        z_m: Some(4.0),
        alpha_deg: Some(alpha),
        beta_deg: Some(0.0),
        gamma_deg: Some(180.0),
        quaternion_wxyz: None,
    });
    cam0.depth = Some(CameraDepthRaw {
        clears_ghosts: Some(true),
        ..Default::default()
    });
    let mut h = start(sensors, vec![cam0]).await;
    let sim = SimCamera::start(SimCameraOptions {
        scenario,
        connect: h.skeleton,
        depth: Some(h.depth),
        camera_id: None,
        token: None,
    })
    .unwrap();
    let persistence = Persistence {
        human_speed_mps: 0.2,
        exit_areas: Vec::new(),
    };
    let human = HumanModel::example();
    let mut ghosts = Ghosts::default();
    let mut depth_frames = 0;
    let start_at = tokio::time::Instant::now();
    // Until the ghost is seen free, or (the person present) ten depth frames after the loss
    // kept it; a loaded machine renders slowly, so the cap is generous.
    while start_at.elapsed() < Duration::from_secs(15)
        && ghosts.counts.seen_free == 0
        && (vanishes || depth_frames < 10)
    {
        match h.next_input().await {
            (_, Input::Camera(obs)) => {
                let caps: Vec<_> = obs
                    .bodies
                    .iter()
                    .map(|b| body_capsules(&human, obs.joint_set, b))
                    .collect();
                ghosts.on_frame(&obs.camera_id, obs.t_capture, &caps, &persistence);
            }
            (_, Input::PointCloud(pc)) => {
                if let Some(img) = &pc.free_space
                    && ghosts.counts.made > 0
                {
                    depth_frames += 1;
                    on_free_space(&mut ghosts, img, pc.t_capture, &persistence);
                }
            }
            _ => {}
        }
    }
    sim.stop().await;
    h.cancel.cancel();
    (ghosts.counts.made, ghosts.counts.seen_free, depth_frames)
}
