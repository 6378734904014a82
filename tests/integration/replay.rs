//! Flight recorder and replay: recordings round-trip, `cellguard replay` is byte-identical run
//! after run, scenario recordings drive the core through the states the scenario is meant to
//! exercise, and a live recording made over loopback sockets replays.

use std::process::Command;

use cellguard::recording::{Recording, replay};
use cellguard::sim::camera::{Scenario, ScenarioRecordingOptions, scenario_recording};

use crate::util::{root, temp_dir};

fn demo_config() -> String {
    std::fs::read_to_string(root().join("config/demo.toml")).unwrap()
}

fn states(transcript: &str) -> Vec<String> {
    transcript
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| {
            v["output"]["StateChanged"]["to"]
                .as_str()
                .map(str::to_owned)
        })
        .collect()
}

fn run_replay(path: &std::path::Path) -> Vec<u8> {
    let out = Command::new(env!("CARGO_BIN_EXE_cellguard"))
        .arg("replay")
        .arg(path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "replay failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}

#[test]
fn demo_scenario_replays_byte_identically_and_visits_every_state() {
    let scenario = Scenario::builtin("demo").unwrap();
    let rec = scenario_recording(
        &scenario,
        &demo_config(),
        &ScenarioRecordingOptions::default(),
    )
    .unwrap();
    let dir = temp_dir("demo");
    let path = dir.join("demo.ndjson");
    rec.write(&path).unwrap();
    let first = run_replay(&path);
    let second = run_replay(&path);
    assert_eq!(first, second, "replay transcripts differ");
    let text = String::from_utf8(first).unwrap();
    let visited = states(&text);
    for want in ["normal", "reduced_speed", "monitored_stop", "pose_stop"] {
        assert!(
            visited.iter().any(|s| s == want),
            "{want} not in {visited:?}\n{text}"
        );
    }
    // The person walks away: the robot is back to normal after the pose stop ...
    let pose = visited.iter().position(|s| s == "pose_stop").unwrap();
    assert!(visited[pose..].iter().any(|s| s == "normal"), "{visited:?}");
    // ... and when the recording ends the camera goes stale: fault, never "nobody there".
    assert_eq!(
        visited.last().map(String::as_str),
        Some("fault"),
        "{visited:?}"
    );
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn recording_files_round_trip() {
    let scenario = Scenario::builtin("two_people").unwrap();
    let rec = scenario_recording(
        &scenario,
        &demo_config(),
        &ScenarioRecordingOptions::default(),
    )
    .unwrap();
    let text = String::from_utf8(rec.to_ndjson()).unwrap();
    let back = Recording::parse(&text).unwrap();
    assert!(back == rec, "recording changed through its file");
    assert_eq!(replay(&back, None).unwrap(), replay(&rec, None).unwrap());
}

/// A k4abt `offline_processor` export of the `hand_raise` person, as the Azure Kinect sample
/// writes it (millimetres, camera frame, device microseconds, no confidences).
fn k4abt_export(camera_pose: &cellguard::perception::extrinsics::Extrinsics) -> String {
    use cellguard::core::JointSet;
    use cellguard::sim::camera::scenario::wire_body;
    let scenario = Scenario::builtin("hand_raise").unwrap();
    let mut frames = Vec::new();
    for k in 0..(15 * 30) {
        let t = k as f64 / 30.0;
        let bodies: Vec<serde_json::Value> = scenario
            .people_at(t)
            .iter()
            .map(|(id, landmarks)| {
                let body = wire_body(
                    *id,
                    landmarks,
                    JointSet::K4abt32,
                    |p| camera_pose.to_camera(p),
                    1000.0,
                );
                let joints: Vec<[f64; 3]> = body
                    .joints
                    .iter()
                    .map(|j| {
                        let j = j.unwrap();
                        [j[0], j[1], j[2]]
                    })
                    .collect();
                serde_json::json!({
                    "body_id": id,
                    "joint_positions": joints,
                    "joint_orientations": vec![[1.0, 0.0, 0.0, 0.0]; 32],
                })
            })
            .collect();
        frames.push(serde_json::json!({
            "timestamp_usec": 123_456_789u64 + (t * 1e6) as u64,
            "frame_id": k,
            "num_bodies": bodies.len(),
            "bodies": bodies,
        }));
    }
    serde_json::json!({
        "k4abt_sdk_version": "1.1.2",
        "source_file": "hand_raise.mkv",
        "joint_names": cellguard::perception::joints::K4ABT_32,
        "bone_list": [],
        "frames": frames,
    })
    .to_string()
}

#[test]
fn a_k4abt_export_is_detected_converted_and_replayed() {
    let config = demo_config().replace("joint_set = \"kinect_v2_25\"", "joint_set = \"k4abt_32\"");
    let parsed = cellguard::config::Config::from_toml_str(&config).unwrap();
    let pose = parsed.cameras[0].spec.extrinsics;
    let dir = temp_dir("k4abt");
    let export = dir.join("export.json");
    std::fs::write(&export, k4abt_export(&pose)).unwrap();
    let config_path = dir.join("cell.toml");
    std::fs::write(&config_path, &config).unwrap();
    let run = || {
        Command::new(env!("CARGO_BIN_EXE_cellguard"))
            .arg("replay")
            .arg(&export)
            .arg("--config")
            .arg(&config_path)
            .output()
            .unwrap()
    };
    let first = run();
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    assert_eq!(first.stdout, run().stdout);
    let visited = states(&String::from_utf8(first.stdout).unwrap());
    // The person at 2.5 m raises a hand at 3 s: the converted session drives a pose stop.
    assert!(visited.iter().any(|s| s == "normal"), "{visited:?}");
    assert!(visited.iter().any(|s| s == "pose_stop"), "{visited:?}");
    // Without --config the export cannot be placed in the cell: a usage error (exit 64).
    let out = Command::new(env!("CARGO_BIN_EXE_cellguard"))
        .arg("replay")
        .arg(&export)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(64));
    let _ = std::fs::remove_dir_all(dir);
}

#[tokio::test]
async fn a_live_recording_over_loopback_replays() {
    use cellguard::core::{Input, RobotStatus, Time};
    use cellguard::recording::Recorder;
    use cellguard::sim::camera::{SimCamera, SimCameraOptions};
    use cellguard::tasks::sensors::{Sensors, SensorsOptions};
    use std::time::Duration;

    let mut text = demo_config();
    text = text.replace("timeout_ms = 150", "timeout_ms = 500");
    let config = cellguard::config::Config::from_toml_str(&text).unwrap();
    // The daemon's demo config names the scenario camera's pose through sim_config_text; here
    // the camera frame does not matter (the recording holds world-frame bodies).
    let origin = tokio::time::Instant::now();
    let sensors = Sensors::bind(SensorsOptions {
        sensors: config.sensors.clone(),
        cameras: config.cameras.clone(),
        origin,
        observer: None,
        depth: None,
    })
    .await
    .unwrap();
    let addr = sensors.skeleton_addr();
    let (tx, mut rx) = tokio::sync::mpsc::channel(16);
    let cancel = tokio_util::sync::CancellationToken::new();
    tokio::spawn(sensors.run(tx, |t, i| (t, i), cancel.clone()));
    let sim = SimCamera::start(SimCameraOptions {
        scenario: Scenario::builtin("hand_raise").unwrap(),
        connect: addr,
        depth: None,
        camera_id: None,
        token: None,
    })
    .unwrap();
    let mut recorder = Recorder::new(Duration::from_secs(60), &text);
    let now = || Time::from_nanos(origin.elapsed().as_nanos() as u64);
    recorder.push(now(), &Input::RobotLinkUp);
    let q = [0.0, -1.57, 0.0, -1.57, 0.0, 0.0];
    let status = Input::RobotStatus(RobotStatus {
        q,
        qd: [0.0; 6],
        tcp_pose: cellguard::kinematics::pose_to_ur(&config.core.robot.fk_flange(&q)),
        speed_scaling: 1.0,
        target_speed_fraction: 1.0,
        robot_mode: 7,
        safety_mode: 1,
        runtime_state: 2,
        controller_time_s: 0.0,
        reset_input: None,
    });
    let mut cameras = 0;
    let mut robot_tick = tokio::time::interval(Duration::from_millis(8));
    while cameras < 20 {
        tokio::select! {
            Some((t, input)) = rx.recv() => {
                recorder.push(t, &input);
                cameras += 1;
            }
            _ = robot_tick.tick() => recorder.push(now(), &status),
        }
    }
    sim.stop().await;
    cancel.cancel();
    let rec = recorder.snapshot("request", "test");
    let text_rec = String::from_utf8(rec.to_ndjson()).unwrap();
    let back = Recording::parse(&text_rec).unwrap();
    assert!(back == rec);
    let a = replay(&back, None).unwrap();
    assert_eq!(a, replay(&back, None).unwrap());
    assert!(states(&a).iter().any(|s| s == "normal"), "{a}");
}

#[test]
fn mediapipe_and_coco_cameras_drive_the_demo_through_every_state() {
    // The demo's person seen by a MediaPipe Pose or COCO tracker instead of a Kinect v2: the
    // same story (slow, stop, pose stop with the hand above the nose, resume), so the new
    // joint sets' bones, capsules and pose landmarks all reach the core.
    for (set, name) in [
        (cellguard::core::JointSet::Mediapipe33, "mediapipe_33"),
        (cellguard::core::JointSet::Coco17, "coco_17"),
    ] {
        let mut scenario = Scenario::builtin("demo").unwrap();
        scenario.cameras[0].joint_set = set;
        let config = demo_config().replace(
            "joint_set = \"kinect_v2_25\"",
            &format!("joint_set = \"{name}\""),
        );
        let rec =
            scenario_recording(&scenario, &config, &ScenarioRecordingOptions::default()).unwrap();
        let text = replay(&rec, None).unwrap();
        let visited = states(&text);
        for want in ["normal", "reduced_speed", "monitored_stop", "pose_stop"] {
            assert!(
                visited.iter().any(|s| s == want),
                "{name}: {want} not in {visited:?}"
            );
        }
        let pose = visited.iter().position(|s| s == "pose_stop").unwrap();
        assert!(
            visited[pose..].iter().any(|s| s == "normal"),
            "{name}: {visited:?}"
        );
    }
}
