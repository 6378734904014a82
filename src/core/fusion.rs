//! Fusion search: the closest robot-link / body pair over every fresh camera (and over the
//! ghosts), with bounding-capsule pruning so that twelve bodies cost little more than one.
//!
//! The pruning is exact: every (link, body) pair is ranked by a lower bound of its gap (the
//! distance from the link segment to the body's bounding capsule, minus both radii) and visited
//! best-first, until no remaining bound can beat the best pair found. The witness points of the
//! winners come from the geometry module (`min_separation` on that one link and body, or
//! `closest_of_pair`).

use std::cmp::Ordering;
use std::collections::BinaryHeap;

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

/// The bounding capsule of a body, or `None` for a body without parts.
pub fn body_bound(b: &BodyCapsules) -> Option<Bound> {
    let first = b.parts.first()?;
    let (mut lo, mut hi) = (first.a, first.a);
    // Selects, not `f64::min`/`max`: the parts' coordinates are finite (see `body_capsules`),
    // and for those both give the same value (the running bound when equal), without `min`'s
    // NaN handling.
    for p in &b.parts {
        for e in [p.a, p.b] {
            for k in 0..3 {
                lo[k] = if e[k] < lo[k] { e[k] } else { lo[k] };
                hi[k] = if e[k] > hi[k] { e[k] } else { hi[k] };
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
    // The axis runs along coordinate `k` over the whole box, so every end point's nearest
    // axis point differs from it only in the other two coordinates (no segment projection).
    let off_axis = |p: [f64; 3]| {
        let mut d2 = 0.0;
        for j in 0..3 {
            if j != k {
                d2 += (p[j] - center[j]) * (p[j] - center[j]);
            }
        }
        d2
    };
    // Selects again: the squared distances and radii are finite and never -0.
    let radius = b
        .parts
        .iter()
        .map(|p| {
            let (da, db) = (off_axis(p.a), off_axis(p.b));
            (if db > da { db } else { da }).sqrt() + p.radius
        })
        .fold(0.0, |m, r| if r > m { r } else { m });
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

/// [`lower_bound`] of every (body, link) pair, one row of `caps.links.len()` per body in
/// `bodies`' order (`INFINITY` for a body without a bound, which has no parts). One evaluation
/// computes them once for the fusion scan, the ghosts' nearest pair and the ISO search.
pub fn lower_bounds(caps: &RobotCapsules, bodies: &[(&BodyCapsules, Option<&Bound>)]) -> Vec<f64> {
    let mut lbs = Vec::with_capacity(bodies.len() * caps.links.len());
    for (_, bound) in bodies {
        match bound {
            Some(b) => lbs.extend(caps.links.iter().map(|l| lower_bound(l, b))),
            None => lbs.extend(caps.links.iter().map(|_| f64::INFINITY)),
        }
    }
    lbs
}

/// Searches every fresh skeleton for the closest (link, body part) pair. The answer is the
/// exhaustive minimum; among equal gaps, the first body in nearest-first order (by its bound;
/// ties in camera and body order), then link, then part order, so the search is
/// deterministic. `lbs` is [`lower_bounds`] of the fresh bodies in camera, then body order
/// (every body of every fresh skeleton frame, bounded or not).
pub fn scan(now: Time, cameras: &[CameraTrack], caps: &RobotCapsules, lbs: &[f64]) -> Option<Hit> {
    // Every (body, link) lower bound, once: the body's rank takes their minimum and the
    // best-first order takes them all (the same values `best_first` would compute).
    let n = caps.links.len();
    let mut bodies: Vec<(f64, usize, usize, &BodyCapsules, &Bound, usize)> =
        Vec::with_capacity(lbs.len() / n.max(1));
    let mut fresh = 0;
    for (ci, cam) in cameras.iter().enumerate() {
        let Some(f) = cam.fresh_skeleton(now) else {
            continue;
        };
        for (bi, (body, bound)) in f.capsules.iter().zip(&f.bounds).enumerate() {
            let row = fresh * n;
            fresh += 1;
            if let Some(bound) = bound {
                let lb = lbs
                    .get(row..row + n)
                    .unwrap_or(&[])
                    .iter()
                    .copied()
                    .fold(f64::INFINITY, f64::min);
                bodies.push((lb, ci, bi, body, bound, row));
            }
        }
    }
    bodies.sort_by(|x, y| x.0.total_cmp(&y.0).then((x.1, x.2).cmp(&(y.1, y.2))));
    let ranked: Vec<(&BodyCapsules, &Bound)> = bodies.iter().map(|b| (b.3, b.4)).collect();
    let (rank, link, part, gap) = best_first(
        caps,
        &ranked,
        |rank, li| {
            lbs.get(bodies[rank].5 + li)
                .copied()
                .unwrap_or(f64::NEG_INFINITY)
        },
        |rank, li, pi| (rank, li, pi),
    )?;
    let (_, camera, body, _, _, _) = bodies[rank];
    Some(Hit {
        camera,
        body,
        link,
        part,
        gap,
    })
}

/// A (body, link) pair in the best-first order: `(lower bound, body, link)` and its sort key,
/// the bound in [`f64::total_cmp`]'s order ([`total_order_key`]), then body, then link. The
/// heap pops the greatest, so the order is reversed: the least bound first, ties by body, then
/// link.
struct Ranked(f64, usize, usize, (i64, usize, usize));

impl Ranked {
    fn new(lb: f64, body: usize, link: usize) -> Ranked {
        Ranked(lb, body, link, (total_order_key(lb), body, link))
    }
}

/// An integer that orders like [`f64::total_cmp`] (the same transform of the bits it makes
/// for every comparison), so the heap compares integers.
fn total_order_key(x: f64) -> i64 {
    let bits = x.to_bits() as i64;
    bits ^ ((((bits >> 63) as u64) >> 1) as i64)
}

impl Ord for Ranked {
    fn cmp(&self, other: &Self) -> Ordering {
        other.3.cmp(&self.3)
    }
}

impl PartialOrd for Ranked {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl PartialEq for Ranked {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}

impl Eq for Ranked {}

/// The closest (link, part) pair over `bodies`: `(body index, link, part, gap)`. Every
/// (body, link) pair is ranked by the lower bound of its gap and visited best-first, until no
/// bound can beat the best gap found (with a slack for rounding): exact, and for people at
/// similar distances far cheaper than visiting whole bodies. Among equal gaps the smallest
/// `key(body, link, part)` wins. `lb(body, link)` is [`lower_bound`] of that link and the
/// body's bound (a caller that has them already passes them instead of computing them again).
fn best_first<K: Ord>(
    caps: &RobotCapsules,
    bodies: &[(&BodyCapsules, &Bound)],
    lb: impl Fn(usize, usize) -> f64,
    key: impl Fn(usize, usize, usize) -> K,
) -> Option<(usize, usize, usize, f64)> {
    let mut order: Vec<Ranked> = Vec::with_capacity(bodies.len() * caps.links.len());
    for bi in 0..bodies.len() {
        for li in 0..caps.links.len() {
            order.push(Ranked::new(lb(bi, li), bi, li));
        }
    }
    // A heap, not a sort: the search usually stops after a few pairs, and the keys are unique
    // (body, link), so it pops exactly the sorted order.
    let mut order = BinaryHeap::from(order);
    let mut best: Option<(f64, K, (usize, usize, usize))> = None;
    while let Some(Ranked(lb, bi, li, _)) = order.pop() {
        if best
            .as_ref()
            .is_some_and(|(g, _, _)| lb - BOUND_SLACK_M > *g)
        {
            break;
        }
        let link = &caps.links[li];
        for (pi, part) in bodies[bi].0.parts.iter().enumerate() {
            let (_, _, d2) = geometry::closest_points_segments(link.a, link.b, part.a, part.b);
            let gap = d2.sqrt() - link.radius - part.radius;
            let beats = best
                .as_ref()
                .is_none_or(|(g, k, _)| gap < *g || (gap == *g && key(bi, li, pi) < *k));
            if beats {
                best = Some((gap, key(bi, li, pi), (bi, li, pi)));
            }
        }
    }
    best.map(|(gap, _, (bi, li, pi))| (bi, li, pi, gap))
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

/// The exact closest pair (witness points, part name) of a [`scan`] hit: what
/// `geometry::min_separation` returns for the hit's link and body. The scan visited every part
/// of that (body, link) pair and kept the first part (in part order) with the least gap,
/// computed as `min_separation` computes it, so that is the part `min_separation` picks; only
/// its witness points are computed again, not every part's distance.
pub fn resolve(
    now: Time,
    cameras: &[CameraTrack],
    caps: &RobotCapsules,
    hit: &Hit,
) -> Option<geometry::Closest> {
    let f = cameras.get(hit.camera)?.fresh_skeleton(now)?;
    geometry::closest_of_pair(caps, f.capsules.get(hit.body)?, hit.link, hit.part)
}

/// Slack on the bound test of [`nearest`]: the lower bound and a pair's gap are computed with
/// different roundings, so a body is skipped only when its bound beats the best by more than
/// any rounding can make up.
const BOUND_SLACK_M: f64 = 1e-9;

/// The closest (robot capsule, body part) pair over `bodies`, each with its bounding capsule:
/// the body index and exactly what `geometry::min_separation` returns for those bodies (the
/// same pair, ties included: the first in body, part, link order). Bodies are visited
/// nearest-first by their bound, and a (body, link) pair whose bound cannot beat the best gap
/// so far is skipped: with ghosts (bodies that count like people) the exhaustive search was
/// the core step's largest cost. `lbs` is [`lower_bounds`] of `bodies`.
pub fn nearest(
    caps: &RobotCapsules,
    bodies: &[(&BodyCapsules, Option<&Bound>)],
    lbs: &[f64],
) -> Option<(usize, geometry::Closest)> {
    // A body without a bound has no parts, hence no pair.
    let (index, bounded): (Vec<usize>, Vec<(&BodyCapsules, &Bound)>) = bodies
        .iter()
        .enumerate()
        .filter_map(|(i, (b, bound))| Some((i, (*b, (*bound)?))))
        .unzip();
    // `min_separation`'s tie order: body, part, link (in the caller's body order).
    let n = caps.links.len();
    let (k, li, pi, _) = best_first(
        caps,
        &bounded,
        |k, li| {
            lbs.get(index[k] * n + li)
                .copied()
                .unwrap_or(f64::NEG_INFINITY)
        },
        |k, li, pi| (index[k], pi, li),
    )?;
    let closest = geometry::closest_of_pair(caps, bounded[k].0, li, pi)?;
    Some((index[k], closest))
}

#[cfg(test)]
mod tests {
    //! The bounding capsule against the straightforward `f64::min`/`max` construction.

    use proptest::prelude::*;

    use super::*;
    use crate::geometry::{BodyPart, PartKind};

    fn reference(b: &BodyCapsules) -> Option<([f64; 3], [f64; 3])> {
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
        Some((lo, hi))
    }

    proptest! {
        /// The heap's integer key orders exactly like `f64::total_cmp` (negative values, both
        /// zeros, infinities and NaNs included).
        #[test]
        fn total_order_key_orders_like_total_cmp(
            a in prop_oneof![any::<f64>(), prop::sample::select(vec![0.0, -0.0, f64::INFINITY, f64::NEG_INFINITY, f64::NAN, -f64::NAN])],
            b in prop_oneof![any::<f64>(), prop::sample::select(vec![0.0, -0.0, f64::INFINITY, f64::NEG_INFINITY, f64::NAN, -f64::NAN])],
        ) {
            prop_assert_eq!(total_order_key(a).cmp(&total_order_key(b)), a.total_cmp(&b));
        }

        /// The box `body_bound` spans is `f64::min`/`max`'s over every end point, and every
        /// end point lies within the bound's radius of its axis.
        #[test]
        fn body_bound_spans_the_min_max_box(
            ends in prop::collection::vec(
                (prop::array::uniform3(-3.0f64..3.0), prop::array::uniform3(-3.0f64..3.0)),
                1..30,
            ),
        ) {
            let body = BodyCapsules {
                body_id: 1,
                parts: ends
                    .iter()
                    .map(|(a, b)| BodyPart {
                        name: "test",
                        kind: PartKind::Arm,
                        a: *a,
                        b: *b,
                        radius: 0.05,
                        low_confidence: false,
                    })
                    .collect(),
                missing_joints: 0,
                low_confidence_joints: 0,
            };
            let Some(bound) = body_bound(&body) else {
                return Err(TestCaseError::fail("no bound"));
            };
            let Some((lo, hi)) = reference(&body) else {
                return Err(TestCaseError::fail("no box"));
            };
            for k in 0..3 {
                let mid = 0.5 * (lo[k] + hi[k]);
                prop_assert!(bound.a[k] == lo[k] || bound.a[k] == mid);
                prop_assert!(bound.b[k] == hi[k] || bound.b[k] == mid);
            }
            for p in &body.parts {
                for e in [p.a, p.b] {
                    let (_, _, d2) = geometry::closest_points_segments(bound.a, bound.b, e, e);
                    prop_assert!(d2.sqrt() + p.radius <= bound.radius + 1e-12);
                }
            }
        }
    }
}
