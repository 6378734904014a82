//! The separation laws as pure functions of numbers: the thesis zones law (§6.4/§6.5) and the
//! ISO/TS 15066 §5.5.4 protective separation distance. No state, no geometry.

use super::config::{Iso15066, StoppingModel, Zones};

/// Zones law. Hazard: a person close to a moving robot. At or inside the stop distance the robot
/// must stop (`None`); between stop and slow distance the speed is linear in the separation
/// (thesis §6.5: `(d - stop) / (slow - stop)`), beyond it full speed. The result is the raw law
/// value in (0, 1]; the caller applies the speed floor.
pub fn zones_fraction(zones: &Zones, separation_m: f64) -> Option<f64> {
    // Not `<`: a NaN separation must never read as "far away".
    if separation_m.is_nan() || separation_m <= zones.stop_distance_m {
        return None;
    }
    let span = zones.slow_distance_m - zones.stop_distance_m;
    if span <= 0.0 {
        // Pure SRMS (thesis §6.4): stop or go.
        return Some(1.0);
    }
    Some(((separation_m - zones.stop_distance_m) / span).min(1.0))
}

/// Stopping time T_s (s) and distance S_s (m) from robot speed `v` (m/s), or `None` when `v` is
/// beyond what the stopping model covers (the robot may not go that fast).
pub fn stopping(model: &StoppingModel, v: f64) -> Option<(f64, f64)> {
    match model {
        StoppingModel::Deceleration {
            deceleration_mps2: a,
        } => Some((v / a, v * v / (2.0 * a))),
        StoppingModel::Table(rows) => {
            let first = rows.first()?;
            if v <= first.speed_mps {
                // Below the first measured speed, assume the first row: conservative, since
                // stopping time and distance do not decrease with speed.
                return Some((first.time_s, first.distance_m));
            }
            for pair in rows.windows(2) {
                let (lo, hi) = (pair[0], pair[1]);
                if v <= hi.speed_mps {
                    let t = (v - lo.speed_mps) / (hi.speed_mps - lo.speed_mps);
                    return Some((
                        lo.time_s + t * (hi.time_s - lo.time_s),
                        lo.distance_m + t * (hi.distance_m - lo.distance_m),
                    ));
                }
            }
            None
        }
    }
}

/// ISO/TS 15066 protective separation distance for a robot moving toward the person at `v_r`:
/// `S_p = v_h (T_r + T_s) + v_r T_r + S_s + C + Z_d + Z_r`. `None` when `v_r` is beyond the
/// stopping model.
pub fn protective_distance(iso: &Iso15066, v_r: f64) -> Option<f64> {
    let (t_s, s_s) = stopping(&iso.stopping, v_r)?;
    Some(
        iso.human_speed_mps * (iso.reaction_time_s + t_s)
            + v_r * iso.reaction_time_s
            + s_s
            + iso.intrusion_distance_m
            + iso.human_uncertainty_m
            + iso.robot_uncertainty_m,
    )
}

/// The highest robot speed toward the person (m/s) that keeps `S_p(v) <= separation`, or `None`
/// when even standing still does not (the robot must stop). `S_p` is non-decreasing in `v`.
pub fn max_robot_speed(iso: &Iso15066, separation_m: f64) -> Option<f64> {
    if separation_m.is_nan() {
        return None;
    }
    let s0 = protective_distance(iso, 0.0)?;
    if s0 > separation_m {
        return None;
    }
    match &iso.stopping {
        StoppingModel::Deceleration {
            deceleration_mps2: a,
        } => {
            // v²/(2a) + v (T_r + v_h/a) + (v_h T_r + K - d) <= 0, largest root.
            let b = iso.reaction_time_s + iso.human_speed_mps / a;
            let c = s0 - separation_m; // <= 0 here
            let disc = b * b - 4.0 * (0.5 / a) * c;
            Some(((-b + disc.max(0.0).sqrt()) * a).max(0.0))
        }
        StoppingModel::Table(rows) => {
            let v_top = rows.last().map_or(0.0, |r| r.speed_mps);
            if protective_distance(iso, v_top).is_some_and(|s| s <= separation_m) {
                return Some(v_top);
            }
            // Bisection on the monotone S_p; 48 halvings are below 1e-14 of the table span.
            let (mut lo, mut hi) = (0.0, v_top);
            for _ in 0..48 {
                let mid = 0.5 * (lo + hi);
                if protective_distance(iso, mid).is_some_and(|s| s <= separation_m) {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            Some(lo)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::config::StoppingRow;

    fn iso(stopping: StoppingModel) -> Iso15066 {
        Iso15066 {
            human_speed_mps: 1.6,
            reaction_time_s: 0.25,
            intrusion_distance_m: 0.2,
            human_uncertainty_m: 0.1,
            robot_uncertainty_m: 0.05,
            assumed_robot_speed_mps: 0.0,
            stopping,
        }
    }

    #[test]
    fn zones_law_matches_thesis_formula() {
        let z = Zones {
            stop_distance_m: 1.3,
            slow_distance_m: 1.8,
        };
        assert_eq!(zones_fraction(&z, 1.3), None);
        assert_eq!(zones_fraction(&z, 1.0), None);
        assert_eq!(zones_fraction(&z, f64::NAN), None);
        assert!((zones_fraction(&z, 1.55).unwrap_or(0.0) - 0.5).abs() < 1e-12);
        assert_eq!(zones_fraction(&z, 2.5), Some(1.0));
        assert_eq!(zones_fraction(&z, f64::INFINITY), Some(1.0));
    }

    #[test]
    fn worked_example_from_background_notes() {
        // safety-background §1.4 with C = 0.2: v_r = 1.0, T_s = 0.45 s, S_s ≈ 0.23 m → ≈ 1.95 m.
        let table = StoppingModel::Table(vec![StoppingRow {
            speed_mps: 1.0,
            time_s: 0.45,
            distance_m: 0.225,
        }]);
        let sp = protective_distance(&iso(table), 1.0).unwrap_or(0.0);
        assert!(
            (sp - (1.6 * 0.7 + 0.25 + 0.225 + 0.35)).abs() < 1e-12,
            "{sp}"
        );
        assert!((sp - 1.945).abs() < 1e-9);
    }

    #[test]
    fn max_speed_inverts_protective_distance() {
        for model in [
            StoppingModel::Deceleration {
                deceleration_mps2: 1.5,
            },
            StoppingModel::Table(vec![
                StoppingRow {
                    speed_mps: 0.25,
                    time_s: 0.2,
                    distance_m: 0.03,
                },
                StoppingRow {
                    speed_mps: 1.0,
                    time_s: 0.45,
                    distance_m: 0.23,
                },
            ]),
        ] {
            let p = iso(model);
            let s0 = protective_distance(&p, 0.0).unwrap_or(f64::INFINITY);
            assert_eq!(max_robot_speed(&p, s0 - 0.01), None);
            for d in [s0, s0 + 0.1, s0 + 0.5, s0 + 1.0] {
                let v = max_robot_speed(&p, d).unwrap_or(-1.0);
                assert!(v >= 0.0);
                let sp = protective_distance(&p, v).unwrap_or(f64::INFINITY);
                assert!(sp <= d + 1e-9, "S_p({v}) = {sp} > {d}");
                // Highest: a bit faster breaks the bound (unless capped by the table).
                if let Some(sp_more) = protective_distance(&p, v + 1e-3) {
                    assert!(
                        sp_more > d - 1e-9,
                        "v = {v} is not the highest speed for d = {d}"
                    );
                }
            }
        }
    }
}
