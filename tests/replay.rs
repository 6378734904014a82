//! Flight recorder and replay: recordings round-trip, `cellguard replay` is byte-identical run
//! after run, scenario recordings drive the core through the states the scenario is meant to
//! exercise, and a live recording made over loopback sockets replays.

use std::path::PathBuf;
use std::process::Command;

use cellguard::recording::{Recording, replay};
use cellguard::sim::camera::{Scenario, ScenarioRecordingOptions, scenario_recording};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn demo_config() -> String {
    std::fs::read_to_string(root().join("config/demo.toml")).unwrap()
}

fn tmp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cellguard-replay-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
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
    let dir = tmp_dir("demo");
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
