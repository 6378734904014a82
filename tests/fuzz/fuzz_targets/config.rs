//! Fuzz target: a TOML config through parsing, validation and the composition of the core's
//! config (what `cellguard check-config`, startup and every reload do with an operator's
//! file), then the reload comparison against the shipped example.
#![no_main]

use cellguard::config::Config;
use libfuzzer_sys::fuzz_target;

const EXAMPLE: &str = include_str!("../../../config/cellguard.toml");

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    match Config::from_toml_str(text) {
        Ok(config) => {
            if let Ok(example) = Config::from_toml_str(EXAMPLE) {
                let _ = example.restart_only_changes(&config);
                let _ = config.restart_only_changes(&example);
            }
        }
        Err(err) => {
            let lines = err.problem_lines();
            assert!(!lines.is_empty(), "a rejected config names no problem");
        }
    }
});
