//! UR family robot models: Denavit-Hartenberg parameters, joint limits, joint speed limits and
//! forward kinematics to every joint frame, the flange and an optional TCP.
//!
//! Values and their sources are in `docs/kinematics.md`. The DH convention is the classic one of
//! the thesis (eq. 3.1) and of Universal Robots' own table: `T(i-1,i) = Rz(theta_i) Tz(d_i)
//! Tx(a_i) Rx(alpha_i)`, so frame 6 is the tool flange (`tool0`) and the FK of `actual_q` equals
//! the controller's `actual_TCP_pose` when the controller's TCP offset is zero.

use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

/// Classic Denavit-Hartenberg parameters of a 6-joint arm, index 0 = joint 1 (metres, radians).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DhParams {
    /// Link lengths `a_i` (m).
    pub a: [f64; 6],
    /// Link offsets `d_i` (m).
    pub d: [f64; 6],
    /// Link twists `alpha_i` (rad).
    pub alpha: [f64; 6],
}

/// The twists every UR arm shares; the closed-form IK relies on them.
pub const UR_ALPHA: [f64; 6] = [FRAC_PI_2, 0.0, 0.0, FRAC_PI_2, -FRAC_PI_2, 0.0];

impl DhParams {
    /// A UR-structured chain from the six numbers Universal Robots publishes.
    pub const fn ur(d1: f64, a2: f64, a3: f64, d4: f64, d5: f64, d6: f64) -> Self {
        DhParams {
            a: [0.0, a2, a3, 0.0, 0.0, 0.0],
            d: [d1, 0.0, 0.0, d4, d5, d6],
            alpha: UR_ALPHA,
        }
    }
}

/// Joint position limits (rad), index 0 = base. Infinite for a joint without a limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    /// Lower limits (rad).
    pub lower: [f64; 6],
    /// Upper limits (rad).
    pub upper: [f64; 6],
}

impl JointLimits {
    /// The same symmetric limit `[-limit, limit]` for every joint.
    pub const fn symmetric(limit: [f64; 6]) -> Self {
        JointLimits {
            lower: [
                -limit[0], -limit[1], -limit[2], -limit[3], -limit[4], -limit[5],
            ],
            upper: limit,
        }
    }

    /// True when every angle is within its limit.
    pub fn contains(&self, q: &[f64; 6]) -> bool {
        (0..6).all(|i| q[i] >= self.lower[i] && q[i] <= self.upper[i])
    }
}

/// Why a custom DH model was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    /// A parameter is NaN or infinite.
    #[error("{param} is not a finite number")]
    NonFinite {
        /// Which parameter, e.g. `a[1]`.
        param: String,
    },
    /// The chain does not have the UR structure the closed-form IK needs.
    #[error("not a UR-structured chain: {what}")]
    NotUrStructure {
        /// What is off.
        what: String,
    },
    /// A lower limit is above its upper limit, or a speed limit is not positive.
    #[error("joint {joint}: {what}")]
    BadLimit {
        /// Joint index, 1-based as on the teach pendant.
        joint: usize,
        /// What is off.
        what: String,
    },
}

/// A robot arm: DH chain, joint limits, joint speed limits and the TCP offset on the flange.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotModel {
    name: String,
    dh: DhParams,
    limits: JointLimits,
    max_joint_speed: [f64; 6],
    tcp: Isometry3<f64>,
    /// `cos(alpha_i / 2)`, `sin(alpha_i / 2)`: the fixed half of every link rotation.
    half_alpha: [(f64, f64); 6],
}

/// Forward kinematics result: base-to-joint-frame transforms, the flange and the TCP.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fk {
    /// `frames[i]` is the base-to-frame-(i+1) transform, `frames[5]` is the flange.
    pub frames: [Isometry3<f64>; 6],
    /// The tool flange (`tool0`), equal to `frames[5]`.
    pub flange: Isometry3<f64>,
    /// The TCP: the flange times the model's TCP offset (the flange when there is none).
    pub tcp: Isometry3<f64>,
}

const TWO_PI: f64 = 2.0 * PI;
const DEG: f64 = PI / 180.0;

/// Names known to [`RobotModel::by_name`], in the order of the product spec.
pub const MODEL_NAMES: [&str; 7] = ["ur3", "ur5", "ur10", "ur3e", "ur5e", "ur10e", "ur16e"];

impl RobotModel {
    /// A UR model by name (`ur3`, `ur5`, `ur10`, `ur3e`, `ur5e`, `ur10e`, `ur16e`, any case),
    /// with the manufacturer's published DH parameters, joint ranges and maximum joint speeds.
    pub fn by_name(name: &str) -> Option<RobotModel> {
        let lower = name.trim().to_ascii_lowercase();
        // DH: Universal Robots, "DH parameters for calculations of kinematics and dynamics".
        // Speeds: the data sheets of each model (deg/s). Ranges: +-360 deg on every joint,
        // except wrist 3 of the UR3 / UR3e which turns without limit.
        let (dh, speeds_deg, wrist3_unlimited) = match lower.as_str() {
            "ur3" => (
                DhParams::ur(0.1519, -0.24365, -0.21325, 0.11235, 0.08535, 0.0819),
                [180.0, 180.0, 180.0, 360.0, 360.0, 360.0],
                true,
            ),
            "ur5" => (
                DhParams::ur(0.089159, -0.425, -0.39225, 0.10915, 0.09465, 0.0823),
                [180.0; 6],
                false,
            ),
            "ur10" => (
                DhParams::ur(0.1273, -0.612, -0.5723, 0.163941, 0.1157, 0.0922),
                [120.0, 120.0, 180.0, 180.0, 180.0, 180.0],
                false,
            ),
            "ur3e" => (
                DhParams::ur(0.15185, -0.24355, -0.2132, 0.13105, 0.08535, 0.0921),
                [180.0, 180.0, 180.0, 360.0, 360.0, 360.0],
                true,
            ),
            "ur5e" => (
                DhParams::ur(0.1625, -0.425, -0.3922, 0.1333, 0.0997, 0.0996),
                [180.0; 6],
                false,
            ),
            "ur10e" => (
                DhParams::ur(0.1807, -0.6127, -0.57155, 0.17415, 0.11985, 0.11655),
                [120.0, 120.0, 180.0, 180.0, 180.0, 180.0],
                false,
            ),
            "ur16e" => (
                DhParams::ur(0.1807, -0.4784, -0.36, 0.17415, 0.11985, 0.11655),
                [120.0, 120.0, 180.0, 180.0, 180.0, 180.0],
                false,
            ),
            _ => return None,
        };
        let mut range = [TWO_PI; 6];
        if wrist3_unlimited {
            range[5] = f64::INFINITY;
        }
        let speeds = speeds_deg.map(|s| s * DEG);
        RobotModel::from_dh(&lower, dh, JointLimits::symmetric(range), speeds).ok()
    }

    /// A model from custom DH parameters (for example from config). The chain must have the UR
    /// structure (twists `[pi/2, 0, 0, pi/2, -pi/2, 0]`, `a1 = a4 = a5 = a6 = 0`, `d2 = d3 = 0`,
    /// `a2, a3, d6` non-zero) because the closed-form IK depends on it.
    // Several parallel arrays are checked per joint; an index reads best.
    #[allow(clippy::needless_range_loop)]
    pub fn from_dh(
        name: &str,
        dh: DhParams,
        limits: JointLimits,
        max_joint_speed_rad_s: [f64; 6],
    ) -> Result<RobotModel, ModelError> {
        for i in 0..6 {
            for (label, value) in [("a", dh.a[i]), ("d", dh.d[i]), ("alpha", dh.alpha[i])] {
                if !value.is_finite() {
                    return Err(ModelError::NonFinite {
                        param: format!("{label}[{i}]"),
                    });
                }
            }
            if (dh.alpha[i] - UR_ALPHA[i]).abs() > 1e-9 {
                return Err(ModelError::NotUrStructure {
                    what: format!("alpha[{i}] must be {}", UR_ALPHA[i]),
                });
            }
        }
        for i in [0, 3, 4, 5] {
            if dh.a[i] != 0.0 {
                return Err(ModelError::NotUrStructure {
                    what: format!("a[{i}] must be 0"),
                });
            }
        }
        for i in [1, 2] {
            if dh.d[i] != 0.0 {
                return Err(ModelError::NotUrStructure {
                    what: format!("d[{i}] must be 0"),
                });
            }
        }
        for (label, value) in [("a[1]", dh.a[1]), ("a[2]", dh.a[2]), ("d[5]", dh.d[5])] {
            if value == 0.0 {
                return Err(ModelError::NotUrStructure {
                    what: format!("{label} must not be 0"),
                });
            }
        }
        for i in 0..6 {
            let (lo, hi) = (limits.lower[i], limits.upper[i]);
            if lo.is_nan() || hi.is_nan() || lo > hi {
                return Err(ModelError::BadLimit {
                    joint: i + 1,
                    what: "lower limit must not be above the upper limit".into(),
                });
            }
            let speed = max_joint_speed_rad_s[i];
            if !(speed.is_finite() && speed > 0.0) {
                return Err(ModelError::BadLimit {
                    joint: i + 1,
                    what: "maximum joint speed must be a positive number".into(),
                });
            }
        }
        let half_alpha = dh.alpha.map(|alpha| {
            let (s, c) = (alpha * 0.5).sin_cos();
            (c, s)
        });
        Ok(RobotModel {
            name: name.to_string(),
            dh,
            limits,
            max_joint_speed: max_joint_speed_rad_s,
            tcp: Isometry3::identity(),
            half_alpha,
        })
    }

    /// The same model with a TCP offset (flange to TCP), as set on the controller.
    pub fn with_tcp(mut self, tcp: Isometry3<f64>) -> Self {
        self.tcp = tcp;
        self
    }

    /// The model name (lowercase for the built-in models).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The DH parameters.
    pub fn dh(&self) -> &DhParams {
        &self.dh
    }

    /// Joint position limits (rad).
    pub fn joint_limits(&self) -> &JointLimits {
        &self.limits
    }

    /// Maximum joint speeds (rad/s), index 0 = base.
    pub fn max_joint_speed(&self) -> &[f64; 6] {
        &self.max_joint_speed
    }

    /// The TCP offset on the flange (identity when none is set).
    pub fn tcp_offset(&self) -> &Isometry3<f64> {
        &self.tcp
    }

    /// The transform from frame `i` to frame `i + 1` (joint `i + 1` at angle `theta`).
    pub fn link_transform(&self, i: usize, theta: f64) -> Isometry3<f64> {
        // Rz(theta) Tz(d) Tx(a) Rx(alpha): rotation qz(theta) * qx(alpha), translation
        // (a cos theta, a sin theta, d). Half-angle sin/cos give both the quaternion and,
        // by double-angle identities, the translation with one sin_cos call.
        let (sh, ch) = (theta * 0.5).sin_cos();
        let (ca, sa) = self.half_alpha[i];
        let rotation =
            UnitQuaternion::new_unchecked(Quaternion::new(ch * ca, ch * sa, sh * sa, sh * ca));
        let cos = ch * ch - sh * sh;
        let sin = 2.0 * sh * ch;
        let a = self.dh.a[i];
        Isometry3::from_parts(Translation3::new(a * cos, a * sin, self.dh.d[i]), rotation)
    }

    /// Forward kinematics: every base-to-joint frame, the flange and the TCP.
    pub fn fk(&self, q: &[f64; 6]) -> Fk {
        let mut frames = [Isometry3::identity(); 6];
        let mut acc = Isometry3::identity();
        for i in 0..6 {
            acc *= self.link_transform(i, q[i]);
            frames[i] = acc;
        }
        let flange = frames[5];
        Fk {
            frames,
            flange,
            tcp: flange * self.tcp,
        }
    }

    /// The flange pose only.
    pub fn fk_flange(&self, q: &[f64; 6]) -> Isometry3<f64> {
        let mut acc = Isometry3::identity();
        for (i, theta) in q.iter().enumerate() {
            acc *= self.link_transform(i, *theta);
        }
        acc
    }
}
