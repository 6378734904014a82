//! Pose conventions: UR poses (metres + rotation vector), intrinsic XYZ Euler angles (thesis
//! §4.3, §6.1 camera poses), quaternions, 4x4 matrices and pose differences.
//!
//! The rotation-vector conversions are written out rather than taken from nalgebra's
//! `scaled_axis` because that goes through `acos(w)`, which loses about eight digits near the
//! identity; `atan2(|v|, w)` keeps full precision at every angle.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

/// A pose as the UR controller reports `actual_TCP_pose`: `[x, y, z, rx, ry, rz]`, metres and a
/// rotation vector (axis times angle, angle in `[0, pi]`).
pub fn pose_to_ur(pose: &Isometry3<f64>) -> [f64; 6] {
    let t = pose.translation.vector;
    let r = rotation_vector(&pose.rotation);
    [t.x, t.y, t.z, r.x, r.y, r.z]
}

/// The pose of a UR `[x, y, z, rx, ry, rz]` (metres, rotation vector).
pub fn ur_to_pose(p: &[f64; 6]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        from_rotation_vector(&Vector3::new(p[3], p[4], p[5])),
    )
}

/// The rotation vector (axis times angle, angle in `[0, pi]`) of a rotation.
pub fn rotation_vector(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let mut w = q.w;
    let mut v = q.imag();
    // q and -q are the same rotation; w >= 0 picks the angle in [0, pi].
    if w < 0.0 {
        w = -w;
        v = -v;
    }
    let n = v.norm();
    if n < 1e-300 {
        return Vector3::zeros();
    }
    let angle = 2.0 * n.atan2(w);
    v * (angle / n)
}

/// The rotation of a rotation vector.
pub fn from_rotation_vector(r: &Vector3<f64>) -> UnitQuaternion<f64> {
    let angle = r.norm();
    let half = 0.5 * angle;
    // sin(half) / angle, with its series for tiny angles (no 0/0).
    let k = if angle < 1e-8 {
        0.5 - angle * angle / 48.0
    } else {
        half.sin() / angle
    };
    UnitQuaternion::new_normalize(Quaternion::new(half.cos(), r.x * k, r.y * k, r.z * k))
}

/// A pose from a position and intrinsic XYZ Euler angles (radians): rotate about X by `alpha`,
/// then about the new Y by `beta`, then about the newest Z by `gamma`; `R = Rx Ry Rz`. This is
/// how the thesis gives camera poses (§4.3, §6.1).
pub fn euler_xyz_intrinsic(
    x: f64,
    y: f64,
    z: f64,
    alpha: f64,
    beta: f64,
    gamma: f64,
) -> Isometry3<f64> {
    let rx = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha);
    let ry = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), beta);
    let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), gamma);
    Isometry3::from_parts(Translation3::new(x, y, z), rx * ry * rz)
}

/// The intrinsic XYZ Euler angles `[alpha, beta, gamma]` (radians) of a rotation, with `beta` in
/// `[-pi/2, pi/2]`. At `beta = +-pi/2` (gimbal lock) `gamma` is set to 0 and `alpha` carries
/// the rotation.
pub fn to_euler_xyz_intrinsic(q: &UnitQuaternion<f64>) -> [f64; 3] {
    let m = q.to_rotation_matrix();
    let m = m.matrix();
    // R = Rx(a) Ry(b) Rz(c): R[0][2] = sin b, R[0][0] = cos b cos c, R[0][1] = -cos b sin c,
    // R[1][2] = -sin a cos b, R[2][2] = cos a cos b.
    let sb = m[(0, 2)].clamp(-1.0, 1.0);
    let beta = sb.asin();
    let cb = (m[(0, 0)] * m[(0, 0)] + m[(0, 1)] * m[(0, 1)]).sqrt();
    if cb > 1e-12 {
        let alpha = (-m[(1, 2)]).atan2(m[(2, 2)]);
        let gamma = (-m[(0, 1)]).atan2(m[(0, 0)]);
        [alpha, beta, gamma]
    } else {
        // Gimbal lock: R = Rx(a +- c) Ry(+-pi/2); R[1][0] = sin(a +- c), R[1][1] = cos(a +- c).
        let alpha = m[(1, 0)].atan2(m[(1, 1)]);
        [alpha, beta, 0.0]
    }
}

/// A unit quaternion from `[w, x, y, z]` (the k4abt order), normalised; `None` when it is not
/// finite or too short to normalise.
pub fn quaternion_wxyz(wxyz: [f64; 4]) -> Option<UnitQuaternion<f64>> {
    let q = Quaternion::new(wxyz[0], wxyz[1], wxyz[2], wxyz[3]);
    let n = q.norm();
    if !n.is_finite() || n < 1e-9 {
        return None;
    }
    Some(UnitQuaternion::new_unchecked(q / n))
}

/// `[w, x, y, z]` of a unit quaternion, with `w >= 0`.
pub fn to_quaternion_wxyz(q: &UnitQuaternion<f64>) -> [f64; 4] {
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    [s * q.w, s * q.i, s * q.j, s * q.k]
}

/// The 4x4 homogeneous matrix of a pose, row-major.
pub fn to_row_major(pose: &Isometry3<f64>) -> [f64; 16] {
    let m = pose.to_homogeneous();
    let mut out = [0.0; 16];
    for r in 0..4 {
        for c in 0..4 {
            out[4 * r + c] = m[(r, c)];
        }
    }
    out
}

/// Position distance (m) and rotation angle (rad) between two poses, both accurate to full
/// precision even for tiny differences.
pub fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let dp = (a.translation.vector - b.translation.vector).norm();
    let dq = a.rotation.inverse() * b.rotation;
    let angle = 2.0 * dq.imag().norm().atan2(dq.w.abs());
    (dp, angle)
}

/// An angle wrapped to `(-pi, pi]`.
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::PI;
    // Fast path: most angles (atan2 results and their small sums) need at most one turn.
    if a > -PI && a <= PI {
        return a;
    }
    if a > PI && a <= 3.0 * PI {
        let w = a - 2.0 * PI;
        if w > -PI {
            return w;
        }
    }
    if a <= -PI && a > -3.0 * PI {
        let w = a + 2.0 * PI;
        if w <= PI {
            return w;
        }
    }
    let mut w = a.rem_euclid(2.0 * PI);
    if w > PI {
        w -= 2.0 * PI;
    }
    w
}
