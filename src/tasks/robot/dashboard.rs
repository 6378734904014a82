//! Dashboard client (TCP 29999): one request line, one reply line, with a timeout.

use std::time::Duration;

use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::tcp::{OwnedReadHalf, OwnedWriteHalf};

use crate::protocol::dashboard::{self, Command};

use super::RobotLinkError;

/// A connected dashboard client.
#[derive(Debug)]
pub struct DashboardClient {
    reader: BufReader<OwnedReadHalf>,
    writer: OwnedWriteHalf,
    timeout: Duration,
}

impl DashboardClient {
    /// Connects and reads the greeting.
    pub async fn connect(addr: &str, timeout: Duration) -> Result<DashboardClient, RobotLinkError> {
        let stream = super::connect("dashboard", addr, timeout).await?;
        let (rd, writer) = stream.into_split();
        let mut client = DashboardClient {
            reader: BufReader::new(rd),
            writer,
            timeout,
        };
        let greeting = client.read_line().await?;
        if !greeting.starts_with("Connected: Universal Robots Dashboard Server") {
            return Err(RobotLinkError::Dashboard(format!(
                "unexpected greeting {greeting:?}"
            )));
        }
        Ok(client)
    }

    async fn read_line(&mut self) -> Result<String, RobotLinkError> {
        let mut line = String::new();
        let n = tokio::time::timeout(
            self.timeout,
            (&mut self.reader)
                .take(dashboard::MAX_LINE_LEN as u64)
                .read_line(&mut line),
        )
        .await
        .map_err(|_| RobotLinkError::Dashboard("no reply within the timeout".to_owned()))??;
        if n == 0 {
            return Err(RobotLinkError::Closed("dashboard"));
        }
        Ok(line.trim_end().to_owned())
    }

    /// Sends a command and returns the reply line.
    pub async fn command(&mut self, cmd: &Command) -> Result<String, RobotLinkError> {
        self.writer.write_all(cmd.as_line().as_bytes()).await?;
        self.writer.flush().await?;
        self.read_line().await
    }

    /// Sends a command that must succeed with its documented reply (`play` → `Starting program`).
    pub async fn expect_success(&mut self, cmd: &Command) -> Result<(), RobotLinkError> {
        let reply = self.command(cmd).await?;
        match cmd.success_reply() {
            Some(expected) if reply == expected => Ok(()),
            Some(_) => Err(RobotLinkError::Refused {
                command: cmd.as_line().trim_end().to_owned(),
                reply,
            }),
            None => Ok(()),
        }
    }

    /// `programState`: the state and the loaded program's name.
    pub async fn program_state(
        &mut self,
    ) -> Result<(dashboard::ProgramState, String), RobotLinkError> {
        let reply = self.command(&Command::ProgramState).await?;
        dashboard::parse_program_state_reply(&reply).ok_or(RobotLinkError::Dashboard(format!(
            "programState answered {reply:?}"
        )))
    }

    /// `is in remote control` (PolyScope 5.6+): `None` when the controller does not know the
    /// query (CB3, older e-Series), which have no local/remote distinction to check.
    pub async fn is_in_remote_control(&mut self) -> Result<Option<bool>, RobotLinkError> {
        let reply = self.command(&Command::IsInRemoteControl).await?;
        Ok(dashboard::parse_remote_control_reply(&reply))
    }

    /// `robotmode`.
    pub async fn robot_mode(&mut self) -> Result<i32, RobotLinkError> {
        let reply = self.command(&Command::RobotMode).await?;
        dashboard::parse_robot_mode_reply(&reply).ok_or(RobotLinkError::Dashboard(format!(
            "robotmode answered {reply:?}"
        )))
    }

    /// `safetymode`.
    pub async fn safety_mode(&mut self) -> Result<i32, RobotLinkError> {
        let reply = self.command(&Command::SafetyMode).await?;
        dashboard::parse_safety_mode_reply(&reply).ok_or(RobotLinkError::Dashboard(format!(
            "safetymode answered {reply:?}"
        )))
    }
}
