//! Camera extrinsics from point pairs (pure): the rigid transform that maps marker positions
//! seen by a camera onto the same markers' world positions (the robot's TCP), by the
//! Kabsch/Umeyama method without scale.
//!
//! `p_world = R p_camera + t`, the `[cameras.pose]` convention (`docs/cameras.md` §3). With the
//! centroids `c_w`, `c_c` and `H = Σ (c_i - c_c)(w_i - c_w)ᵀ = U Σ Vᵀ`, `R = V diag(1, 1, d) Uᵀ`
//! with `d = sign(det(V Uᵀ))` (a reflection is never a camera pose) and `t = c_w - R c_c`.
//! Every pair's residual `|R c_i + t - w_i|` is reported, with the RMS; the caller refuses a
//! solution above its limit (10 mm by default) because a bad correspondence, a marker not at
//! the TCP or the wrong camera frame all show up there first.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

/// One correspondence: the marker in the world frame (the TCP) and in the camera frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointPair {
    /// World position (m).
    pub world: [f64; 3],
    /// Position in the camera's frame (m).
    pub camera: [f64; 3],
}

/// The solved camera pose and how well it fits.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// Camera-to-world rotation.
    pub rotation: UnitQuaternion<f64>,
    /// Camera origin in the world frame (m).
    pub translation: [f64; 3],
    /// `|R c_i + t - w_i|` for every pair, in input order (m).
    pub residuals_m: Vec<f64>,
    /// Root mean square of the residuals (m).
    pub rms_m: f64,
}

/// Why no pose could be solved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    /// Fewer than three pairs.
    #[error("{0} point pairs: at least 3 (better 6 or more, spread over the cell) are needed")]
    TooFewPoints(usize),
    /// A coordinate is NaN or infinite.
    #[error("pair {0}: a coordinate is not finite")]
    NonFinite(usize),
    /// The points are (nearly) on one line, so a rotation about it is undetermined.
    #[error(
        "the points are nearly collinear (spread {spread_m:.3} m across the line): the rotation \
         about that line is undetermined; add poses off the line"
    )]
    Degenerate {
        /// The second singular value's spread, metres.
        spread_m: f64,
    },
}

/// Below this spread (m) across the best-fit line, the points count as collinear.
pub const MIN_SPREAD_M: f64 = 0.02;

/// Solves the camera pose from point pairs.
pub fn solve(pairs: &[PointPair]) -> Result<Calibration, CalibrationError> {
    if pairs.len() < 3 {
        return Err(CalibrationError::TooFewPoints(pairs.len()));
    }
    for (i, p) in pairs.iter().enumerate() {
        if !p.world.iter().chain(p.camera.iter()).all(|v| v.is_finite()) {
            return Err(CalibrationError::NonFinite(i));
        }
    }
    let n = pairs.len() as f64;
    let v = |a: [f64; 3]| Vector3::new(a[0], a[1], a[2]);
    let cw = pairs.iter().map(|p| v(p.world)).sum::<Vector3<f64>>() / n;
    let cc = pairs.iter().map(|p| v(p.camera)).sum::<Vector3<f64>>() / n;
    let mut h = Matrix3::zeros();
    for p in pairs {
        h += (v(p.camera) - cc) * (v(p.world) - cw).transpose();
    }
    let svd = h.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(CalibrationError::Degenerate { spread_m: 0.0 });
    };
    // The singular values of H are sums of squares (m²) over the points: the second one says
    // how far the points spread off their best-fit line.
    let mut sv: Vec<f64> = svd.singular_values.iter().copied().collect();
    sv.sort_by(|a, b| b.total_cmp(a));
    let spread_m = (sv[1] / n).sqrt();
    if spread_m < MIN_SPREAD_M {
        return Err(CalibrationError::Degenerate { spread_m });
    }
    let vm = v_t.transpose();
    let d = (vm * u.transpose()).determinant().signum();
    let r = vm * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    let t = cw - r * cc;
    let residuals_m: Vec<f64> = pairs
        .iter()
        .map(|p| (r * v(p.camera) + t - v(p.world)).norm())
        .collect();
    let rms_m = (residuals_m.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
    let rotation = UnitQuaternion::from_matrix(&r);
    Ok(Calibration {
        rotation,
        translation: [t.x, t.y, t.z],
        residuals_m,
        rms_m,
    })
}

impl Calibration {
    /// The `[cameras.pose]` block to paste into the config (position and `quaternion_wxyz`,
    /// the convention `perception::extrinsics::Extrinsics::from_quaternion_wxyz` reads).
    pub fn pose_block(&self) -> String {
        let q = self.rotation.quaternion();
        // The quaternion's sign is free; a non-negative w reads more naturally.
        let s = if q.w < 0.0 { -1.0 } else { 1.0 };
        let [x, y, z] = self.translation;
        format!(
            "[cameras.pose]\nx_m = {x:.4}\ny_m = {y:.4}\nz_m = {z:.4}\nquaternion_wxyz = [{:.6}, {:.6}, {:.6}, {:.6}]\n",
            s * q.w,
            s * q.i,
            s * q.j,
            s * q.k
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::extrinsics::Extrinsics;

    /// A fixed, spread set of TCP positions around a UR10's reach, and a deterministic
    /// "noise" of at most `amp` per axis (no randomness in a pure layer's tests either).
    fn pairs(pose: &Extrinsics, amp: f64) -> Vec<PointPair> {
        let world = [
            [0.6, -0.4, 0.3],
            [0.8, 0.3, 0.5],
            [0.4, 0.6, 0.9],
            [-0.3, 0.7, 0.4],
            [-0.6, -0.2, 0.8],
            [0.2, -0.8, 1.1],
            [0.5, 0.0, 1.3],
            [-0.2, -0.5, 0.2],
        ];
        world
            .iter()
            .enumerate()
            .map(|(i, w)| {
                let c = pose.to_camera(*w);
                let e = |k: usize| amp * (((i * 7 + k * 3) % 5) as f64 / 2.0 - 1.0);
                PointPair {
                    world: *w,
                    camera: [c[0] + e(0), c[1] + e(1), c[2] + e(2)],
                }
            })
            .collect()
    }

    fn demo_pose() -> Extrinsics {
        Extrinsics::from_euler_xyz_deg([2.5, 1.0, 2.2], 113.429, -37.403, -165.254).unwrap()
    }

    #[test]
    fn recovers_a_known_pose_exactly_without_noise() {
        let pose = demo_pose();
        let cal = solve(&pairs(&pose, 0.0)).unwrap();
        assert!(cal.rms_m < 1e-9, "{}", cal.rms_m);
        for (a, b) in cal.translation.iter().zip(pose.position()) {
            assert!((a - b).abs() < 1e-9);
        }
        // The solved pose maps camera points onto world points like the true one.
        let solved = Extrinsics::from_quaternion_wxyz(
            cal.translation,
            [
                cal.rotation.w,
                cal.rotation.i,
                cal.rotation.j,
                cal.rotation.k,
            ],
        )
        .unwrap();
        let p = [0.3, -0.2, 3.0];
        for (a, b) in solved.to_world(p).iter().zip(pose.to_world(p)) {
            assert!((a - b).abs() < 1e-9);
        }
    }

    #[test]
    fn noise_shows_in_the_residuals_and_the_pose_stays_close() {
        let pose = demo_pose();
        let cal = solve(&pairs(&pose, 0.003)).unwrap();
        assert_eq!(cal.residuals_m.len(), 8);
        assert!(cal.rms_m > 0.0005 && cal.rms_m < 0.006, "{}", cal.rms_m);
        for (a, b) in cal.translation.iter().zip(pose.position()) {
            assert!((a - b).abs() < 0.02, "{a} vs {b}");
        }
        // One swapped correspondence is a gross error that the RMS reveals.
        let mut bad = pairs(&pose, 0.0);
        let w = bad[0].world;
        bad[0].world = bad[1].world;
        bad[1].world = w;
        assert!(solve(&bad).unwrap().rms_m > 0.05);
    }

    #[test]
    fn refuses_too_few_non_finite_and_collinear_points() {
        let pose = demo_pose();
        let p = pairs(&pose, 0.0);
        assert_eq!(solve(&p[..2]), Err(CalibrationError::TooFewPoints(2)));
        let mut nan = p.clone();
        nan[3].camera[1] = f64::NAN;
        assert_eq!(solve(&nan), Err(CalibrationError::NonFinite(3)));
        let line: Vec<PointPair> = (0..5)
            .map(|i| {
                let w = [0.1 * i as f64, 0.0, 0.5];
                PointPair {
                    world: w,
                    camera: pose.to_camera(w),
                }
            })
            .collect();
        assert!(matches!(
            solve(&line),
            Err(CalibrationError::Degenerate { .. })
        ));
    }

    #[test]
    fn the_pose_block_reads_back_through_the_config_convention() {
        let pose = demo_pose();
        let cal = solve(&pairs(&pose, 0.0)).unwrap();
        let block = cal.pose_block();
        assert!(block.starts_with("[cameras.pose]\nx_m = 2.5000\ny_m = 1.0000\nz_m = 2.2000\n"));
        let table: toml::Table = toml::from_str(&block).unwrap();
        let q: Vec<f64> = table["cameras"]["pose"]["quaternion_wxyz"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_float().unwrap())
            .collect();
        assert!(q[0] >= 0.0);
        let back =
            Extrinsics::from_quaternion_wxyz(cal.translation, [q[0], q[1], q[2], q[3]]).unwrap();
        let p = [1.0, 0.5, 2.0];
        for (a, b) in back.to_world(p).iter().zip(pose.to_world(p)) {
            assert!((a - b).abs() < 1e-5);
        }
    }
}
