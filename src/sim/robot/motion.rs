//! The simulator's motion model: joint-space trapezoidal moves (leading axis `a`/`v`, `t`
//! overrides), time scaling by the speed slider and pause ramp, `stopj` deceleration, and the
//! model's joint position and speed limits. Deterministic; time is an argument.

/// Joint position and speed limits of the simulated arm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Lower joint limits, rad.
    pub q_min: [f64; 6],
    /// Upper joint limits, rad.
    pub q_max: [f64; 6],
    /// Maximum joint speeds, rad/s.
    pub qd_max: [f64; 6],
}

/// Why a move cannot be planned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// The target is outside the joint limits.
    #[error("joint {joint} target {value:.4} rad is outside the limits")]
    JointLimit {
        /// Joint index (0-based).
        joint: usize,
        /// Requested angle.
        value: f64,
    },
    /// A non-finite or non-positive parameter.
    #[error("invalid motion parameter {0}")]
    BadParameter(&'static str),
}

/// A normalised trapezoid: path parameter s from 0 to 1 over `t_total` (path time).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Profile {
    t_total: f64,
    t_acc: f64,
    v_peak: f64,
}

impl Profile {
    /// s, ds/dτ, d²s/dτ² at path time τ.
    fn eval(&self, tau: f64) -> (f64, f64, f64) {
        let Profile {
            t_total,
            t_acc,
            v_peak,
        } = *self;
        if t_total <= 0.0 || tau >= t_total {
            return (1.0, 0.0, 0.0);
        }
        let tau = tau.max(0.0);
        let acc = if t_acc > 0.0 { v_peak / t_acc } else { 0.0 };
        if tau < t_acc {
            (0.5 * acc * tau * tau, acc * tau, acc)
        } else if tau <= t_total - t_acc {
            (
                0.5 * acc * t_acc * t_acc + v_peak * (tau - t_acc),
                v_peak,
                0.0,
            )
        } else {
            let rem = t_total - tau;
            (1.0 - 0.5 * acc * rem * rem, acc * rem, -acc)
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
enum Motion {
    Idle,
    Move {
        start: [f64; 6],
        delta: [f64; 6],
        profile: Profile,
        tau: f64,
    },
    Stop {
        q0: [f64; 6],
        qd0: [f64; 6],
        t_stop: f64,
        elapsed: f64,
    },
}

/// The arm: actual and target joint state and the current motion.
#[derive(Debug, Clone, PartialEq)]
pub struct Arm {
    limits: Limits,
    motion: Motion,
    /// Joint positions, rad.
    pub q: [f64; 6],
    /// Joint speeds, rad/s.
    pub qd: [f64; 6],
    /// Joint accelerations, rad/s².
    pub qdd: [f64; 6],
    /// Target of the current move (or the current position).
    pub target_q: [f64; 6],
}

const STANDSTILL: f64 = 1e-9;

impl Arm {
    /// An arm at rest at `q0`.
    pub fn new(q0: [f64; 6], limits: Limits) -> Arm {
        Arm {
            limits,
            motion: Motion::Idle,
            q: q0,
            qd: [0.0; 6],
            qdd: [0.0; 6],
            target_q: q0,
        }
    }

    /// Whether a move or stop is in progress.
    pub fn is_moving(&self) -> bool {
        !matches!(self.motion, Motion::Idle)
    }

    /// Whether a move (not a stop) is in progress.
    pub fn is_executing_move(&self) -> bool {
        matches!(self.motion, Motion::Move { .. })
    }

    /// Whether all joints are at standstill.
    pub fn at_standstill(&self) -> bool {
        self.qd.iter().all(|v| v.abs() < STANDSTILL)
    }

    /// The limits.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// Starts `movej(q, a, v, t)` from standstill: leading axis `a` rad/s², `v` rad/s, or the
    /// time `t` s when positive; stretched so no joint exceeds its speed limit.
    pub fn move_j(&mut self, q: [f64; 6], a: f64, v: f64, t: f64) -> Result<(), PlanError> {
        for (joint, &value) in q.iter().enumerate() {
            if !value.is_finite() {
                return Err(PlanError::BadParameter("q"));
            }
            if value < self.limits.q_min[joint] || value > self.limits.q_max[joint] {
                return Err(PlanError::JointLimit { joint, value });
            }
        }
        if !(t.is_finite() && t >= 0.0) {
            return Err(PlanError::BadParameter("t"));
        }
        if t == 0.0 && !(a.is_finite() && a > 0.0 && v.is_finite() && v > 0.0) {
            return Err(PlanError::BadParameter("a/v"));
        }
        let start = self.q;
        let delta: [f64; 6] = std::array::from_fn(|i| q[i] - start[i]);
        let lead = delta.iter().fold(0.0f64, |m, d| m.max(d.abs()));
        self.target_q = q;
        if lead < 1e-12 {
            self.motion = Motion::Idle;
            return Ok(());
        }
        // Normalise by the leading axis distance: path parameter s in [0, 1].
        let (a_n, v_n) = (a / lead, v / lead);
        let mut profile = if t > 0.0 {
            let t_acc = t * 0.25;
            Profile {
                t_total: t,
                t_acc,
                v_peak: 1.0 / (t - t_acc),
            }
        } else if v_n * v_n / a_n >= 1.0 {
            let t_acc = (1.0 / a_n).sqrt();
            Profile {
                t_total: 2.0 * t_acc,
                t_acc,
                v_peak: a_n * t_acc,
            }
        } else {
            let t_acc = v_n / a_n;
            Profile {
                t_total: 1.0 / v_n + t_acc,
                t_acc,
                v_peak: v_n,
            }
        };
        // Joint speed limits: stretch the whole profile in time (the path is kept).
        let stretch = delta
            .iter()
            .zip(&self.limits.qd_max)
            .map(|(d, max)| d.abs() * profile.v_peak / max)
            .fold(1.0f64, f64::max);
        if stretch > 1.0 {
            profile.t_total *= stretch;
            profile.t_acc *= stretch;
            profile.v_peak /= stretch;
        }
        self.motion = Motion::Move {
            start,
            delta,
            profile,
            tau: 0.0,
        };
        Ok(())
    }

    /// Decelerates all joints to zero at `a` rad/s² on the leading axis, keeping the path.
    pub fn stop_j(&mut self, a: f64) -> Result<(), PlanError> {
        if !(a.is_finite() && a > 0.0) {
            return Err(PlanError::BadParameter("a"));
        }
        let lead = self.qd.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        self.target_q = self.q;
        if lead < STANDSTILL {
            self.motion = Motion::Idle;
            self.qd = [0.0; 6];
            return Ok(());
        }
        self.motion = Motion::Stop {
            q0: self.q,
            qd0: self.qd,
            t_stop: lead / a,
            elapsed: 0.0,
        };
        Ok(())
    }

    /// Advances by `dt` seconds of real time; a move advances by `dt * scaling` of path time
    /// (the speed slider and pause ramp), a stop in real time.
    pub fn step(&mut self, dt: f64, scaling: f64) {
        let dt = if dt.is_finite() { dt.max(0.0) } else { 0.0 };
        let scaling = if scaling.is_finite() {
            scaling.clamp(0.0, 1.0)
        } else {
            0.0
        };
        match &mut self.motion {
            Motion::Idle => {
                self.qd = [0.0; 6];
                self.qdd = [0.0; 6];
            }
            Motion::Move {
                start,
                delta,
                profile,
                tau,
            } => {
                *tau += dt * scaling;
                let (s, ds, dds) = profile.eval(*tau);
                for i in 0..6 {
                    self.q[i] = start[i] + delta[i] * s;
                    self.qd[i] = delta[i] * ds * scaling;
                    self.qdd[i] = delta[i] * dds * scaling * scaling;
                }
                if *tau >= profile.t_total {
                    self.q = self.target_q;
                    self.motion = Motion::Idle;
                    self.qd = [0.0; 6];
                    self.qdd = [0.0; 6];
                }
            }
            Motion::Stop {
                q0,
                qd0,
                t_stop,
                elapsed,
            } => {
                *elapsed = (*elapsed + dt).min(*t_stop);
                let e = *elapsed;
                for i in 0..6 {
                    self.q[i] = q0[i] + qd0[i] * (e - e * e / (2.0 * *t_stop));
                    self.qd[i] = qd0[i] * (1.0 - e / *t_stop);
                    self.qdd[i] = -qd0[i] / *t_stop;
                }
                if e >= *t_stop {
                    self.motion = Motion::Idle;
                    self.qd = [0.0; 6];
                    self.qdd = [0.0; 6];
                    self.target_q = self.q;
                }
            }
        }
        // Position limits are hard: a controller protective-stops before crossing them.
        for i in 0..6 {
            self.q[i] = self.q[i].clamp(self.limits.q_min[i], self.limits.q_max[i]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: Limits = Limits {
        q_min: [-6.3; 6],
        q_max: [6.3; 6],
        qd_max: [2.0; 6],
    };

    fn run(arm: &mut Arm, seconds: f64, scaling: f64) -> f64 {
        let dt = 0.002;
        let mut peak = 0.0f64;
        for _ in 0..(seconds / dt) as usize {
            arm.step(dt, scaling);
            peak = peak.max(arm.qd[0].abs());
        }
        peak
    }

    #[test]
    fn trapezoid_reaches_target_with_leading_axis_speed() {
        let mut arm = Arm::new([0.0; 6], LIMITS);
        arm.move_j([1.0, 0.5, 0.0, 0.0, 0.0, 0.0], 1.0, 0.5, 0.0)
            .unwrap();
        // 1 rad at v 0.5, a 1: t = 1/0.5 + 0.5 = 2.5 s.
        let peak = run(&mut arm, 2.4, 1.0);
        assert!(arm.is_moving());
        assert!((peak - 0.5).abs() < 1e-6, "peak {peak}");
        run(&mut arm, 0.2, 1.0);
        assert!(!arm.is_moving());
        assert_eq!(arm.q[..2], [1.0, 0.5]);
    }

    #[test]
    fn slider_scales_time_and_speed_limits_stretch() {
        let mut arm = Arm::new([0.0; 6], LIMITS);
        arm.move_j([1.0, 0.0, 0.0, 0.0, 0.0, 0.0], 1.0, 0.5, 0.0)
            .unwrap();
        let peak = run(&mut arm, 4.9, 0.5);
        assert!((peak - 0.25).abs() < 1e-6);
        assert!(arm.is_moving(), "half speed takes twice as long (5 s)");
        run(&mut arm, 0.2, 0.5);
        assert!(!arm.is_moving());

        let mut arm = Arm::new([0.0; 6], LIMITS);
        arm.move_j([3.0, 0.0, 0.0, 0.0, 0.0, 0.0], 100.0, 10.0, 0.0)
            .unwrap();
        let peak = run(&mut arm, 3.0, 1.0);
        assert!(peak <= 2.0 + 1e-9, "speed limit kept: {peak}");
    }

    #[test]
    fn stopj_decelerates_at_a() {
        let mut arm = Arm::new([0.0; 6], LIMITS);
        arm.move_j([2.0, -2.0, 0.0, 0.0, 0.0, 0.0], 2.0, 1.0, 0.0)
            .unwrap();
        run(&mut arm, 1.0, 1.0);
        assert!((arm.qd[0] - 1.0).abs() < 1e-9);
        arm.stop_j(4.0).unwrap();
        run(&mut arm, 0.2, 1.0);
        assert!(
            (arm.qd[0] - 0.2).abs() < 1e-6,
            "1 rad/s - 4 * 0.2 s = 0.2, got {}",
            arm.qd[0]
        );
        assert!((arm.qd[1] + 0.2).abs() < 1e-6, "path kept");
        run(&mut arm, 0.1, 1.0);
        assert!(!arm.is_moving() && arm.at_standstill());
    }

    #[test]
    fn joint_limits_reject_targets_and_t_overrides() {
        let mut arm = Arm::new([0.0; 6], LIMITS);
        assert!(matches!(
            arm.move_j([7.0, 0.0, 0.0, 0.0, 0.0, 0.0], 1.0, 1.0, 0.0),
            Err(PlanError::JointLimit { joint: 0, .. })
        ));
        arm.move_j([0.5, 0.0, 0.0, 0.0, 0.0, 0.0], 1.0, 1.0, 3.0)
            .unwrap();
        run(&mut arm, 2.9, 1.0);
        assert!(arm.is_moving());
        run(&mut arm, 0.2, 1.0);
        assert!(!arm.is_moving());
    }
}
