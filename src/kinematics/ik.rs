//! Closed-form inverse kinematics of UR-structured arms (Hawkins 2013; thesis §3.8): shoulder
//! left/right (theta1), wrist up/down (theta5), elbow up/down (theta3), up to 8 solutions.
//!
//! Singularities never produce NaN: an `acos` argument just outside `[-1, 1]` by rounding is
//! clamped (the two branches then coincide and are deduplicated), one further out means "not
//! reachable" and that branch is dropped; at the wrist singularity (`sin theta5 = 0`, joints 4
//! and 6 aligned) theta6 is free and set to 0. Every candidate is checked by forward kinematics
//! and dropped unless it reproduces the target within [`IK_TOLERANCE`], so a returned solution
//! is never garbage.

use std::f64::consts::FRAC_PI_2;

use nalgebra::{Isometry3, Point3};

use super::model::RobotModel;
use super::transform::{pose_error, wrap_angle};

/// A solution is returned only when its FK is within this distance (m) and angle (rad) of the
/// target.
pub const IK_TOLERANCE: f64 = 1e-9;

/// How far outside `[-1, 1]` an `acos` argument may be and still count as the boundary.
const ACOS_SLACK: f64 = 1e-9;

/// Below this `|sin theta5|` the wrist counts as singular.
const WRIST_SINGULAR: f64 = 1e-12;

/// Two solutions closer than this (rad, every joint) are the same.
const SAME_SOLUTION: f64 = 1e-9;

fn acos_branch(x: f64) -> Option<f64> {
    if x.is_nan() || x.abs() > 1.0 + ACOS_SLACK {
        None
    } else {
        Some(x.clamp(-1.0, 1.0).acos())
    }
}

impl RobotModel {
    /// Every closed-form joint solution (up to 8) that puts the flange at `flange`, angles
    /// wrapped to `(-pi, pi]`, in a fixed order (shoulder, wrist, elbow branches). Empty when
    /// the pose is out of reach or not finite. Joint limits are not applied (UR arms have
    /// +-360 deg on every joint, so every wrapped solution is within them).
    pub fn ik(&self, flange: &Isometry3<f64>) -> Vec<[f64; 6]> {
        let mut out = Vec::with_capacity(8);
        self.ik_into(flange, &mut out);
        out
    }

    /// [`RobotModel::ik`] for a TCP pose: removes the model's TCP offset first.
    pub fn ik_tcp(&self, tcp: &Isometry3<f64>) -> Vec<[f64; 6]> {
        self.ik(&(tcp * self.tcp_offset().inverse()))
    }

    /// [`RobotModel::ik`] into a caller's buffer (cleared first), without allocating.
    pub fn ik_into(&self, flange: &Isometry3<f64>, out: &mut Vec<[f64; 6]>) {
        out.clear();
        let t = flange.to_homogeneous();
        if t.iter().any(|v| !v.is_finite()) {
            return;
        }
        let dh = self.dh();
        let (a2, a3, d4, d6) = (dh.a[1], dh.a[2], dh.d[3], dh.d[5]);
        let (nx, ny) = (t[(0, 0)], t[(1, 0)]);
        let (ox, oy) = (t[(0, 1)], t[(1, 1)]);
        let (ax, ay) = (t[(0, 2)], t[(1, 2)]);
        let (px, py) = (t[(0, 3)], t[(1, 3)]);

        // Wrist centre p5 = p6 - d6 z6 (eq. 3.5); theta1 from its distance d4 to the base axis.
        let p5x = px - d6 * ax;
        let p5y = py - d6 * ay;
        let r = p5x.hypot(p5y);
        if r < 1e-12 {
            // Wrist centre on the base axis: theta1 is undetermined (shoulder singularity with
            // d4 = 0 only); UR arms have d4 > 0, so this is simply out of reach.
            return;
        }
        let Some(phi) = acos_branch(d4 / r) else {
            return;
        };
        let psi = p5y.atan2(p5x);
        let theta1s = [psi + phi + FRAC_PI_2, psi - phi + FRAC_PI_2];
        let n1 = if phi.abs() < 1e-12 { 1 } else { 2 };
        for th1 in theta1s.into_iter().take(n1) {
            // Angles are wrapped as soon as they are known, so the transforms built from them
            // are the ones of the returned solution and serve the FK check too.
            let th1 = wrap_angle(th1);
            let (s1, c1) = th1.sin_cos();
            let t01 = self.link_transform(0, th1);
            let t01_inv = t01.inverse();
            // theta5. Eq. 3.7 gives cos theta5 = (p6x s1 - p6y c1 - d4) / d6, which equals
            // z6 . (s1, -c1, 0) because theta1 puts the wrist centre at d4 from the arm plane.
            // acos of that loses half the digits near theta5 = 0 or pi (the wrist singularity,
            // 1e-16 in cos is 1e-8 rad); atan2 with |sin theta5| from the other two components
            // of z6 keeps them all.
            let c5 = ax * s1 - ay * c1;
            let s5_abs = (ax * c1 + ay * s1).hypot(t[(2, 2)]);
            let th5 = s5_abs.atan2(c5);
            let n5 = if th5.abs() < 1e-12 { 1 } else { 2 };
            for (th5, s5) in [(th5, s5_abs), (-th5, -s5_abs)].into_iter().take(n5) {
                let th5 = wrap_angle(th5);
                // theta6 (eq. 3.8); free at the wrist singularity.
                let th6 = if s5.abs() < WRIST_SINGULAR {
                    0.0
                } else {
                    let sign = s5.signum();
                    (sign * (-ox * s1 + oy * c1)).atan2(sign * (nx * s1 - ny * c1))
                };
                let th6 = wrap_angle(th6);
                // The planar 3R arm of joints 2, 3, 4 (eq. 3.9-3.11): T14 = T01^-1 T06 T46^-1.
                let t46 = self.link_transform(4, th5) * self.link_transform(5, th6);
                let t14 = t01_inv * flange * t46.inverse();
                let p13 = t14 * Point3::new(0.0, -d4, 0.0);
                let (x, y) = (p13.x, p13.y);
                let c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3);
                let Some(th3) = acos_branch(c3) else {
                    continue;
                };
                let n3 = if th3.abs() < 1e-12 { 1 } else { 2 };
                let r14 = t14.rotation.to_rotation_matrix();
                let th234 = r14[(1, 0)].atan2(r14[(0, 0)]);
                for th3 in [th3, -th3].into_iter().take(n3) {
                    let (s3, c3) = th3.sin_cos();
                    let th2 = wrap_angle(y.atan2(x) - (a3 * s3).atan2(a2 + a3 * c3));
                    let th3 = wrap_angle(th3);
                    let th4 = wrap_angle(th234 - th2 - th3);
                    let q = [th1, th2, th3, th4, th5, th6];
                    if q.iter().any(|v| !v.is_finite()) {
                        continue;
                    }
                    // FK of exactly q, sharing the joint 1 and joint 5-6 transforms.
                    let fk = t01
                        * self.link_transform(1, th2)
                        * self.link_transform(2, th3)
                        * self.link_transform(3, th4)
                        * t46;
                    push_checked(flange, &fk, q, out);
                }
            }
        }
    }
}

/// Keep `q` if `fk` (its forward kinematics) reproduces `target` and it is not a duplicate.
fn push_checked(
    target: &Isometry3<f64>,
    fk: &Isometry3<f64>,
    q: [f64; 6],
    out: &mut Vec<[f64; 6]>,
) {
    let (dp, dr) = pose_error(fk, target);
    if !(dp <= IK_TOLERANCE && dr <= IK_TOLERANCE) {
        return;
    }
    let duplicate = out.iter().any(|s| {
        s.iter()
            .zip(q.iter())
            .all(|(a, b)| wrap_angle(a - b).abs() < SAME_SOLUTION)
    });
    if !duplicate {
        out.push(q);
    }
}
