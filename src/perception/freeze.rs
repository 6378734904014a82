//! Frozen-tracker detection: a tracker that keeps re-sending the same scene with new sequence
//! numbers and fresh capture times looks alive, but the person it reports may have moved.
//!
//! Real trackers jitter, so joint coordinates that are bit-identical over many consecutive
//! frames with people in view mean the pipeline is stuck. An empty scene is legitimately
//! identical frame after frame and is never counted.
//!
//! Invariant: the detector only sees accepted frames of one camera, in arrival order; it keeps
//! a copy of the last one and a count of consecutive identical frames, nothing else.

use crate::body::Body;

/// Default `max_identical_frames` (a third of a second at 30 Hz).
pub const DEFAULT_MAX_IDENTICAL_FRAMES: u32 = 10;

/// Smallest accepted `max_identical_frames`: one repeat can be a coincidence of quantisation.
pub const MIN_MAX_IDENTICAL_FRAMES: u32 = 2;

/// Whether two frames report the same people with bit-identical joints: same body ids (in
/// any order), and for every joint both missing or both present at exactly the same
/// coordinates (compared bit for bit, confidences ignored). Frames without bodies are never
/// identical.
pub fn same_scene(previous: &[Body], current: &[Body]) -> bool {
    if current.is_empty() || previous.len() != current.len() {
        return false;
    }
    current.iter().all(|body| {
        previous
            .iter()
            .find(|p| p.id == body.id)
            .is_some_and(|p| same_joints(p, body))
    })
}

fn same_joints(a: &Body, b: &Body) -> bool {
    a.joints.len() == b.joints.len()
        && a.joints.iter().zip(&b.joints).all(|(x, y)| match (x, y) {
            (None, None) => true,
            (Some(x), Some(y)) => x
                .position
                .iter()
                .zip(&y.position)
                .all(|(u, v)| u.to_bits() == v.to_bits()),
            _ => false,
        })
}

/// What the detector concluded about one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FreezeVerdict {
    /// The frame differs from the previous one (or is empty): the run of repeats is over.
    Changed,
    /// The frame repeats the previous one; this many consecutive repeats so far, within the
    /// limit.
    Repeated(u32),
    /// More consecutive repeats than the limit: the tracker is frozen, refuse the frame.
    Frozen(u32),
}

/// Per-camera state: the last accepted frame's bodies and the current run of repeats.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FreezeDetector {
    last: Vec<Body>,
    identical: u32,
}

impl FreezeDetector {
    /// A detector that has seen nothing.
    pub fn new() -> Self {
        Self::default()
    }

    /// Consecutive identical frames seen so far.
    pub fn identical(&self) -> u32 {
        self.identical
    }

    /// Records a frame that passed every other check and says whether it is frozen: more than
    /// `max_identical` consecutive frames identical to their predecessor.
    pub fn observe(&mut self, bodies: &[Body], max_identical: u32) -> FreezeVerdict {
        if same_scene(&self.last, bodies) {
            self.identical = self.identical.saturating_add(1);
            if self.identical > max_identical {
                FreezeVerdict::Frozen(self.identical)
            } else {
                FreezeVerdict::Repeated(self.identical)
            }
        } else {
            self.identical = 0;
            self.last = bodies.to_vec();
            FreezeVerdict::Changed
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::Joint;

    fn body(id: u64, x: f64) -> Body {
        let mut joints = vec![
            Some(Joint {
                position: [x, 0.5, 1.0],
                confidence: 1.0,
            });
            25
        ];
        joints[4] = None;
        Body { id, joints }
    }

    #[test]
    fn same_scene_is_bit_exact_and_order_free() {
        let a = vec![body(1, 1.0), body(2, 2.0)];
        assert!(same_scene(&a, &a.clone()));
        assert!(same_scene(&a, &[body(2, 2.0), body(1, 1.0)]));
        // One ulp anywhere is movement.
        assert!(!same_scene(
            &a,
            &[body(1, 1.0), body(2, f64::from_bits(2.0f64.to_bits() + 1))]
        ));
        let mut missing = a.clone();
        missing[0].joints[0] = None;
        assert!(!same_scene(&a, &missing));
        // Another id, another count of bodies.
        assert!(!same_scene(&a, &[body(1, 1.0), body(3, 2.0)]));
        assert!(!same_scene(&a, &[body(1, 1.0)]));
        // Confidence is not a coordinate.
        let mut conf = a.clone();
        if let Some(j) = conf[0].joints[0].as_mut() {
            j.confidence = 0.5;
        }
        assert!(same_scene(&a, &conf));
        // An empty cell is legitimately identical.
        assert!(!same_scene(&[], &[]));
    }

    #[test]
    fn frozen_only_after_more_than_the_limit_until_a_frame_differs() {
        let mut d = FreezeDetector::new();
        let still = vec![body(1, 1.0)];
        assert_eq!(d.observe(&still, 3), FreezeVerdict::Changed);
        for n in 1..=3 {
            assert_eq!(d.observe(&still, 3), FreezeVerdict::Repeated(n));
        }
        assert_eq!(d.observe(&still, 3), FreezeVerdict::Frozen(4));
        assert_eq!(d.observe(&still, 3), FreezeVerdict::Frozen(5));
        assert_eq!(d.observe(&[body(1, 1.001)], 3), FreezeVerdict::Changed);
        assert_eq!(d.identical(), 0);
        assert_eq!(d.observe(&[body(1, 1.001)], 3), FreezeVerdict::Repeated(1));
    }

    #[test]
    fn empty_frames_never_count() {
        let mut d = FreezeDetector::new();
        for _ in 0..20 {
            assert_eq!(d.observe(&[], 2), FreezeVerdict::Changed);
        }
        // Someone walking in after an empty cell starts a fresh run.
        assert_eq!(d.observe(&[body(1, 1.0)], 2), FreezeVerdict::Changed);
        assert_eq!(d.observe(&[body(1, 1.0)], 2), FreezeVerdict::Repeated(1));
        assert_eq!(d.observe(&[], 2), FreezeVerdict::Changed);
        assert_eq!(d.observe(&[body(1, 1.0)], 2), FreezeVerdict::Changed);
    }
}
