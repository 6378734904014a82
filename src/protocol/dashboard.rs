//! Dashboard server codec (TCP 29999): line framing, commands, and the exact reply strings
//! real clients match on (`ur-protocols.md` §4; ur-rtde demands e.g. `Starting program`).
//!
//! Sans-IO: [`split_line`] frames, [`Command::parse`] reads a request, [`Command::as_line`]
//! writes one, and the reply helpers produce and parse the replies.

use crate::protocol::rtde::{robot_mode, safety_mode};

/// The greeting a dashboard server sends on connect.
pub const GREETING: &str = "Connected: Universal Robots Dashboard Server";
/// What an e-Series controller in *local control* answers to a dashboard command that acts
/// (`play`, `pause`, `stop`, `load`, power …); queries still answer
/// (UniversalRobots/Universal_Robots_ROS2_Driver#181, integrator review gap #4).
pub const LOCAL_CONTROL_REFUSAL: &str = "Command is not allowed due to safety reasons, please switch robot to Remote Control mode and reconnect to port 29999";
/// Longest line accepted; longer input is a protocol error (protects the server's buffer).
pub const MAX_LINE_LEN: usize = 4096;

/// Why the input is not a dashboard line.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// No newline within [`MAX_LINE_LEN`] bytes.
    #[error("line longer than {MAX_LINE_LEN} bytes")]
    LineTooLong,
}

/// Splits the first line off `buf`: `Ok(None)` when no full line is there yet. The line has
/// its `\n` (and a `\r` before it) removed; invalid UTF-8 is replaced.
pub fn split_line(buf: &[u8]) -> Result<Option<(String, usize)>, DecodeError> {
    match buf.iter().position(|&b| b == b'\n') {
        Some(pos) => {
            let line = &buf[..pos];
            let line = line.strip_suffix(b"\r").unwrap_or(line);
            Ok(Some((String::from_utf8_lossy(line).into_owned(), pos + 1)))
        }
        None if buf.len() > MAX_LINE_LEN => Err(DecodeError::LineTooLong),
        None => Ok(None),
    }
}

/// A dashboard command.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Command {
    /// `power on`.
    PowerOn,
    /// `power off`.
    PowerOff,
    /// `brake release`.
    BrakeRelease,
    /// `play`.
    Play,
    /// `pause`.
    Pause,
    /// `stop`.
    Stop,
    /// `robotmode`.
    RobotMode,
    /// `safetymode`.
    SafetyMode,
    /// `safetystatus`.
    SafetyStatus,
    /// `running`.
    Running,
    /// `programState`.
    ProgramState,
    /// `unlock protective stop`.
    UnlockProtectiveStop,
    /// `close safety popup`.
    CloseSafetyPopup,
    /// `restart safety`.
    RestartSafety,
    /// `PolyscopeVersion`.
    PolyscopeVersion,
    /// `version`.
    Version,
    /// `get robot model`.
    GetRobotModel,
    /// `get serial number`.
    GetSerialNumber,
    /// `is in remote control`.
    IsInRemoteControl,
    /// `load <program>`.
    Load(String),
    /// `quit`.
    Quit,
    /// `shutdown`.
    Shutdown,
    /// Anything else (kept verbatim for the error reply).
    Unknown(String),
}

impl Command {
    /// Parses one request line (surrounding whitespace ignored, case as the controller expects).
    pub fn parse(line: &str) -> Command {
        let line = line.trim();
        match line {
            "power on" => Command::PowerOn,
            "power off" => Command::PowerOff,
            "brake release" => Command::BrakeRelease,
            "play" => Command::Play,
            "pause" => Command::Pause,
            "stop" => Command::Stop,
            "robotmode" => Command::RobotMode,
            "safetymode" => Command::SafetyMode,
            "safetystatus" => Command::SafetyStatus,
            "running" => Command::Running,
            "programState" => Command::ProgramState,
            "unlock protective stop" => Command::UnlockProtectiveStop,
            "close safety popup" => Command::CloseSafetyPopup,
            "restart safety" => Command::RestartSafety,
            "PolyscopeVersion" => Command::PolyscopeVersion,
            "version" => Command::Version,
            "get robot model" => Command::GetRobotModel,
            "get serial number" => Command::GetSerialNumber,
            "is in remote control" => Command::IsInRemoteControl,
            "quit" => Command::Quit,
            "shutdown" => Command::Shutdown,
            other => match other.strip_prefix("load ") {
                Some(program) => Command::Load(program.trim().to_owned()),
                None => Command::Unknown(other.to_owned()),
            },
        }
    }

    /// The request line, with its `\n`.
    pub fn as_line(&self) -> String {
        let text = match self {
            Command::PowerOn => "power on",
            Command::PowerOff => "power off",
            Command::BrakeRelease => "brake release",
            Command::Play => "play",
            Command::Pause => "pause",
            Command::Stop => "stop",
            Command::RobotMode => "robotmode",
            Command::SafetyMode => "safetymode",
            Command::SafetyStatus => "safetystatus",
            Command::Running => "running",
            Command::ProgramState => "programState",
            Command::UnlockProtectiveStop => "unlock protective stop",
            Command::CloseSafetyPopup => "close safety popup",
            Command::RestartSafety => "restart safety",
            Command::PolyscopeVersion => "PolyscopeVersion",
            Command::Version => "version",
            Command::GetRobotModel => "get robot model",
            Command::GetSerialNumber => "get serial number",
            Command::IsInRemoteControl => "is in remote control",
            Command::Quit => "quit",
            Command::Shutdown => "shutdown",
            Command::Load(p) => return format!("load {p}\n"),
            Command::Unknown(s) => return format!("{s}\n"),
        };
        format!("{text}\n")
    }

    /// The reply a successful execution of a simple command gives (the strings clients match).
    pub fn success_reply(&self) -> Option<&'static str> {
        Some(match self {
            Command::PowerOn => "Powering on",
            Command::PowerOff => "Powering off",
            Command::BrakeRelease => "Brake releasing",
            Command::Play => "Starting program",
            Command::Pause => "Pausing program",
            Command::Stop => "Stopped",
            Command::UnlockProtectiveStop => "Protective stop releasing",
            Command::CloseSafetyPopup => "closing safety popup",
            Command::RestartSafety => "Restarting safety",
            Command::Quit => "Disconnected",
            Command::Shutdown => "Shutting down",
            _ => return None,
        })
    }

    /// The reply when the command could not be executed (`Failed to execute: play`).
    pub fn failure_reply(&self) -> String {
        format!("Failed to execute: {}", self.as_line().trim_end())
    }
}

/// Reads an `is in remote control` reply (`true|false`, PolyScope 5.6+).
pub fn parse_remote_control_reply(line: &str) -> Option<bool> {
    match line.trim() {
        "true" => Some(true),
        "false" => Some(false),
        _ => None,
    }
}

/// Reply to an unknown command.
pub fn unknown_reply(cmd: &str) -> String {
    format!("could not understand: '{cmd}'")
}

/// `Robotmode: RUNNING`.
pub fn robot_mode_reply(mode: i32) -> String {
    format!("Robotmode: {}", robot_mode::name(mode))
}

/// Reads a `Robotmode: X` reply.
pub fn parse_robot_mode_reply(line: &str) -> Option<i32> {
    robot_mode::from_name(line.trim().strip_prefix("Robotmode: ")?)
}

/// `Safetymode: NORMAL`.
pub fn safety_mode_reply(mode: i32) -> String {
    format!("Safetymode: {}", safety_mode::name(mode))
}

/// `Safetystatus: NORMAL`.
pub fn safety_status_reply(mode: i32) -> String {
    format!("Safetystatus: {}", safety_mode::name(mode))
}

/// Reads a `Safetymode: X` or `Safetystatus: X` reply.
pub fn parse_safety_mode_reply(line: &str) -> Option<i32> {
    let line = line.trim();
    let name = line
        .strip_prefix("Safetymode: ")
        .or_else(|| line.strip_prefix("Safetystatus: "))?;
    safety_mode::from_name(name)
}

/// `Program running: true`.
pub fn running_reply(running: bool) -> String {
    format!("Program running: {running}")
}

/// Reads a `Program running: true|false` reply.
pub fn parse_running_reply(line: &str) -> Option<bool> {
    match line.trim().strip_prefix("Program running: ")? {
        "true" => Some(true),
        "false" => Some(false),
        _ => None,
    }
}

/// The dashboard's program states.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProgramState {
    /// `STOPPED`.
    Stopped,
    /// `PLAYING`.
    Playing,
    /// `PAUSED`.
    Paused,
}

impl ProgramState {
    /// Wire name.
    pub fn as_str(self) -> &'static str {
        match self {
            ProgramState::Stopped => "STOPPED",
            ProgramState::Playing => "PLAYING",
            ProgramState::Paused => "PAUSED",
        }
    }
}

/// `PLAYING <program>`.
pub fn program_state_reply(state: ProgramState, program: &str) -> String {
    format!("{} {program}", state.as_str())
}

/// Reads a `programState` reply into the state and the program name.
pub fn parse_program_state_reply(line: &str) -> Option<(ProgramState, String)> {
    let line = line.trim();
    let (state, program) = line.split_once(' ').unwrap_or((line, ""));
    let state = match state {
        "STOPPED" => ProgramState::Stopped,
        "PLAYING" => ProgramState::Playing,
        "PAUSED" => ProgramState::Paused,
        _ => return None,
    };
    Some((state, program.to_owned()))
}

/// `URSoftware 5.11.0.108249 (Dec 13 2026)`.
pub fn polyscope_version_reply(version: &str, date: &str) -> String {
    format!("URSoftware {version} ({date})")
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn exact_strings() {
        assert_eq!(
            Command::parse("play").success_reply(),
            Some("Starting program")
        );
        assert_eq!(
            Command::parse("pause\r").success_reply(),
            Some("Pausing program")
        );
        assert_eq!(Command::parse("stop").success_reply(), Some("Stopped"));
        assert_eq!(Command::Play.failure_reply(), "Failed to execute: play");
        assert_eq!(robot_mode_reply(7), "Robotmode: RUNNING");
        assert_eq!(safety_mode_reply(3), "Safetymode: PROTECTIVE_STOP");
        assert_eq!(running_reply(false), "Program running: false");
        assert_eq!(
            program_state_reply(ProgramState::Playing, "a.urp"),
            "PLAYING a.urp"
        );
        assert_eq!(Command::parse("load x.urp"), Command::Load("x.urp".into()));
        assert_eq!(unknown_reply("fly"), "could not understand: 'fly'");
    }

    #[test]
    fn replies_round_trip() {
        for m in -1..=8 {
            assert_eq!(parse_robot_mode_reply(&robot_mode_reply(m)), Some(m));
        }
        for m in 1..=9 {
            assert_eq!(parse_safety_mode_reply(&safety_mode_reply(m)), Some(m));
        }
        assert_eq!(parse_running_reply(&running_reply(true)), Some(true));
        assert_eq!(
            parse_program_state_reply("PAUSED cellguard_task"),
            Some((ProgramState::Paused, "cellguard_task".into()))
        );
        let all = [
            Command::PowerOn,
            Command::PowerOff,
            Command::BrakeRelease,
            Command::Play,
            Command::Pause,
            Command::Stop,
            Command::RobotMode,
            Command::SafetyMode,
            Command::SafetyStatus,
            Command::Running,
            Command::ProgramState,
            Command::UnlockProtectiveStop,
            Command::CloseSafetyPopup,
            Command::RestartSafety,
            Command::PolyscopeVersion,
            Command::Version,
            Command::GetRobotModel,
            Command::GetSerialNumber,
            Command::IsInRemoteControl,
            Command::Quit,
            Command::Shutdown,
            Command::Load("p.urp".into()),
        ];
        for c in all {
            assert_eq!(Command::parse(&c.as_line()), c);
        }
    }

    #[test]
    fn line_framing() {
        assert_eq!(split_line(b"play\r\nstop"), Ok(Some(("play".into(), 6))));
        assert_eq!(split_line(b"pla"), Ok(None));
        assert_eq!(
            split_line(&[b'a'; MAX_LINE_LEN + 1]),
            Err(DecodeError::LineTooLong)
        );
    }

    proptest! {
        #[test]
        fn decode_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
            if let Ok(Some((line, _))) = split_line(&bytes) {
                let _ = Command::parse(&line);
                let _ = parse_program_state_reply(&line);
                let _ = parse_robot_mode_reply(&line);
            }
        }
    }
}
