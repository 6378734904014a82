//! Closed-form distances in f64: point to segment, segment to segment (Ericson, "Real-Time
//! Collision Detection" §5.1.9), and the minimum separation between robot capsules and body
//! capsules or points, with witness points on both surfaces.
//!
//! Written out rather than delegated to parry3d because parry3d 0.31 is f32 and dynamically
//! dispatched; these are a few dozen flops, deterministic, and property-tested against parry3d
//! and brute-force sampling (`tests/integration/kinematics.rs`).

use super::human::BodyCapsules;
use super::robot::{RobotCapsules, RobotLink};

/// The closest robot-human pair.
#[derive(Debug, Clone, PartialEq)]
pub struct Closest {
    /// Surface-to-surface distance (m), 0 when the capsules overlap.
    pub distance_m: f64,
    /// The robot link.
    pub link: RobotLink,
    /// The tracker's body id.
    pub body_id: u64,
    /// The bone (`"elbow_left-wrist_left"`) or joint sphere (`"hand_left"`) of the body.
    pub part: String,
    /// Witness point on the robot capsule's surface (m, world frame).
    pub robot_point: [f64; 3],
    /// Witness point on the body part's surface (m, world frame).
    pub human_point: [f64; 3],
    /// True when the part rests on a low-confidence joint.
    pub low_confidence: bool,
}

/// The point (of a point cloud) closest to the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosestPoint {
    /// Distance from the point to the robot capsule's surface (m), 0 when inside.
    pub distance_m: f64,
    /// The robot link.
    pub link: RobotLink,
    /// Index of the point in the slice.
    pub index: usize,
    /// The point itself (m, world frame).
    pub point: [f64; 3],
    /// Witness point on the robot capsule's surface (m, world frame).
    pub robot_point: [f64; 3],
}

#[inline]
fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline]
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
fn axpy(p: [f64; 3], t: f64, d: [f64; 3]) -> [f64; 3] {
    [p[0] + t * d[0], p[1] + t * d[1], p[2] + t * d[2]]
}

/// The closest points of segments `p1 q1` and `p2 q2`: `(c1, c2, squared distance)`.
/// Degenerate segments (points) are handled; the result is finite for finite input.
#[inline]
pub fn closest_points_segments(
    p1: [f64; 3],
    q1: [f64; 3],
    p2: [f64; 3],
    q2: [f64; 3],
) -> ([f64; 3], [f64; 3], f64) {
    const EPS: f64 = 1e-18;
    let d1 = sub(q1, p1);
    let d2 = sub(q2, p2);
    let r = sub(p1, p2);
    let a = dot(d1, d1);
    let e = dot(d2, d2);
    let f = dot(d2, r);
    let (s, t);
    if a <= EPS && e <= EPS {
        s = 0.0;
        t = 0.0;
    } else if a <= EPS {
        s = 0.0;
        t = (f / e).clamp(0.0, 1.0);
    } else {
        let c = dot(d1, r);
        if e <= EPS {
            t = 0.0;
            s = (-c / a).clamp(0.0, 1.0);
        } else {
            let b = dot(d1, d2);
            let denom = a * e - b * b;
            // Parallel segments (denom ~ 0): any s works; pick 0 and let t follow.
            let mut s0 = if denom > EPS * a * e {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let mut t0 = (b * s0 + f) / e;
            if t0 < 0.0 {
                t0 = 0.0;
                s0 = (-c / a).clamp(0.0, 1.0);
            } else if t0 > 1.0 {
                t0 = 1.0;
                s0 = ((b - c) / a).clamp(0.0, 1.0);
            }
            s = s0;
            t = t0;
        }
    }
    let c1 = axpy(p1, s, d1);
    let c2 = axpy(p2, t, d2);
    let d = sub(c1, c2);
    (c1, c2, dot(d, d))
}

/// The closest point of segment `p q` to `x`.
pub fn closest_point_segment(p: [f64; 3], q: [f64; 3], x: [f64; 3]) -> [f64; 3] {
    let d = sub(q, p);
    let len2 = dot(d, d);
    if len2 <= 1e-18 {
        return p;
    }
    let t = (dot(sub(x, p), d) / len2).clamp(0.0, 1.0);
    axpy(p, t, d)
}

/// Surface witness points and surface distance of two spheres of radius `ra` at `ca` and `rb`
/// at `cb` (the closest axis points of two capsules). When the centres coincide there is no
/// direction; both witnesses are then the centre.
fn surface_pair(
    ca: [f64; 3],
    ra: f64,
    cb: [f64; 3],
    rb: f64,
    dist2: f64,
) -> (f64, [f64; 3], [f64; 3]) {
    let centre = dist2.sqrt();
    let distance = (centre - ra - rb).max(0.0);
    if centre <= 1e-12 {
        return (distance, ca, cb);
    }
    let dir = sub(cb, ca);
    let pa = axpy(ca, ra / centre, dir);
    let pb = axpy(cb, -rb / centre, dir);
    (distance, pa, pb)
}

/// Best pair so far: centre-line gap, link, body, part, both axis points.
type Candidate = (f64, usize, usize, usize, [f64; 3], [f64; 3]);

/// The minimum surface-to-surface separation between the robot and every body, with the
/// closest pair. `None` when there is nothing to compare (no robot capsule or no body part at
/// all): the caller must treat that as "unknown", not as "nobody there". Ties keep the first
/// pair in body, part, robot-link order, so the result is deterministic. Parts whose
/// coordinates are not finite are never in a body (see `body_capsules`).
pub fn min_separation(robot: &RobotCapsules, bodies: &[BodyCapsules]) -> Option<Closest> {
    // Track the best pair by index and centre-line distance; build the answer once at the end.
    let mut best: Option<Candidate> = None;
    for (bi, body) in bodies.iter().enumerate() {
        for (pi, part) in body.parts.iter().enumerate() {
            for (li, link) in robot.links.iter().enumerate() {
                let (cr, ch, d2) = closest_points_segments(link.a, link.b, part.a, part.b);
                let gap = d2.sqrt() - link.radius - part.radius;
                if best.as_ref().is_none_or(|b| gap < b.0) {
                    best = Some((gap, li, bi, pi, cr, ch));
                }
            }
        }
    }
    let (_, li, bi, pi, cr, ch) = best?;
    pair_closest(robot, &bodies[bi], li, pi, cr, ch)
}

/// The [`Closest`] answer of one (robot capsule `li`, part `pi` of `body`) pair, from the axis
/// points `cr` and `ch` that `closest_points_segments` gave for it.
fn pair_closest(
    robot: &RobotCapsules,
    body: &BodyCapsules,
    li: usize,
    pi: usize,
    cr: [f64; 3],
    ch: [f64; 3],
) -> Option<Closest> {
    let link = robot.links.get(li)?;
    let part = body.parts.get(pi)?;
    let d = sub(cr, ch);
    let (distance_m, robot_point, human_point) =
        surface_pair(cr, link.radius, ch, part.radius, dot(d, d));
    Some(Closest {
        distance_m,
        link: link.link,
        body_id: body.body_id,
        part: part.name.to_string(),
        robot_point,
        human_point,
        low_confidence: part.low_confidence,
    })
}

/// The [`Closest`] answer of one (robot capsule `li`, part `pi` of `body`) pair: what
/// [`min_separation`] returns when that pair is the minimum (for pruned searches that found the
/// pair by other means). `None` when an index is out of range.
pub fn closest_of_pair(
    robot: &RobotCapsules,
    body: &BodyCapsules,
    li: usize,
    pi: usize,
) -> Option<Closest> {
    let link = robot.links.get(li)?;
    let part = body.parts.get(pi)?;
    let (cr, ch, _) = closest_points_segments(link.a, link.b, part.a, part.b);
    pair_closest(robot, body, li, pi, cr, ch)
}

/// The point closest to the robot's surface, for point clouds. Non-finite points are skipped;
/// `None` when there is no robot capsule or no finite point.
pub fn points_separation(robot: &RobotCapsules, points: &[[f32; 3]]) -> Option<ClosestPoint> {
    let mut best: Option<(f64, usize, usize, [f64; 3])> = None;
    for (idx, p) in points.iter().enumerate() {
        let x = [f64::from(p[0]), f64::from(p[1]), f64::from(p[2])];
        if !x.iter().all(|v| v.is_finite()) {
            continue;
        }
        for (li, link) in robot.links.iter().enumerate() {
            let c = closest_point_segment(link.a, link.b, x);
            let d = sub(x, c);
            let gap = dot(d, d).sqrt() - link.radius;
            if best.as_ref().is_none_or(|b| gap < b.0) {
                best = Some((gap, li, idx, c));
            }
        }
    }
    let (_, li, index, c) = best?;
    let link = &robot.links[li];
    let p = points[index];
    let point = [f64::from(p[0]), f64::from(p[1]), f64::from(p[2])];
    let d = sub(point, c);
    let (distance_m, robot_point, _) = surface_pair(c, link.radius, point, 0.0, dot(d, d));
    Some(ClosestPoint {
        distance_m,
        link: link.link,
        index,
        point,
        robot_point,
    })
}
