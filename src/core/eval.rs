//! One evaluation of the cell: fuse every fresh camera into the minimum separation, then apply
//! the configured separation law to get the speed fraction it allows.

use crate::geometry::{self, LinkCapsule, RobotCapsules};

use crate::perception::pointcloud;

use super::config::{Iso15066, Law, MIN_SPEED_FLOOR, SafetyConfig};
use super::fusion;
use super::input::RobotStatus;
use super::law;
use super::time::Time;
use super::track::{CameraTrack, LinkVelocity};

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
    /// ISO law: S_p at the currently commanded speed for the most critical link (the one with
    /// the least margin, which need not be the closest link).
    pub protective_m: Option<f64>,
    /// ISO law: that link's separation minus its S_p (negative: violated).
    pub protective_margin_m: Option<f64>,
    /// ISO law: the per-link pairs the law used.
    pub pairs: Vec<LinkPair>,
}

impl Evaluation {
    /// Recomputes the exported S_p and margin for the speed actually commanded this cycle.
    pub fn refresh_protective(&mut self, law: &Law, commanded: f64) {
        let Law::Iso15066(iso) = law else { return };
        let (sp, margin) = protective(iso, &self.pairs, commanded);
        self.protective_m = sp;
        self.protective_margin_m = margin;
    }
}

/// S_p at `commanded` for the link with the least margin, and that margin.
fn protective(iso: &Iso15066, pairs: &[LinkPair], commanded: f64) -> (Option<f64>, Option<f64>) {
    let critical = pairs
        .iter()
        .filter_map(|p| {
            let sp = law::protective_distance(iso, commanded * p.v_full)?;
            Some((p.separation_m - sp, sp))
        })
        .min_by(|a, b| a.0.total_cmp(&b.0));
    (
        critical
            .map(|(_, sp)| sp)
            .or_else(|| law::protective_distance(iso, 0.0)),
        critical.map(|(m, _)| m),
    )
}

/// One candidate pair for the ISO law: a link, its separation and its speed toward the person
/// at full slider.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkPair {
    /// Separation of this link from the nearest person, metres.
    pub separation_m: f64,
    /// This link's speed toward that person at full slider, m/s.
    pub v_full: f64,
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Velocity (m/s) of the point of `link`'s axis nearest to `p`: a rigid link's velocity field
/// is affine, so along its axis it interpolates the two end velocities exactly. (A surface point
/// differs by at most ω·radius, which the robot uncertainty Z_r covers.)
fn point_velocity(link: &LinkCapsule, v: &LinkVelocity, p: [f64; 3]) -> [f64; 3] {
    let ab = sub(link.b, link.a);
    let len2 = dot(ab, ab);
    let t = if len2 > 0.0 {
        (dot(sub(p, link.a), ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    [
        (1.0 - t) * v.a[0] + t * v.b[0],
        (1.0 - t) * v.a[1] + t * v.b[1],
        (1.0 - t) * v.a[2] + t * v.b[2],
    ]
}

/// Fuses the fresh cameras against the robot and applies the law.
pub fn evaluate(
    now: Time,
    cfg: &SafetyConfig,
    cloud_margin_m: Option<f64>,
    cameras: &[CameraTrack],
    robot: &(RobotCapsules, Vec<LinkVelocity>),
    status: &RobotStatus,
    commanded: f64,
) -> Evaluation {
    let caps = &robot.0;
    let iso = matches!(cfg.law, Law::Iso15066(_));
    let mut closest: Option<ClosestPair> = None;
    let mut consider = |c: ClosestPair| {
        if closest.as_ref().is_none_or(|b| c.distance_m < b.distance_m) {
            closest = Some(c);
        }
    };
    // Hazard: one camera occluded while another sees the person. The minimum over every fresh
    // camera and every body is the only safe fusion.
    let (best, per_link) = fusion::scan(now, cameras, caps, iso);
    if let Some(hit) = best
        && let Some(c) = fusion::resolve(now, cameras, caps, &hit)
    {
        consider(ClosestPair {
            camera: cameras[hit.camera].req.id.clone(),
            link: c.link.as_str().to_string(),
            body_id: c.body_id,
            part: c.part,
            robot_point: c.robot_point,
            human_point: c.human_point,
            distance_m: c.distance_m,
        });
    }
    // Point clouds: the robot's own points are removed with the robot state of this cycle.
    // Hazard: the robot hiding a person. Only points within the small margin of the robot's
    // surface go; a robot that moved since the capture leaves points behind, which stop it
    // (the safe direction).
    for cam in cameras {
        let Some(f) = cam.fresh_cloud(now) else {
            continue;
        };
        let found = match cloud_margin_m {
            Some(m) => pointcloud::self_filter_and_separation(&f.obs.points, caps, m),
            None => geometry::points_separation(caps, &f.obs.points),
        };
        if let Some(c) = found {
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
                    protective_margin_m: None,
                    pairs: Vec::new(),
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
                protective_margin_m: None,
                pairs: Vec::new(),
            }
        }
        Law::Iso15066(iso) => {
            let pairs = link_pairs(now, cameras, robot, &per_link, cloud_margin_m, status, iso);
            iso_evaluation(iso, cfg, pairs, separation_m, closest, commanded, floor)
        }
    }
}

/// Per robot link: the separation to the nearest person over all fresh cameras, and that
/// link's speed toward the person extrapolated to full slider.
fn link_pairs(
    now: Time,
    cameras: &[CameraTrack],
    robot: &(RobotCapsules, Vec<LinkVelocity>),
    per_link: &[Option<fusion::Hit>],
    cloud_margin_m: Option<f64>,
    status: &RobotStatus,
    iso: &Iso15066,
) -> Vec<LinkPair> {
    let (caps, vel) = robot;
    let effective = (status.target_speed_fraction * status.speed_scaling).max(MIN_SPEED_FLOOR);
    // Self-filtered clouds, once per evaluation (the same rule as
    // `perception::pointcloud::self_filter_and_separation`).
    let clouds: Vec<Vec<[f32; 3]>> = cameras
        .iter()
        .filter_map(|c| c.fresh_cloud(now))
        .map(|f| {
            f.obs
                .points
                .iter()
                .copied()
                .filter(|p| {
                    let x = [f64::from(p[0]), f64::from(p[1]), f64::from(p[2])];
                    cloud_margin_m
                        .is_none_or(|m| caps.signed_distance(x).is_none_or(|(d, _)| d >= m))
                })
                .collect()
        })
        .collect();
    let mut out = Vec::with_capacity(caps.links.len());
    for (li, (link, lv)) in caps.links.iter().zip(vel).enumerate() {
        let mut best: Option<(f64, [f64; 3], [f64; 3])> = None;
        let mut keep = |d: f64, r: [f64; 3], h: [f64; 3]| {
            if best.is_none_or(|b| d < b.0) {
                best = Some((d, r, h));
            }
        };
        if let Some(hit) = per_link.get(li).copied().flatten()
            && let Some((gap, cr, ch)) = fusion::axis_points(now, cameras, caps, &hit)
        {
            keep(gap, cr, ch);
        }
        if !clouds.is_empty() {
            let single = RobotCapsules { links: vec![*link] };
            for pts in &clouds {
                if let Some(c) = geometry::points_separation(&single, pts) {
                    keep(c.distance_m, c.robot_point, c.point);
                }
            }
        }
        let Some((d, rp, hp)) = best else { continue };
        let v = point_velocity(link, lv, rp);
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
    pairs: Vec<LinkPair>,
    separation_m: Option<f64>,
    closest: Option<ClosestPair>,
    commanded: f64,
    floor: f64,
) -> Evaluation {
    // The fraction each link allows: v_r(f) = f · v_full must keep S_p(v_r) <= d.
    let allowed_at = |margin: f64| -> Option<f64> {
        let mut f: f64 = 1.0;
        for p in &pairs {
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
    let (protective_m, protective_margin_m) = protective(iso, &pairs, commanded);
    Evaluation {
        separation_m,
        closest,
        allowed: allowed.unwrap_or(0.0).clamp(floor, 1.0),
        stop,
        clear,
        protective_m,
        protective_margin_m,
        pairs,
    }
}
