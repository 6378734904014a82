//! The separation laws as pure functions of numbers: the thesis zones law (§6.4/§6.5) and the
//! ISO/TS 15066 §5.5.4 protective separation distance. No state, no geometry.
//!
//! The ISO law is evaluated per (robot point, human point) pair as a function of the speed
//! fraction `f` the core would command (UR time scaling: every joint speed scales with `f`).
//! What stops is the whole arm, so the stopping time T_s comes from the arm's motion (the
//! joint-space stop at the commanded deceleration, and the stopping model at the arm's fastest
//! point), never from the speed toward one person; only S_r and S_s, the robot's own approach,
//! use the pair's directed speed. During T_r the robot may still speed up: by the program's
//! acceleration `robot_acceleration_mps2`, or up to `assumed_robot_speed_mps`. See
//! `docs/safety.md` ("The ISO/TS 15066 law") for the derivation.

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

/// Zones law with hysteresis between `normal` and `reduced_speed`. Hazard: a person standing
/// at the slow distance making the state (and the speed) chatter with every centimetre of
/// sensor noise. Once slowed (`slowed`: the core is not in `normal`, or the plain law is below
/// full speed now), the slow boundary is
/// `slow + hysteresis`: the speed stays linear in the separation, now over the wider span, and
/// reaches full speed (`normal`) only beyond that boundary. Entering the slow zone is therefore
/// a small step down (slowing at once is safe), leaving it is continuous; the result is never
/// above [`zones_fraction`]. The stop distance is unchanged. A pure monitored stop (slow =
/// stop) has no slow zone and no hysteresis here (the stop latch has its own).
pub fn zones_fraction_hysteresis(
    zones: &Zones,
    separation_m: f64,
    slowed: bool,
    hysteresis_m: f64,
) -> Option<f64> {
    let plain = zones_fraction(zones, separation_m)?;
    // Entering the slow zone takes the widened law in the same cycle.
    if (!slowed && plain >= 1.0) || zones.slow_distance_m <= zones.stop_distance_m {
        return Some(plain);
    }
    let widened = Zones {
        stop_distance_m: zones.stop_distance_m,
        slow_distance_m: zones.slow_distance_m + hysteresis_m.max(0.0),
    };
    zones_fraction(&widened, separation_m)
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

/// The arm's motion at full slider, the same for every pair of one evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ArmMotion {
    /// Fastest joint speed extrapolated to full slider, rad/s (the leading axis of a joint
    /// stop).
    pub omega_full_rad_s: f64,
    /// Fastest point speed of the arm's capsule axes extrapolated to full slider, m/s.
    pub v_arm_full_mps: f64,
    /// Deceleration of the stop the core commands (`stop_deceleration_rad_s2`), rad/s².
    pub stop_deceleration_rad_s2: f64,
}

/// Stopping time T_s (s) of the whole arm when the stop signal comes at the end of T_r with the
/// slider at `f`: the longer of the joint-space stop (`stopj(a)`, the leading joint at
/// `f · ω_full` decelerating at `a`) and the stopping model at the arm's fastest point speed
/// reachable by then. `None` when that speed is beyond the stopping model.
pub fn arm_stopping_time(iso: &Iso15066, arm: &ArmMotion, f: f64) -> Option<f64> {
    let joint = if arm.stop_deceleration_rad_s2 > 0.0 {
        f * arm.omega_full_rad_s / arm.stop_deceleration_rad_s2
    } else {
        f64::INFINITY
    };
    let v_reach = reach(iso, f * arm.v_arm_full_mps.max(iso.assumed_robot_speed_mps));
    let (t_model, _) = stopping(&iso.stopping, v_reach)?;
    Some(joint.max(t_model))
}

/// The speed reachable by the end of T_r from `v` (program acceleration; 0 when not given).
fn reach(iso: &Iso15066, v: f64) -> f64 {
    v + iso.robot_acceleration_mps2 * iso.reaction_time_s
}

/// S_p of one pair at slider fraction `f`: `v_toward_full` is the pair's robot-point speed
/// toward its human point at full slider (>= 0). With `v_d = f · max(v_toward_full, v_assumed)`,
/// `v_+ = v_d + a_r T_r` and the whole-arm stopping time `T_s(f)`:
///
/// `S_p = v_h (T_r + T_s) + (v_d T_r + a_r T_r² / 2) + max(v_+ T_s / 2, S_s(v_+)) + C + Z_d + Z_r`.
///
/// `None` when the stopping model does not cover the speeds (the robot may not go that fast).
pub fn pair_protective_distance(
    iso: &Iso15066,
    arm: &ArmMotion,
    v_toward_full: f64,
    f: f64,
) -> Option<f64> {
    pair_protective_distance_with(iso, arm_stopping_time(iso, arm, f)?, v_toward_full, f)
}

/// [`pair_protective_distance`] with the whole-arm stopping time `t_s` =
/// [`arm_stopping_time`]`(f)` already known: it depends on `f` only, so a search over many
/// pairs at one fraction computes it once. The same arithmetic, so the same result to the bit.
pub fn pair_protective_distance_with(
    iso: &Iso15066,
    t_s: f64,
    v_toward_full: f64,
    f: f64,
) -> Option<f64> {
    let t_r = iso.reaction_time_s;
    let v_d = f * v_toward_full.max(iso.assumed_robot_speed_mps);
    let v_plus = reach(iso, v_d);
    let s_r = v_d * t_r + 0.5 * iso.robot_acceleration_mps2 * t_r * t_r;
    // Braking toward the person: a linear ramp down over the arm's T_s, or the stopping
    // model's own distance at that speed, whichever is longer.
    let (_, s_model) = stopping(&iso.stopping, v_plus)?;
    let s_s = (0.5 * v_plus * t_s).max(s_model);
    Some(
        iso.human_speed_mps * (t_r + t_s)
            + s_r
            + s_s
            + iso.intrusion_distance_m
            + iso.human_uncertainty_m
            + iso.robot_uncertainty_m,
    )
}

/// Bisection steps of [`max_fraction`]: 2⁻³⁰ of full slider, far below the output deadband.
const FRACTION_STEPS: u32 = 30;

/// The largest slider fraction in [0, 1] that keeps this pair's `S_p(f) <= separation`, or
/// `None` when even `f = 0` does not (the robot must stop). `S_p` is non-decreasing in `f`,
/// so bisection finds it; the result is always on the safe side (`S_p(result) <= d`).
pub fn max_fraction(
    iso: &Iso15066,
    arm: &ArmMotion,
    v_toward_full: f64,
    separation_m: f64,
) -> Option<f64> {
    let fits = |f: f64| {
        pair_protective_distance(iso, arm, v_toward_full, f).is_some_and(|s| s <= separation_m)
    };
    // Not `!(d >= s)` spelled out: a NaN separation fits nothing.
    if !fits(0.0) {
        return None;
    }
    if fits(1.0) {
        return Some(1.0);
    }
    let (mut lo, mut hi) = (0.0, 1.0);
    for _ in 0..FRACTION_STEPS {
        let mid = 0.5 * (lo + hi);
        if fits(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(lo)
}

/// The grid of [`max_fraction`]'s results: its bisection over [0, 1] returns a multiple of
/// 2⁻³⁰ (every midpoint is one, exactly).
const FRACTION_GRID: f64 = 1.0 / (1u64 << FRACTION_STEPS) as f64;

/// [`max_fraction`] of a pair already known not to fit at `below` in (0, 1]: `s_below` is its
/// S_p there (`None`: beyond the stopping model), the caller's own check. The same result,
/// found with a handful of S_p evaluations instead of thirty-two; the ISO search calls it for
/// the pairs that lower its best fraction.
///
/// Why the same: S_p is non-decreasing in `f` (to the bit, not only in exact arithmetic: every
/// term is a sum, product or maximum of non-negative terms that are non-decreasing in `f`, and
/// rounding is monotone; the search's pruning relies on the same property). So the bisection
/// of [`max_fraction`] ends with the largest multiple of 2⁻³⁰ whose S_p fits, and no multiple
/// at or above `below` fits. This search keeps the same bracket (the lower end fits, the upper
/// does not) on the same grid and ends when it is one grid step wide, at that same multiple;
/// it only picks its probes by false position (the Illinois variant, with a bisection step
/// whenever two probes in a row failed to halve the bracket), which for the nearly linear S_p
/// takes a few steps. A `below` of 0 does not fit, so neither does anything: `None`.
pub fn max_fraction_below(
    iso: &Iso15066,
    arm: &ArmMotion,
    v_toward_full: f64,
    separation_m: f64,
    below: f64,
    s_below: Option<f64>,
) -> Option<f64> {
    if below == 0.0 {
        return None;
    }
    if !(below > 0.0 && below <= 1.0) {
        return max_fraction(iso, arm, v_toward_full, separation_m);
    }
    let s_at = |k: u64| pair_protective_distance(iso, arm, v_toward_full, k as f64 * FRACTION_GRID);
    // `max_fraction`'s first test, the same arithmetic.
    let s0 = s_at(0).filter(|s| *s <= separation_m)?;
    // Bracket on the grid: `lo` fits, `hi` does not (`hi` at or above `below`); with the
    // excess S_p - separation at each end for the false-position probes.
    let (mut lo, mut g_lo) = (0u64, s0 - separation_m);
    let mut hi = (below / FRACTION_GRID).ceil() as u64;
    let mut g_hi = s_below.map_or(f64::INFINITY, |s| s - separation_m);
    let mut last_moved_lo: Option<bool> = None;
    let mut stale = 0u32;
    let mut width_ref = hi - lo;
    while hi - lo > 1 {
        let width = hi - lo;
        let k = if stale < 2 && g_hi.is_finite() && g_hi > g_lo {
            let t = -g_lo / (g_hi - g_lo);
            (lo + (t * width as f64) as u64).clamp(lo + 1, hi - 1)
        } else {
            lo + width / 2
        };
        match s_at(k) {
            Some(s) if s <= separation_m => {
                lo = k;
                g_lo = s - separation_m;
                if last_moved_lo == Some(true) {
                    g_hi *= 0.5;
                }
                last_moved_lo = Some(true);
            }
            s => {
                hi = k;
                g_hi = s.map_or(f64::INFINITY, |s| s - separation_m);
                if last_moved_lo == Some(false) {
                    g_lo *= 0.5;
                }
                last_moved_lo = Some(false);
            }
        }
        if 2 * (hi - lo) <= width_ref + 1 {
            width_ref = hi - lo;
            stale = 0;
        } else {
            stale += 1;
        }
    }
    Some(lo as f64 * FRACTION_GRID)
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
            robot_acceleration_mps2: 0.0,
            stopping,
        }
    }

    fn arm(omega: f64, v_arm: f64) -> ArmMotion {
        ArmMotion {
            omega_full_rad_s: omega,
            v_arm_full_mps: v_arm,
            stop_deceleration_rad_s2: 3.0,
        }
    }

    fn decel(a: f64) -> StoppingModel {
        StoppingModel::Deceleration {
            deceleration_mps2: a,
        }
    }

    #[test]
    fn a_sideways_sweep_still_needs_its_stopping_time() {
        // Review F1: the wrist sweeps at 0.924 m/s perpendicular to the person (no speed toward
        // them). T_s is the arm's: 0.924 / 2 = 0.462 s, so S_p = 1.6 (0.25 + 0.462) + 0.35.
        let p = iso(decel(2.0));
        let sp = pair_protective_distance(&p, &arm(1.0, 0.924), 0.0, 1.0).unwrap_or(0.0);
        assert!((sp - (1.6 * (0.25 + 0.462) + 0.35)).abs() < 1e-9, "{sp}");
        // The joint-space stop is longer when the leading joint is fast: 2.0 rad/s at 3 rad/s².
        let sp = pair_protective_distance(&p, &arm(2.0, 0.924), 0.0, 1.0).unwrap_or(0.0);
        assert!(
            (sp - (1.6 * (0.25 + 2.0 / 3.0) + 0.35)).abs() < 1e-9,
            "{sp}"
        );
        // The slider scales every speed, and with it T_s.
        let sp = pair_protective_distance(&p, &arm(1.0, 0.924), 0.0, 0.5).unwrap_or(0.0);
        assert!((sp - (1.6 * (0.25 + 0.231) + 0.35)).abs() < 1e-9, "{sp}");
    }

    #[test]
    fn the_robot_may_speed_up_toward_the_person_during_the_reaction_time() {
        // At rest, with the program's acceleration a_r = 2 m/s²: S_r = a_r T_r² / 2 and the
        // speed reached, a_r T_r = 0.5 m/s, must still be braked (T_s from the model).
        let mut p = iso(decel(2.0));
        p.robot_acceleration_mps2 = 2.0;
        let sp = pair_protective_distance(&p, &arm(0.0, 0.0), 0.0, 0.0).unwrap_or(0.0);
        let (t_s, v_plus) = (0.5 / 2.0, 0.5);
        let want = 1.6 * (0.25 + t_s) + 0.5 * 2.0 * 0.0625 + (0.5 * v_plus * t_s) + 0.35;
        assert!((sp - want).abs() < 1e-9, "{sp} vs {want}");
        // With the program's maximum instead: the robot is taken to move at it already.
        let mut p = iso(decel(2.0));
        p.assumed_robot_speed_mps = 1.0;
        let sp = pair_protective_distance(&p, &arm(0.0, 0.0), 0.0, 1.0).unwrap_or(0.0);
        let want = 1.6 * (0.25 + 0.5) + 0.25 + 0.25 + 0.35;
        assert!((sp - want).abs() < 1e-9, "{sp} vs {want}");
    }

    #[test]
    fn max_fraction_is_the_largest_safe_fraction() {
        let mut p = iso(decel(1.5));
        p.robot_acceleration_mps2 = 1.0;
        let a = arm(1.2, 1.1);
        for v in [0.0, 0.3, 0.9, 1.1] {
            let s0 = pair_protective_distance(&p, &a, v, 0.0).unwrap_or(f64::INFINITY);
            assert_eq!(max_fraction(&p, &a, v, s0 - 1e-3), None);
            assert_eq!(max_fraction(&p, &a, v, f64::NAN), None);
            for d in [s0, s0 + 0.1, s0 + 0.4, s0 + 3.0] {
                let f = max_fraction(&p, &a, v, d).unwrap_or(-1.0);
                assert!((0.0..=1.0).contains(&f), "{f}");
                let sp = pair_protective_distance(&p, &a, v, f).unwrap_or(f64::INFINITY);
                assert!(sp <= d, "S_p({f}) = {sp} > {d}");
                if f < 1.0 {
                    let more = pair_protective_distance(&p, &a, v, f + 1e-6).unwrap_or(0.0);
                    assert!(more > d - 1e-6, "f = {f} is not the largest for d = {d}");
                }
            }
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

    fn table() -> StoppingModel {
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
            StoppingRow {
                speed_mps: 2.0,
                time_s: 0.7,
                distance_m: 0.6,
            },
        ])
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(2000))]

        /// The ISO search's shortcut for a pair that does not fit at its best fraction so far
        /// returns exactly what the bisection returns, for both stopping models (the table's
        /// top speed is within reach, so S_p is `None` for the fast fractions).
        #[test]
        fn max_fraction_below_equals_the_bisection(
            use_table in proptest::bool::ANY,
            accel in proptest::sample::select(vec![0.0, 1.0, 2.0]),
            assumed in proptest::sample::select(vec![0.0, 0.5, 1.0]),
            omega in 0.0f64..3.0,
            v_arm in 0.0f64..2.5,
            v in 0.0f64..2.5,
            separation in 0.0f64..4.0,
            below_kind in 0u8..4,
            below_x in 0.0f64..1.0,
            below_k in 0u64..(1u64 << FRACTION_STEPS),
        ) {
            let mut p = iso(if use_table { table() } else { decel(2.0) });
            p.robot_acceleration_mps2 = accel;
            p.assumed_robot_speed_mps = assumed;
            let a = arm(omega, v_arm);
            let below = match below_kind {
                0 => below_x,
                1 => below_k as f64 * FRACTION_GRID,
                2 => 1.0,
                _ => 0.0,
            };
            let s_below = pair_protective_distance(&p, &a, v, below);
            // The precondition: the pair does not fit at `below`.
            if s_below.is_some_and(|s| s <= separation) {
                return Ok(());
            }
            let fast = max_fraction_below(&p, &a, v, separation, below, s_below);
            let exact = max_fraction(&p, &a, v, separation);
            proptest::prop_assert_eq!(fast, exact);
            proptest::prop_assert!(exact.is_none_or(|f| f < below));
        }
    }

    proptest::proptest! {
        /// The hysteresis never allows more than the plain law, keeps the stop distance, and
        /// once slowed gives full speed only beyond slow + hysteresis.
        #[test]
        fn zones_hysteresis_is_never_faster_and_exits_only_beyond_the_margin(
            stop in 0.2f64..1.0,
            span in 0.0f64..1.5,
            h in 0.0f64..0.3,
            d in 0.0f64..4.0,
            slowed in proptest::bool::ANY,
        ) {
            let z = Zones { stop_distance_m: stop, slow_distance_m: stop + span };
            let plain = zones_fraction(&z, d);
            let hyst = zones_fraction_hysteresis(&z, d, slowed, h);
            proptest::prop_assert_eq!(plain.is_none(), hyst.is_none());
            if let (Some(p), Some(f)) = (plain, hyst) {
                proptest::prop_assert!(f <= p);
                if slowed && span > 0.0 && f >= 1.0 {
                    proptest::prop_assert!(d >= stop + span + h);
                }
                if !slowed && p >= 1.0 {
                    proptest::prop_assert_eq!(f, 1.0);
                }
            }
        }
    }
}
