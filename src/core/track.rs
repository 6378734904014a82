//! Per-source tracking: the latest accepted frame of each camera and the latest robot state,
//! their freshness deadlines, and the plausibility checks that decide whether data is real.
//!
//! Hazard covered here: acting on data that is stale, out of order or impossible as if it were
//! a true picture of the cell (the thesis and ssm_safety read a missing person as "nobody
//! there"; here missing means stale, and stale or impossible means stop).

use std::time::Duration;

use crate::geometry::{self, BodyCapsules, HumanModel, RobotCapsules, RobotGeometry};
use crate::kinematics::RobotModel;

use super::config::CameraRequirement;
use super::fusion::{Bound, body_bound};
use super::input::{Body, CameraObservation, PointCloudObservation, RobotFinding, RobotStatus};
use super::state::Implausible;
use super::time::Time;

/// Coordinates beyond this (m) cannot be in any cell: a unit or calibration error.
pub const MAX_ABS_COORDINATE_M: f64 = 100.0;

/// Tolerance on the model's joint speed limits before a reported speed is implausible.
const JOINT_SPEED_TOLERANCE: f64 = 1.2;

/// Tolerance on joint position limits (rad): encoders report slightly past a soft limit.
const JOINT_LIMIT_TOLERANCE_RAD: f64 = 0.01;

/// The accepted skeleton frame of one camera.
#[derive(Debug, Clone)]
pub struct SkeletonFrame {
    /// The observation as received.
    pub obs: CameraObservation,
    /// Receive time.
    pub received: Time,
    /// Capsules of each body, precomputed once per frame.
    pub capsules: Vec<BodyCapsules>,
    /// Bounding sphere of each body's capsules (for pruning the fusion search).
    pub bounds: Vec<Option<Bound>>,
    /// Stale at or after this time.
    pub deadline: Time,
}

/// The accepted point-cloud frame of one camera.
#[derive(Debug, Clone)]
pub struct CloudFrame {
    /// The observation as received.
    pub obs: PointCloudObservation,
    /// Stale at or after this time.
    pub deadline: Time,
}

/// What the core knows about one configured camera.
#[derive(Debug, Clone)]
pub struct CameraTrack {
    /// The configured requirement.
    pub req: CameraRequirement,
    /// Latest accepted skeleton frame.
    pub skeleton: Option<SkeletonFrame>,
    /// Latest accepted point cloud.
    pub cloud: Option<CloudFrame>,
    /// Set by an implausible frame, cleared by the next plausible one.
    pub implausible: Option<Implausible>,
    /// Body id of the latest rejected teleport (its last plausible position is a ghost).
    pub teleported: Option<u64>,
    /// Ordering state of the skeleton stream.
    pub skeleton_order: StreamOrder,
    /// Ordering state of the depth stream (its own connection, epoch and `seq`).
    pub cloud_order: StreamOrder,
    /// Frames accepted / ignored (out of order) counters.
    pub accepted: u64,
    /// Frames dropped as out of order or duplicate.
    pub out_of_order: u64,
}

/// What a stream has accepted so far: frames at or below it are replays or reorders.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StreamOrder {
    /// Sequence epoch of the newest accepted frame (a new sender connection starts a new one).
    pub epoch: u64,
    /// Highest sequence number accepted in that epoch.
    pub last_seq: Option<u64>,
    /// Latest capture time accepted (over every epoch: time never goes back).
    pub last_capture: Option<Time>,
}

impl StreamOrder {
    /// Whether a frame `(epoch, seq, t_capture)` is older than or equal to what was accepted.
    /// Hazard: a replayed or reordered frame renewing freshness with an old picture. A newer
    /// epoch (a restarted sender) restarts the `seq` check, but never the capture-time check.
    fn is_older(&self, epoch: u64, seq: u64, t_capture: Time) -> bool {
        let older_epoch = epoch < self.epoch;
        let older_seq = epoch == self.epoch && self.last_seq.is_some_and(|s| seq <= s);
        let older_time = self.last_capture.is_some_and(|t| t_capture < t);
        older_epoch || older_seq || older_time
    }

    fn accept(&mut self, epoch: u64, seq: u64, t_capture: Time) {
        self.epoch = epoch;
        self.last_seq = Some(seq);
        self.last_capture = Some(t_capture);
    }
}

/// Outcome of offering a frame to a camera track.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameVerdict {
    /// Accepted: freshness renewed.
    Accepted,
    /// Older than or equal to what we have: ignored, freshness not renewed.
    OutOfOrder,
    /// Impossible data: the camera's data is dropped and the core faults.
    Implausible(Implausible),
}

fn finite_point(p: &[f64; 3]) -> Result<(), Implausible> {
    if !p.iter().all(|v| v.is_finite()) {
        return Err(Implausible::NonFinite);
    }
    if p.iter().any(|v| v.abs() > MAX_ABS_COORDINATE_M) {
        return Err(Implausible::OutOfRange);
    }
    Ok(())
}

/// Checks one skeleton observation on its own (no history).
pub fn check_skeleton(obs: &CameraObservation) -> Result<(), Implausible> {
    for body in &obs.bodies {
        if !obs.joint_set.accepts_joint_count(body.joints.len()) {
            return Err(Implausible::WrongJointCount);
        }
        for j in body.joints.iter().flatten() {
            finite_point(&j.position)?;
            if !(0.0..=1.0).contains(&j.confidence) {
                return Err(Implausible::NonFinite);
            }
        }
    }
    Ok(())
}

/// Mean displacement speed (m/s) of the joints a body has in both frames, or `None` when they
/// share no joint.
fn body_speed(prev: &Body, next: &Body, dt_s: f64) -> Option<f64> {
    let mut sum = [0.0; 3];
    let mut n = 0usize;
    for (a, b) in prev.joints.iter().zip(&next.joints) {
        if let (Some(a), Some(b)) = (a, b) {
            for (s, (pb, pa)) in sum.iter_mut().zip(b.position.iter().zip(&a.position)) {
                *s += pb - pa;
            }
            n += 1;
        }
    }
    if n == 0 {
        return None;
    }
    let inv = 1.0 / n as f64;
    let d = (sum[0] * sum[0] + sum[1] * sum[1] + sum[2] * sum[2]).sqrt() * inv;
    Some(if dt_s > 0.0 {
        d / dt_s
    } else if d > 0.0 {
        f64::INFINITY
    } else {
        0.0
    })
}

impl CameraTrack {
    /// A track with no data yet (stale).
    pub fn new(req: CameraRequirement) -> CameraTrack {
        CameraTrack {
            req,
            skeleton: None,
            cloud: None,
            implausible: None,
            teleported: None,
            skeleton_order: StreamOrder::default(),
            cloud_order: StreamOrder::default(),
            accepted: 0,
            out_of_order: 0,
        }
    }

    fn deadline(&self, t_capture: Time, now: Time) -> Time {
        // Fresh from the earlier of capture and receive time: a capture stamp in the future
        // must not extend freshness.
        t_capture.min(now).saturating_add(self.req.timeout)
    }

    fn check_order(
        &mut self,
        cloud: bool,
        (epoch, seq, t_capture): (u64, u64, Time),
        now: Time,
    ) -> Result<(), FrameVerdict> {
        if t_capture > now.saturating_add(self.req.timeout) {
            return Err(FrameVerdict::Implausible(Implausible::FutureTimestamp));
        }
        let order = if cloud {
            &self.cloud_order
        } else {
            &self.skeleton_order
        };
        if order.is_older(epoch, seq, t_capture) {
            self.out_of_order += 1;
            return Err(FrameVerdict::OutOfOrder);
        }
        Ok(())
    }

    fn reject(&mut self, why: Implausible) -> FrameVerdict {
        // Drop everything this camera told us: its picture of the cell is not trustworthy.
        self.skeleton = None;
        self.cloud = None;
        self.implausible = Some(why);
        FrameVerdict::Implausible(why)
    }

    /// Offers a skeleton frame.
    pub fn offer_skeleton(
        &mut self,
        obs: CameraObservation,
        now: Time,
        human: &HumanModel,
        max_human_speed_mps: f64,
    ) -> FrameVerdict {
        if let Err(v) = self.check_order(false, (obs.epoch, obs.seq, obs.t_capture), now) {
            return match v {
                FrameVerdict::Implausible(why) => self.reject(why),
                other => other,
            };
        }
        if let Err(why) = check_skeleton(&obs) {
            return self.reject(why);
        }
        // Hazard: a tracking glitch that swaps or jumps a body (a person "teleporting" away
        // from the robot would read as safe). Compare with the previous frame of this camera.
        if let Some(prev) = &self.skeleton {
            let dt = obs
                .t_capture
                .saturating_duration_since(prev.obs.t_capture)
                .as_secs_f64();
            for body in &obs.bodies {
                if let Some(old) = prev.obs.bodies.iter().find(|b| b.id == body.id)
                    && prev.obs.joint_set == obs.joint_set
                    && body_speed(old, body, dt).is_some_and(|v| v > max_human_speed_mps)
                {
                    // The last plausible frame stays the reference (review F8): the jumped body
                    // is accepted only once consistent with it, and the controller turns the
                    // old position into a ghost. The frame itself renews nothing.
                    self.implausible = Some(Implausible::Teleport);
                    self.teleported = Some(body.id);
                    return FrameVerdict::Implausible(Implausible::Teleport);
                }
            }
        }
        let capsules: Vec<BodyCapsules> = obs
            .bodies
            .iter()
            .map(|b| geometry::body_capsules(human, obs.joint_set, b))
            .collect();
        let bounds = capsules.iter().map(body_bound).collect();
        self.skeleton_order
            .accept(obs.epoch, obs.seq, obs.t_capture);
        self.implausible = None;
        self.accepted += 1;
        let deadline = self.deadline(obs.t_capture, now);
        self.skeleton = Some(SkeletonFrame {
            obs,
            received: now,
            capsules,
            bounds,
            deadline,
        });
        FrameVerdict::Accepted
    }

    /// Offers a point-cloud frame.
    pub fn offer_cloud(&mut self, obs: PointCloudObservation, now: Time) -> FrameVerdict {
        if let Err(v) = self.check_order(true, (obs.epoch, obs.seq, obs.t_capture), now) {
            return match v {
                FrameVerdict::Implausible(why) => self.reject(why),
                other => other,
            };
        }
        for p in &obs.points {
            let p = [f64::from(p[0]), f64::from(p[1]), f64::from(p[2])];
            if let Err(why) = finite_point(&p) {
                return self.reject(why);
            }
        }
        self.cloud_order.accept(obs.epoch, obs.seq, obs.t_capture);
        self.implausible = None;
        self.accepted += 1;
        let deadline = self.deadline(obs.t_capture, now);
        self.cloud = Some(CloudFrame { obs, deadline });
        FrameVerdict::Accepted
    }

    /// The skeleton frame, if still fresh at `now`.
    pub fn fresh_skeleton(&self, now: Time) -> Option<&SkeletonFrame> {
        self.skeleton.as_ref().filter(|f| now < f.deadline)
    }

    /// The cloud frame, if still fresh at `now`.
    pub fn fresh_cloud(&self, now: Time) -> Option<&CloudFrame> {
        self.cloud.as_ref().filter(|f| now < f.deadline)
    }

    /// Fresh when any of its data is fresh.
    pub fn is_fresh(&self, now: Time) -> bool {
        self.fresh_skeleton(now).is_some() || self.fresh_cloud(now).is_some()
    }

    /// Age of the newest data (from capture time), if any.
    pub fn age(&self, now: Time) -> Option<Duration> {
        let t = [
            self.skeleton.as_ref().map(|f| f.obs.t_capture),
            self.cloud.as_ref().map(|f| f.obs.t_capture),
        ]
        .into_iter()
        .flatten()
        .max()?;
        Some(now.saturating_duration_since(t))
    }

    /// Next staleness deadline after `now`.
    pub fn next_deadline(&self, now: Time) -> Option<Time> {
        [
            self.skeleton.as_ref().map(|f| f.deadline),
            self.cloud.as_ref().map(|f| f.deadline),
        ]
        .into_iter()
        .flatten()
        .filter(|d| *d > now)
        .min()
    }
}

/// Whether the cameras have the cell in view at `now`: every required camera fresh, and some
/// camera at all. Only then is "nobody there" evidence (a separation clear, persons the
/// tracker lost gone).
#[must_use]
pub fn cell_in_view(cameras: &[CameraTrack], now: Time) -> bool {
    cameras.iter().all(|c| !c.req.required || c.is_fresh(now))
        && cameras.iter().any(|c| c.is_fresh(now))
}

/// The robot as the core knows it.
#[derive(Debug, Clone, Default)]
pub struct RobotTrack {
    /// Link state as last reported.
    pub connected: bool,
    /// Latest plausible status and its receive time.
    pub status: Option<(RobotStatus, Time)>,
    /// Capsules at the latest status, and the velocities of each capsule's end points.
    pub capsules: Option<(RobotCapsules, Vec<LinkVelocity>)>,
    /// Set by an implausible status, cleared by the next plausible one.
    pub implausible: Option<Implausible>,
    /// What the link last found wrong (`Input::RobotFindings`), in the link's order.
    pub findings: Vec<RobotFinding>,
    /// The controller's clock against the core's, from the reports' own timestamps.
    pub clock: ControllerClock,
}

/// How fast the clock offset estimate may rise (s per s of controller time): far above any
/// crystal's drift (tens of ppm), far below a queue filling up, so a report delayed on the
/// network does not move the estimate while drift is still followed.
pub const CLOCK_OFFSET_RISE_PER_S: f64 = 1e-3;

/// The robot controller's clock as the core's clock (pure): the offset of the least-delayed
/// report seen (receive time minus the controller's `timestamp`), allowed to rise slowly so
/// that drift is followed. A report that sat in a queue (a saturated link, a TCP
/// retransmission) arrives later than its timestamp says, so with this offset the core can tell
/// *when* a report describes the arm, not only when it arrived: the stop supervision judges a
/// late report at the moment it describes (bounded by the robot state timeout), instead of
/// mistaking an old picture of a decelerating arm for one that does not stop.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ControllerClock {
    /// Estimated core time minus controller time (s), and the controller time it was last
    /// updated at.
    offset: Option<(f64, f64)>,
}

impl ControllerClock {
    /// A report with controller time `controller_s` arrived at `received`. A controller clock
    /// that went back (a restarted controller) starts the estimate over.
    pub fn observe(&mut self, controller_s: f64, received: Time) {
        if !controller_s.is_finite() {
            return;
        }
        let sample = received.as_secs_f64() - controller_s;
        self.offset = Some(match self.offset {
            Some((prev, at)) if controller_s >= at => {
                let risen = prev + (controller_s - at) * CLOCK_OFFSET_RISE_PER_S;
                (sample.min(risen), controller_s)
            }
            _ => (sample, controller_s),
        });
    }

    /// The core time (s) a report with controller time `controller_s` describes, once any
    /// report has been seen.
    pub fn describes(&self, controller_s: f64) -> Option<f64> {
        let (offset, _) = self.offset?;
        controller_s.is_finite().then_some(controller_s + offset)
    }
}

/// Time step of the forward-kinematics central difference for link velocities (s).
pub const FD_STEP_S: f64 = 1e-3;

/// Velocities (m/s) of a link capsule's two end points. A rigid link's velocity field is affine,
/// so along the axis it interpolates these exactly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkVelocity {
    /// Velocity of end `a`.
    pub a: [f64; 3],
    /// Velocity of end `b`.
    pub b: [f64; 3],
}

fn link_velocities(
    model: &RobotModel,
    geom: &RobotGeometry,
    q: &[f64; 6],
    qd: &[f64; 6],
) -> Vec<LinkVelocity> {
    // Central difference of forward kinematics: second-order accurate, no Jacobian needed.
    let step = |sign: f64| {
        let mut q2 = *q;
        for (x, v) in q2.iter_mut().zip(qd) {
            *x += sign * v * FD_STEP_S;
        }
        geometry::robot_capsules(model, geom, &q2)
    };
    let (minus, plus) = (step(-1.0), step(1.0));
    let k = 0.5 / FD_STEP_S;
    let diff = |p: [f64; 3], m: [f64; 3]| [(p[0] - m[0]) * k, (p[1] - m[1]) * k, (p[2] - m[2]) * k];
    minus
        .links
        .iter()
        .zip(&plus.links)
        .map(|(m, p)| LinkVelocity {
            a: diff(p.a, m.a),
            b: diff(p.b, m.b),
        })
        .collect()
}

/// Checks a robot status against the model.
pub fn check_robot(st: &RobotStatus, model: &RobotModel) -> Result<(), Implausible> {
    let all = st.q.iter().chain(&st.qd).chain(&st.tcp_pose).chain([
        &st.speed_scaling,
        &st.target_speed_fraction,
        &st.controller_time_s,
    ]);
    if !all.into_iter().all(|v| v.is_finite()) {
        return Err(Implausible::NonFinite);
    }
    if !(0.0..=1.0).contains(&st.speed_scaling) || !(0.0..=1.0).contains(&st.target_speed_fraction)
    {
        return Err(Implausible::ScalingOutOfRange);
    }
    let lim = model.joint_limits();
    for i in 0..6 {
        if st.q[i] < lim.lower[i] - JOINT_LIMIT_TOLERANCE_RAD
            || st.q[i] > lim.upper[i] + JOINT_LIMIT_TOLERANCE_RAD
        {
            return Err(Implausible::JointOutOfLimits);
        }
        if st.qd[i].abs() > model.max_joint_speed()[i] * JOINT_SPEED_TOLERANCE {
            return Err(Implausible::JointOverspeed);
        }
    }
    Ok(())
}

impl RobotTrack {
    /// Offers a status; on success caches the capsules and link velocities.
    pub fn offer(
        &mut self,
        st: RobotStatus,
        now: Time,
        model: &RobotModel,
        geom: &RobotGeometry,
    ) -> Result<(), Implausible> {
        self.connected = true;
        if let Err(why) = check_robot(&st, model) {
            self.status = None;
            self.capsules = None;
            self.implausible = Some(why);
            return Err(why);
        }
        let caps = geometry::robot_capsules(model, geom, &st.q);
        let vel = link_velocities(model, geom, &st.q, &st.qd);
        self.capsules = Some((caps, vel));
        self.clock.observe(st.controller_time_s, now);
        self.status = Some((st, now));
        self.implausible = None;
        Ok(())
    }

    /// Recomputes the cached capsules (after a geometry change).
    pub fn recompute(&mut self, model: &RobotModel, geom: &RobotGeometry) {
        if let Some((st, now)) = self.status.take() {
            let _ = self.offer(st, now, model, geom);
        }
    }

    /// The link came up (a status follows; until then the state is not fresh).
    pub fn link_up(&mut self) {
        self.connected = true;
    }

    /// The link went down: forget the state (it no longer describes the robot).
    pub fn link_down(&mut self) {
        self.connected = false;
        self.status = None;
        self.capsules = None;
        self.findings.clear();
        // The next session may be another controller, or this one restarted.
        self.clock = ControllerClock::default();
    }

    /// Stale at or after this time.
    pub fn deadline(&self, timeout: Duration) -> Option<Time> {
        self.status.as_ref().map(|(_, t)| t.saturating_add(timeout))
    }

    /// Whether the state is fresh at `now`.
    pub fn is_fresh(&self, now: Time, timeout: Duration) -> bool {
        self.deadline(timeout).is_some_and(|d| now < d)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_controller_clock_keeps_the_least_delayed_offset_and_follows_drift_slowly() {
        let mut c = ControllerClock::default();
        assert_eq!(c.describes(5.0), None);
        // Controller time = core time + 100 s, reports 2 ms in flight.
        c.observe(100.0, Time::from_millis(2));
        assert!((c.describes(100.5).unwrap() - 0.502).abs() < 1e-9);
        // A report that queued for 300 ms moves the estimate only by the allowed rise (1 ms in
        // the 1 s of controller time since the last report), not by its 300 ms.
        c.observe(101.0, Time::from_millis(1_300));
        assert!((c.describes(101.0).unwrap() - 1.003).abs() < 1e-9);
        // A faster one lowers it at once.
        c.observe(102.0, Time::from_millis(2_001));
        assert!((c.describes(102.0).unwrap() - 2.001).abs() < 1e-9);
        // Drift: the offset rises by 0.5 ms over 10 s; the estimate rises with it (at most
        // CLOCK_OFFSET_RISE_PER_S, i.e. 10 ms in 10 s).
        c.observe(112.0, Time::from_nanos(12_001_500_000));
        assert!((c.describes(112.0).unwrap() - 12.0015).abs() < 1e-9);
        // A controller clock that went back (a restart) starts over.
        c.observe(3.0, Time::from_millis(20_000));
        assert!((c.describes(3.0).unwrap() - 20.0).abs() < 1e-9);
        // A link loss forgets it.
        let mut track = RobotTrack {
            clock: c,
            ..RobotTrack::default()
        };
        track.link_down();
        assert_eq!(track.clock.describes(3.0), None);
    }

    #[test]
    fn a_new_epoch_restarts_the_seq_check_but_never_the_clock() {
        let mut o = StreamOrder::default();
        let t = Time::from_millis;
        assert!(!o.is_older(1, 900, t(10)));
        o.accept(1, 900, t(10));
        // Same epoch: a replay or reorder.
        assert!(o.is_older(1, 900, t(20)));
        assert!(o.is_older(1, 5, t(20)));
        // A restarted sender at seq 0 on a new connection: accepted at once (not after 900).
        assert!(!o.is_older(2, 0, t(20)));
        o.accept(2, 0, t(20));
        // The old connection's late frames are now out of order, whatever their seq.
        assert!(o.is_older(1, 901, t(30)));
        // A new epoch never makes an older capture time acceptable.
        assert!(o.is_older(3, 0, t(15)));
    }
}
