//! Config changes: the most restrictive combination of two configs, limit by limit.
//!
//! Hazard: a reload that loosens a limit (smaller distances, higher speeds, longer timeouts)
//! while a person is inside the old limit. The core applies `most_restrictive(old, new)` at
//! once (so every tightening takes effect immediately) and the full new config only when the
//! robot is stopped or the cell is clear (`Controller` decides when).

use super::config::{
    CameraRequirement, CoreConfig, Iso15066, Law, Persistence, PoseStop, SafetyConfig,
    StoppingModel, Zones,
};

/// Whether two configs are identical (the new config is then no looser than the merge).
pub fn same(a: &CoreConfig, b: &CoreConfig) -> bool {
    a == b
}

fn zones(a: &Zones, b: &Zones) -> Zones {
    Zones {
        stop_distance_m: a.stop_distance_m.max(b.stop_distance_m),
        slow_distance_m: a.slow_distance_m.max(b.slow_distance_m),
    }
}

fn iso(a: &Iso15066, b: &Iso15066) -> Iso15066 {
    let stopping = match (&a.stopping, &b.stopping) {
        (
            StoppingModel::Deceleration {
                deceleration_mps2: x,
            },
            StoppingModel::Deceleration {
                deceleration_mps2: y,
            },
        ) => StoppingModel::Deceleration {
            deceleration_mps2: x.min(*y),
        },
        // Two different tables or models do not merge limit by limit: keep the old one until
        // the new config applies in full.
        (old, _) => old.clone(),
    };
    Iso15066 {
        human_speed_mps: a.human_speed_mps.max(b.human_speed_mps),
        reaction_time_s: a.reaction_time_s.max(b.reaction_time_s),
        intrusion_distance_m: a.intrusion_distance_m.max(b.intrusion_distance_m),
        human_uncertainty_m: a.human_uncertainty_m.max(b.human_uncertainty_m),
        robot_uncertainty_m: a.robot_uncertainty_m.max(b.robot_uncertainty_m),
        assumed_robot_speed_mps: a.assumed_robot_speed_mps.max(b.assumed_robot_speed_mps),
        robot_acceleration_mps2: a.robot_acceleration_mps2.max(b.robot_acceleration_mps2),
        stopping,
    }
}

/// Faster reach growth and fewer exit areas (only those in both) are the stricter side.
fn persistence(a: &Persistence, b: &Persistence) -> Persistence {
    Persistence {
        human_speed_mps: a.human_speed_mps.max(b.human_speed_mps),
        exit_areas: a
            .exit_areas
            .iter()
            .filter(|x| b.exit_areas.contains(x))
            .copied()
            .collect(),
    }
}

fn pose(a: &Option<PoseStop>, b: &Option<PoseStop>) -> Option<PoseStop> {
    match (a, b) {
        (Some(a), Some(b)) => Some(PoseStop {
            margin_m: a.margin_m.min(b.margin_m),
            hold_time: a.hold_time.min(b.hold_time),
            absolute_hand_height_m: match (a.absolute_hand_height_m, b.absolute_hand_height_m) {
                (Some(x), Some(y)) => Some(x.min(y)),
                (x, y) => x.or(y),
            },
            min_confidence: a.min_confidence.min(b.min_confidence),
        }),
        // Enabled is stricter than disabled.
        (x, y) => x.clone().or_else(|| y.clone()),
    }
}

fn opt<T: Clone>(a: &Option<T>, b: &Option<T>, f: impl Fn(&T, &T) -> T) -> Option<T> {
    match (a, b) {
        (Some(a), Some(b)) => Some(f(a, b)),
        (a, _) => a.clone(),
    }
}

fn safety(a: &SafetyConfig, b: &SafetyConfig) -> SafetyConfig {
    let law = match (&a.law, &b.law) {
        (Law::Zones(x), Law::Zones(y)) => Law::Zones(zones(x, y)),
        (Law::Iso15066(x), Law::Iso15066(y)) => Law::Iso15066(iso(x, y)),
        // Switching law is not comparable limit by limit: it waits.
        (old, _) => old.clone(),
    };
    SafetyConfig {
        law,
        zones: opt(&a.zones, &b.zones, zones),
        iso15066: opt(&a.iso15066, &b.iso15066, iso),
        resume_hysteresis_m: a.resume_hysteresis_m.max(b.resume_hysteresis_m),
        resume_delay: a.resume_delay.max(b.resume_delay),
        speed_ramp_per_s: a.speed_ramp_per_s.min(b.speed_ramp_per_s),
        min_speed_fraction: a.min_speed_fraction.min(b.min_speed_fraction),
        stop_deceleration_rad_s2: a.stop_deceleration_rad_s2.max(b.stop_deceleration_rad_s2),
        robot_state_timeout: a.robot_state_timeout.min(b.robot_state_timeout),
        max_human_speed_mps: a.max_human_speed_mps.min(b.max_human_speed_mps),
        pose_stop: pose(&a.pose_stop, &b.pose_stop),
        persistence: persistence(&a.persistence, &b.persistence),
        restart: super::restart::RestartPolicy::strictest(&a.restart, &b.restart),
    }
}

fn cameras(a: &[CameraRequirement], b: &[CameraRequirement]) -> Vec<CameraRequirement> {
    // Removing a camera loosens (it was watching part of the cell); adding one tightens. The new
    // config's order comes first so that a tightening change merges to exactly the new list.
    let mut out: Vec<CameraRequirement> = b
        .iter()
        .map(|y| match a.iter().find(|x| x.id == y.id) {
            Some(x) => CameraRequirement {
                id: y.id.clone(),
                required: x.required || y.required,
                timeout: x.timeout.min(y.timeout),
                // A view drops ghosts: merged, only an unchanged one keeps doing so.
                view: if x.view == y.view { y.view } else { None },
                // Depth evidence drops ghosts too: merged, only where both configs allow it.
                clears_ghosts: x.clears_ghosts && y.clears_ghosts,
            },
            // A camera only the new config has watches more of the cell (tighter), but its
            // depth evidence waits for the new config itself.
            None => CameraRequirement {
                clears_ghosts: false,
                ..y.clone()
            },
        })
        .collect();
    out.extend(
        a.iter()
            .filter(|x| !b.iter().any(|y| y.id == x.id))
            .cloned(),
    );
    out
}

/// The most restrictive combination of `old` and `new`. Robot model and geometry do not merge
/// (a different arm or capsule set is not "tighter"): the old ones stay until `new` applies.
pub fn most_restrictive(old: &CoreConfig, new: &CoreConfig) -> CoreConfig {
    CoreConfig {
        safety: safety(&old.safety, &new.safety),
        robot: old.robot.clone(),
        geometry: old.geometry.clone(),
        human: old.human,
        cameras: cameras(&old.cameras, &new.cameras),
        // A smaller self-filter margin keeps more points (tighter); no filter is tightest.
        cloud_self_filter_margin_m: match (
            old.cloud_self_filter_margin_m,
            new.cloud_self_filter_margin_m,
        ) {
            (Some(a), Some(b)) => Some(a.min(b)),
            _ => None,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam(id: &str, clears_ghosts: bool) -> CameraRequirement {
        CameraRequirement {
            id: id.into(),
            required: true,
            timeout: std::time::Duration::from_millis(100),
            view: None,
            clears_ghosts,
        }
    }

    #[test]
    fn depth_clears_ghosts_in_a_merge_only_where_both_configs_let_it() {
        let merged = cameras(
            &[cam("a", true), cam("b", false), cam("c", true)],
            &[
                cam("a", true),
                cam("b", true),
                cam("c", false),
                cam("d", true),
            ],
        );
        let got: Vec<(&str, bool)> = merged
            .iter()
            .map(|c| (c.id.as_str(), c.clears_ghosts))
            .collect();
        assert_eq!(got, [("a", true), ("b", false), ("c", false), ("d", false)]);
    }
}
