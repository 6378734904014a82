//! Config changes at runtime: what of a new config applies now and what waits. Hazard: a
//! looser limit taking effect while someone is inside the old one. A change applies at once
//! only as far as it tightens (`merge::most_restrictive`); a loosening waits ("pending") until
//! the robot is stopped or the cell is clear (`normal`), then applies in full.
//!
//! Invariants:
//! - A change is installed at a cycle boundary, never in the middle of `step`.
//! - Camera tracks are carried over by id, so a reload does not make a fresh camera stale (or
//!   a stale one fresh).

use super::config::CoreConfig;
use super::merge;
use super::state::SafetyState;
use super::track::CameraTrack;

/// What to do with an offered config.
#[derive(Debug)]
pub struct Offer {
    /// Install this now (the new config, or its merge with the old one when it loosens).
    pub install: CoreConfig,
    /// The full new config, when it loosens something and must wait.
    pub pending: Option<Box<CoreConfig>>,
}

/// Splits a new config into what applies now and what waits.
#[must_use]
pub fn offer(active: &CoreConfig, new: CoreConfig) -> Offer {
    let merged = merge::most_restrictive(active, &new);
    let new_is_no_looser = merged == new;
    if new_is_no_looser {
        Offer {
            install: merged,
            pending: None,
        }
    } else {
        Offer {
            install: merged,
            pending: Some(Box::new(new)),
        }
    }
}

/// Whether a pending (loosening) config may apply now: the robot is stopped, or the cell is
/// clear (`normal`: nothing limits the speed).
#[must_use]
pub fn may_apply_pending(state: &SafetyState) -> bool {
    !state.is_moving() || matches!(state, SafetyState::Normal)
}

/// The camera tracks for `cfg`: existing tracks kept by id (with the new requirement), new
/// cameras start without data.
#[must_use]
pub fn carry_tracks(mut old: Vec<CameraTrack>, cfg: &CoreConfig) -> Vec<CameraTrack> {
    cfg.cameras
        .iter()
        .map(|req| match old.iter().position(|t| t.req.id == req.id) {
            Some(i) => {
                let mut t = old.swap_remove(i);
                t.req = req.clone();
                t
            }
            None => CameraTrack::new(req.clone()),
        })
        .collect()
}
