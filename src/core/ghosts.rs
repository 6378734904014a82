//! Persons the tracker lost: ghosts. Absence of detection is not evidence of clearance, so a
//! body that disappears from a camera whose frames stay fresh (what Kinect and k4abt do with a
//! person occluded by the arm) is kept as a *ghost*: held at its last plausible position, its
//! reach growing at the configured human speed from the time it was last seen, and counted by
//! every law exactly like a person.
//!
//! A ghost is dropped only on evidence:
//! - a tracked body that can account for it appears within its reach (a body the tracker
//!   acquired after the ghost was made: a new id in its camera, or the lost id again);
//! - it was lost where people leave: inside a configured exit area, or at a side edge of the
//!   losing camera's field of view when that camera's config says its side edges are where
//!   people leave (`[[cameras]] fov_edge_margin_deg`, [`CameraView`]);
//! - an operator reset with every required camera fresh (the controller calls [`Ghosts::reset`]);
//! - a depth camera that may clear ghosts sees the ghost's whole region free: every ray
//!   through it returns beyond it (`free_space.rs` decides, [`Ghosts::drop_seen_free`] drops).
//!   The foreground point cloud cannot tell free space from space the arm occludes; that rule
//!   uses the frame's range image, which counts every return.

use std::collections::BTreeSet;

use crate::geometry::BodyCapsules;

use super::config::{CameraView, Persistence};
use super::fusion::{Bound, body_bound};
use super::time::Time;

/// A body that claims a ghost may be this much farther from the ghost's last position than the
/// ghost's reach: tracker noise and the difference between a lost and a re-acquired skeleton's
/// joint centroid.
pub const REASSOCIATION_SLACK_M: f64 = 0.3;

/// A body another camera still sees this close to a lost body is the same person: no ghost.
pub const SAME_PERSON_M: f64 = 0.5;

/// One body as last seen by one camera.
#[derive(Debug, Clone)]
struct Seen {
    id: u64,
    centroid: [f64; 3],
    capsules: BodyCapsules,
    t: Time,
}

/// A person the tracker lost.
#[derive(Debug, Clone)]
pub struct Ghost {
    /// The camera that lost it.
    pub camera_id: String,
    /// Its tracker id in that camera.
    pub body_id: u64,
    /// Capsules at its last plausible position.
    pub capsules: BodyCapsules,
    /// Joint centroid at that position (m).
    pub centroid: [f64; 3],
    /// Capture time of the last frame that showed it.
    pub last_seen: Time,
    /// Bounding capsule of `capsules` (the inflated bound is this one grown by the reach).
    bound: Option<Bound>,
    /// Bodies tracked when it was made: they are other people and cannot claim it.
    known: BTreeSet<(String, u64)>,
}

impl Ghost {
    /// How far the person may have walked since last seen (m).
    pub fn reach_m(&self, now: Time, human_speed_mps: f64) -> f64 {
        human_speed_mps * now.saturating_duration_since(self.last_seen).as_secs_f64()
    }

    /// Its capsules inflated by its reach at `now`, and their bound.
    pub fn inflated(&self, now: Time, human_speed_mps: f64) -> (BodyCapsules, Option<Bound>) {
        let reach = self.reach_m(now, human_speed_mps);
        let mut caps = self.capsules.clone();
        for p in &mut caps.parts {
            p.radius += reach;
        }
        // Every part grows by the same reach, so the bound grows by it too (no new search of
        // the parts each cycle).
        let bound = self.bound.map(|b| Bound {
            radius: b.radius + reach,
            ..b
        });
        (caps, bound)
    }
}

/// A ghost as the laws see it: a body whose parts are inflated by its reach.
#[derive(Debug, Clone)]
pub struct GhostBody {
    /// The camera that lost it.
    pub camera_id: String,
    /// Inflated capsules (the body id is the lost body's).
    pub capsules: BodyCapsules,
    /// Their bound.
    pub bound: Option<Bound>,
}

/// Why ghosts went away (counters for the snapshot and the tests).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GhostCounts {
    /// Ghosts made.
    pub made: u64,
    /// Claimed by a tracked body within reach.
    pub reassociated: u64,
    /// Bodies lost inside an exit area (no ghost made).
    pub exited: u64,
    /// Bodies lost at a side edge of the losing camera's view (no ghost made).
    pub left_view: u64,
    /// Cleared by an operator reset.
    pub reset: u64,
    /// Seen free by a depth camera (`free_space.rs`).
    pub seen_free: u64,
}

/// The ghosts of every camera, and what each camera last showed.
#[derive(Debug, Clone, Default)]
pub struct Ghosts {
    seen: Vec<(String, Vec<Seen>)>,
    ghosts: Vec<Ghost>,
    /// Counters.
    pub counts: GhostCounts,
}

fn centroid(b: &BodyCapsules) -> Option<[f64; 3]> {
    let n = b.parts.len();
    if n == 0 {
        return None;
    }
    let mut c = [0.0; 3];
    for p in &b.parts {
        for (k, ck) in c.iter_mut().enumerate() {
            *ck += 0.5 * (p.a[k] + p.b[k]);
        }
    }
    Some(c.map(|v| v / n as f64))
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

impl Ghosts {
    /// The current ghosts.
    pub fn list(&self) -> &[Ghost] {
        &self.ghosts
    }

    fn known(&self) -> BTreeSet<(String, u64)> {
        self.seen
            .iter()
            .flat_map(|(cam, bodies)| bodies.iter().map(move |s| (cam.clone(), s.id)))
            .collect()
    }

    /// An accepted skeleton frame of `camera` captured at `t`, with its bodies' capsules (a
    /// camera with no view configured: no loss is at an edge).
    pub fn on_frame(&mut self, camera: &str, t: Time, bodies: &[BodyCapsules], cfg: &Persistence) {
        self.on_frame_in_view(camera, t, bodies, cfg, None);
    }

    /// [`on_frame`](Ghosts::on_frame) for a camera with `view`: a body it loses at a side edge
    /// of that view walked out of it.
    pub fn on_frame_in_view(
        &mut self,
        camera: &str,
        t: Time,
        bodies: &[BodyCapsules],
        cfg: &Persistence,
        view: Option<&CameraView>,
    ) {
        let now: Vec<Seen> = bodies
            .iter()
            .filter_map(|b| {
                Some(Seen {
                    id: b.body_id,
                    centroid: centroid(b)?,
                    capsules: b.clone(),
                    t,
                })
            })
            .collect();
        // Claims first: a body the tracker (re)acquired within a ghost's reach accounts for
        // it. Each body claims at most one ghost, the nearest.
        // (The reach test goes first: it is a few flops, the `known` lookup a set search with
        // a string key, and both are pure filters, so the order does not change the claim.)
        for s in &now {
            let claim = self
                .ghosts
                .iter()
                .enumerate()
                .map(|(i, g)| (i, dist(g.centroid, s.centroid), g))
                .filter(|(_, d, g)| *d <= g.reach_m(t, cfg.human_speed_mps) + REASSOCIATION_SLACK_M)
                .filter(|(_, _, g)| !g.known.contains(&(camera.to_owned(), s.id)))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(i, _, _)| i);
            if let Some(i) = claim {
                self.ghosts.remove(i);
                self.counts.reassociated += 1;
            }
        }
        let previous = match self.seen.iter().position(|(c, _)| c == camera) {
            Some(i) => std::mem::replace(&mut self.seen[i].1, now),
            None => {
                self.seen.push((camera.to_owned(), now));
                Vec::new()
            }
        };
        let current: Vec<u64> = bodies.iter().map(|b| b.body_id).collect();
        for lost in previous.into_iter().filter(|s| !current.contains(&s.id)) {
            // Where people leave a camera's view: its side edge (configured per camera).
            if view.is_some_and(|v| v.at_side_edge(lost.centroid)) {
                self.counts.left_view += 1;
                continue;
            }
            self.lose(camera, lost, cfg);
        }
    }

    /// A body of `camera` jumped beyond the human speed bound: its last plausible position
    /// becomes a ghost (the jumped body is another body until it is consistent).
    pub fn on_teleport(&mut self, camera: &str, body_id: u64, cfg: &Persistence) {
        let Some(i) = self.seen.iter().position(|(c, _)| c == camera) else {
            return;
        };
        let bodies = &mut self.seen[i].1;
        if let Some(j) = bodies.iter().position(|s| s.id == body_id) {
            let lost = bodies.remove(j);
            self.lose(camera, lost, cfg);
        }
    }

    fn lose(&mut self, camera: &str, lost: Seen, cfg: &Persistence) {
        // Where people leave: no ghost.
        if cfg.exit_areas.iter().any(|a| a.contains(lost.centroid)) {
            self.counts.exited += 1;
            return;
        }
        // Another camera still sees this person.
        let still_seen = self.seen.iter().any(|(c, bodies)| {
            c != camera
                && bodies
                    .iter()
                    .any(|s| dist(s.centroid, lost.centroid) <= SAME_PERSON_M)
        });
        if still_seen {
            return;
        }
        let known = self.known();
        self.counts.made += 1;
        self.ghosts.push(Ghost {
            camera_id: camera.to_owned(),
            body_id: lost.id,
            bound: body_bound(&lost.capsules),
            capsules: lost.capsules,
            centroid: lost.centroid,
            last_seen: lost.t,
            known,
        });
    }

    /// Drops every ghost that a depth camera saw free (`free_space.rs` decides).
    pub fn drop_seen_free(&mut self, mut seen_free: impl FnMut(&Ghost) -> bool) {
        let before = self.ghosts.len();
        self.ghosts.retain(|g| !seen_free(g));
        self.counts.seen_free += (before - self.ghosts.len()) as u64;
    }

    /// An operator reset with the cell in view: every ghost goes.
    pub fn reset(&mut self) {
        self.counts.reset += self.ghosts.len() as u64;
        self.ghosts.clear();
    }

    /// A camera left the config: what it showed is forgotten, its ghosts stay.
    pub fn forget_camera(&mut self, camera: &str) {
        self.seen.retain(|(c, _)| c != camera);
    }

    /// Every ghost inflated by its reach at `now`, as the laws take them.
    pub fn bodies(&self, now: Time, cfg: &Persistence) -> Vec<GhostBody> {
        self.ghosts
            .iter()
            .map(|g| {
                let (capsules, bound) = g.inflated(now, cfg.human_speed_mps);
                GhostBody {
                    camera_id: g.camera_id.clone(),
                    capsules,
                    bound,
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::config::ExitArea;
    use crate::core::tests::standing;
    use crate::geometry::{HumanModel, body_capsules};

    fn caps(id: u64, x: f64, y: f64) -> BodyCapsules {
        body_capsules(
            &HumanModel::example(),
            crate::core::JointSet::KinectV2_25,
            &standing(id, x, y, false),
        )
    }

    fn cfg() -> Persistence {
        Persistence {
            human_speed_mps: 1.6,
            exit_areas: vec![ExitArea {
                x_min_m: 3.0,
                x_max_m: 5.0,
                y_min_m: -5.0,
                y_max_m: 5.0,
            }],
        }
    }

    #[test]
    fn a_lost_body_is_a_ghost_until_a_new_body_within_reach_claims_it() {
        let mut g = Ghosts::default();
        let t = Time::from_millis;
        g.on_frame(
            "cam0",
            t(0),
            &[caps(1, 0.3, 0.0), caps(2, -2.0, 0.0)],
            &cfg(),
        );
        g.on_frame("cam0", t(100), &[caps(2, -2.0, 0.0)], &cfg());
        assert_eq!(g.list().len(), 1);
        assert_eq!(g.list()[0].body_id, 1);
        // Person 2, tracked all along, never claims it, however far its reach grows.
        g.on_frame("cam0", t(5000), &[caps(2, -2.0, 0.0)], &cfg());
        assert_eq!(g.list().len(), 1);
        // A new id 1.5 m away 0.5 s after the loss: beyond reach (0.8 + 0.3 m).
        g.on_frame(
            "cam0",
            t(500),
            &[caps(2, -2.0, 0.0), caps(7, 1.8, 0.0)],
            &cfg(),
        );
        assert_eq!(g.list().len(), 1);
        // A new id next to the last position: re-acquired.
        g.on_frame(
            "cam0",
            t(5100),
            &[caps(2, -2.0, 0.0), caps(7, 1.8, 0.0), caps(8, 0.4, 0.0)],
            &cfg(),
        );
        assert!(g.list().is_empty());
        assert_eq!(g.counts.reassociated, 1);
    }

    #[test]
    fn a_body_lost_in_an_exit_area_leaves_no_ghost() {
        let mut g = Ghosts::default();
        let t = Time::from_millis;
        g.on_frame("cam0", t(0), &[caps(1, 4.0, 0.0)], &cfg());
        g.on_frame("cam0", t(100), &[], &cfg());
        assert!(g.list().is_empty());
        assert_eq!(g.counts.exited, 1);
    }

    /// A camera at (-3, 0, 1) m looking along +x (camera x along world -y, y down), 70 deg
    /// wide, whose side edges (5 deg margin) are where people leave.
    fn side_view() -> CameraView {
        CameraView {
            extrinsics: crate::perception::extrinsics::Extrinsics::from_euler_xyz_deg(
                [-3.0, 0.0, 1.0],
                0.0,
                90.0,
                -90.0,
            )
            .unwrap_or_else(|e| panic!("{e}")),
            horizontal_fov_deg: 70.0,
            edge_margin_deg: 5.0,
        }
    }

    #[test]
    fn the_view_edge_is_the_side_edge_of_that_camera() {
        let v = side_view();
        // On the optical axis, and straight below it (a bottom edge is not a side edge).
        assert!(!v.at_side_edge([1.0, 0.0, 1.0]));
        assert!(!v.at_side_edge([1.0, 0.0, -3.0]));
        // 4 m in front: the edge band starts at atan(|y| / 4) = 30 deg, |y| = 2.31 m.
        assert!(!v.at_side_edge([1.0, 2.2, 1.0]));
        assert!(v.at_side_edge([1.0, 2.4, 1.0]));
        assert!(v.at_side_edge([1.0, -2.4, 1.0]));
        // Behind the camera.
        assert!(!v.at_side_edge([-4.0, 3.0, 1.0]));
    }

    #[test]
    fn a_body_lost_at_the_side_edge_of_its_cameras_view_leaves_no_ghost() {
        let mut g = Ghosts::default();
        let t = Time::from_millis;
        let v = side_view();
        let view = Some(&v);
        g.on_frame_in_view(
            "cam0",
            t(0),
            &[caps(1, 1.0, 2.5), caps(2, 1.0, 0.5)],
            &cfg(),
            view,
        );
        g.on_frame_in_view("cam0", t(100), &[], &cfg(), view);
        // Body 1 walked out of the view; body 2 vanished in the middle of it.
        assert_eq!(g.counts.left_view, 1);
        assert_eq!(g.list().len(), 1);
        assert_eq!(g.list()[0].body_id, 2);
        // Another camera's view edge is no evidence for this camera's loss.
        let mut g = Ghosts::default();
        g.on_frame("cam0", t(0), &[caps(1, 1.0, 2.5)], &cfg());
        g.on_frame("cam0", t(100), &[], &cfg());
        assert_eq!(g.list().len(), 1);
    }

    #[test]
    fn reach_grows_at_human_speed_and_inflates_every_part() {
        let mut g = Ghosts::default();
        let t = Time::from_millis;
        g.on_frame("cam0", t(0), &[caps(1, 1.0, 0.0)], &cfg());
        g.on_frame("cam0", t(100), &[], &cfg());
        let inflated = &g.bodies(t(1000), &cfg())[0].capsules;
        let base = caps(1, 1.0, 0.0);
        for (a, b) in inflated.parts.iter().zip(&base.parts) {
            assert!((a.radius - b.radius - 1.6).abs() < 1e-9);
        }
        g.reset();
        assert!(g.list().is_empty());
    }

    #[test]
    fn a_body_another_camera_still_sees_is_not_a_ghost() {
        let mut g = Ghosts::default();
        let t = Time::from_millis;
        g.on_frame("cam1", t(0), &[caps(5, 1.0, 0.1)], &cfg());
        g.on_frame("cam0", t(0), &[caps(1, 1.0, 0.0)], &cfg());
        g.on_frame("cam0", t(100), &[], &cfg());
        assert!(g.list().is_empty());
    }

    proptest::proptest! {
        #[test]
        fn a_ghost_is_never_dropped_without_evidence(
            frames in proptest::collection::vec(
                (0usize..2, proptest::collection::vec((1u64..6, -3.0f64..3.0, -3.0f64..3.0), 0..4)),
                1..30,
            ),
        ) {
            // No exit areas, no reset, no depth: a ghost may go only when a body within its
            // reach (plus the slack) appears in the frame that drops it.
            let cfg = Persistence { human_speed_mps: 1.6, exit_areas: Vec::new() };
            let mut g = Ghosts::default();
            for (k, (cam, bodies)) in frames.iter().enumerate() {
                let t = Time::from_millis(100 * k as u64);
                let mut seen_ids = Vec::new();
                let caps_list: Vec<BodyCapsules> = bodies
                    .iter()
                    .filter(|(id, _, _)| {
                        let fresh = !seen_ids.contains(id);
                        seen_ids.push(*id);
                        fresh
                    })
                    .map(|(id, x, y)| caps(*id, *x, *y))
                    .collect();
                let before: Vec<Ghost> = g.list().to_vec();
                let camera = ["cam0", "cam1"][*cam];
                g.on_frame(camera, t, &caps_list, &cfg);
                for gone in before.iter().filter(|b| {
                    !g.list().iter().any(|a| a.camera_id == b.camera_id
                        && a.body_id == b.body_id && a.last_seen == b.last_seen)
                }) {
                    let reach = gone.reach_m(t, cfg.human_speed_mps) + REASSOCIATION_SLACK_M;
                    let claimed = caps_list
                        .iter()
                        .filter_map(centroid)
                        .any(|c| dist(c, gone.centroid) <= reach + 1e-9);
                    proptest::prop_assert!(claimed, "ghost {} dropped without a body in reach", gone.body_id);
                }
            }
        }
    }
}
