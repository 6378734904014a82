//! Fusion search: the closest robot-link / body pair over every fresh camera, overall and per
//! link, with bounding-sphere pruning so that six people cost little more than one.
//!
//! The pruning is exact: a body is skipped for a link only when a lower bound of their gap
//! (distance from the link segment to the body's bounding-sphere centre, minus both radii) is
//! already no better than the best pair found. The witness points of the winners come from
//! `geometry::min_separation` on that one link and body, so they are the geometry module's.

use crate::geometry::{self, BodyCapsules, LinkCapsule, RobotCapsules};

use super::time::Time;
use super::track::CameraTrack;

/// A capsule containing every capsule of a body: its axis runs along the longest side of the
/// body's bounding box (vertical for a standing person), so it is tight for tall thin shapes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bound {
    /// Axis start (m).
    pub a: [f64; 3],
    /// Axis end (m).
    pub b: [f64; 3],
    /// Radius including the capsule radii (m).
    pub radius: f64,
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
}

/// The bounding capsule of a body, or `None` for a body without parts.
pub fn body_bound(b: &BodyCapsules) -> Option<Bound> {
    let first = b.parts.first()?;
    let (mut lo, mut hi) = (first.a, first.a);
    for p in &b.parts {
        for e in [p.a, p.b] {
            for k in 0..3 {
                lo[k] = lo[k].min(e[k]);
                hi[k] = hi[k].max(e[k]);
            }
        }
    }
    let ext = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    let k = if ext[2] >= ext[0] && ext[2] >= ext[1] {
        2
    } else if ext[1] >= ext[0] {
        1
    } else {
        0
    };
    let center = [
        0.5 * (lo[0] + hi[0]),
        0.5 * (lo[1] + hi[1]),
        0.5 * (lo[2] + hi[2]),
    ];
    let (mut a, mut bb) = (center, center);
    a[k] = lo[k];
    bb[k] = hi[k];
    let radius = b
        .parts
        .iter()
        .map(|p| {
            let da = dist(p.a, geometry::closest_point_segment(a, bb, p.a));
            let db = dist(p.b, geometry::closest_point_segment(a, bb, p.b));
            da.max(db) + p.radius
        })
        .fold(0.0, f64::max);
    Some(Bound { a, b: bb, radius })
}

/// One candidate pair: camera index, body index in that camera's frame, link index, gap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Index into the camera tracks.
    pub camera: usize,
    /// Index into that frame's bodies.
    pub body: usize,
    /// Index into the robot capsules.
    pub link: usize,
    /// Index into that body's parts.
    pub part: usize,
    /// Surface gap (negative when overlapping).
    pub gap: f64,
}

/// A lower bound of the surface gap between a link and any part inside a body bound.
pub fn lower_bound(link: &LinkCapsule, b: &Bound) -> f64 {
    let (_, _, d2) = geometry::closest_points_segments(link.a, link.b, b.a, b.b);
    d2.sqrt() - link.radius - b.radius
}

/// Searches every fresh skeleton. Returns the overall best pair and, when `per_link`, the best
/// pair of each link (pruning then uses each link's own best).
pub fn scan(
    now: Time,
    cameras: &[CameraTrack],
    caps: &RobotCapsules,
    per_link: bool,
) -> (Option<Hit>, Vec<Option<Hit>>) {
    let mut best: Option<Hit> = None;
    let mut links: Vec<Option<Hit>> = if per_link {
        vec![None; caps.links.len()]
    } else {
        Vec::new()
    };
    // Visit bodies nearest-first (by lower bound) so the best pair is found early and the
    // others are pruned; ties keep camera and body order, so the search is deterministic.
    let mut order: Vec<(f64, usize, usize)> = Vec::new();
    for (ci, cam) in cameras.iter().enumerate() {
        let Some(f) = cam.fresh_skeleton(now) else {
            continue;
        };
        for (bi, bound) in f.bounds.iter().enumerate() {
            if let Some(bound) = bound {
                let lb = caps
                    .links
                    .iter()
                    .map(|l| lower_bound(l, bound))
                    .fold(f64::INFINITY, f64::min);
                order.push((lb, ci, bi));
            }
        }
    }
    order.sort_by(|x, y| x.0.total_cmp(&y.0).then((x.1, x.2).cmp(&(y.1, y.2))));
    for (lb_body, ci, bi) in order {
        if !per_link && best.is_some_and(|h| lb_body >= h.gap) {
            break;
        }
        let Some(f) = cameras[ci].fresh_skeleton(now) else {
            continue;
        };
        let (Some(body), Some(Some(bound))) = (f.capsules.get(bi), f.bounds.get(bi)) else {
            continue;
        };
        for (li, link) in caps.links.iter().enumerate() {
            let threshold = if per_link {
                links[li].map_or(f64::INFINITY, |h| h.gap)
            } else {
                best.map_or(f64::INFINITY, |h| h.gap)
            };
            if lower_bound(link, bound) >= threshold {
                continue;
            }
            for (pi, part) in body.parts.iter().enumerate() {
                let (_, _, d2) = geometry::closest_points_segments(link.a, link.b, part.a, part.b);
                let gap = d2.sqrt() - link.radius - part.radius;
                let hit = Hit {
                    camera: ci,
                    body: bi,
                    link: li,
                    part: pi,
                    gap,
                };
                if per_link && links[li].is_none_or(|h| gap < h.gap) {
                    links[li] = Some(hit);
                }
                if best.is_none_or(|h| gap < h.gap) {
                    best = Some(hit);
                }
            }
        }
    }
    (best, links)
}

/// The axis points of a hit's link and part: `(gap, point on the link axis, point on the part
/// axis)`. The direction between them is the direction of the separation.
pub fn axis_points(
    now: Time,
    cameras: &[CameraTrack],
    caps: &RobotCapsules,
    hit: &Hit,
) -> Option<(f64, [f64; 3], [f64; 3])> {
    let f = cameras.get(hit.camera)?.fresh_skeleton(now)?;
    let part = f.capsules.get(hit.body)?.parts.get(hit.part)?;
    let link = caps.links.get(hit.link)?;
    let (cr, ch, _) = geometry::closest_points_segments(link.a, link.b, part.a, part.b);
    Some((hit.gap.max(0.0), cr, ch))
}

/// The exact closest pair (witness points, part name) of a hit.
pub fn resolve(
    now: Time,
    cameras: &[CameraTrack],
    caps: &RobotCapsules,
    hit: &Hit,
) -> Option<geometry::Closest> {
    let f = cameras.get(hit.camera)?.fresh_skeleton(now)?;
    let single = RobotCapsules {
        links: vec![*caps.links.get(hit.link)?],
    };
    geometry::min_separation(&single, std::slice::from_ref(f.capsules.get(hit.body)?))
}
