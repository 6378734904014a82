//! Kinematics and separation geometry: FK against reference poses and an independent DH
//! evaluation, IK round trips for every model (random and near-singular poses), transform and
//! distance properties (against parry3d and brute force), body capsules, config validation and
//! the `cellguard kin` command line.

use std::f64::consts::{FRAC_PI_2, PI};
use std::process::Command;

use cellguard::config::ConfigProblem;
use cellguard::core::{Body, Joint, JointSet};
use cellguard::geometry::{
    self, BodyCapsules, GeometryConfig, GeometryConfigRaw, HumanModel, LinkCapsule, RobotCapsules,
    RobotGeometry, RobotLink, body_capsules, closest_points_segments, min_separation,
    points_separation, robot_capsules,
};
use cellguard::kinematics::{
    DhParams, JointLimits, MODEL_NAMES, RobotModel, euler_xyz_intrinsic, pose_error, pose_to_ur,
    quaternion_wxyz, to_euler_xyz_intrinsic, to_quaternion_wxyz, ur_to_pose, wrap_angle,
};
use nalgebra::{Isometry3, Matrix4, Point3, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;

const DEG: f64 = PI / 180.0;

// ---------------------------------------------------------------------------------------------
// Helpers

/// A small deterministic generator (xorshift64*) so the bulk round trips are reproducible.
struct Rng(u64);

impl Rng {
    fn next_f64(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let x = self.0.wrapping_mul(0x2545_F491_4F6C_DD1D);
        (x >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in `(-pi, pi]`-ish.
    fn angle(&mut self) -> f64 {
        (self.next_f64() * 2.0 - 1.0) * PI
    }

    fn q(&mut self) -> [f64; 6] {
        [(); 6].map(|_| self.angle())
    }
}

/// The DH chain evaluated independently: plain 4x4 matrices of thesis eq. 3.1, multiplied.
fn dh_matrices(dh: &DhParams, q: &[f64; 6]) -> [Matrix4<f64>; 6] {
    let mut out = [Matrix4::identity(); 6];
    let mut acc = Matrix4::identity();
    for i in 0..6 {
        let (st, ct) = q[i].sin_cos();
        let (sa, ca) = dh.alpha[i].sin_cos();
        let a = dh.a[i];
        #[rustfmt::skip]
        let t = Matrix4::new(
            ct, -st * ca,  st * sa, a * ct,
            st,  ct * ca, -ct * sa, a * st,
            0.0,      sa,       ca, dh.d[i],
            0.0,     0.0,      0.0, 1.0,
        );
        acc *= t;
        out[i] = acc;
    }
    out
}

/// Position error and rotation error (rad) between a matrix and an isometry, from the matrices.
fn matrix_error(m: &Matrix4<f64>, iso: &Isometry3<f64>) -> (f64, f64) {
    let h = iso.to_homogeneous();
    let dp = (m.fixed_view::<3, 1>(0, 3) - h.fixed_view::<3, 1>(0, 3)).norm();
    let r = m.fixed_view::<3, 3>(0, 0).transpose() * h.fixed_view::<3, 3>(0, 0);
    // |R - I|_F = 2 sqrt(2) sin(theta / 2) for a rotation by theta.
    let f = (r - nalgebra::Matrix3::identity()).norm();
    let theta = 2.0 * (f / (2.0 * 2f64.sqrt())).min(1.0).asin();
    (dp, theta)
}

fn same_q(a: &[f64; 6], b: &[f64; 6], tol: f64) -> bool {
    a.iter()
        .zip(b.iter())
        .all(|(x, y)| wrap_angle(x - y).abs() < tol)
}

/// Checks every IK solution against the independent DH product; returns the solutions.
fn check_ik(model: &RobotModel, target: &Isometry3<f64>, label: &str) -> Vec<[f64; 6]> {
    let sols = model.ik(target);
    assert!(sols.len() <= 8, "{label}: {} solutions", sols.len());
    for s in &sols {
        assert!(
            s.iter().all(|v| v.is_finite() && *v > -PI && *v <= PI),
            "{label}: {s:?}"
        );
        let m = dh_matrices(model.dh(), s)[5];
        let (dp, dr) = matrix_error(&m, target);
        assert!(
            dp <= 1e-8 && dr <= 1e-8,
            "{label}: {s:?} off by {dp} m, {dr} rad"
        );
    }
    sols
}

fn model(name: &str) -> RobotModel {
    RobotModel::by_name(name).expect("built-in model")
}

// ---------------------------------------------------------------------------------------------
// Forward kinematics

/// Reference flange poses `[x, y, z, rx, ry, rz]` worked out by hand from the published DH
/// parameters: zero pose `x = a2 + a3, y = -(d4 + d6), z = d1 - d5`, orientation Rx(90 deg);
/// home `[0,-90,-90,-180,-90,0]` deg: `x = d6 - a3, y = -d4, z = d1 - a2 - d5`, orientation
/// 120 deg about (1,1,1).
fn reference(model: &str) -> ([f64; 6], [f64; 6]) {
    let r = 2.0 * PI / 3.0 / 3f64.sqrt();
    match model {
        "ur10" => (
            [-1.1843, -0.256141, 0.0116, FRAC_PI_2, 0.0, 0.0],
            [0.6645, -0.163941, 0.6236, r, r, r],
        ),
        "ur10e" => (
            [-1.18425, -0.2907, 0.06085, FRAC_PI_2, 0.0, 0.0],
            [0.6881, -0.17415, 0.67355, r, r, r],
        ),
        _ => unreachable!(),
    }
}

#[test]
fn fk_matches_reference_poses_for_ur10_and_ur10e() {
    let home = [0.0, -90.0, -90.0, -180.0, -90.0, 0.0].map(|d| d * DEG);
    for name in ["ur10", "ur10e"] {
        let m = model(name);
        let (zero_ref, home_ref) = reference(name);
        for (q, expected) in [([0.0; 6], zero_ref), (home, home_ref)] {
            let got = pose_to_ur(&m.fk(&q).flange);
            let (dp, dr) = pose_error(&ur_to_pose(&got), &ur_to_pose(&expected));
            assert!(
                dp < 1e-12 && dr < 1e-12,
                "{name} {q:?}: {got:?} vs {expected:?}"
            );
        }
    }
    // The upright pose [0,-90,0,-90,0,0] deg of a UR10: z = d1 - a2 - a3 + d5 = 1.4273 m.
    let up = [0.0, -90.0, 0.0, -90.0, 0.0, 0.0].map(|d| d * DEG);
    let p = pose_to_ur(&model("ur10").fk(&up).flange);
    assert!(
        (p[0]).abs() < 1e-12 && (p[1] + 0.256141).abs() < 1e-12 && (p[2] - 1.4273).abs() < 1e-12
    );
}

#[test]
fn published_dh_values_are_exact() {
    let ur10 = model("ur10");
    assert_eq!(ur10.dh().d, [0.1273, 0.0, 0.0, 0.163941, 0.1157, 0.0922]);
    assert_eq!(ur10.dh().a, [0.0, -0.612, -0.5723, 0.0, 0.0, 0.0]);
    let ur16e = model("UR16e");
    assert_eq!(ur16e.name(), "ur16e");
    assert_eq!(ur16e.dh().a[1], -0.4784);
    assert!((ur10.max_joint_speed()[0] - 120.0 * DEG).abs() < 1e-15);
    assert!(model("ur3").joint_limits().upper[5].is_infinite());
    assert!((ur10.joint_limits().upper[0] - 2.0 * PI).abs() < 1e-15);
    assert!(RobotModel::by_name("ur20").is_none());
}

#[test]
fn fk_equals_an_independent_dh_matrix_product_for_every_frame_and_model() {
    let mut rng = Rng(0x1234_5678_9abc_def1);
    for name in MODEL_NAMES {
        let m = model(name);
        for _ in 0..500 {
            let q = rng.q();
            let fk = m.fk(&q);
            let reference = dh_matrices(m.dh(), &q);
            for (i, frame) in fk.frames.iter().enumerate() {
                let (dp, dr) = matrix_error(&reference[i], frame);
                assert!(dp < 1e-12 && dr < 1e-12, "{name} frame {i}: {dp} {dr}");
            }
            assert_eq!(fk.flange, fk.frames[5]);
            assert_eq!(fk.tcp, fk.flange);
        }
    }
}

#[test]
fn tcp_offset_is_applied_on_the_flange() {
    let tcp = Isometry3::from_parts(
        Translation3::new(0.0, 0.0, 0.2),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3),
    );
    let m = model("ur5e").with_tcp(tcp);
    let q = [0.1, -1.0, 1.2, -0.3, 1.4, 0.2];
    let fk = m.fk(&q);
    let (dp, dr) = pose_error(&fk.tcp, &(fk.flange * tcp));
    assert!(dp < 1e-15 && dr < 1e-15);
    let tip = fk.flange * Point3::new(0.0, 0.0, 0.2);
    assert!((Point3::from(fk.tcp.translation.vector) - tip).norm() < 1e-15);
    // IK for the TCP finds the flange solutions.
    let sols = m.ik_tcp(&fk.tcp);
    assert!(sols.iter().any(|s| same_q(s, &q, 1e-8)), "{sols:?}");
}

#[test]
fn custom_dh_is_validated() {
    let ur10 = model("ur10");
    let limits = *ur10.joint_limits();
    let speeds = *ur10.max_joint_speed();
    let ok = RobotModel::from_dh("mine", *ur10.dh(), limits, speeds).expect("ur10 DH is valid");
    assert_eq!(ok.fk(&[0.4; 6]), ur10.fk(&[0.4; 6]));
    let mut bad = *ur10.dh();
    bad.alpha[1] = 0.1;
    assert!(RobotModel::from_dh("bad", bad, limits, speeds).is_err());
    let mut bad = *ur10.dh();
    bad.d[5] = f64::NAN;
    assert!(RobotModel::from_dh("bad", bad, limits, speeds).is_err());
    let mut bad = *ur10.dh();
    bad.a[4] = 0.01;
    assert!(RobotModel::from_dh("bad", bad, limits, speeds).is_err());
    let inverted = JointLimits {
        lower: limits.upper,
        upper: limits.lower,
    };
    assert!(RobotModel::from_dh("bad", *ur10.dh(), inverted, speeds).is_err());
    assert!(RobotModel::from_dh("bad", *ur10.dh(), limits, [0.0; 6]).is_err());
}

// ---------------------------------------------------------------------------------------------
// Inverse kinematics

#[test]
fn ik_round_trips_thousands_of_random_poses_for_every_model() {
    let mut rng = Rng(0x0dd_ba11_cafe_f00d);
    for name in MODEL_NAMES {
        let m = model(name);
        let mut total = 0;
        for n in 0..2000 {
            let q = rng.q();
            let target = m.fk(&q).flange;
            let sols = check_ik(&m, &target, &format!("{name} #{n}"));
            assert!(
                sols.iter().any(|s| same_q(s, &q, 1e-7)),
                "{name} #{n}: generating {q:?} not among {sols:?}"
            );
            total += sols.len();
        }
        // Most random poses have all 8 solutions; far fewer means a lost branch.
        assert!(
            total > 2000 * 6,
            "{name}: only {total} solutions in 2000 poses"
        );
    }
}

/// Joint angles whose wrist centre lies exactly on the shoulder-singular cylinder (its
/// in-plane coordinate in frame 1 is 0), found by bisection over the shoulder angle.
fn shoulder_singular(m: &RobotModel, mut q: [f64; 6]) -> Option<[f64; 6]> {
    let x = |q2: f64| {
        let mut qq = q;
        qq[1] = q2;
        let fk = m.fk(&qq);
        (fk.frames[0].inverse() * Point3::from(fk.frames[4].translation.vector)).x
    };
    let (mut lo, mut hi) = (-PI, 0.0);
    // Find a sign change on a coarse grid first.
    let mut found = false;
    for k in 0..64 {
        let a = -PI + PI * k as f64 / 64.0;
        let b = a + PI / 64.0;
        if x(a) * x(b) < 0.0 {
            (lo, hi) = (a, b);
            found = true;
            break;
        }
    }
    if !found {
        return None;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if x(lo) * x(mid) <= 0.0 {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    q[1] = 0.5 * (lo + hi);
    Some(q)
}

#[test]
fn ik_near_singularities_returns_fewer_solutions_never_garbage() {
    for name in MODEL_NAMES {
        let m = model(name);
        let base = [0.4, -1.1, 1.3, -0.7, 0.9, 0.5];
        let mut cases = Vec::new();
        // Wrist singularity (joints 4 and 6 aligned) and its neighbourhood.
        for q5 in [0.0, PI, 1e-13, -1e-10, 1e-7, -1e-5, PI - 1e-9] {
            let mut q = base;
            q[4] = q5;
            cases.push((format!("q5={q5:e}"), q));
        }
        // Elbow singularity (arm stretched) and its neighbourhood.
        for q3 in [0.0, 1e-12, -1e-9, 1e-6, PI] {
            let mut q = base;
            q[2] = q3;
            cases.push((format!("q3={q3:e}"), q));
        }
        // Shoulder singularity: wrist centre on the cylinder of radius d4 about the base axis.
        let q = shoulder_singular(&m, base).expect("a shoulder-singular configuration exists");
        let fk = m.fk(&q);
        let wc = fk.frames[0].inverse() * Point3::from(fk.frames[4].translation.vector);
        assert!(wc.x.abs() < 1e-12, "{name}: not singular, x = {}", wc.x);
        cases.push(("shoulder".into(), q));
        // Everything at once.
        cases.push(("all".into(), [0.0, -FRAC_PI_2, 0.0, -FRAC_PI_2, 0.0, 0.0]));
        for (label, q) in cases {
            let target = m.fk(&q).flange;
            let sols = check_ik(&m, &target, &format!("{name} {label}"));
            assert!(
                !sols.is_empty(),
                "{name} {label}: reachable pose without solution"
            );
            // Away from the exact wrist singularity the generating q must be found.
            if q[4].sin().abs() > 1e-6 {
                assert!(
                    sols.iter().any(|s| same_q(s, &q, 1e-6)),
                    "{name} {label}: {q:?} not among {sols:?}"
                );
            }
        }
    }
}

#[test]
fn ik_of_unreachable_or_non_finite_poses_is_empty() {
    let m = model("ur10");
    let far = Isometry3::translation(3.0, 0.0, 0.5);
    assert!(m.ik(&far).is_empty());
    let nan = Isometry3::translation(f64::NAN, 0.0, 0.5);
    assert!(m.ik(&nan).is_empty());
    // Wrist centre inside the d4 cylinder around the base axis: unreachable.
    let inside = Isometry3::translation(0.0, 0.0, 0.5);
    let sols = m.ik(&inside);
    assert!(sols.is_empty(), "{sols:?}");
}

// ---------------------------------------------------------------------------------------------
// Transforms

fn arb_pose() -> impl Strategy<Value = Isometry3<f64>> {
    (
        prop::array::uniform3(-5.0f64..5.0),
        prop::array::uniform3(-1.0f64..1.0),
        0.0f64..PI,
    )
        .prop_map(|(t, axis, angle)| {
            let axis = Vector3::from(axis);
            let axis = if axis.norm() < 1e-3 {
                Vector3::z_axis()
            } else {
                nalgebra::Unit::new_normalize(axis)
            };
            Isometry3::from_parts(
                Translation3::from(Vector3::from(t)),
                UnitQuaternion::from_axis_angle(&axis, angle),
            )
        })
}

proptest! {
    #[test]
    fn compose_and_inverse_are_consistent(a in arb_pose(), b in arb_pose()) {
        let ab = a * b;
        let (dp, dr) = pose_error(&(ab * b.inverse()), &a);
        prop_assert!(dp < 1e-12 && dr < 1e-12);
        let (dp, dr) = pose_error(&ab.inverse(), &(b.inverse() * a.inverse()));
        prop_assert!(dp < 1e-12 && dr < 1e-12);
        // The matrix of a composition is the product of the matrices.
        let m = a.to_homogeneous() * b.to_homogeneous();
        prop_assert!((m - ab.to_homogeneous()).norm() < 1e-12);
    }

    #[test]
    fn ur_pose_round_trips(a in arb_pose()) {
        let p = pose_to_ur(&a);
        let angle = Vector3::new(p[3], p[4], p[5]).norm();
        prop_assert!(angle <= PI + 1e-12);
        let (dp, dr) = pose_error(&ur_to_pose(&p), &a);
        prop_assert!(dp < 1e-12 && dr < 1e-12, "{} {}", dp, dr);
    }

    #[test]
    fn euler_xyz_intrinsic_is_rx_ry_rz_and_round_trips(
        a in -PI..PI, b in -1.5f64..1.5, g in -PI..PI, t in prop::array::uniform3(-3.0f64..3.0)
    ) {
        let pose = euler_xyz_intrinsic(t[0], t[1], t[2], a, b, g);
        let (sa, ca) = a.sin_cos();
        let (sb, cb) = b.sin_cos();
        let (sg, cg) = g.sin_cos();
        let rx = nalgebra::Matrix3::new(1.0, 0.0, 0.0, 0.0, ca, -sa, 0.0, sa, ca);
        let ry = nalgebra::Matrix3::new(cb, 0.0, sb, 0.0, 1.0, 0.0, -sb, 0.0, cb);
        let rz = nalgebra::Matrix3::new(cg, -sg, 0.0, sg, cg, 0.0, 0.0, 0.0, 1.0);
        let r = pose.rotation.to_rotation_matrix();
        prop_assert!((r.matrix() - rx * ry * rz).norm() < 1e-12);
        prop_assert!((pose.translation.vector - Vector3::from(t)).norm() < 1e-15);
        let back = to_euler_xyz_intrinsic(&pose.rotation);
        let again = euler_xyz_intrinsic(0.0, 0.0, 0.0, back[0], back[1], back[2]);
        let (_, dr) = pose_error(&again, &Isometry3::from_parts(Translation3::identity(), pose.rotation));
        prop_assert!(dr < 1e-9);
    }

    #[test]
    fn quaternion_wxyz_round_trips(a in arb_pose(), scale in 0.1f64..10.0) {
        let w = to_quaternion_wxyz(&a.rotation);
        prop_assert!(w[0] >= 0.0);
        let q = quaternion_wxyz(w.map(|c| c * scale)).expect("finite, non-zero");
        prop_assert!(q.angle_to(&a.rotation) < 1e-9);
    }
}

#[test]
fn thesis_transformation_example_4_8() {
    // Rz(90 deg) and translation (-7, 3, 4) map (2, 3, 4) to (-10, 5, 8).
    let t = euler_xyz_intrinsic(-7.0, 3.0, 4.0, 0.0, 0.0, FRAC_PI_2);
    let p = t * Point3::new(2.0, 3.0, 4.0);
    assert!((p - Point3::new(-10.0, 5.0, 8.0)).norm() < 1e-12);
    assert!(quaternion_wxyz([0.0; 4]).is_none());
    assert!(quaternion_wxyz([f64::NAN, 0.0, 0.0, 1.0]).is_none());
}

#[test]
fn tiny_and_half_turn_rotation_vectors_keep_precision() {
    for angle in [1e-12, 1e-9, 1e-6, PI - 1e-9, PI] {
        let q = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), angle);
        let p = pose_to_ur(&Isometry3::from_parts(Translation3::identity(), q));
        assert!(
            (p[4] - angle).abs() <= 1e-15 * angle.max(1.0) * 4.0,
            "{angle}: {p:?}"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Distances

fn arb_point() -> impl Strategy<Value = [f64; 3]> {
    prop::array::uniform3(-1.0f64..1.0)
}

/// Brute force: the minimum over sampled pairs of points on the two segments.
fn brute_segments(p1: [f64; 3], q1: [f64; 3], p2: [f64; 3], q2: [f64; 3], n: usize) -> f64 {
    let at = |p: [f64; 3], q: [f64; 3], t: f64| [0, 1, 2].map(|k| p[k] + t * (q[k] - p[k]));
    let mut best = f64::INFINITY;
    for i in 0..=n {
        let a = at(p1, q1, i as f64 / n as f64);
        for j in 0..=n {
            let b = at(p2, q2, j as f64 / n as f64);
            let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
            best = best.min(d);
        }
    }
    best
}

fn len(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn on_segment(p: [f64; 3], q: [f64; 3], x: [f64; 3]) -> bool {
    // x is on segment pq when |px| + |xq| = |pq|.
    (len(p, x) + len(x, q) - len(p, q)).abs() < 1e-9
}

proptest! {
    #[test]
    fn segment_distance_is_symmetric_non_negative_and_matches_brute_force(
        p1 in arb_point(), q1 in arb_point(), p2 in arb_point(), q2 in arb_point()
    ) {
        let (c1, c2, d2) = closest_points_segments(p1, q1, p2, q2);
        let (e2, e1, d2r) = closest_points_segments(p2, q2, p1, q1);
        prop_assert!(d2 >= 0.0);
        prop_assert!((d2.sqrt() - d2r.sqrt()).abs() < 1e-12);
        prop_assert!(on_segment(p1, q1, c1) && on_segment(p2, q2, c2));
        prop_assert!(on_segment(p1, q1, e1) && on_segment(p2, q2, e2));
        prop_assert!((len(c1, c2) - d2.sqrt()).abs() < 1e-12);
        let n = 60;
        let brute = brute_segments(p1, q1, p2, q2, n);
        // Sampling can only overestimate, by at most half a sample step on each segment.
        let step = (len(p1, q1) + len(p2, q2)) / n as f64;
        prop_assert!(brute >= d2.sqrt() - 1e-12, "brute {} < exact {}", brute, d2.sqrt());
        prop_assert!(brute <= d2.sqrt() + step, "brute {} vs exact {}", brute, d2.sqrt());
    }

    #[test]
    fn capsule_distance_matches_parry3d(
        p1 in arb_point(), q1 in arb_point(), p2 in arb_point(), q2 in arb_point(),
        r1 in 0.0f64..0.3, r2 in 0.0f64..0.3
    ) {
        let link = LinkCapsule { link: RobotLink::Forearm, a: p1, b: q1, radius: r1 };
        let robot = RobotCapsules { links: vec![link] };
        let body = one_part_body(p2, q2, r2);
        let ours = min_separation(&robot, std::slice::from_ref(&body)).expect("one pair");
        let id = geometry::parry::identity();
        // parry's closed-form segment distance (f32) plus the radii: agrees to f32 precision.
        let axes = parry3d::query::distance(
            &id,
            &geometry::parry::link_segment(&link),
            &id,
            &geometry::parry::part_segment(&body.parts[0]),
        )
        .expect("segment-segment is supported")
        .distance;
        let theirs = (f64::from(axes) - r1 - r2).max(0.0);
        prop_assert!((ours.distance_m - theirs).abs() < 1e-5,
            "ours {} parry segments {}", ours.distance_m, theirs);
        prop_assert!(ours.distance_m >= 0.0);
        if ours.distance_m > 1e-9 {
            // Witnesses on both surfaces, as far apart as the distance.
            prop_assert!(link.signed_distance(ours.robot_point).abs() < 1e-9);
            let part = LinkCapsule { link: RobotLink::Tool, a: p2, b: q2, radius: r2 };
            prop_assert!(part.signed_distance(ours.human_point).abs() < 1e-9);
            prop_assert!((len(ours.robot_point, ours.human_point) - ours.distance_m).abs() < 1e-9);
        }
    }

    #[test]
    fn points_separation_matches_brute_force(
        pts in prop::collection::vec(prop::array::uniform3(-2.0f32..2.0), 1..40),
        q in prop::array::uniform6(-PI..PI)
    ) {
        let m = model("ur10");
        let robot = robot_capsules(&m, &RobotGeometry::example_ur10(), &q);
        let got = points_separation(&robot, &pts).expect("points and capsules");
        let mut best = f64::INFINITY;
        for p in &pts {
            let x = p.map(f64::from);
            for c in &robot.links {
                best = best.min(c.signed_distance(x).max(0.0));
            }
        }
        prop_assert!((got.distance_m - best).abs() < 1e-12);
        prop_assert_eq!(got.point, pts[got.index].map(f64::from));
        if got.distance_m > 0.0 {
            prop_assert!((len(got.point, got.robot_point) - got.distance_m).abs() < 1e-9);
        }
    }
}

fn one_part_body(a: [f64; 3], b: [f64; 3], radius: f64) -> BodyCapsules {
    BodyCapsules {
        body_id: 9,
        parts: vec![geometry::BodyPart {
            name: "test",
            kind: geometry::PartKind::Arm,
            a,
            b,
            radius,
            low_confidence: false,
        }],
        missing_joints: 0,
        low_confidence_joints: 0,
    }
}

// ---------------------------------------------------------------------------------------------
// Robot and body capsules

/// A standing person (Kinect v2 order) at `(x, y)` on the floor, facing the robot.
fn kinect_person(id: u64, x: f64, y: f64) -> Body {
    let pos: [[f64; 3]; 25] = [
        [0.0, 0.0, 1.0],    // spine_base
        [0.0, 0.0, 1.25],   // spine_mid
        [0.0, 0.0, 1.5],    // neck
        [0.0, 0.0, 1.65],   // head
        [0.0, -0.2, 1.45],  // shoulder_left
        [0.0, -0.25, 1.2],  // elbow_left
        [0.0, -0.27, 0.95], // wrist_left
        [0.0, -0.27, 0.88], // hand_left
        [0.0, 0.2, 1.45],   // shoulder_right
        [0.0, 0.25, 1.2],   // elbow_right
        [0.0, 0.27, 0.95],  // wrist_right
        [0.0, 0.27, 0.88],  // hand_right
        [0.0, -0.1, 0.95],  // hip_left
        [0.0, -0.1, 0.5],   // knee_left
        [0.0, -0.1, 0.08],  // ankle_left
        [0.1, -0.1, 0.03],  // foot_left
        [0.0, 0.1, 0.95],   // hip_right
        [0.0, 0.1, 0.5],    // knee_right
        [0.0, 0.1, 0.08],   // ankle_right
        [0.1, 0.1, 0.03],   // foot_right
        [0.0, 0.0, 1.45],   // spine_shoulder
        [0.0, -0.27, 0.8],  // hand_tip_left
        [0.03, -0.25, 0.9], // thumb_left
        [0.0, 0.27, 0.8],   // hand_tip_right
        [0.03, 0.25, 0.9],  // thumb_right
    ];
    Body {
        id,
        joints: pos
            .iter()
            .map(|p| {
                Some(Joint {
                    position: [p[0] + x, p[1] + y, p[2]],
                    confidence: 1.0,
                })
            })
            .collect(),
    }
}

#[test]
fn robot_capsules_follow_fk_and_config() {
    let m = model("ur10");
    let mut g = RobotGeometry::example_ur10();
    let q = [0.3, -1.0, 1.2, -0.4, 1.1, 0.2];
    let caps = robot_capsules(&m, &g, &q);
    assert_eq!(caps.links.len(), 10);
    let fk = m.fk(&q);
    let base = caps.links[0];
    assert_eq!(base.link, RobotLink::Base);
    assert_eq!(base.a, [0.0, 0.0, 0.0]);
    assert!((base.b[2] - 0.1273).abs() < 1e-12);
    let tool = caps.links.last().copied().expect("tool capsule");
    assert_eq!(tool.link, RobotLink::Tool);
    let tip = fk.flange * Point3::new(0.0, 0.0, 0.15);
    assert!(len(tool.b, [tip.x, tip.y, tip.z]) < 1e-12);
    // Every link is present, in order, and neighbouring capsules share end points.
    let links: Vec<&str> = caps.links.iter().map(|c| c.link.as_str()).collect();
    assert_eq!(
        links,
        [
            "base",
            "shoulder",
            "upper_arm",
            "forearm",
            "forearm",
            "wrist_1",
            "wrist_1",
            "wrist_2",
            "wrist_3",
            "tool"
        ]
    );
    for w in caps.links.windows(2) {
        assert!(
            len(w[0].b, w[1].a) < 1e-12,
            "{:?} -> {:?}",
            w[0].link,
            w[1].link
        );
    }
    // The upper arm is offset along the shoulder axis by the configured amount.
    let shoulder_axis = fk.frames[0].rotation * Vector3::z();
    let ua = caps.links[2];
    let f1 = fk.frames[0].translation.vector;
    let along = (Vector3::from(ua.a) - f1).dot(&shoulder_axis);
    assert!((along - 0.220941).abs() < 1e-12);
    // The base pose moves everything.
    g.base_pose = euler_xyz_intrinsic(1.0, 2.0, 0.5, 0.0, 0.0, FRAC_PI_2);
    let moved = robot_capsules(&m, &g, &q);
    for (a, b) in caps.links.iter().zip(moved.links.iter()) {
        let pa = g.base_pose * Point3::from(Vector3::from(a.a));
        assert!(len([pa.x, pa.y, pa.z], b.a) < 1e-12);
    }
}

#[test]
fn body_capsules_for_both_joint_sets() {
    let human = HumanModel::example();
    let person = kinect_person(7, 1.5, 0.0);
    let caps = body_capsules(&human, JointSet::KinectV2_25, &person);
    assert_eq!(caps.body_id, 7);
    assert_eq!(caps.parts.len(), 24 + 3);
    assert_eq!(caps.missing_joints, 0);
    assert!(caps.parts.iter().any(|p| p.name == "elbow_left-wrist_left"));
    let head = caps
        .parts
        .iter()
        .find(|p| p.name == "head")
        .expect("head sphere");
    assert_eq!(head.a, head.b);
    assert_eq!(head.radius, human.head_radius_m);

    // k4abt: 31 bones + 3 spheres, every joint connected.
    let k4 = Body {
        id: 1,
        joints: (0..32)
            .map(|i| {
                Some(Joint {
                    position: [i as f64 * 0.01, 0.0, 1.0],
                    confidence: 1.0,
                })
            })
            .collect(),
    };
    let caps = body_capsules(&human, JointSet::K4abt32, &k4);
    assert_eq!(caps.parts.len(), 31 + 3);
    let mut touched = [false; 32];
    for (a, b, _) in geometry::bones(JointSet::K4abt32) {
        touched[a] = true;
        touched[b] = true;
    }
    assert!(touched.iter().all(|t| *t));
    assert_eq!(geometry::joint_names(JointSet::K4abt32)[26], "head");
    assert_eq!(
        geometry::joint_names(JointSet::KinectV2_25)[24],
        "thumb_right"
    );
}

#[test]
fn missing_joints_skip_their_parts_and_low_confidence_is_flagged_and_inflated() {
    let human = HumanModel::example();
    let mut person = kinect_person(3, 1.5, 0.0);
    person.joints[5] = None; // elbow_left
    if let Some(j) = person.joints[10].as_mut() {
        j.confidence = 0.2; // wrist_right occluded
    }
    if let Some(j) = person.joints[11].as_mut() {
        j.position[0] = f64::NAN; // hand_right garbage
    }
    let caps = body_capsules(&human, JointSet::KinectV2_25, &person);
    assert_eq!(caps.missing_joints, 2);
    assert_eq!(caps.low_confidence_joints, 1);
    assert!(!caps.parts.iter().any(|p| p.name.contains("elbow_left")));
    assert!(!caps.parts.iter().any(|p| p.name == "hand_right"));
    let fore = caps
        .parts
        .iter()
        .find(|p| p.name == "elbow_right-wrist_right")
        .expect("kept although occluded");
    assert!(fore.low_confidence);
    assert_eq!(
        fore.radius,
        human.arm_radius_m + human.low_confidence_margin_m
    );
    // The boundary: a joint exactly at the threshold (Kinect "inferred", k4abt LOW = 0.5) is a
    // guess and gets the margin too; just above it does not.
    if let Some(j) = person.joints[9].as_mut() {
        j.confidence = human.low_confidence_below; // elbow_right inferred
    }
    let caps = body_capsules(&human, JointSet::KinectV2_25, &person);
    assert_eq!(caps.low_confidence_joints, 2);
    if let Some(j) = person.joints[9].as_mut() {
        j.confidence = human.low_confidence_below + 1e-9;
    }
    let caps = body_capsules(&human, JointSet::KinectV2_25, &person);
    assert_eq!(caps.low_confidence_joints, 1);
    // A joint list of the wrong length only loses what is absent.
    person.joints.truncate(20);
    let caps = body_capsules(&human, JointSet::KinectV2_25, &person);
    assert_eq!(caps.missing_joints, 2 + 5);
}

#[test]
fn min_separation_finds_the_closest_pair_over_several_bodies() {
    let m = model("ur10");
    let g = RobotGeometry::example_ur10();
    let human = HumanModel::example();
    let q = [0.0, -FRAC_PI_2, 0.0, -FRAC_PI_2, 0.0, 0.0]; // upright
    let robot = robot_capsules(&m, &g, &q);
    let far = body_capsules(&human, JointSet::KinectV2_25, &kinect_person(1, 3.0, 0.0));
    let near = body_capsules(&human, JointSet::KinectV2_25, &kinect_person(2, 0.0, 1.0));
    let got = min_separation(&robot, &[far.clone(), near.clone()]).expect("bodies present");
    assert_eq!(got.body_id, 2);
    // Brute force over every pair.
    let mut best = f64::INFINITY;
    for body in [&far, &near] {
        for p in &body.parts {
            for c in &robot.links {
                let (_, _, d2) = closest_points_segments(c.a, c.b, p.a, p.b);
                best = best.min((d2.sqrt() - c.radius - p.radius).max(0.0));
            }
        }
    }
    assert!((got.distance_m - best).abs() < 1e-12);
    assert!(got.distance_m > 0.0);
    assert!((len(got.robot_point, got.human_point) - got.distance_m).abs() < 1e-9);
    // Walk the near person into the robot: distance 0 when overlapping.
    let inside = body_capsules(&human, JointSet::KinectV2_25, &kinect_person(4, 0.0, 0.0));
    let hit = min_separation(&robot, &[inside]).expect("present");
    assert_eq!(hit.distance_m, 0.0);
    // Nothing to compare: None, never "far away".
    assert!(min_separation(&robot, &[]).is_none());
    let empty = BodyCapsules {
        body_id: 5,
        parts: vec![],
        missing_joints: 25,
        low_confidence_joints: 0,
    };
    assert!(min_separation(&robot, &[empty]).is_none());
    assert!(points_separation(&robot, &[[f32::NAN, 0.0, 0.0]]).is_none());
}

// ---------------------------------------------------------------------------------------------
// Config

const EXAMPLE_GEOMETRY: &str = r#"
[robot]
base_position_m = [0.0, 0.0, 0.0]
base_euler_xyz_deg = [0.0, 0.0, 0.0]
base_radius_m = 0.10
shoulder_radius_m = 0.09
upper_arm_radius_m = 0.075
forearm_radius_m = 0.065
wrist_1_radius_m = 0.06
wrist_2_radius_m = 0.06
wrist_3_radius_m = 0.06
upper_arm_offset_m = 0.220941
forearm_offset_m = 0.049041
tool_tip_m = [0.0, 0.0, 0.15]
tool_radius_m = 0.05

[human]
torso_radius_m = 0.15
neck_radius_m = 0.07
head_radius_m = 0.12
arm_radius_m = 0.06
hand_radius_m = 0.10
leg_radius_m = 0.09
foot_radius_m = 0.07
low_confidence_below = 0.5
low_confidence_margin_m = 0.05
"#;

fn validate(text: &str) -> (Option<GeometryConfig>, Vec<ConfigProblem>) {
    let raw: GeometryConfigRaw = toml::from_str(text).expect("parses");
    let mut problems = Vec::new();
    let cfg = GeometryConfig::validate(&raw, "geometry", &mut problems);
    (cfg, problems)
}

#[test]
fn documented_geometry_validates_to_the_examples() {
    let (cfg, problems) = validate(EXAMPLE_GEOMETRY);
    assert!(problems.is_empty(), "{problems:?}");
    let cfg = cfg.expect("valid");
    assert_eq!(cfg.robot, RobotGeometry::example_ur10());
    assert_eq!(cfg.human, HumanModel::example());
    // The same block is in docs/kinematics.md.
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/kinematics.md"))
        .expect("docs/kinematics.md");
    for line in EXAMPLE_GEOMETRY.lines().filter(|l| l.contains('=')) {
        assert!(doc.contains(line), "docs/kinematics.md lacks `{line}`");
    }
}

#[test]
fn geometry_validation_reports_every_problem_with_its_key_path() {
    let text = EXAMPLE_GEOMETRY
        .replace("forearm_radius_m = 0.065\n", "")
        .replace("tool_radius_m = 0.05", "tool_radius_m = -0.05")
        .replace("low_confidence_below = 0.5", "low_confidence_below = 1.5")
        .replace("head_radius_m = 0.12", "head_radius_m = 120.0");
    let (cfg, problems) = validate(&text);
    assert!(cfg.is_none());
    let paths: Vec<&str> = problems.iter().map(|p| p.key_path.as_str()).collect();
    assert_eq!(
        paths,
        [
            "geometry.robot.forearm_radius_m",
            "geometry.robot.tool_radius_m",
            "geometry.human.head_radius_m",
            "geometry.human.low_confidence_below",
        ]
    );
    let unknown = EXAMPLE_GEOMETRY.replace("[human]", "[human]\nshoe_size = 3");
    assert!(toml::from_str::<GeometryConfigRaw>(&unknown).is_err());
    let (_, problems) = validate("");
    assert_eq!(problems.len(), 2);
}

// ---------------------------------------------------------------------------------------------
// Command line

fn kin(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_cellguard"))
        .arg("kin")
        .args(args)
        .output()
        .expect("run cellguard");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn kin_fk_prints_the_spec_json() {
    let q = "0,-1.5707963267948966,-1.5707963267948966,-3.141592653589793,-1.5707963267948966,0";
    let (code, out, err) = kin(&["fk", "--model", "ur10", "--q", q]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("json");
    let keys: Vec<&String> = v.as_object().expect("object").keys().collect();
    assert_eq!(keys.len(), 3);
    assert_eq!(v["model"], "ur10");
    let pose: Vec<f64> = serde_json::from_value(v["tcp_pose"].clone()).expect("6 numbers");
    let (_, home) = reference("ur10");
    assert!(
        pose.iter()
            .zip(home.iter())
            .all(|(a, b)| (a - b).abs() < 1e-9),
        "{pose:?}"
    );
    let frames: Vec<Vec<f64>> = serde_json::from_value(v["frames"].clone()).expect("frames");
    assert_eq!(frames.len(), 6);
    assert!(
        frames
            .iter()
            .all(|f| f.len() == 16 && f[12..] == [0.0, 0.0, 0.0, 1.0])
    );
    // Row-major: the translation is in elements 3, 7, 11.
    assert!((frames[5][3] - pose[0]).abs() < 1e-12 && (frames[5][11] - pose[2]).abs() < 1e-12);
    assert!((frames[0][11] - 0.1273).abs() < 1e-12);
}

#[test]
fn kin_ik_prints_every_solution() {
    let q = [0.3, -1.2, 1.1, -0.5, 0.7, 2.0];
    let p = pose_to_ur(&model("ur5e").fk(&q).flange);
    let pose = p.map(|v| format!("{v:.17}")).join(",");
    let (code, out, err) = kin(&["ik", "--model", "ur5e", "--pose", &pose]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("json");
    let sols: Vec<[f64; 6]> = serde_json::from_value(v["solutions"].clone()).expect("solutions");
    assert_eq!(sols.len(), 8);
    assert!(sols.iter().any(|s| same_q(s, &q, 1e-8)));
    let (code, out, _) = kin(&["ik", "--model", "ur5e", "--pose", "5,0,0,0,0,0"]);
    assert_eq!(code, 0);
    assert_eq!(out.trim(), r#"{"solutions":[]}"#);
}

#[test]
fn kin_bad_arguments_exit_64_with_a_message() {
    let cases: [&[&str]; 7] = [
        &["fk", "--model", "ur11", "--q", "0,0,0,0,0,0"],
        &["fk", "--model", "ur10", "--q", "0,0,0,0,0"],
        &["fk", "--model", "ur10", "--q", "0,0,0,0,0,x"],
        &["fk", "--model", "ur10", "--q", "0,0,0,0,0,inf"],
        &["fk", "--model", "ur10"],
        &["ik", "--model", "ur10", "--pose", "1,2,3"],
        &["ik", "--pose", "1,2,3,0,0,0"],
    ];
    for args in cases {
        let (code, out, err) = kin(args);
        assert_eq!(code, 64, "{args:?}: {out} {err}");
        assert!(out.is_empty(), "{args:?}: {out}");
        assert!(!err.trim().is_empty(), "{args:?}: no message");
    }
}

proptest! {
    #[test]
    fn wrap_angle_lands_in_minus_pi_to_pi_and_keeps_the_direction(a in -50.0f64..50.0) {
        let w = wrap_angle(a);
        prop_assert!(w > -PI && w <= PI, "{} -> {}", a, w);
        let turns = (a - w) / (2.0 * PI);
        prop_assert!((turns - turns.round()).abs() < 1e-9, "{} -> {}", a, w);
    }
}

#[test]
fn wrap_angle_edges() {
    assert_eq!(wrap_angle(PI), PI);
    assert_eq!(wrap_angle(-PI), PI);
    assert_eq!(wrap_angle(3.0 * PI), PI);
    assert_eq!(wrap_angle(0.0), 0.0);
    assert!((wrap_angle(-3.0 * PI) - PI).abs() < 1e-12);
}
