//! Raised-hand detection for the pose stop. Hazard: a person signalling "stop" (a raised
//! hand) is ignored. Rule: any hand joint (wrist, hand, hand tip) above the same person's head
//! joint by the margin; optionally the thesis's absolute hand height. A hand must stay raised
//! for the hold time before it latches a stop (a one-frame glitch does not).
//!
//! [`RaisedHands`] remembers, per (camera, tracker body), since when a hand is seen raised. It
//! yields the [`Evidence`] that arms and releases the pose latch; the latch itself lives in
//! `latch.rs`.
//!
//! Invariants:
//! - A raised hand counts only while the camera that saw it is fresh: a stale camera's entries
//!   are forgotten, and "the hand is down" needs the camera that saw it up.
//! - An implausible frame forgets that camera's raised hands: its data is not evidence of
//!   anything, and the fault it raises stops the robot anyway.

use std::collections::BTreeMap;

use super::config::PoseStop;
use super::latch::{Evidence, Latch, ResetEvidence, ResetRefusal};
use super::state::Cause;
use super::time::Time;
use super::track::CameraTrack;

/// Who has a hand raised, and since when.
#[derive(Debug, Clone, Default)]
pub struct RaisedHands {
    /// (camera, body) → since when a hand is seen raised, and the cause it would latch.
    raised: BTreeMap<(String, u64), (Time, Cause)>,
}

impl RaisedHands {
    /// Updates the map from the newest accepted skeleton frame of `camera`: bodies with a hand
    /// raised are added (keeping their first sighting), every other body of that camera is
    /// dropped.
    pub fn observe(&mut self, camera: &CameraTrack, pose: &PoseStop, now: Time) {
        let id = &camera.req.id;
        let Some(frame) = camera.skeleton.as_ref() else {
            return;
        };
        let js = frame.obs.joint_set;
        let mut seen: Vec<(u64, Option<Cause>)> = Vec::with_capacity(frame.obs.bodies.len());
        for body in &frame.obs.bodies {
            let ok = |k: usize| {
                body.joints
                    .get(k)
                    .copied()
                    .flatten()
                    .filter(|j| j.confidence >= pose.min_confidence)
            };
            let head = js.head().and_then(ok);
            let hands = js.hand_joints().iter().filter_map(|k| ok(*k));
            let mut cause = None;
            for h in hands {
                if head.is_some_and(|hd| h.position[2] > hd.position[2] + pose.margin_m) {
                    cause = Some(Cause::HandAboveHead {
                        camera_id: id.clone(),
                        body_id: body.id,
                    });
                    break;
                }
                if pose
                    .absolute_hand_height_m
                    .is_some_and(|z| h.position[2] > z)
                    && cause.is_none()
                {
                    cause = Some(Cause::HandAboveAbsoluteHeight {
                        camera_id: id.clone(),
                        body_id: body.id,
                    });
                }
            }
            seen.push((body.id, cause));
        }
        self.raised.retain(|(cam, body), _| {
            cam != id || seen.iter().any(|(b, c)| b == body && c.is_some())
        });
        for (body, cause) in seen {
            if let Some(cause) = cause {
                self.raised
                    .entry((id.clone(), body))
                    .or_insert((now, cause));
            }
        }
    }

    /// Forgets every raised hand seen by `camera_id` (its frame was implausible).
    pub fn forget_camera(&mut self, camera_id: &str) {
        self.raised.retain(|(cam, _), _| cam != camera_id);
    }

    /// Keeps only the cameras still configured (after a config change).
    pub fn keep_cameras(&mut self, cameras: &[CameraTrack]) {
        self.raised
            .retain(|(cam, _), _| cameras.iter().any(|c| c.req.id == *cam));
    }

    /// Forgets the raised hands of cameras whose skeleton data is no longer fresh.
    pub fn forget_stale(&mut self, cameras: &[CameraTrack], now: Time) {
        self.raised.retain(|(cam, _), _| {
            cameras
                .iter()
                .any(|c| c.req.id == *cam && c.fresh_skeleton(now).is_some())
        });
    }

    /// The pose latch's evidence this cycle, under the rule in force (`None`: switched off)
    /// with the latch as it is (`None`: not set). Raised hands seen only by a camera that
    /// went stale no longer count as seen.
    #[must_use]
    pub fn latch_evidence(
        &mut self,
        pose: Option<&PoseStop>,
        latch: Option<&Latch>,
        cameras: &[CameraTrack],
        now: Time,
    ) -> Evidence {
        self.forget_stale(cameras, now);
        match (pose, latch) {
            // The rule is off (a pending config cannot switch it off while it is latched, so
            // this latch was restored at start): it stays until a reset, with nothing to wait
            // for.
            (None, _) => Evidence::Clear,
            (Some(pose), None) => self.arming(pose, now),
            // Evidence that the hand is down needs the camera that saw it up.
            (Some(_), Some(latch)) => self.holding(&latch.cause, cameras, now),
        }
    }

    /// Evidence for arming the pose latch: the earliest hand raised for at least the hold
    /// time, else `Clear`.
    #[must_use]
    pub fn arming(&self, pose: &PoseStop, now: Time) -> Evidence {
        self.raised
            .values()
            .filter(|(since, _)| now >= since.saturating_add(pose.hold_time))
            .min_by_key(|(since, _)| *since)
            .map_or(Evidence::Clear, |(_, cause)| {
                Evidence::Active(cause.clone())
            })
    }

    /// Evidence for releasing a pose latch armed by `cause`: a raised hand on a fresh camera
    /// holds it; so does a stale camera that saw the raised hand (it cannot see it go down).
    #[must_use]
    pub fn holding(&self, cause: &Cause, cameras: &[CameraTrack], now: Time) -> Evidence {
        match self.reset_evidence(cause, cameras, now) {
            ResetEvidence::Clear => Evidence::Clear,
            ResetEvidence::Refused(_) => Evidence::Unknown,
        }
    }

    /// What an operator reset of a pose latch armed by `cause` would see now.
    #[must_use]
    pub fn reset_evidence(
        &self,
        cause: &Cause,
        cameras: &[CameraTrack],
        now: Time,
    ) -> ResetEvidence {
        if self.present(cameras, now) {
            ResetEvidence::Refused(ResetRefusal::HandStillRaised)
        } else if !latch_camera_fresh(cause, cameras, now) {
            ResetEvidence::Refused(ResetRefusal::CameraNotFresh)
        } else {
            ResetEvidence::Clear
        }
    }

    /// When each raised hand reaches the hold time (a pose-stop deadline).
    pub fn hold_deadlines(&self, pose: &PoseStop) -> impl Iterator<Item = Time> + '_ {
        let hold = pose.hold_time;
        self.raised
            .values()
            .map(move |(s, _)| s.saturating_add(hold))
    }

    /// Whether a raised hand is seen by a fresh camera.
    fn present(&self, cameras: &[CameraTrack], now: Time) -> bool {
        let fresh = |cam: &String| {
            cameras
                .iter()
                .any(|c| c.req.id == *cam && c.fresh_skeleton(now).is_some())
        };
        self.raised.keys().any(|(cam, _)| fresh(cam))
    }
}

/// Whether the camera that saw the pose in `cause` is fresh (true for other causes).
fn latch_camera_fresh(cause: &Cause, cameras: &[CameraTrack], now: Time) -> bool {
    match cause {
        Cause::HandAboveHead { camera_id, .. }
        | Cause::HandAboveAbsoluteHeight { camera_id, .. } => cameras
            .iter()
            .any(|c| c.req.id == *camera_id && c.fresh_skeleton(now).is_some()),
        _ => true,
    }
}
