//! What each input does before the cycle runs: a camera frame to its track, the persons the
//! tracker lost and the raised hands; a point cloud to its track; a robot sample to the robot
//! track and the reset button; a config change to the config in force and the pending one,
//! which applies at the start of a later cycle (`maybe_apply_pending`, the cycle's step 1).
//! Counted, never trusted: an input the core ignores is counted by [`IgnoreReason`] (shown in
//! `/api/status`). Decisions are the cycle's (`controller.rs`), not made here.

use super::Controller;
use crate::core::config::CoreConfig;
use crate::core::faults::IgnoreReason;
use crate::core::free_space;
use crate::core::input::{CameraObservation, PointCloudObservation, RobotStatus};
use crate::core::output::{Alarm, Output};
use crate::core::reconfig;
use crate::core::state::Implausible;
use crate::core::time::Time;
use crate::core::track::FrameVerdict;

impl Controller {
    /// A point cloud: to its camera's track; its free-space evidence, from a camera that may
    /// clear ghosts, to the ghosts (`free_space.rs`).
    pub(super) fn on_cloud(&mut self, now: Time, mut obs: PointCloudObservation) {
        match self.camera_index(&obs.camera_id) {
            Some(i) => {
                let (free, t) = (obs.free_space.take(), obs.t_capture);
                let v = self.cameras[i].offer_cloud(obs, now);
                self.count_verdict(v);
                // Ghost rule (c): only a camera the config lets clear ghosts, only from an
                // accepted frame that is fresh.
                if let Some(image) = free
                    && v == FrameVerdict::Accepted
                    && self.cameras[i].req.clears_ghosts
                    && self.cameras[i].fresh_cloud(now).is_some()
                {
                    let persistence = &self.cfg.safety.persistence;
                    free_space::on_free_space(&mut self.ghosts, &image, t, persistence);
                }
            }
            None => self.ignore(IgnoreReason::UnknownCamera),
        }
    }

    /// A robot sample: to the robot track, then its reset-button bit (timed on the robot's
    /// clock) to the button.
    pub(super) fn on_robot_status(&mut self, now: Time, st: RobotStatus) {
        let button = st.reset_input.map(|p| (p, st.controller_time_s));
        let (model, geom) = (&self.cfg.robot, &self.cfg.geometry);
        if self.robot.offer(st, now, model, geom).is_err() {
            self.ignore(IgnoreReason::ImplausibleRobotStatus);
            // Data that cannot be real says nothing about the button either.
            self.button.interrupted();
        } else if let Some((pressed, controller_time_s)) = button {
            self.on_button(now, pressed, controller_time_s);
        }
    }

    fn camera_index(&self, id: &str) -> Option<usize> {
        self.cameras.iter().position(|c| c.req.id == id)
    }

    fn ignore(&mut self, why: IgnoreReason) {
        *self.ignored.entry(why).or_insert(0) += 1;
    }

    fn count_verdict(&mut self, v: FrameVerdict) {
        match v {
            FrameVerdict::Accepted => {}
            FrameVerdict::OutOfOrder => self.ignore(IgnoreReason::OutOfOrderFrame),
            FrameVerdict::Implausible(_) => self.ignore(IgnoreReason::ImplausibleFrame),
        }
    }

    /// A skeleton frame: to its camera's track; an accepted frame then feeds the persons the
    /// tracker lost (`ghosts.rs`) and the raised hands (`pose.rs`), a teleport leaves a ghost.
    pub(super) fn on_camera(&mut self, now: Time, obs: CameraObservation) {
        let Some(i) = self.camera_index(&obs.camera_id) else {
            // Hazard: trusting a camera nobody configured (wrong extrinsics, wrong cell).
            self.ignore(IgnoreReason::UnknownCamera);
            return;
        };
        let human = &self.cfg.human;
        let bound = self.cfg.safety.max_human_speed_mps;
        let v = self.cameras[i].offer_skeleton(obs, now, human, bound);
        self.count_verdict(v);
        let persistence = &self.cfg.safety.persistence;
        match v {
            FrameVerdict::Accepted => {
                if let Some(f) = &self.cameras[i].skeleton {
                    let req = &self.cameras[i].req;
                    self.ghosts.on_frame_in_view(
                        &req.id,
                        f.obs.t_capture,
                        &f.capsules,
                        persistence,
                        req.view.as_ref(),
                    );
                }
                if let Some(pose) = &self.cfg.safety.pose_stop {
                    self.raised.observe(&self.cameras[i], pose, now);
                }
            }
            FrameVerdict::Implausible(Implausible::Teleport) => {
                // Hazard: a tracking error read as "the person left" (review F8). The last
                // plausible position stays, as a ghost.
                if let Some(body) = self.cameras[i].teleported.take() {
                    self.ghosts
                        .on_teleport(&self.cameras[i].req.id, body, persistence);
                }
                self.raised.forget_camera(&self.cameras[i].req.id);
            }
            // An implausible frame is no evidence of anything, raised hands included; the
            // fault it raises stops the robot anyway.
            FrameVerdict::Implausible(_) => self.raised.forget_camera(&self.cameras[i].req.id),
            FrameVerdict::OutOfOrder => {}
        }
    }

    /// A config change: what tightens applies now, what loosens waits (`reconfig.rs`).
    pub(super) fn on_config(&mut self, new: CoreConfig) {
        let offer = reconfig::offer(&self.cfg, new);
        let deferred = offer.pending.is_some();
        self.install(offer.install);
        // Hazard: a looser limit taking effect while someone is inside the old one.
        self.pending = offer.pending;
        self.outputs
            .push_back(Output::Alarm(Alarm::ConfigAccepted { deferred }));
    }

    /// Installs a config at a cycle boundary: camera tracks are kept by id.
    pub(super) fn install(&mut self, cfg: CoreConfig) {
        self.cameras = reconfig::carry_tracks(std::mem::take(&mut self.cameras), &cfg);
        let geometry_changed = cfg.robot != self.cfg.robot || cfg.geometry != self.cfg.geometry;
        self.raised.keep_cameras(&self.cameras);
        self.cfg = cfg;
        if geometry_changed {
            self.robot.recompute(&self.cfg.robot, &self.cfg.geometry);
        }
    }

    /// A deferred (loosening) config applies once the robot is stopped or the hazard is gone,
    /// and never while a latch waits for an operator reset. Hazard (F7): a file save releasing
    /// a latched stop (the pose stop disabled, or its restart policy made `auto`); the reset
    /// must be a deliberate action at the cell.
    pub(super) fn maybe_apply_pending(&mut self) {
        if reconfig::may_apply_pending(&self.state)
            && self.manual_latches().is_empty()
            && let Some(cfg) = self.pending.take()
        {
            self.install(*cfg);
            self.outputs.push_back(Output::Alarm(Alarm::ConfigApplied));
        }
    }
}
