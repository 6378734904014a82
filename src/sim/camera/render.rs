//! Depth rendering for the simulated camera: rays through every pixel (the same pinhole and
//! half-pixel convention as `perception::depth`) cast against the scenario's people (as
//! capsules), its static boxes and the floor (z = 0).
//!
//! The static part is rendered once; per frame only rays that hit a person's bounding sphere
//! are tested against that person's capsules, so a 512×424 frame costs a few milliseconds.

use crate::perception::depth::RayTable;
use crate::perception::joints::{LANDMARKS, Landmark};

use super::scenario::{Scenario, SimCameraSpec};

/// Farthest rendered depth; beyond it the pixel has no measurement (0).
const MAX_RANGE_M: f64 = 8.0;

/// Body segments (landmark pairs) and their radii, metres.
const SEGMENTS: &[(Landmark, Landmark, f64)] = &[
    (Landmark::Pelvis, Landmark::SpineChest, 0.16),
    (Landmark::SpineChest, Landmark::Neck, 0.14),
    (Landmark::Head, Landmark::Head, 0.11),
    (Landmark::ShoulderLeft, Landmark::ShoulderRight, 0.06),
    (Landmark::ShoulderLeft, Landmark::ElbowLeft, 0.05),
    (Landmark::ElbowLeft, Landmark::HandLeft, 0.045),
    (Landmark::HandLeft, Landmark::HandTipLeft, 0.045),
    (Landmark::ShoulderRight, Landmark::ElbowRight, 0.05),
    (Landmark::ElbowRight, Landmark::HandRight, 0.045),
    (Landmark::HandRight, Landmark::HandTipRight, 0.045),
    (Landmark::HipLeft, Landmark::KneeLeft, 0.08),
    (Landmark::KneeLeft, Landmark::AnkleLeft, 0.06),
    (Landmark::AnkleLeft, Landmark::FootLeft, 0.05),
    (Landmark::HipRight, Landmark::KneeRight, 0.08),
    (Landmark::KneeRight, Landmark::AnkleRight, 0.06),
    (Landmark::AnkleRight, Landmark::FootRight, 0.05),
];

/// Renders depth images of one scenario camera.
#[derive(Debug, Clone)]
pub struct DepthRenderer {
    origin: [f64; 3],
    /// Unit ray directions in the world frame, and the factor from ray length to depth (Z).
    rays: Vec<([f64; 3], f64)>,
    background: Option<Vec<f64>>,
    width: usize,
}

impl DepthRenderer {
    /// Precomputes the rays of a camera.
    pub fn new(camera: &SimCameraSpec) -> Self {
        let (w, h) = camera.depth_size;
        let table = RayTable::new(w, h, &camera.intrinsics);
        let rot = camera.pose.camera_to_world.rotation;
        let rays = table
            .rays()
            .iter()
            .map(|r| {
                let d = nalgebra::Vector3::new(f64::from(r[0]), f64::from(r[1]), 1.0);
                let n = d.norm();
                let w = rot * (d / n);
                ([w.x, w.y, w.z], 1.0 / n)
            })
            .collect();
        DepthRenderer {
            origin: camera.pose.position(),
            rays,
            background: None,
            width: w as usize,
        }
    }

    /// Image width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    fn static_depth(&self, scenario: &Scenario) -> Vec<f64> {
        self.rays
            .iter()
            .map(|(d, _)| {
                let mut best = f64::INFINITY;
                if d[2] < -1e-9 {
                    let t = -self.origin[2] / d[2];
                    if t > 0.0 {
                        best = t;
                    }
                }
                for (min, max) in &scenario.scene {
                    if let Some(t) = ray_box(self.origin, *d, *min, *max) {
                        best = best.min(t);
                    }
                }
                best
            })
            .collect()
    }

    /// The depth image (u16 millimetres, row-major, 0 = no measurement) at scenario time `t`.
    pub fn render(&self, scenario: &Scenario, t: f64) -> Vec<u16> {
        let background_owned;
        let background = match &self.background {
            Some(b) => b,
            None => {
                background_owned = self.static_depth(scenario);
                &background_owned
            }
        };
        let mut ray_len = background.clone();
        for (_, landmarks) in scenario.people_at(t) {
            let at = |l: Landmark| landmarks[LANDMARKS.iter().position(|x| *x == l).unwrap_or(0)];
            let capsules: Vec<_> = SEGMENTS
                .iter()
                .map(|(a, b, r)| (at(*a), at(*b), *r))
                .collect();
            // Bounding sphere of the person: centre of the landmarks, radius to the farthest.
            let n = landmarks.len() as f64;
            let c = landmarks.iter().fold([0.0; 3], |acc, p| {
                [acc[0] + p[0] / n, acc[1] + p[1] / n, acc[2] + p[2] / n]
            });
            let radius = landmarks.iter().map(|p| dist(*p, c)).fold(0.0, f64::max) + 0.2;
            for (i, (d, _)) in self.rays.iter().enumerate() {
                if ray_sphere(self.origin, *d, c, radius).is_none() {
                    continue;
                }
                for (a, b, r) in &capsules {
                    if let Some(t) = ray_capsule(self.origin, *d, *a, *b, *r)
                        && t < ray_len[i]
                    {
                        ray_len[i] = t;
                    }
                }
            }
        }
        ray_len
            .iter()
            .zip(&self.rays)
            .map(|(t, (_, to_z))| {
                let z = t * to_z;
                if z.is_finite() && z > 0.0 && z <= MAX_RANGE_M {
                    (z * 1000.0).round() as u16
                } else {
                    0
                }
            })
            .collect()
    }

    /// Caches the static part of the scene (call once per scenario).
    pub fn with_background(mut self, scenario: &Scenario) -> Self {
        self.background = Some(self.static_depth(scenario));
        self
    }
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    let d = sub(a, b);
    dot(d, d).sqrt()
}

fn ray_sphere(o: [f64; 3], d: [f64; 3], c: [f64; 3], r: f64) -> Option<f64> {
    let oc = sub(o, c);
    let b = dot(oc, d);
    let h = b * b - (dot(oc, oc) - r * r);
    if h < 0.0 {
        return None;
    }
    let t = -b - h.sqrt();
    if t > 0.0 {
        Some(t)
    } else {
        let t2 = -b + h.sqrt();
        (t2 > 0.0).then_some(0.0)
    }
}

/// Nearest positive hit of a unit ray with a capsule (segment a-b, radius r).
fn ray_capsule(o: [f64; 3], d: [f64; 3], a: [f64; 3], b: [f64; 3], r: f64) -> Option<f64> {
    let ba = sub(b, a);
    let oa = sub(o, a);
    let baba = dot(ba, ba);
    if baba < 1e-12 {
        return ray_sphere(o, d, a, r).filter(|t| *t > 0.0);
    }
    let bard = dot(ba, d);
    let baoa = dot(ba, oa);
    let rdoa = dot(d, oa);
    let oaoa = dot(oa, oa);
    let qa = baba - bard * bard;
    let qb = baba * rdoa - baoa * bard;
    let qc = baba * oaoa - baoa * baoa - r * r * baba;
    let h = qb * qb - qa * qc;
    if h < 0.0 {
        return None;
    }
    if qa.abs() > 1e-12 {
        let t = (-qb - h.sqrt()) / qa;
        let y = baoa + t * bard;
        if y > 0.0 && y < baba && t > 0.0 {
            return Some(t);
        }
    }
    // The caps: the nearer end sphere.
    let ta = ray_sphere(o, d, a, r).filter(|t| *t > 0.0);
    let tb = ray_sphere(o, d, b, r).filter(|t| *t > 0.0);
    match (ta, tb) {
        (Some(x), Some(y)) => Some(x.min(y)),
        (x, y) => x.or(y),
    }
}

fn ray_box(o: [f64; 3], d: [f64; 3], min: [f64; 3], max: [f64; 3]) -> Option<f64> {
    let mut t0 = 0.0f64;
    let mut t1 = f64::INFINITY;
    for k in 0..3 {
        if d[k].abs() < 1e-12 {
            if o[k] < min[k] || o[k] > max[k] {
                return None;
            }
            continue;
        }
        let inv = 1.0 / d[k];
        let (a, b) = ((min[k] - o[k]) * inv, (max[k] - o[k]) * inv);
        let (near, far) = if a < b { (a, b) } else { (b, a) };
        t0 = t0.max(near);
        t1 = t1.min(far);
        if t0 > t1 {
            return None;
        }
    }
    (t0 > 0.0).then_some(t0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ray_primitives() {
        let o = [0.0, 0.0, 0.0];
        let d = [0.0, 0.0, 1.0];
        assert!(
            (ray_capsule(o, d, [-1.0, 0.0, 2.0], [1.0, 0.0, 2.0], 0.1).unwrap() - 1.9).abs() < 1e-9
        );
        assert!(
            (ray_capsule(o, d, [0.0, 0.0, 3.0], [0.0, 0.0, 5.0], 0.1).unwrap() - 2.9).abs() < 1e-9
        );
        assert_eq!(
            ray_capsule(o, d, [-1.0, 1.0, 2.0], [1.0, 1.0, 2.0], 0.1),
            None
        );
        assert!((ray_box(o, d, [-1.0, -1.0, 4.0], [1.0, 1.0, 5.0]).unwrap() - 4.0).abs() < 1e-9);
        assert_eq!(ray_box(o, d, [2.0, -1.0, 4.0], [3.0, 1.0, 5.0]), None);
    }

    #[test]
    fn a_person_in_front_of_the_camera_is_nearer_than_the_floor() {
        let s = Scenario::builtin("hand_raise").unwrap();
        let cam = &s.cameras[0];
        let r = DepthRenderer::new(cam).with_background(&s);
        let with = r.render(&s, 1.0);
        let mut empty = s.clone();
        empty.people.clear();
        let without = r.render(&empty, 1.0);
        let nearer = with
            .iter()
            .zip(&without)
            .filter(|(a, b)| **a > 0 && **a + 100 < **b)
            .count();
        // A person ~4 m away covers a few thousand pixels of a 512x424 Kinect image.
        assert!(nearer > 1000, "{nearer} pixels");
    }
}
