//! `ConfigProblem` and the field validators every config section shares. A leaf: it imports
//! nothing from the crate, so any layer (the pure ones included) can report config problems
//! without depending on the composer in `config.rs`.
//!
//! Each validator checks one field, pushes at most one problem with the field's full key path
//! and returns the value only when it is usable. Messages are lowercase and name the accepted
//! range, so an operator can fix the file from the message alone. Sections keep their own
//! wording of "missing" (why there is no default differs per section), so `required` takes it.

use std::fmt;
use std::time::Duration;

/// One problem found while validating a config, with the TOML key path it concerns.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigProblem {
    /// Dotted key path, e.g. `cameras[0].timeout_ms`.
    pub key_path: String,
    /// Lowercase description of what is wrong.
    pub message: String,
}

impl ConfigProblem {
    /// A problem at `key_path`.
    pub fn new(key_path: impl Into<String>, message: impl Into<String>) -> ConfigProblem {
        ConfigProblem {
            key_path: key_path.into(),
            message: message.into(),
        }
    }
}

impl fmt::Display for ConfigProblem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.key_path, self.message)
    }
}

/// `path.key`: the key path of field `key` in the table at `path`.
pub fn key_path(path: &str, key: &str) -> String {
    format!("{path}.{key}")
}

/// The value, or a problem `missing` at `key_path` (for example
/// `"missing (safety limits have no default)"`).
pub fn required<T>(
    value: Option<T>,
    key_path: &str,
    missing: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<T> {
    if value.is_none() {
        problems.push(ConfigProblem::new(key_path, missing));
    }
    value
}

/// `ok`, or a problem `message` at `key_path`. Returns `ok`.
pub fn check(ok: bool, key_path: &str, message: &str, problems: &mut Vec<ConfigProblem>) -> bool {
    if !ok {
        problems.push(ConfigProblem::new(key_path, message));
    }
    ok
}

/// A finite value `>= lo`.
pub fn finite_at_least(
    value: f64,
    lo: f64,
    key_path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<f64> {
    let ok = value.is_finite() && value >= lo;
    let message = format!("must be a finite number >= {lo}");
    check(ok, key_path, &message, problems).then_some(value)
}

/// A finite value `> lo`.
pub fn finite_above(
    value: f64,
    lo: f64,
    key_path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<f64> {
    let ok = value.is_finite() && value > lo;
    let message = format!("must be a finite number > {lo}");
    check(ok, key_path, &message, problems).then_some(value)
}

/// A value in `(0, max]`.
pub fn in_zero_to(
    value: f64,
    max: f64,
    key_path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<f64> {
    let ok = value.is_finite() && value > 0.0 && value <= max;
    let message = format!("must be a number in (0, {max}]");
    check(ok, key_path, &message, problems).then_some(value)
}

/// A length in `[0, max_m]` metres.
pub fn length_at_most(
    value: f64,
    max_m: f64,
    key_path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<f64> {
    length(
        value,
        max_m,
        ">= 0",
        (0.0..=max_m).contains(&value),
        key_path,
        problems,
    )
}

/// A length in `(0, max_m]` metres.
pub fn positive_length_at_most(
    value: f64,
    max_m: f64,
    key_path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<f64> {
    let ok = (0.0..=max_m).contains(&value) && value > 0.0;
    length(value, max_m, "> 0", ok, key_path, problems)
}

fn length(
    value: f64,
    max_m: f64,
    what: &str,
    ok: bool,
    key_path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<f64> {
    let message = format!("must be a finite length {what} and <= {max_m} m, got {value}");
    check(ok, key_path, &message, problems).then_some(value)
}

/// A vector whose components are finite and within `±limit`.
pub fn vector_within(
    value: [f64; 3],
    limit: f64,
    key_path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<[f64; 3]> {
    let ok = value.iter().all(|x| x.is_finite() && x.abs() <= limit);
    let message = format!("every component must be finite and within +-{limit}");
    check(ok, key_path, &message, problems).then_some(value)
}

/// A milliseconds value `> 0`, as a `Duration`.
pub fn millis_positive(
    value: u64,
    key_path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<Duration> {
    check(value > 0, key_path, "must be > 0", problems).then_some(Duration::from_millis(value))
}

/// A seconds value, finite and in `[min, max]`, as a `Duration`.
pub fn seconds_in(
    value: f64,
    min: f64,
    max: f64,
    key_path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<Duration> {
    let ok = value.is_finite() && value >= min && value <= max;
    let message = format!("{value} is outside [{min}, {max}] seconds");
    // Lazily: `from_secs_f64` panics on a negative or non-finite value, so it must only see a
    // value that passed the check (`then_some` would build it first; found by fuzz_config).
    check(ok, key_path, &message, problems).then(|| Duration::from_secs_f64(value))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_negative_or_non_finite_seconds_value_is_a_problem_not_a_panic() {
        for v in [
            -1.0,
            -0.0001,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            1e300,
        ] {
            let mut problems = Vec::new();
            assert_eq!(
                seconds_in(v, 0.0, 3600.0, "a.b_s", &mut problems),
                None,
                "{v}"
            );
            assert_eq!(problems.len(), 1, "{v}: {problems:?}");
        }
    }

    #[test]
    fn validators_report_the_key_path_and_the_range() {
        let mut problems = Vec::new();
        assert_eq!(finite_above(0.0, 0.0, "s.k", &mut problems), None);
        assert_eq!(finite_at_least(0.0, 0.0, "s.k", &mut problems), Some(0.0));
        assert_eq!(in_zero_to(f64::NAN, 2.0, "s.n", &mut problems), None);
        assert_eq!(
            positive_length_at_most(0.0, 5.0, "s.r", &mut problems),
            None
        );
        assert_eq!(length_at_most(0.0, 5.0, "s.r", &mut problems), Some(0.0));
        assert_eq!(required::<u8>(None, "s.m", "missing", &mut problems), None);
        let lines: Vec<String> = problems.iter().map(|p| p.to_string()).collect();
        assert_eq!(
            lines,
            [
                "s.k: must be a finite number > 0",
                "s.n: must be a number in (0, 2]",
                "s.r: must be a finite length > 0 and <= 5 m, got 0",
                "s.m: missing",
            ]
        );
    }
}
