//! The simulator's fault modes and its test-control language: one line per command, one line per
//! reply, spoken over the loopback control port (`sim-robot --control-port`) or passed to
//! [`crate::sim::robot::SimRobotHandle::control`] in process. Pure: parsing only; the controller
//! applies a [`ControlCommand`] under its lock.
//!
//! The fault modes stand for things a real cell does to cellguard that the five UR ports alone
//! cannot produce: an e-Series pendant switched to local control, an operator pressing Play or
//! starting another program, a fieldbus or second RTDE client fighting over the slider, and the
//! digital inputs a reset button or a safety PLC drives.

/// Fault modes of the simulated controller (all off by default: a cooperative robot).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Faults {
    /// e-Series *local control*: the dashboard refuses every command that acts (UR's exact
    /// refusal string) and programs on the script ports are dropped; queries still answer.
    pub local_control: bool,
    /// Dashboard `pause` answers `Failed to execute: pause` and pauses nothing.
    pub refuse_pause: bool,
    /// The script ports accept bytes and discard them (nothing runs, nothing is reported).
    pub discard_scripts: bool,
    /// RTDE inputs are never `IN_USE`: several clients may own and write the same field, as a
    /// fieldbus writing next to an RTDE client does.
    pub shared_inputs: bool,
}

/// Which digital input bank a bit belongs to (`actual_digital_input_bits`: standard 0-7,
/// configurable 8-15, tool 16-17).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputBank {
    /// Standard inputs DI0-DI7 (bits 0-7).
    Standard,
    /// Configurable inputs CI0-CI7 (bits 8-15).
    Configurable,
    /// Tool inputs TI0-TI1 (bits 16-17).
    Tool,
}

impl InputBank {
    /// The bit of input `n` in `actual_digital_input_bits`, or `None` when `n` is out of range.
    pub fn bit(self, n: u32) -> Option<u32> {
        let (shift, width) = match self {
            InputBank::Standard => (0, 8),
            InputBank::Configurable => (8, 8),
            InputBank::Tool => (16, 2),
        };
        (n < width).then_some(shift + n)
    }
}

/// One control command.
#[derive(Debug, Clone, PartialEq)]
pub enum ControlCommand {
    /// `remote on|off`: leave or enter e-Series local control.
    Remote(bool),
    /// `refuse_pause on|off`.
    RefusePause(bool),
    /// `discard_scripts on|off`.
    DiscardScripts(bool),
    /// `shared_inputs on|off`.
    SharedInputs(bool),
    /// `play`: the pendant's Play button (works in local and remote mode).
    PendantPlay,
    /// `pause`: the pendant's Pause button.
    PendantPause,
    /// `stop`: the pendant's Stop button.
    PendantStop,
    /// `program <urscript>`: a program started from the pendant (`\n` in the text stands for a
    /// newline), bypassing local mode and `discard_scripts`.
    Program(String),
    /// `slider <f>`: the operator moves the pendant slider once (the next RTDE slider write
    /// with mask 1 takes it back).
    Slider(f64),
    /// `slider pin <f>`: the slider is held at `f`; RTDE slider writes no longer change it
    /// (a second writer that always wins).
    PinSlider(f64),
    /// `slider unpin`.
    UnpinSlider,
    /// `input standard|configurable|tool <n> on|off`: one digital input.
    Input(InputBank, u32, bool),
    /// `inputs <bits>`: the whole `actual_digital_input_bits` word (decimal or 0x hex).
    Inputs(u64),
    /// `protective_stop`: a collision.
    ProtectiveStop,
    /// `state`: one line of `key=value` pairs.
    State,
}

fn on_off(word: Option<&str>) -> Result<bool, String> {
    match word {
        Some("on") => Ok(true),
        Some("off") => Ok(false),
        other => Err(format!("expected on|off, got {:?}", other.unwrap_or(""))),
    }
}

fn fraction(word: Option<&str>) -> Result<f64, String> {
    let text = word.ok_or("missing slider fraction")?;
    match text.parse::<f64>() {
        Ok(f) if (0.0..=1.0).contains(&f) => Ok(f),
        _ => Err(format!("slider fraction must be 0..1, got {text:?}")),
    }
}

impl ControlCommand {
    /// Parses one control line; the error says what was wrong.
    pub fn parse(line: &str) -> Result<ControlCommand, String> {
        let line = line.trim();
        let (head, rest) = line.split_once(' ').unwrap_or((line, ""));
        let mut words = rest.split_whitespace();
        let cmd = match head {
            "remote" => ControlCommand::Remote(on_off(words.next())?),
            "refuse_pause" => ControlCommand::RefusePause(on_off(words.next())?),
            "discard_scripts" => ControlCommand::DiscardScripts(on_off(words.next())?),
            "shared_inputs" => ControlCommand::SharedInputs(on_off(words.next())?),
            "play" => ControlCommand::PendantPlay,
            "pause" => ControlCommand::PendantPause,
            "stop" => ControlCommand::PendantStop,
            "program" if !rest.trim().is_empty() => {
                ControlCommand::Program(format!("{}\n", rest.trim().replace("\\n", "\n")))
            }
            "program" => return Err("program needs URScript text".to_owned()),
            "slider" => match words.next() {
                Some("pin") => ControlCommand::PinSlider(fraction(words.next())?),
                Some("unpin") => ControlCommand::UnpinSlider,
                other => ControlCommand::Slider(fraction(other)?),
            },
            "input" => {
                let bank = match words.next() {
                    Some("standard") => InputBank::Standard,
                    Some("configurable") => InputBank::Configurable,
                    Some("tool") => InputBank::Tool,
                    other => {
                        return Err(format!(
                            "input bank must be standard|configurable|tool, got {:?}",
                            other.unwrap_or("")
                        ));
                    }
                };
                let n = words
                    .next()
                    .and_then(|w| w.parse::<u32>().ok())
                    .filter(|n| bank.bit(*n).is_some())
                    .ok_or("input number out of range (standard/configurable 0-7, tool 0-1)")?;
                ControlCommand::Input(bank, n, on_off(words.next())?)
            }
            "inputs" => {
                let text = words.next().ok_or("inputs needs a bit word")?;
                let bits = match text.strip_prefix("0x") {
                    Some(hex) => u64::from_str_radix(hex, 16),
                    None => text.parse::<u64>(),
                }
                .map_err(|_| format!("bad bit word {text:?}"))?;
                if bits >> 18 != 0 {
                    return Err("only bits 0-17 are inputs".to_owned());
                }
                ControlCommand::Inputs(bits)
            }
            "protective_stop" => ControlCommand::ProtectiveStop,
            "state" => ControlCommand::State,
            "" => return Err("empty command".to_owned()),
            other => return Err(format!("unknown command {other:?}")),
        };
        if !matches!(cmd, ControlCommand::Program(_)) && words.next().is_some() {
            return Err(format!("trailing words in {line:?}"));
        }
        Ok(cmd)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_command() {
        let p = |s: &str| ControlCommand::parse(s).unwrap();
        assert_eq!(p("remote off"), ControlCommand::Remote(false));
        assert_eq!(p("refuse_pause on"), ControlCommand::RefusePause(true));
        assert_eq!(
            p("discard_scripts on"),
            ControlCommand::DiscardScripts(true)
        );
        assert_eq!(p("shared_inputs on"), ControlCommand::SharedInputs(true));
        assert_eq!(p("play"), ControlCommand::PendantPlay);
        assert_eq!(p("pause"), ControlCommand::PendantPause);
        assert_eq!(p("stop"), ControlCommand::PendantStop);
        assert_eq!(
            p("program def f():\\n  movej([0,0,0,0,0,0])\\nend"),
            ControlCommand::Program("def f():\n  movej([0,0,0,0,0,0])\nend\n".to_owned())
        );
        assert_eq!(p("slider 0.4"), ControlCommand::Slider(0.4));
        assert_eq!(p("slider pin 1"), ControlCommand::PinSlider(1.0));
        assert_eq!(p("slider unpin"), ControlCommand::UnpinSlider);
        assert_eq!(
            p("input tool 1 on"),
            ControlCommand::Input(InputBank::Tool, 1, true)
        );
        assert_eq!(p("inputs 0x30001"), ControlCommand::Inputs(0x30001));
        assert_eq!(p("protective_stop"), ControlCommand::ProtectiveStop);
        assert_eq!(p("state"), ControlCommand::State);
    }

    #[test]
    fn refuses_bad_lines_with_a_reason() {
        for bad in [
            "",
            "remote maybe",
            "slider 1.5",
            "slider pin",
            "input tool 2 on",
            "input analog 0 on",
            "inputs 0x40000",
            "play now",
            "program",
            "fly",
        ] {
            assert!(ControlCommand::parse(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn input_bits_follow_ur_numbering() {
        assert_eq!(InputBank::Standard.bit(7), Some(7));
        assert_eq!(InputBank::Configurable.bit(0), Some(8));
        assert_eq!(InputBank::Tool.bit(1), Some(17));
        assert_eq!(InputBank::Tool.bit(2), None);
    }
}
