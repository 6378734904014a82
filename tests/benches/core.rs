//! Criterion benchmark of one full safety-core step for a skeleton observation (issue 3 target:
//! p99 <= 50 us with 1 and 6 bodies): `handle_input(Camera)` (plausibility, body capsules,
//! fusion, separation law, pose rule, state and speed) plus draining the outputs. Besides
//! criterion's estimate, each bench prints the p50 / p99 / max of individually timed steps.
//! Figures go to `docs/benchmarks.md`.

use std::cell::RefCell;
use std::hint::black_box;
use std::io::Write as _;
use std::time::{Duration, Instant};

use cellguard::core::config::{self, SafetyConfigRaw};
use cellguard::core::{
    Body, CameraObservation, CameraRequirement, Controller, CoreConfig, Input, Joint, JointSet,
    RobotStatus, Time,
};
use cellguard::geometry::{GeometryConfig, HumanModel, RobotGeometry};
use cellguard::kinematics::RobotModel;
use criterion::{Criterion, criterion_group, criterion_main};

const ZONES: &str = r#"
law = "zones"
resume_hysteresis_m = 0.1
resume_delay_ms = 1000
speed_ramp_per_s = 0.5
min_speed_fraction = 0.05
stop_deceleration_rad_s2 = 3.0
robot_state_timeout_ms = 100000000
max_human_speed_mps = 5.0
[zones]
stop_distance_m = 0.5
slow_distance_m = 3.0
[iso15066]
human_speed_mps = 1.6
reaction_time_ms = 250
intrusion_distance_m = 0.1
human_uncertainty_m = 0.05
robot_uncertainty_m = 0.02
assumed_robot_speed_mps = 0.0
robot_acceleration_mps2 = 2.0
stopping = "deceleration"
stopping_deceleration_mps2 = 2.0
[pose_stop]
enabled = true
hand_above_head_margin_m = 0.1
hold_time_ms = 300
[restart]
daemon_start = "auto"
monitored_stop = "auto"
pose_stop = "manual"
camera_fault = "auto"
robot_fault = "auto"
implausible_data = "manual"
stop_not_effective = "manual"
"#;

fn core_config(law: &str) -> CoreConfig {
    let text = ZONES.replace("law = \"zones\"", &format!("law = \"{law}\""));
    let raw: SafetyConfigRaw = toml::from_str(&text).expect("toml");
    let mut problems = Vec::new();
    let safety = config::validate(&raw, "safety", &mut problems).expect("valid");
    CoreConfig::compose(
        safety,
        RobotModel::by_name("ur10").expect("ur10"),
        &GeometryConfig {
            robot: RobotGeometry::example_ur10(),
            human: HumanModel::example(),
        },
        vec![CameraRequirement {
            id: "cam0".into(),
            required: true,
            timeout: Duration::from_secs(100_000),
            view: None,
            clears_ghosts: false,
        }],
        Some(0.05),
    )
}

/// A standing Kinect v2 person around `(x, y)`, head (joint 3) on top, hands down.
fn body(id: u64, x: f64, y: f64) -> Body {
    let mut joints: Vec<Option<Joint>> = (0..25)
        .map(|i| {
            let f = i as f64;
            Some(Joint {
                position: [x + 0.02 * (f % 5.0), y + 0.1 * (f * 0.7).sin(), 0.06 * f],
                confidence: 1.0,
            })
        })
        .collect();
    joints[3] = Some(Joint {
        position: [x, y, 1.75],
        confidence: 1.0,
    });
    Body { id, joints }
}

/// One step with `n_bodies` tracked bodies and `n_ghosts` persons the tracker lost (issue 12:
/// 6 + 6 under the ISO law, p99 <= 50 us). Ghosts are made by one frame with every body
/// followed by frames without the lost ones; the timed steps then advance 1 us each, so the
/// ghosts' reach stays within what a real loss of a second or so gives.
fn bench_step(c: &mut Criterion, law: &str, n_bodies: usize, n_ghosts: usize) {
    let name = if n_ghosts == 0 {
        format!("core_step_{law}_{n_bodies}_bodies")
    } else {
        format!("core_step_{law}_{n_bodies}_bodies_{n_ghosts}_ghosts")
    };
    let mut core = Controller::new(core_config(law), Time::ZERO);
    core.handle_input(
        Time::from_millis(1),
        Input::RobotStatus(RobotStatus {
            q: [0.3, -1.2, 1.1, -0.5, 0.7, 2.0],
            qd: [0.5, 0.2, -0.3, 0.1, 0.0, 0.0],
            tcp_pose: [0.0; 6],
            speed_scaling: 1.0,
            target_speed_fraction: 1.0,
            robot_mode: 7,
            safety_mode: 1,
            runtime_state: 2,
            controller_time_s: 0.0,
            reset_input: None,
        }),
    );
    // People on a ring 1.5 - 2.5 m from the base: inside the slow zone, so the law works.
    let bodies: Vec<Body> = (0..n_bodies)
        .map(|i| {
            let a = i as f64 * 1.047;
            let r = 1.5 + 0.2 * i as f64;
            body(i as u64 + 1, r * a.cos(), r * a.sin())
        })
        .collect();
    let mut seq = 0u64;
    if n_ghosts > 0 {
        // The lost ones: on the same ring, between the tracked ones.
        let mut all = bodies.clone();
        all.extend((0..n_ghosts).map(|i| {
            let a = i as f64 * 1.047 + 0.52;
            let r = 1.6 + 0.2 * i as f64;
            body(100 + i as u64, r * a.cos(), r * a.sin())
        }));
        for frame in [all, bodies.clone()] {
            seq += 1;
            let now = Time::from_millis(2);
            core.handle_input(
                now,
                Input::Camera(CameraObservation {
                    camera_id: "cam0".into(),
                    epoch: 0,
                    seq,
                    t_capture: now,
                    joint_set: JointSet::KinectV2_25,
                    bodies: frame,
                }),
            );
        }
        while core.poll_output().is_some() {}
        assert_eq!(core.snapshot().ghosts.len(), n_ghosts, "ghosts made");
    }
    let tick = if n_ghosts == 0 { 1_000_000 } else { 1_000 };
    let samples: RefCell<Vec<Duration>> = RefCell::new(Vec::new());
    let mut step = |core: &mut Controller| {
        seq += 1;
        let now = Time::from_nanos(10_000_000 + seq * tick);
        let obs = CameraObservation {
            camera_id: "cam0".into(),
            epoch: 0,
            seq,
            t_capture: now,
            joint_set: JointSet::KinectV2_25,
            bodies: bodies.clone(),
        };
        let t0 = Instant::now();
        core.handle_input(now, Input::Camera(obs));
        while let Some(o) = core.poll_output() {
            black_box(o);
        }
        t0.elapsed()
    };
    c.bench_function(&name, |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                let d = step(&mut core);
                samples.borrow_mut().push(d);
                total += d;
            }
            total
        })
    });
    let mut s = samples.into_inner();
    s.sort_unstable();
    if !s.is_empty() {
        let q = |p: f64| s[((s.len() - 1) as f64 * p) as usize];
        writeln!(
            std::io::stderr().lock(),
            "{name}: {} steps, p50 {:?}, p99 {:?}, max {:?} (state {})",
            s.len(),
            q(0.5),
            q(0.99),
            s[s.len() - 1],
            core.state().name()
        )
        .ok();
    }
}

fn bench(c: &mut Criterion) {
    for law in ["zones", "iso15066"] {
        for n in [1, 6] {
            bench_step(c, law, n, 0);
        }
    }
    bench_step(c, "iso15066", 6, 6);
}

criterion_group!(benches, bench);
criterion_main!(benches);
