//! `CoreSnapshot`: everything `/api/status` and the dashboard need from the core, as plain
//! serializable data (the daemon adds connection, config hash and HTTP-side fields).

use std::collections::{BTreeMap, VecDeque};

use serde::Serialize;

use super::config::{CoreConfig, Law};
use super::eval::{ClosestPair, Evaluation};
use super::faults::IgnoreReason;
use super::input::RobotStatus;
use super::latch::{Latches, Release};
use super::state::SafetyState;
use super::time::Time;
use super::track::{CameraTrack, RobotTrack};

/// One state change, for the event list.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct EventRecord {
    /// Monotonic time of the change, ms.
    pub t_ms: u64,
    /// New state name.
    pub state: String,
    /// Its cause (`Display` form) or speed limit, if any.
    pub cause: Option<String>,
}

/// Per-camera status.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraSnapshot {
    /// Camera id.
    pub id: String,
    /// Required by config.
    pub required: bool,
    /// Fresh now.
    pub fresh: bool,
    /// Age of the newest accepted data (from capture time), ms; null before the first frame.
    pub age_ms: Option<u64>,
    /// Bodies in the newest accepted skeleton frame (0 when stale).
    pub bodies: usize,
    /// Points in the newest accepted cloud (0 when stale or none).
    pub points: usize,
    /// Last accepted sequence number.
    pub last_seq: Option<u64>,
    /// Frames accepted by the core.
    pub frames_accepted: u64,
    /// Frames ignored as out of order or duplicated.
    pub frames_out_of_order: u64,
    /// Set when the camera's last frame was implausible.
    pub implausible: Option<String>,
}

/// Robot status as the core knows it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotSnapshot {
    /// The link reported up.
    pub connected: bool,
    /// The latest plausible status is fresh.
    pub fresh: bool,
    /// Age of the latest status, ms.
    pub age_ms: Option<u64>,
    /// The latest plausible status.
    pub status: Option<RobotStatus>,
}

/// One robot capsule for the dashboard.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CapsuleSnapshot {
    /// Link name.
    pub link: String,
    /// Segment start.
    pub a: [f64; 3],
    /// Segment end.
    pub b: [f64; 3],
    /// Radius, m.
    pub radius: f64,
}

/// One body for the dashboard.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BodySnapshot {
    /// Camera that saw it.
    pub camera: String,
    /// Tracker body id.
    pub id: u64,
    /// `kinect_v2_25` or `k4abt_32`.
    pub joint_set: String,
    /// `[x, y, z, conf]` or null, in joint-set order.
    pub joints: Vec<Option<[f64; 4]>>,
}

/// The law's parameters for the dashboard.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ZonesSnapshot {
    /// `zones` or `iso15066`.
    pub law: String,
    /// Zones law stop distance.
    pub stop_distance_m: Option<f64>,
    /// Zones law slow distance.
    pub slow_distance_m: Option<f64>,
    /// Resume hysteresis.
    pub resume_hysteresis_m: f64,
}

/// One person the tracker lost (a ghost), for `/api/status` and the dashboard.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct GhostSnapshot {
    /// The camera that lost it.
    pub camera: String,
    /// Its tracker id there.
    pub body_id: u64,
    /// Joint centroid where it was last seen, world frame (m).
    pub last_position: [f64; 3],
    /// How long ago it was last seen, ms.
    pub lost_ms: u64,
    /// How far it may have walked since (its capsules grow by this), m.
    pub reach_m: f64,
}

/// One latch, for `/api/status` and the dashboard.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, serde::Deserialize)]
pub struct LatchSnapshot {
    /// `implausible`, `fault`, `pose` or `separation`.
    pub kind: String,
    /// What armed it (`Display` form).
    pub cause: String,
    /// `held`, `clearing` or `awaiting_reset`.
    pub phase: String,
    /// Only an operator reset releases it.
    pub manual: bool,
}

/// Everything `/api/status` needs from the core.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CoreSnapshot {
    /// Core time of the snapshot, ms.
    pub t_ms: u64,
    /// Spec state name.
    pub state: String,
    /// Cause (`Display` form) of a stop, what limits the speed in `reduced_speed`
    /// (`separation_in_slow_zone`, `protective_separation_limits_speed`), or null.
    pub cause: Option<String>,
    /// Cause kind (bounded label) or null.
    pub cause_kind: Option<String>,
    /// When the current state began, ms (core time line).
    pub since_ms: u64,
    /// Commanded speed fraction (0 while stopped).
    pub speed_fraction: f64,
    /// Speed fraction the law allows now (before the ramp); 0 when it demands a stop.
    pub allowed_fraction: f64,
    /// Minimum separation, null when nobody is seen (or nothing is known).
    pub min_separation_m: Option<f64>,
    /// ISO law protective separation distance S_p at the commanded speed, for the most critical
    /// link (least margin; not necessarily the closest link); null under the zones law.
    pub protective_separation_m: Option<f64>,
    /// ISO law: that link's separation minus S_p (negative: violated); null otherwise.
    pub protective_margin_m: Option<f64>,
    /// Closest pair.
    pub closest: Option<ClosestPair>,
    /// Per camera, in config order.
    pub cameras: Vec<CameraSnapshot>,
    /// Robot.
    pub robot: RobotSnapshot,
    /// Robot capsules at the latest status.
    pub robot_capsules: Vec<CapsuleSnapshot>,
    /// Bodies of the fresh cameras.
    pub bodies: Vec<BodySnapshot>,
    /// Law parameters.
    pub zones: ZonesSnapshot,
    /// Last state changes (oldest first).
    pub events: Vec<EventRecord>,
    /// A loosening config change is waiting.
    pub config_pending: bool,
    /// The latches set now.
    pub latches: Vec<LatchSnapshot>,
    /// The start interlock holds the robot in `startup` until an operator start.
    pub awaiting_operator_start: bool,
    /// Persons the tracker lost, counted by every law like a person until evidence drops them.
    pub ghosts: Vec<GhostSnapshot>,
    /// Inputs the core ignored, by reason.
    pub ignored_inputs: BTreeMap<String, u64>,
}

/// What `build` reads from the controller.
#[derive(Debug)]
pub(super) struct View<'a> {
    pub(super) now: Time,
    pub(super) cfg: &'a CoreConfig,
    pub(super) pending: bool,
    pub(super) state: &'a SafetyState,
    pub(super) since: Time,
    pub(super) speed_fraction: f64,
    pub(super) eval: Option<&'a Evaluation>,
    pub(super) cameras: &'a [CameraTrack],
    pub(super) robot: &'a RobotTrack,
    pub(super) events: &'a VecDeque<EventRecord>,
    pub(super) ignored: &'a BTreeMap<IgnoreReason, u64>,
    pub(super) latches: &'a Latches,
    pub(super) awaiting_operator_start: bool,
    pub(super) ghosts: &'a [super::ghosts::Ghost],
}

fn ms(d: std::time::Duration) -> u64 {
    u64::try_from(d.as_millis()).unwrap_or(u64::MAX)
}

pub(super) fn build(v: View<'_>) -> CoreSnapshot {
    let now = v.now;
    let s = &v.cfg.safety;
    let cameras = v
        .cameras
        .iter()
        .map(|c| CameraSnapshot {
            id: c.req.id.clone(),
            required: c.req.required,
            fresh: c.is_fresh(now),
            age_ms: c.age(now).map(ms),
            bodies: c.fresh_skeleton(now).map_or(0, |f| f.obs.bodies.len()),
            points: c.fresh_cloud(now).map_or(0, |f| f.obs.points.len()),
            last_seq: c.skeleton_order.last_seq.or(c.cloud_order.last_seq),
            frames_accepted: c.accepted,
            frames_out_of_order: c.out_of_order,
            implausible: c.implausible.map(|i| i.as_str().to_string()),
        })
        .collect();
    let bodies = v
        .cameras
        .iter()
        .filter_map(|c| c.fresh_skeleton(now).map(|f| (c, f)))
        .flat_map(|(c, f)| {
            f.obs.bodies.iter().map(move |b| BodySnapshot {
                camera: c.req.id.clone(),
                id: b.id,
                joint_set: f.obs.joint_set.as_str().to_string(),
                joints: b
                    .joints
                    .iter()
                    .map(|j| j.map(|j| [j.position[0], j.position[1], j.position[2], j.confidence]))
                    .collect(),
            })
        })
        .collect();
    let robot_capsules = v
        .robot
        .capsules
        .as_ref()
        .map_or_else(Vec::new, |(caps, _)| {
            caps.links
                .iter()
                .map(|l| CapsuleSnapshot {
                    link: l.link.as_str().to_string(),
                    a: l.a,
                    b: l.b,
                    radius: l.radius,
                })
                .collect()
        });
    let (stop, slow) = match &s.law {
        Law::Zones(z) => (Some(z.stop_distance_m), Some(z.slow_distance_m)),
        Law::Iso15066(_) => (None, None),
    };
    let allowed = v.eval.map_or(0.0, |e| if e.stop { 0.0 } else { e.allowed });
    CoreSnapshot {
        t_ms: now.as_nanos() / 1_000_000,
        state: v.state.name().to_string(),
        cause: v.state.reason(),
        cause_kind: v
            .state
            .cause()
            .map_or_else(
                || v.state.speed_limit().map(|l| l.as_str()),
                |c| Some(c.kind()),
            )
            .map(str::to_owned),
        since_ms: v.since.as_nanos() / 1_000_000,
        speed_fraction: v.speed_fraction,
        allowed_fraction: allowed,
        min_separation_m: v.eval.and_then(|e| e.separation_m),
        protective_separation_m: v.eval.and_then(|e| e.protective_m),
        protective_margin_m: v.eval.and_then(|e| e.protective_margin_m),
        closest: v.eval.and_then(|e| e.closest.clone()),
        cameras,
        robot: RobotSnapshot {
            connected: v.robot.connected,
            fresh: v.robot.is_fresh(now, s.robot_state_timeout),
            age_ms: v
                .robot
                .status
                .as_ref()
                .map(|(_, t)| ms(now.saturating_duration_since(*t))),
            status: v.robot.status.as_ref().map(|(st, _)| st.clone()),
        },
        robot_capsules,
        bodies,
        zones: ZonesSnapshot {
            law: s.law.name().to_string(),
            stop_distance_m: stop,
            slow_distance_m: slow,
            resume_hysteresis_m: s.resume_hysteresis_m,
        },
        events: v.events.iter().cloned().collect(),
        config_pending: v.pending,
        latches: v
            .latches
            .iter()
            .map(|l| LatchSnapshot {
                kind: l.kind.as_str().to_owned(),
                cause: l.cause.to_string(),
                phase: l.phase.as_str().to_owned(),
                manual: v.latches.release(l.kind, &v.cfg.safety) == Release::OperatorReset,
            })
            .collect(),
        awaiting_operator_start: v.awaiting_operator_start,
        ghosts: v
            .ghosts
            .iter()
            .map(|g| GhostSnapshot {
                camera: g.camera_id.clone(),
                body_id: g.body_id,
                last_position: g.centroid,
                lost_ms: ms(now.saturating_duration_since(g.last_seen)),
                reach_m: g.reach_m(now, s.persistence.human_speed_mps),
            })
            .collect(),
        ignored_inputs: v
            .ignored
            .iter()
            .map(|(k, n)| (k.as_str().to_string(), *n))
            .collect(),
    }
}
