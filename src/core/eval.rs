//! One evaluation of the cell: fuse every fresh camera into the minimum separation, then apply
//! the configured separation law to get the speed fraction it allows.

use crate::geometry::{self, BodyCapsules, LinkCapsule, RobotCapsules};

use crate::perception::pointcloud;

use super::config::{Iso15066, Law, MIN_SPEED_FLOOR, SafetyConfig};
use super::fusion;
use super::ghosts::GhostBody;
use super::input::RobotStatus;
use super::latch::Evidence;
use super::law::{self, ArmMotion};
use super::state::Cause;
use super::time::Time;
use super::track::{self, CameraTrack, LinkVelocity};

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
    /// ISO law: the arm's motion the law used.
    pub arm: ArmMotion,
    /// ISO law: the pairs evaluated exactly.
    pub pairs: Vec<LinkPair>,
    /// ISO law: the commanded fraction `protective_m` and `protective_margin_m` are for.
    protective_at: Option<f64>,
}

impl Evaluation {
    /// Recomputes the exported S_p and margin for the speed actually commanded this cycle
    /// (with the law this evaluation was made with). A fraction equal to the one they were
    /// computed for keeps them: they are a function of it, the arm and the pairs only.
    pub fn refresh_protective(&mut self, law: &Law, commanded: f64) {
        let Law::Iso15066(iso) = law else { return };
        if self
            .protective_at
            .is_some_and(|f| f.to_bits() == commanded.to_bits())
        {
            return;
        }
        let (sp, margin) = protective(iso, &self.arm, &self.pairs, commanded);
        self.protective_m = sp;
        self.protective_margin_m = margin;
        self.protective_at = Some(commanded);
    }
}

/// The separation latch's evidence: a person at or inside the stop distance (`eval.stop`) is
/// active; the separation beyond the stop distance plus the hysteresis (`eval.clear`), with
/// the cell in view, is clear; the band in between, or no evaluation at all, is unknown (no
/// progress towards a resume). Clearance needs fresh frames from every required camera (and
/// from some camera at all): stale or missing data never advances the resume timer, so after
/// a camera fault a full resume delay of fresh evidence is needed.
#[must_use]
pub fn separation_evidence(
    eval: Option<&Evaluation>,
    law: &Law,
    cameras: &[CameraTrack],
    now: Time,
) -> Evidence {
    let cause = match law {
        Law::Zones(_) => Cause::SeparationBelowStopDistance,
        Law::Iso15066(_) => Cause::SeparationBelowProtectiveDistance,
    };
    match eval {
        Some(e) if e.stop => Evidence::Active(cause),
        Some(e) if e.clear && track::cell_in_view(cameras, now) => Evidence::Clear,
        _ => Evidence::Unknown,
    }
}

/// S_p at `commanded` for the evaluated pair with the least margin, and that margin.
fn protective(
    iso: &Iso15066,
    arm: &ArmMotion,
    pairs: &[LinkPair],
    commanded: f64,
) -> (Option<f64>, Option<f64>) {
    // T_s depends on the fraction only: once, not once per pair (the same arithmetic as
    // `law::pair_protective_distance`, so the same values to the bit).
    let t_s = law::arm_stopping_time(iso, arm, commanded);
    let s_p =
        |v: f64| t_s.and_then(|t_s| law::pair_protective_distance_with(iso, t_s, v, commanded));
    let critical = pairs
        .iter()
        .filter_map(|p| {
            let sp = s_p(p.v_full)?;
            Some((p.separation_m - sp, sp))
        })
        .min_by(|a, b| a.0.total_cmp(&b.0));
    (
        critical.map(|(_, sp)| sp).or_else(|| s_p(0.0)),
        critical.map(|(m, _)| m),
    )
}

/// One (robot capsule, body part or point) pair the ISO law evaluated exactly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkPair {
    /// Index of the robot capsule.
    pub link: usize,
    /// Surface separation of the pair, metres (0 when overlapping).
    pub separation_m: f64,
    /// Speed of the capsule's witness point toward the human point at full slider, m/s.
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

/// Fuses the fresh cameras and the ghosts (persons the tracker lost, inflated by their reach)
/// against the robot and applies the law. `slowed` (the core is not in `normal`) applies the
/// law's hysteresis between `normal` and `reduced_speed`: full speed again needs the
/// separation beyond the boundary that slowed the robot by `resume_hysteresis_m`.
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    now: Time,
    cfg: &SafetyConfig,
    cloud_margin_m: Option<f64>,
    cameras: &[CameraTrack],
    ghosts: &[GhostBody],
    robot: &(RobotCapsules, Vec<LinkVelocity>),
    status: &RobotStatus,
    commanded: f64,
    slowed: bool,
) -> Evaluation {
    let caps = &robot.0;
    let mut closest: Option<ClosestPair> = None;
    let mut consider = |c: ClosestPair| {
        if closest.as_ref().is_none_or(|b| c.distance_m < b.distance_m) {
            closest = Some(c);
        }
    };
    // Hazard: one camera occluded while another sees the person. The minimum over every fresh
    // camera and every body is the only safe fusion.
    // Every fresh body, then every ghost, and each one's (body, link) lower bounds: computed
    // once for the scan, the ghosts' nearest pair and the ISO search, which all prune by them.
    let mut bodies = fresh_bodies(now, cameras, ghosts.len());
    let tracked = bodies.len();
    bodies.extend(ghosts.iter().map(|g| (&g.capsules, g.bound.as_ref())));
    let lbs = fusion::lower_bounds(caps, &bodies);
    let split = (tracked * caps.links.len()).min(lbs.len());
    let best = fusion::scan(now, cameras, caps, &lbs[..split]);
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
    // Hazard: a person the tracker lost is still there. A ghost counts like a person.
    if !ghosts.is_empty() {
        let ghost_bodies = bodies.get(tracked..).unwrap_or(&[]);
        if let Some((gi, c)) = fusion::nearest(caps, ghost_bodies, &lbs[split..]) {
            consider(ClosestPair {
                camera: ghosts[gi].camera_id.clone(),
                link: c.link.as_str().to_string(),
                body_id: c.body_id,
                part: format!("ghost {}", c.part),
                robot_point: c.robot_point,
                human_point: c.human_point,
                distance_m: c.distance_m,
            });
        }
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
                    arm: ArmMotion::default(),
                    pairs: Vec::new(),
                    protective_at: None,
                };
            };
            let raw = law::zones_fraction_hysteresis(z, d, slowed, cfg.resume_hysteresis_m);
            Evaluation {
                separation_m,
                closest,
                allowed: raw.unwrap_or(0.0).max(floor),
                stop: raw.is_none(),
                // Hazard: chattering stop/go at the boundary (sensor noise of a few cm).
                clear: d > z.stop_distance_m + cfg.resume_hysteresis_m,
                protective_m: None,
                protective_margin_m: None,
                arm: ArmMotion::default(),
                pairs: Vec::new(),
                protective_at: None,
            }
        }
        Law::Iso15066(iso) => iso_evaluation(
            now,
            cameras,
            (&bodies, &lbs),
            robot,
            cloud_margin_m,
            status,
            iso,
            cfg,
            (separation_m, closest, best),
            (commanded, slowed),
        ),
    }
}

/// The arm's motion at full slider: the fastest joint and the fastest capsule end point.
pub fn arm_motion(
    vel: &[LinkVelocity],
    status: &RobotStatus,
    stop_deceleration_rad_s2: f64,
) -> ArmMotion {
    let effective = effective_slider(status);
    let omega = status.qd.iter().fold(0.0_f64, |m, w| m.max(w.abs()));
    let v_arm = vel
        .iter()
        .map(|v| norm(v.a).max(norm(v.b)))
        .fold(0.0_f64, f64::max);
    ArmMotion {
        omega_full_rad_s: omega / effective,
        v_arm_full_mps: v_arm / effective,
        stop_deceleration_rad_s2,
    }
}

/// The slider the measured speeds were taken at (UR time scaling: speed ∝ slider · scaling),
/// floored so a robot reported at a 0 slider still extrapolates finitely.
fn effective_slider(status: &RobotStatus) -> f64 {
    (status.target_speed_fraction * status.speed_scaling).max(MIN_SPEED_FLOOR)
}

fn norm(v: [f64; 3]) -> f64 {
    dot(v, v).sqrt()
}

/// Midpoint and half length of the segment `a`-`b`: every point of it is within the half
/// length of the midpoint.
fn sphere(a: [f64; 3], b: [f64; 3]) -> ([f64; 3], f64) {
    let m = [
        0.5 * (a[0] + b[0]),
        0.5 * (a[1] + b[1]),
        0.5 * (a[2] + b[2]),
    ];
    (m, 0.5 * norm(sub(b, a)))
}

/// How far above the search threshold a sphere bound must be before a pair is skipped
/// without its exact distance (m): far beyond the rounding of metre-scale arithmetic, far
/// below anything the law resolves.
const BOUND_SLACK_M: f64 = 1e-9;

/// The speed at full slider of a capsule's axis point `rp` toward the human point `hp`.
/// Hazard: the robot's own motion toward the person. Only the component toward the person
/// counts in S_r and S_s (T_s is the whole arm's); when the points coincide every direction is
/// "toward", so take the full speed.
fn toward_full(link: &LinkCapsule, lv: &LinkVelocity, rp: [f64; 3], hp: [f64; 3], k: f64) -> f64 {
    let v = point_velocity(link, lv, rp);
    let n = sub(hp, rp);
    let len = norm(n);
    let toward = if len > 1e-9 {
        (dot(v, n) / len).max(0.0)
    } else {
        norm(v)
    };
    toward * k
}

/// Self-filtered clouds, once per evaluation (the same rule as
/// `perception::pointcloud::self_filter_and_separation`).
fn filtered_clouds(
    now: Time,
    cameras: &[CameraTrack],
    caps: &RobotCapsules,
    cloud_margin_m: Option<f64>,
) -> Vec<Vec<[f64; 3]>> {
    cameras
        .iter()
        .filter_map(|c| c.fresh_cloud(now))
        .map(|f| {
            f.obs
                .points
                .iter()
                .map(|p| [f64::from(p[0]), f64::from(p[1]), f64::from(p[2])])
                .filter(|x| {
                    cloud_margin_m
                        .is_none_or(|m| caps.signed_distance(*x).is_none_or(|(d, _)| d >= m))
                })
                .collect()
        })
        .collect()
}

/// What the per-pair search found.
#[derive(Debug, Clone, PartialEq)]
pub struct IsoSearch {
    /// The largest fraction every pair allows; `None`: some pair demands a stop.
    pub allowed: Option<f64>,
    /// The pairs evaluated exactly (the others were proven not to lower `allowed`).
    pub pairs: Vec<LinkPair>,
}

/// Everything one ISO search needs besides the pairs' geometry.
#[derive(Debug, Clone, Copy)]
pub struct IsoInputs<'a> {
    /// The law's parameters.
    pub iso: &'a Iso15066,
    /// The arm's motion this cycle.
    pub arm: ArmMotion,
    /// Robot capsules and their end-point velocities.
    pub robot: &'a (RobotCapsules, Vec<LinkVelocity>),
    /// Measured speed → full slider factor (1 / effective slider).
    pub to_full: f64,
}

/// The ISO/TS 15066 constraint for every (robot capsule, body part) pair and every (capsule,
/// cloud point) pair, each with the velocity at that pair's witness point; `margin_m` is
/// subtracted from every separation (the resume hysteresis). The result is the minimum over
/// all pairs of the largest fraction each allows, so adding a body can only lower it.
///
/// Pruning is exact: S_p is non-decreasing in the pair's directed speed, and no point of a
/// capsule moves faster than its faster end (the velocity field of a rigid link is affine), so
/// a pair whose separation is at least S_p at the current best fraction with that end speed
/// cannot lower the best fraction and is skipped; bodies are skipped by their bounding capsule
/// the same way (`lbs` is [`fusion::lower_bounds`] of `skeletons`; a missing entry prunes
/// nothing). (`props::iso_pruned_search_equals_brute_force` checks it.)
///
/// `start` is where the best fraction starts (1, or an upper bound of the answer known from
/// another search: the search with the hysteresis margin starts from the one without it, since
/// less separation never allows more); the result is the same, only fewer pairs are visited.
pub fn iso_search(
    inputs: &IsoInputs<'_>,
    (skeletons, lbs): (&[(&BodyCapsules, Option<&fusion::Bound>)], &[f64]),
    clouds: &[Vec<[f64; 3]>],
    margin_m: f64,
    start: f64,
) -> IsoSearch {
    let IsoInputs {
        iso,
        arm,
        robot: (caps, vel),
        to_full,
    } = *inputs;
    let mut best = start.min(1.0);
    let mut stop = false;
    let mut pairs = Vec::with_capacity(64);
    // T_s at `best`: it depends on the fraction only, so it is computed once per change of
    // `best` instead of once per pair (the same arithmetic as `pair_protective_distance`).
    let mut t_s_best = law::arm_stopping_time(iso, &arm, best);
    for (li, (link, lv)) in caps.links.iter().zip(vel).enumerate() {
        let v_max = norm(lv.a).max(norm(lv.b)) * to_full;
        let s_p = |t_s: Option<f64>, v: f64, f: f64| {
            t_s.and_then(|t_s| law::pair_protective_distance_with(iso, t_s, v, f))
        };
        // Separation (after the margin) at or beyond which no pair of this link can lower
        // `best`: S_p at `best` with the link's fastest point speed.
        let threshold = |t_s: Option<f64>, best: f64| {
            s_p(t_s, v_max, best).map_or(f64::INFINITY, |s| s) + margin_m
        };
        let mut thr = threshold(t_s_best, best);
        let (lm, lh) = sphere(link.a, link.b);
        let mut consider = |gap: f64, rp: [f64; 3], hp: [f64; 3], thr: &mut f64| {
            let d = gap.max(0.0);
            let v = toward_full(link, lv, rp, hp, to_full);
            pairs.push(LinkPair {
                link: li,
                separation_m: d,
                v_full: v,
            });
            // Once a pair demands a stop, `best` is 0 (or below) and no pair can change the
            // outcome: a later one can only demand the stop again. The rest are only exported.
            if stop {
                return;
            }
            // A pair that keeps S_p at the current best fraction cannot lower it (S_p is
            // non-decreasing in f, so its largest fraction is at least `best`): one S_p
            // instead of the bisection's thirty.
            let s_best = s_p(t_s_best, v, best);
            if s_best.is_some_and(|s| s <= d - margin_m) {
                return;
            }
            // `None`: even standing still does not keep S_p; the robot must stop. The search
            // goes on at f = 0 so every violated pair is exported. (`max_fraction` of a pair
            // that does not fit at `best`: a few S_p, and none once `best` is 0.)
            let f = law::max_fraction_below(iso, &arm, v, d - margin_m, best, s_best);
            if f.is_none() {
                stop = true;
            }
            let f = f.unwrap_or(0.0);
            if f < best {
                best = f;
                t_s_best = law::arm_stopping_time(iso, &arm, best);
                *thr = threshold(t_s_best, best);
            }
        };
        for (bi, (body, bound)) in skeletons.iter().enumerate() {
            let lb = lbs.get(bi * caps.links.len() + li).copied();
            if bound.is_some() && lb.is_some_and(|lb| lb >= thr) {
                continue;
            }
            for part in &body.parts {
                // Cheap lower bound first: the segments lie in spheres around their midpoints,
                // so the gap is at least the centre distance less both half lengths and radii.
                // The slack keeps a pair within rounding of `thr` on the exact path, so the
                // bound never changes which pairs are considered.
                let (pm, ph) = sphere(part.a, part.b);
                if norm(sub(lm, pm)) - lh - ph - link.radius - part.radius >= thr + BOUND_SLACK_M {
                    continue;
                }
                let (cr, ch, d2) =
                    geometry::closest_points_segments(link.a, link.b, part.a, part.b);
                let gap = d2.sqrt() - link.radius - part.radius;
                if gap < thr {
                    consider(gap, cr, ch, &mut thr);
                }
            }
        }
        for pts in clouds {
            for p in pts {
                let cr = geometry::closest_point_segment(link.a, link.b, *p);
                let gap = norm(sub(*p, cr)) - link.radius;
                if gap < thr {
                    consider(gap, cr, *p, &mut thr);
                }
            }
        }
    }
    IsoSearch {
        allowed: (!stop).then_some(best),
        pairs,
    }
}

/// The fresh skeleton bodies of every camera with their bounds, with room for `extra` more.
fn fresh_bodies(
    now: Time,
    cameras: &[CameraTrack],
    extra: usize,
) -> Vec<(&BodyCapsules, Option<&fusion::Bound>)> {
    let frames = || cameras.iter().filter_map(|c| c.fresh_skeleton(now));
    let n: usize = frames().map(|f| f.capsules.len().min(f.bounds.len())).sum();
    let mut bodies = Vec::with_capacity(n + extra);
    bodies.extend(frames().flat_map(|f| {
        f.capsules
            .iter()
            .zip(&f.bounds)
            .map(|(c, b)| (c, b.as_ref()))
    }));
    bodies
}

#[allow(clippy::too_many_arguments)]
fn iso_evaluation(
    now: Time,
    cameras: &[CameraTrack],
    (bodies, lbs): (&[(&BodyCapsules, Option<&fusion::Bound>)], &[f64]),
    robot: &(RobotCapsules, Vec<LinkVelocity>),
    cloud_margin_m: Option<f64>,
    status: &RobotStatus,
    iso: &Iso15066,
    cfg: &SafetyConfig,
    found: (Option<f64>, Option<ClosestPair>, Option<fusion::Hit>),
    (commanded, slowed): (f64, bool),
) -> Evaluation {
    let (separation_m, closest, nearest) = found;
    let floor = cfg.min_speed_fraction;
    let inputs = IsoInputs {
        iso,
        arm: arm_motion(&robot.1, status, cfg.stop_deceleration_rad_s2),
        robot,
        to_full: 1.0 / effective_slider(status),
    };
    let clouds = filtered_clouds(now, cameras, &robot.0, cloud_margin_m);
    let search = iso_search(&inputs, (bodies, lbs), &clouds, 0.0, 1.0);
    // Hazard: a floor speed that is still too fast. When the law allows less than the floor
    // the robot must stop, not creep at the floor.
    let stop = search.allowed.is_none_or(|f| f < floor);
    // Hazard: chattering stop/go at the boundary: resume only with the hysteresis margin.
    let with_margin = (!stop)
        .then(|| {
            let start = search.allowed.unwrap_or(1.0);
            iso_search(
                &inputs,
                (bodies, lbs),
                &clouds,
                cfg.resume_hysteresis_m,
                start,
            )
            .allowed
        })
        .flatten();
    let clear = with_margin.is_some_and(|f| f >= floor);
    // Hazard: chattering normal/reduced_speed. Once slowed, every pair's separation counts
    // the hysteresis margin less, so full speed comes back only with that much more room
    // (never above the law without it; within the margin of a stop, the floor).
    let mut allowed = search.allowed.unwrap_or(0.0);
    if slowed || allowed < 1.0 {
        allowed = allowed.min(with_margin.unwrap_or(0.0));
    }
    // The export also covers the overall closest pair, which the search may have proven
    // harmless and skipped: the dashboard's margin is then that pair's.
    let mut pairs = search.pairs;
    if let Some(hit) = nearest
        && let Some((gap, rp, hp)) = fusion::axis_points(now, cameras, &robot.0, &hit)
        && let (Some(link), Some(lv)) = (robot.0.links.get(hit.link), robot.1.get(hit.link))
    {
        pairs.push(LinkPair {
            link: hit.link,
            separation_m: gap,
            v_full: toward_full(link, lv, rp, hp, inputs.to_full),
        });
    }
    let (protective_m, protective_margin_m) = protective(iso, &inputs.arm, &pairs, commanded);
    Evaluation {
        separation_m,
        closest,
        allowed: allowed.clamp(floor, 1.0),
        stop,
        clear,
        protective_m,
        protective_margin_m,
        arm: inputs.arm,
        pairs,
        protective_at: Some(commanded),
    }
}

#[cfg(test)]
mod tests {
    //! The per-pair ISO law against a brute-force evaluation of every pair.

    use proptest::prelude::*;

    use super::*;
    use crate::core::config::StoppingModel;
    use crate::core::tests::standing;
    use crate::core::track::RobotTrack;
    use crate::geometry::{HumanModel, RobotGeometry};
    use crate::kinematics::RobotModel;

    fn iso(assumed: f64, accel: f64) -> Iso15066 {
        Iso15066 {
            human_speed_mps: 1.6,
            reaction_time_s: 0.25,
            intrusion_distance_m: 0.1,
            human_uncertainty_m: 0.05,
            robot_uncertainty_m: 0.02,
            assumed_robot_speed_mps: assumed,
            robot_acceleration_mps2: accel,
            stopping: StoppingModel::Deceleration {
                deceleration_mps2: 2.0,
            },
        }
    }

    fn robot_at(q: [f64; 6], qd: [f64; 6], slider: f64) -> (RobotStatus, RobotTrack) {
        let model = RobotModel::by_name("ur10").unwrap_or_else(|| panic!("ur10"));
        let geom = RobotGeometry::example_ur10();
        let mut st = RobotStatus::at_rest(q, [0.0; 6], 0.0);
        st.qd = qd;
        st.target_speed_fraction = slider;
        let mut track = RobotTrack::default();
        let _ = track.offer(st.clone(), Time::ZERO, &model, &geom);
        (st, track)
    }

    /// Every pair, no pruning: the oracle.
    fn brute_force(
        inputs: &IsoInputs<'_>,
        bodies: &[BodyCapsules],
        clouds: &[Vec<[f64; 3]>],
        margin: f64,
    ) -> Option<f64> {
        let (caps, vel) = inputs.robot;
        let mut best = Some(1.0_f64);
        let mut take = |f: Option<f64>| {
            best = match (best, f) {
                (Some(b), Some(f)) => Some(b.min(f)),
                _ => None,
            }
        };
        for (link, lv) in caps.links.iter().zip(vel) {
            for body in bodies {
                for part in &body.parts {
                    let (cr, ch, d2) =
                        geometry::closest_points_segments(link.a, link.b, part.a, part.b);
                    let d = (d2.sqrt() - link.radius - part.radius).max(0.0);
                    let v = toward_full(link, lv, cr, ch, inputs.to_full);
                    take(law::max_fraction(inputs.iso, &inputs.arm, v, d - margin));
                }
            }
            for p in clouds.iter().flatten() {
                let cr = geometry::closest_point_segment(link.a, link.b, *p);
                let d = (norm(sub(*p, cr)) - link.radius).max(0.0);
                let v = toward_full(link, lv, cr, *p, inputs.to_full);
                take(law::max_fraction(inputs.iso, &inputs.arm, v, d - margin));
            }
        }
        best
    }

    fn bodies_at(spots: &[(f64, f64)]) -> Vec<BodyCapsules> {
        let human = HumanModel::example();
        spots
            .iter()
            .enumerate()
            .map(|(i, (x, y))| {
                geometry::body_capsules(
                    &human,
                    crate::core::JointSet::KinectV2_25,
                    &standing(i as u64 + 1, *x, *y, false),
                )
            })
            .collect()
    }

    fn search(
        inputs: &IsoInputs<'_>,
        bodies: &[BodyCapsules],
        clouds: &[Vec<[f64; 3]>],
        margin: f64,
    ) -> Option<f64> {
        let bounds: Vec<Option<fusion::Bound>> = bodies.iter().map(fusion::body_bound).collect();
        let refs: Vec<(&BodyCapsules, Option<&fusion::Bound>)> = bodies
            .iter()
            .zip(&bounds)
            .map(|(b, o)| (b, o.as_ref()))
            .collect();
        let lbs = fusion::lower_bounds(&inputs.robot.0, &refs);
        iso_search(inputs, (&refs, &lbs), clouds, margin, 1.0).allowed
    }

    /// Ghosts as the controller makes them: `lost` bodies seen at 0 ms, gone at 0 ms, held
    /// with the reach of `lost_ms` at 1.6 m/s.
    fn ghosts_at(lost: &[(f64, f64)], lost_ms: u64) -> Vec<GhostBody> {
        let cfg = crate::core::config::Persistence {
            human_speed_mps: 1.6,
            exit_areas: Vec::new(),
        };
        let mut bodies = bodies_at(lost);
        for b in &mut bodies {
            b.body_id += 100;
        }
        let mut g = super::super::ghosts::Ghosts::default();
        g.on_frame("cam0", Time::ZERO, &bodies, &cfg);
        g.on_frame("cam0", Time::ZERO, &[], &cfg);
        g.bodies(Time::from_millis(lost_ms), &cfg)
    }

    fn spot() -> impl Strategy<Value = (f64, f64)> {
        (0.3f64..3.0, 0.0f64..std::f64::consts::TAU).prop_map(|(r, a)| (r * a.cos(), r * a.sin()))
    }

    fn joints() -> impl Strategy<Value = ([f64; 6], [f64; 6])> {
        (
            prop::array::uniform6(-3.0f64..3.0),
            prop::array::uniform6(-1.5f64..1.5),
        )
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]

        #[test]
        fn iso_pruned_search_equals_brute_force(
            (q, qd) in joints(),
            slider in 0.05f64..1.0,
            spots in prop::collection::vec(spot(), 0..6),
            cloud in prop::collection::vec(prop::array::uniform3(-2.5f64..2.5), 0..8),
            assumed in prop::sample::select(vec![0.0, 0.5, 1.0]),
            margin in prop::sample::select(vec![0.0, 0.1]),
        ) {
            let (st, track) = robot_at(q, qd, slider);
            let Some(robot) = track.capsules.as_ref() else {
                return Ok(()); // q outside the model's limits: no capsules
            };
            let iso = iso(assumed, 2.0);
            let inputs = IsoInputs {
                iso: &iso,
                arm: arm_motion(&robot.1, &st, 3.0),
                robot,
                to_full: 1.0 / effective_slider(&st),
            };
            let bodies = bodies_at(&spots);
            let clouds = vec![cloud];
            let pruned = search(&inputs, &bodies, &clouds, margin);
            let exact = brute_force(&inputs, &bodies, &clouds, margin);
            prop_assert_eq!(pruned, exact);
            // Without the (body, link) lower bounds nothing is pruned by body: the same.
            let refs: Vec<(&BodyCapsules, Option<&fusion::Bound>)> =
                bodies.iter().map(|b| (b, None)).collect();
            let unbounded = iso_search(&inputs, (&refs, &[]), &clouds, margin, 1.0).allowed;
            prop_assert_eq!(unbounded, exact);
        }

        /// The controller's two searches (without and with the hysteresis margin, the second
        /// starting from the first's answer) over tracked bodies and ghosts (inflated by their
        /// reach, with the grown bound the ghosts keep) equal brute force over every pair.
        #[test]
        fn iso_pruned_search_with_ghosts_equals_brute_force(
            (q, qd) in joints(),
            slider in 0.05f64..1.0,
            spots in prop::collection::vec(spot(), 0..6),
            lost in prop::collection::vec(spot(), 0..6),
            lost_ms in 0u64..1500,
            assumed in prop::sample::select(vec![0.0, 0.5]),
            margin in prop::sample::select(vec![0.05, 0.2]),
        ) {
            let (st, track) = robot_at(q, qd, slider);
            let Some(robot) = track.capsules.as_ref() else {
                return Ok(());
            };
            let iso = iso(assumed, 2.0);
            let inputs = IsoInputs {
                iso: &iso,
                arm: arm_motion(&robot.1, &st, 3.0),
                robot,
                to_full: 1.0 / effective_slider(&st),
            };
            let tracked = bodies_at(&spots);
            let bounds: Vec<Option<fusion::Bound>> =
                tracked.iter().map(fusion::body_bound).collect();
            let ghosts = ghosts_at(&lost, lost_ms);
            prop_assert_eq!(ghosts.len(), lost.len());
            let mut refs: Vec<(&BodyCapsules, Option<&fusion::Bound>)> =
                tracked.iter().zip(&bounds).map(|(b, o)| (b, o.as_ref())).collect();
            refs.extend(ghosts.iter().map(|g| (&g.capsules, g.bound.as_ref())));
            let mut all = tracked.clone();
            all.extend(ghosts.iter().map(|g| g.capsules.clone()));
            let lbs = fusion::lower_bounds(&robot.0, &refs);
            let first = iso_search(&inputs, (&refs, &lbs), &[], 0.0, 1.0).allowed;
            prop_assert_eq!(first, brute_force(&inputs, &all, &[], 0.0));
            let second =
                iso_search(&inputs, (&refs, &lbs), &[], margin, first.unwrap_or(1.0)).allowed;
            prop_assert_eq!(second, brute_force(&inputs, &all, &[], margin));
        }

        /// The pruned nearest pair (used for the ghosts) is exactly `min_separation`'s answer.
        #[test]
        fn pruned_nearest_equals_min_separation(
            (q, qd) in joints(),
            lost in prop::collection::vec(spot(), 1..7),
            lost_ms in 0u64..1500,
        ) {
            let (_, track) = robot_at(q, qd, 1.0);
            let Some(robot) = track.capsules.as_ref() else {
                return Ok(());
            };
            let ghosts = ghosts_at(&lost, lost_ms);
            let refs: Vec<(&BodyCapsules, Option<&fusion::Bound>)> =
                ghosts.iter().map(|g| (&g.capsules, g.bound.as_ref())).collect();
            let all: Vec<BodyCapsules> = ghosts.iter().map(|g| g.capsules.clone()).collect();
            let lbs = fusion::lower_bounds(&robot.0, &refs);
            let pruned = fusion::nearest(&robot.0, &refs, &lbs);
            let exact = geometry::min_separation(&robot.0, &all);
            prop_assert_eq!(pruned.as_ref().map(|(_, c)| c), exact.as_ref());
            if let Some((gi, c)) = pruned {
                prop_assert_eq!(ghosts[gi].capsules.body_id, c.body_id);
            }
        }

        /// The fusion scan's hit, resolved, is exactly `min_separation` on the hit's link and
        /// body (the part, the witness points, the distance), and its gap is the minimum over
        /// every fresh body.
        #[test]
        fn resolved_scan_hit_equals_min_separation(
            (q, qd) in joints(),
            spots in prop::collection::vec(spot(), 1..6),
            jitter in prop::collection::vec(prop::array::uniform3(-0.3f64..0.3), 25),
        ) {
            let (_, track) = robot_at(q, qd, 1.0);
            let Some(robot) = track.capsules.as_ref() else {
                return Ok(());
            };
            let bodies: Vec<crate::core::Body> = spots
                .iter()
                .enumerate()
                .map(|(i, (x, y))| {
                    let mut b = standing(i as u64 + 1, *x, *y, false);
                    for (j, d) in b.joints.iter_mut().zip(&jitter) {
                        if let Some(j) = j {
                            for (p, dk) in j.position.iter_mut().zip(d) {
                                *p += dk * (1.0 + i as f64 * 0.3);
                            }
                        }
                    }
                    b
                })
                .collect();
            let mut cam = CameraTrack::new(crate::core::CameraRequirement {
                id: "cam0".into(),
                required: true,
                timeout: std::time::Duration::from_secs(1),
                view: None,
                clears_ghosts: false,
            });
            let now = Time::from_millis(1);
            let _ = cam.offer_skeleton(
                crate::core::CameraObservation {
                    camera_id: "cam0".into(),
                    epoch: 0,
                    seq: 1,
                    t_capture: now,
                    joint_set: crate::core::JointSet::KinectV2_25,
                    bodies,
                },
                now,
                &HumanModel::example(),
                5.0,
            );
            let cams = [cam];
            let fresh = fresh_bodies(now, &cams, 0);
            prop_assert_eq!(fresh.len(), spots.len());
            let lbs = fusion::lower_bounds(&robot.0, &fresh);
            let Some(hit) = fusion::scan(now, &cams, &robot.0, &lbs) else {
                return Err(TestCaseError::fail("no hit"));
            };
            let frame = cams[0].fresh_skeleton(now).map(|f| &f.capsules);
            let body = frame.and_then(|c| c.get(hit.body));
            let single = RobotCapsules { links: vec![robot.0.links[hit.link]] };
            let exact = body.and_then(|b| geometry::min_separation(&single, std::slice::from_ref(b)));
            prop_assert!(exact.is_some());
            prop_assert_eq!(fusion::resolve(now, &cams, &robot.0, &hit), exact.clone());
            let all = frame.and_then(|c| geometry::min_separation(&robot.0, c));
            prop_assert_eq!(
                all.map(|c| c.distance_m),
                exact.map(|c| c.distance_m)
            );
        }

        #[test]
        fn adding_a_body_never_raises_the_allowed_speed(
            (q, qd) in joints(),
            spots in prop::collection::vec(spot(), 1..6),
            extra in spot(),
        ) {
            let (st, track) = robot_at(q, qd, 1.0);
            let Some(robot) = track.capsules.as_ref() else {
                return Ok(());
            };
            let iso = iso(0.0, 2.0);
            let inputs = IsoInputs {
                iso: &iso,
                arm: arm_motion(&robot.1, &st, 3.0),
                robot,
                to_full: 1.0,
            };
            let before = search(&inputs, &bodies_at(&spots), &[], 0.0);
            let mut more = spots.clone();
            more.push(extra);
            let after = search(&inputs, &bodies_at(&more), &[], 0.0);
            // `None` (stop) is the lowest.
            let rank = |f: Option<f64>| f.unwrap_or(-1.0);
            prop_assert!(rank(after) <= rank(before), "{before:?} -> {after:?}");
        }
    }
}
