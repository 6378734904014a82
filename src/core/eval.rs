//! One evaluation of the cell: fuse every fresh camera into the minimum separation, then apply
//! the configured separation law to get the speed fraction it allows.

use crate::geometry::{self, LinkCapsule, RobotCapsules};

use super::config::{Iso15066, Law, MIN_SPEED_FLOOR, SafetyConfig};
use super::input::RobotStatus;
use super::law;
use super::time::Time;
use super::track::{CameraTrack, FD_STEP_S};

/// The closest robot-human pair, as the dashboard shows it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ClosestPair {
    /// Camera whose data gave it.
    pub camera: String,
    /// Robot link name (`forearm`, `tool`, ...).
    pub link: String,
    /// Tracker body id (0 for a point cloud).
    pub body_id: u64,
    /// Bone or joint name (`"point"` for a point cloud).
    pub part: String,
    /// Witness point on the robot surface.
    pub robot_point: [f64; 3],
    /// Witness point on the human surface.
    pub human_point: [f64; 3],
    /// Surface-to-surface distance, metres.
    pub distance_m: f64,
}

/// What one evaluation found.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// Minimum separation over all fresh cameras and bodies; `None` when the fresh cameras see
    /// nobody.
    pub separation_m: Option<f64>,
    /// The pair that gave it.
    pub closest: Option<ClosestPair>,
    /// The speed fraction the law allows, in [floor, 1]; meaningless when `stop`.
    pub allowed: f64,
    /// The law demands a stop.
    pub stop: bool,
    /// The separation is clear of the stop condition by the hysteresis margin.
    pub clear: bool,
    /// ISO law: S_p at the currently commanded speed for the most critical link.
    pub protective_m: Option<f64>,
}

/// One candidate pair for the ISO law: a link, its separation and its speed toward the person
/// at full slider.
struct LinkPair {
    separation_m: f64,
    v_full: f64,
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Velocity (m/s) of the point of `link` nearest to `p`, from the capsule at `q` and at
/// `q + qd·h`: a rigid link's velocity field is affine, so along its axis it interpolates the
/// two end velocities exactly.
fn point_velocity(now: &LinkCapsule, next: &LinkCapsule, p: [f64; 3]) -> [f64; 3] {
    let ab = sub(now.b, now.a);
    let len2 = dot(ab, ab);
    let t = if len2 > 0.0 {
        (dot(sub(p, now.a), ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let va = sub(next.a, now.a);
    let vb = sub(next.b, now.b);
    let inv = 1.0 / FD_STEP_S;
    [
        ((1.0 - t) * va[0] + t * vb[0]) * inv,
        ((1.0 - t) * va[1] + t * vb[1]) * inv,
        ((1.0 - t) * va[2] + t * vb[2]) * inv,
    ]
}

/// Fuses the fresh cameras against the robot and applies the law.
pub fn evaluate(
    now: Time,
    cfg: &SafetyConfig,
    cameras: &[CameraTrack],
    robot: &(RobotCapsules, RobotCapsules),
    status: &RobotStatus,
    commanded: f64,
) -> Evaluation {
    let (caps, caps_next) = robot;
    let mut closest: Option<ClosestPair> = None;
    let mut consider = |c: ClosestPair| {
        if closest.as_ref().is_none_or(|b| c.distance_m < b.distance_m) {
            closest = Some(c);
        }
    };
    // Hazard: one camera occluded while another sees the person. The minimum over every fresh
    // camera and every body is the only safe fusion.
    for cam in cameras {
        if let Some(f) = cam.fresh_skeleton(now)
            && let Some(c) = geometry::min_separation(caps, &f.capsules)
        {
            consider(ClosestPair {
                camera: cam.req.id.clone(),
                link: c.link.as_str().to_string(),
                body_id: c.body_id,
                part: c.part,
                robot_point: c.robot_point,
                human_point: c.human_point,
                distance_m: c.distance_m,
            });
        }
        if let Some(f) = cam.fresh_cloud(now)
            && let Some(c) = geometry::points_separation(caps, &f.obs.points)
        {
            consider(ClosestPair {
                camera: cam.req.id.clone(),
                link: c.link.as_str().to_string(),
                body_id: 0,
                part: "point".to_string(),
                robot_point: c.robot_point,
                human_point: c.point,
                distance_m: c.distance_m,
            });
        }
    }
    let separation_m = closest.as_ref().map(|c| c.distance_m);
    let floor = cfg.min_speed_fraction;
    match &cfg.law {
        Law::Zones(z) => {
            let Some(d) = separation_m else {
                return Evaluation {
                    separation_m,
                    closest,
                    allowed: 1.0,
                    stop: false,
                    clear: true,
                    protective_m: None,
                };
            };
            let raw = law::zones_fraction(z, d);
            Evaluation {
                separation_m,
                closest,
                allowed: raw.unwrap_or(0.0).max(floor),
                stop: raw.is_none(),
                // Hazard: chattering stop/go at the boundary (sensor noise of a few cm).
                clear: d > z.stop_distance_m + cfg.resume_hysteresis_m,
                protective_m: None,
            }
        }
        Law::Iso15066(iso) => {
            let pairs = link_pairs(now, cameras, caps, caps_next, status, iso);
            iso_evaluation(iso, cfg, &pairs, separation_m, closest, commanded, floor)
        }
    }
}

/// Per robot link: the separation to the nearest person over all fresh cameras, and that
/// link's speed toward the person extrapolated to full slider.
fn link_pairs(
    now: Time,
    cameras: &[CameraTrack],
    caps: &RobotCapsules,
    caps_next: &RobotCapsules,
    status: &RobotStatus,
    iso: &Iso15066,
) -> Vec<LinkPair> {
    let effective = (status.target_speed_fraction * status.speed_scaling).max(MIN_SPEED_FLOOR);
    let mut out = Vec::with_capacity(caps.links.len());
    for (link, next) in caps.links.iter().zip(&caps_next.links) {
        let single = RobotCapsules { links: vec![*link] };
        let mut best: Option<(f64, [f64; 3], [f64; 3])> = None;
        let mut keep = |d: f64, r: [f64; 3], h: [f64; 3]| {
            if best.is_none_or(|b| d < b.0) {
                best = Some((d, r, h));
            }
        };
        for cam in cameras {
            if let Some(f) = cam.fresh_skeleton(now)
                && let Some(c) = geometry::min_separation(&single, &f.capsules)
            {
                keep(c.distance_m, c.robot_point, c.human_point);
            }
            if let Some(f) = cam.fresh_cloud(now)
                && let Some(c) = geometry::points_separation(&single, &f.obs.points)
            {
                keep(c.distance_m, c.robot_point, c.point);
            }
        }
        let Some((d, rp, hp)) = best else { continue };
        let v = point_velocity(link, next, rp);
        let n = sub(hp, rp);
        let len = dot(n, n).sqrt();
        // Hazard: the robot's own motion toward the person. Only the component toward the
        // person counts (ISO/TS 15066 v_r); when the points coincide every direction is
        // "toward", so take the full speed.
        let toward = if len > 1e-9 {
            (dot(v, n) / len).max(0.0)
        } else {
            dot(v, v).sqrt()
        };
        let v_full = (toward / effective).max(iso.assumed_robot_speed_mps);
        out.push(LinkPair {
            separation_m: d,
            v_full,
        });
    }
    out
}

fn iso_evaluation(
    iso: &Iso15066,
    cfg: &SafetyConfig,
    pairs: &[LinkPair],
    separation_m: Option<f64>,
    closest: Option<ClosestPair>,
    commanded: f64,
    floor: f64,
) -> Evaluation {
    // The fraction each link allows: v_r(f) = f · v_full must keep S_p(v_r) <= d.
    let allowed_at = |margin: f64| -> Option<f64> {
        let mut f: f64 = 1.0;
        for p in pairs {
            let v_max = law::max_robot_speed(iso, p.separation_m - margin)?;
            if p.v_full > 0.0 {
                f = f.min(v_max / p.v_full);
            }
        }
        Some(f)
    };
    let allowed = allowed_at(0.0);
    // Hazard: a floor speed that is still too fast. When the law allows less than the floor
    // the robot must stop, not creep at the floor.
    let stop = allowed.is_none_or(|f| f < floor);
    let clear = allowed_at(cfg.resume_hysteresis_m).is_some_and(|f| f >= floor);
    // S_p exported for the most critical link at the commanded speed.
    let protective_m = pairs
        .iter()
        .filter_map(|p| {
            let sp = law::protective_distance(iso, commanded * p.v_full)?;
            Some((p.separation_m - sp, sp))
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, sp)| sp)
        .or_else(|| law::protective_distance(iso, 0.0));
    Evaluation {
        separation_m,
        closest,
        allowed: allowed.unwrap_or(0.0).clamp(floor, 1.0),
        stop,
        clear,
        protective_m,
    }
}
