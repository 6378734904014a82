//! Criterion benchmarks for kinematics and separation geometry (targets in issue 2: FK <= 1 us,
//! IK <= 5 us, 1 body <= 20 us, 6 bodies <= 100 us). Figures go to `docs/benchmarks.md`.

use std::hint::black_box;

use cellguard::core::{Body, Joint, JointSet};
use cellguard::geometry::{
    BodyCapsules, HumanModel, RobotGeometry, body_capsules, min_separation, points_separation,
    robot_capsules,
};
use cellguard::kinematics::RobotModel;
use criterion::{Criterion, criterion_group, criterion_main};

/// A Kinect v2 body (25 joints) around `(x, y)`; the exact shape does not matter for timing.
fn body(id: u64, x: f64, y: f64) -> Body {
    Body {
        id,
        joints: (0..25)
            .map(|i| {
                let f = i as f64;
                Some(Joint {
                    position: [x + 0.02 * (f % 5.0), y + 0.1 * ((f * 0.7).sin()), 0.05 * f],
                    confidence: if i % 7 == 0 { 0.3 } else { 1.0 },
                })
            })
            .collect(),
    }
}

fn bench(c: &mut Criterion) {
    let model = RobotModel::by_name("ur10").expect("ur10");
    let geometry = RobotGeometry::example_ur10();
    let human = HumanModel::example();
    let q = [0.3, -1.2, 1.1, -0.5, 0.7, 2.0];
    let target = model.fk(&q).flange;

    c.bench_function("fk_all_frames_ur10", |b| b.iter(|| model.fk(black_box(&q))));
    c.bench_function("ik_ur10_8_solutions", |b| {
        b.iter(|| model.ik(black_box(&target)))
    });
    c.bench_function("robot_capsules_ur10", |b| {
        b.iter(|| robot_capsules(&model, &geometry, black_box(&q)))
    });

    let robot = robot_capsules(&model, &geometry, &q);
    let bodies: Vec<Body> = (0..6)
        .map(|i| body(i, 1.0 + 0.4 * i as f64, -1.0 + 0.3 * i as f64))
        .collect();
    for n in [1usize, 6] {
        // Per camera frame: build every body's capsules, then the minimum over all pairs.
        c.bench_function(&format!("min_separation_{n}_bodies_kinect25"), |b| {
            b.iter(|| {
                let caps: Vec<BodyCapsules> = bodies[..n]
                    .iter()
                    .map(|body| body_capsules(&human, JointSet::KinectV2_25, body))
                    .collect();
                min_separation(black_box(&robot), &caps)
            })
        });
    }

    let points: Vec<[f32; 3]> = (0..10_000)
        .map(|i| {
            let f = i as f32;
            [1.0 + (f * 0.37).sin(), (f * 0.11).cos(), 0.0002 * f]
        })
        .collect();
    c.bench_function("points_separation_10k_points", |b| {
        b.iter(|| points_separation(black_box(&robot), black_box(&points)))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
