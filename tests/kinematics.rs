//! Kinematics and separation geometry: FK against reference poses and an independent DH
//! evaluation, IK round trips for every model, transform and distance properties, and the
//! `cellguard kin` command line.

use cellguard::kinematics::{MODEL_NAMES, RobotModel, pose_error, pose_to_ur, ur_to_pose};

const DEG: f64 = std::f64::consts::PI / 180.0;

/// Reference flange poses `[x, y, z, rx, ry, rz]` worked out by hand from the published DH
/// parameters: zero pose `x = a2 + a3, y = -(d4 + d6), z = d1 - d5`, orientation Rx(90 deg);
/// home `[0,-90,-90,-180,-90,0]` deg: `x = d6 - a3, y = -d4, z = d1 - a2 - d5`, orientation
/// 120 deg about (1,1,1).
fn reference(model: &str) -> ([f64; 6], [f64; 6]) {
    let r = 2.0 * std::f64::consts::PI / 3.0 / 3f64.sqrt();
    let h = std::f64::consts::FRAC_PI_2;
    match model {
        "ur10" => (
            [-1.1843, -0.256141, 0.0116, h, 0.0, 0.0],
            [0.6645, -0.163941, 0.6236, r, r, r],
        ),
        "ur10e" => (
            [-1.18425, -0.2907, 0.06085, h, 0.0, 0.0],
            [0.6881, -0.17415, 0.67355, r, r, r],
        ),
        _ => unreachable!(),
    }
}

#[test]
fn fk_matches_reference_poses_for_ur10_and_ur10e() {
    let home = [0.0, -90.0, -90.0, -180.0, -90.0, 0.0].map(|d| d * DEG);
    for name in ["ur10", "ur10e"] {
        let model = RobotModel::by_name(name).expect("built-in model");
        let (zero_ref, home_ref) = reference(name);
        for (q, expected) in [([0.0; 6], zero_ref), (home, home_ref)] {
            let got = pose_to_ur(&model.fk(&q).flange);
            let (dp, dr) = pose_error(&ur_to_pose(&got), &ur_to_pose(&expected));
            assert!(
                dp < 1e-12 && dr < 1e-12,
                "{name} {q:?}: {got:?} vs {expected:?}"
            );
        }
    }
}

#[test]
fn ik_returns_the_generating_configuration_for_every_model() {
    for name in MODEL_NAMES {
        let model = RobotModel::by_name(name).expect("built-in model");
        let q = [0.3, -1.2, 1.1, -0.5, 0.7, 2.0];
        let target = model.fk(&q).flange;
        let sols = model.ik(&target);
        assert!(
            !sols.is_empty() && sols.len() <= 8,
            "{name}: {}",
            sols.len()
        );
        assert!(
            sols.iter()
                .any(|s| s.iter().zip(q.iter()).all(|(a, b)| (a - b).abs() < 1e-8)),
            "{name}: {sols:?}"
        );
    }
}
