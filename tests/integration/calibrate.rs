//! `cellguard calibrate` end to end: TCP positions from the UR10 model the simulator runs
//! (forward kinematics of a set of joint poses), the marker's camera-frame positions as a
//! bridge would report them in `calib` messages (the demo camera's pose, a few mm of noise),
//! through the binary; the printed `[cameras.pose]` must be the pose the data was made with,
//! and noisy data must be refused.

use std::process::Command;

use cellguard::kinematics::RobotModel;
use cellguard::perception::extrinsics::Extrinsics;

fn demo_pose() -> Extrinsics {
    Extrinsics::from_euler_xyz_deg([2.5, 1.0, 2.2], 113.429, -37.403, -165.254).unwrap()
}

/// Joint poses (degrees) a commissioning engineer might teach: spread over the reach.
const POSES_DEG: [[f64; 6]; 8] = [
    [0.0, -90.0, 90.0, -90.0, -90.0, 0.0],
    [40.0, -70.0, 80.0, -100.0, -90.0, 0.0],
    [-40.0, -110.0, 100.0, -80.0, -90.0, 0.0],
    [90.0, -60.0, 60.0, -90.0, -90.0, 0.0],
    [-90.0, -120.0, 110.0, -80.0, -90.0, 0.0],
    [150.0, -80.0, 120.0, -130.0, -90.0, 0.0],
    [-150.0, -50.0, 40.0, -80.0, -90.0, 0.0],
    [20.0, -130.0, 130.0, -90.0, -90.0, 0.0],
];

fn write_inputs(dir: &std::path::Path, noise_m: f64) -> (std::path::PathBuf, std::path::PathBuf) {
    let model = RobotModel::by_name("ur10").unwrap();
    let pose = demo_pose();
    let mut tcp = String::from("tcp_x,tcp_y,tcp_z\n");
    let mut markers = String::new();
    for (i, deg) in POSES_DEG.iter().enumerate() {
        let q = deg.map(f64::to_radians);
        let t = model.fk_flange(&q).translation.vector;
        tcp.push_str(&format!("{},{},{}\n", t.x, t.y, t.z));
        // The demo config's robot base is the world origin.
        let c = pose.to_camera([t.x, t.y, t.z]);
        let e = |k: usize| noise_m * (((i * 7 + k * 3) % 5) as f64 / 2.0 - 1.0);
        markers.push_str(&format!(
            "{{\"v\":1,\"type\":\"calib\",\"camera_id\":\"cam0\",\"seq\":{i},\"t_capture_ns\":1,\"units\":\"mm\",\"marker\":[{},{},{}]}}\n",
            (c[0] + e(0)) * 1000.0,
            (c[1] + e(1)) * 1000.0,
            (c[2] + e(2)) * 1000.0
        ));
        markers.push_str("{\"v\":1,\"type\":\"heartbeat\",\"camera_id\":\"cam0\",\"seq\":99}\n");
    }
    let (t, m) = (dir.join("tcp.csv"), dir.join("markers.ndjson"));
    std::fs::write(&t, tcp).unwrap();
    std::fs::write(&m, markers).unwrap();
    (t, m)
}

fn calibrate(dir: &std::path::Path, noise_m: f64) -> std::process::Output {
    let (tcp, markers) = write_inputs(dir, noise_m);
    Command::new(env!("CARGO_BIN_EXE_cellguard"))
        .arg("calibrate")
        .arg("--tcp")
        .arg(&tcp)
        .arg("--markers")
        .arg(&markers)
        .arg("--camera-id")
        .arg("cam0")
        .arg("--config")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/config/demo.toml"))
        .output()
        .unwrap()
}

#[test]
fn calibrate_recovers_the_camera_pose_from_tcp_and_marker_positions() {
    let dir = std::env::temp_dir().join(format!("cellguard-calibrate-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = calibrate(&dir, 0.002);
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("# 8 point pairs"), "{text}");
    assert!(text.contains("# RMS "), "{text}");
    // The block parses as the config's pose and maps camera points like the true pose.
    let block = &text[text.find("[cameras.pose]").expect("a pose block")..];
    let table: toml::Table = toml::from_str(block).unwrap();
    let p = &table["cameras"]["pose"];
    let f = |k: &str| p[k].as_float().unwrap();
    let q: Vec<f64> = p["quaternion_wxyz"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_float().unwrap())
        .collect();
    let solved =
        Extrinsics::from_quaternion_wxyz([f("x_m"), f("y_m"), f("z_m")], [q[0], q[1], q[2], q[3]])
            .unwrap();
    let truth = demo_pose();
    for c in [[0.0, 0.0, 2.0], [0.5, -0.3, 4.0]] {
        let (a, b) = (solved.to_world(c), truth.to_world(c));
        let err = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
        assert!(err < 0.01, "{err} m at {c:?}\n{text}");
    }

    // 25 mm of noise: refused with the reason, exit 64, and no block to paste.
    let out = calibrate(&dir, 0.025);
    assert_eq!(out.status.code(), Some(64));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(!text.contains("[cameras.pose]"), "{text}");
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("above the 10.0 mm limit"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let _ = std::fs::remove_dir_all(dir);
}

/// Eight consecutive free ports for sim-robot (dashboard .. RTDE, its control port), and one
/// elsewhere for calibrate's listener.
fn free_ports() -> (u16, u16) {
    for _ in 0..100 {
        let probe = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let base = probe.local_addr().unwrap().port() & !7;
        drop(probe);
        if base < 1024 {
            continue;
        }
        let held: Vec<_> = (base..base + 8)
            .map(|p| std::net::TcpListener::bind(("127.0.0.1", p)))
            .collect();
        if held.iter().all(Result::is_ok) {
            let other = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
            let listen = other.local_addr().unwrap().port();
            if !(base..base + 8).contains(&listen) {
                return (base, listen);
            }
        }
    }
    panic!("no free port range");
}

struct Kill(std::process::Child);
impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn calibrate_live_against_the_simulated_robot() {
    use std::io::Write as _;
    use std::time::{Duration, Instant};

    let (base, listen) = free_ports();
    let bin = env!("CARGO_BIN_EXE_cellguard");
    let _robot = Kill(
        Command::new(bin)
            .args(["sim-robot", "--port-base", &base.to_string()])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap(),
    );
    std::thread::sleep(Duration::from_millis(500));
    let calib = Command::new(bin)
        .args([
            "calibrate",
            "--robot",
            &format!("127.0.0.1:{}", base + 4),
            "--listen",
            &format!("127.0.0.1:{listen}"),
            "--camera-id",
            "cam0",
            "--poses",
            "6",
            "--config",
            concat!(env!("CARGO_MANIFEST_DIR"), "/config/demo.toml"),
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The bridge's side: connect once calibrate says it listens (probing the port earlier
    // could take it, or connect a socket to itself: it is in the ephemeral range).
    let mut calib = calib;
    let stderr = calib.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    let reader = std::thread::spawn(move || {
        use std::io::BufRead as _;
        let mut all = String::new();
        for line in std::io::BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
        {
            let _ = tx.send(line.clone());
            all.push_str(&line);
            all.push('\n');
        }
        all
    });
    let start = Instant::now();
    loop {
        let line = rx
            .recv_timeout(Duration::from_secs(10).saturating_sub(start.elapsed()))
            .expect("calibrate never said it listens");
        if line.contains("waiting for the bridge") {
            break;
        }
    }
    let mut bridge = std::net::TcpStream::connect(("127.0.0.1", listen)).unwrap();
    let model = RobotModel::by_name("ur10").unwrap();
    let pose = demo_pose();
    // Neighbouring joint poses, so that each move is short.
    let poses: [[f64; 6]; 6] = [
        [0.0, -90.0, 90.0, -90.0, -90.0, 0.0],
        [30.0, -80.0, 80.0, -100.0, -90.0, 0.0],
        [60.0, -60.0, 60.0, -90.0, -90.0, 0.0],
        [30.0, -110.0, 110.0, -80.0, -90.0, 0.0],
        [0.0, -120.0, 100.0, -80.0, -90.0, 0.0],
        [-30.0, -70.0, 120.0, -120.0, -90.0, 0.0],
    ];
    let mut seq = 0;
    // Everything calibrate said so far (the reader thread forwards its stderr lines).
    let mut said = String::new();
    for (i, deg) in poses.into_iter().enumerate() {
        let q = deg.map(f64::to_radians);
        let program = format!(
            "def calib_pose():\n  movej([{}], a=8.0, v=3.0)\nend\n",
            q.map(|v| format!("{v:.6}")).join(", ")
        );
        let mut script = std::net::TcpStream::connect(("127.0.0.1", base + 2)).unwrap();
        script.write_all(program.as_bytes()).unwrap();
        drop(script);
        // The bridge reports the marker ten times a second until calibrate has taken this
        // pose (it takes one once the robot is at rest at the new pose). Waiting for its word
        // instead of a fixed number of reports: on a loaded machine the move can outlast any
        // fixed count, and calibrate would then wait for a sixth pose forever.
        let t = model.fk_flange(&q).translation.vector;
        let c = pose.to_camera([t.x, t.y, t.z]);
        let taken = format!("calibrate: pose {} ", i + 1);
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            seq += 1;
            let line = format!(
                "{{\"v\":1,\"type\":\"calib\",\"camera_id\":\"cam0\",\"seq\":{seq},\"t_capture_ns\":1,\"marker\":[{},{},{}]}}\n",
                c[0], c[1], c[2]
            );
            let _ = bridge.write_all(line.as_bytes());
            std::thread::sleep(Duration::from_millis(100));
            let mut done = false;
            while let Ok(l) = rx.try_recv() {
                done |= l.starts_with(&taken);
                said.push_str(&l);
                said.push('\n');
            }
            if done {
                break;
            }
            if Instant::now() > deadline {
                let _ = calib.kill();
                panic!("calibrate never took pose {}; it said:\n{said}", i + 1);
            }
        }
    }
    let out = calib.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = reader.join().unwrap();
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains("# 6 point pairs"), "{stdout}\n{stderr}");
    let block = &stdout[stdout.find("[cameras.pose]").expect("a pose block")..];
    let table: toml::Table = toml::from_str(block).unwrap();
    let p = &table["cameras"]["pose"];
    for (k, want) in [("x_m", 2.5), ("y_m", 1.0), ("z_m", 2.2)] {
        let got = p[k].as_float().unwrap();
        assert!((got - want).abs() < 0.01, "{k} {got}\n{stdout}\n{stderr}");
    }
}
