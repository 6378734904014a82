//! Interoperability of `cellguard sim-robot` with the real third-party client: PyPI `ur-rtde`
//! (`tests/interop/ur_rtde_interop.py`), for a 3.x (125 Hz) and a 5.x (500 Hz) controller.
//!
//! ur-rtde's receive and IO interfaces always connect to the standard RTDE port 30004, so this
//! module runs the simulator on the standard ports; it holds a single test so that nothing else
//! in the test binary binds them concurrently (every other test uses ephemeral ports).

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};

use cellguard::kinematics::{RobotModel, pose_to_ur};

struct Sim(Child);

impl Drop for Sim {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn start_sim(version: &str, q0: &[f64; 6]) -> Sim {
    let q0: Vec<String> = q0.iter().map(|x| x.to_string()).collect();
    let mut child = Command::new(env!("CARGO_BIN_EXE_cellguard"))
        .args([
            "sim-robot",
            "--model",
            "ur10",
            "--controller-version",
            version,
        ])
        .args(["--q0", &q0.join(",")])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn cellguard sim-robot");
    let stdout = child.stdout.take().expect("stdout");
    let mut line = String::new();
    BufReader::new(stdout)
        .read_line(&mut line)
        .expect("read ready line");
    assert!(
        line.starts_with("sim-robot ready"),
        "sim-robot did not start: {line:?}"
    );
    Sim(child)
}

fn run_client(expected_hz: f64) -> serde_json::Value {
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/interop/ur_rtde_interop.py"
    );
    let out = Command::new("python3")
        .args([script, "127.0.0.1", &expected_hz.to_string()])
        .output()
        .expect("run python3");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.code() != Some(2),
        "ur_rtde cannot be imported: run tests/install-deps.sh (pip install ur-rtde)\n{stderr}"
    );
    assert!(out.status.success(), "ur-rtde interop failed: {stderr}");
    serde_json::from_slice(&out.stdout).expect("script output is JSON")
}

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

#[test]
fn ur_rtde_reads_state_and_sets_the_slider_on_cb3_and_e_series() {
    let fk_model = RobotModel::by_name("ur10").unwrap();
    for (version, hz, q0) in [
        ("3.15.0.106818", 125.0, [0.1, -1.2, 1.1, -1.4, -1.5, 0.2]),
        ("5.11.0.108249", 500.0, [-0.3, -1.8, 1.6, -1.2, -1.57, 0.7]),
    ] {
        let sim = start_sim(version, &q0);
        let r = run_client(hz);
        assert_eq!(floats(&r["actual_q"]), q0, "{version}: actual_q");
        let fk = pose_to_ur(&fk_model.fk(&q0).tcp);
        let tcp = floats(&r["actual_tcp_pose"]);
        for i in 0..6 {
            assert!(
                (tcp[i] - fk[i]).abs() < 1e-12,
                "{version}: TCP pose {tcp:?} != FK {fk:?}"
            );
        }
        assert_eq!(r["speed_scaling"].as_f64(), Some(1.0), "{version}");
        assert_eq!(r["runtime_state"].as_u64(), Some(1), "{version}: STOPPED");
        assert_eq!(r["robot_mode"].as_i64(), Some(7), "{version}: RUNNING");
        assert_eq!(r["safety_mode"].as_i64(), Some(1), "{version}: NORMAL");
        assert_eq!(r["target_speed_fraction_before"].as_f64(), Some(1.0));
        assert_eq!(
            r["target_speed_fraction_after"].as_f64(),
            Some(0.3),
            "{version}: slider"
        );
        assert!(
            r["timestamp_advance_1s"].as_f64().unwrap() > 0.0,
            "{version}: data flows"
        );
        drop(sim);
    }
}
