//! Binary entry point: parse the command line, dispatch, map the outcome to an exit code.
//!
//! Exit codes are part of the contract (product spec §1): 0 clean, 64 invalid config or
//! arguments, 1 runtime failure. Everything else lives in the library.

use std::io::Write;
use std::process::ExitCode;

use clap::Parser;

use cellguard::cli::{Cli, Command, EXIT_OK, EXIT_RUNTIME, EXIT_USAGE, KinCommand, Outcome};

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(err) => {
            // --help and --version are successes; every real parse error is a usage error (64),
            // not clap's default 2, so systemd's RestartPreventExitStatus=64 covers it.
            let code = if err.use_stderr() {
                EXIT_USAGE
            } else {
                EXIT_OK
            };
            let _ = err.print();
            return ExitCode::from(code);
        }
    };
    let result = match cli.command {
        Command::Run(args) => cellguard::app::run_daemon(&args),
        Command::Demo(args) => cellguard::demo::run_demo(&args),
        Command::SimRobot(args) => cellguard::sim::robot::run_cli(&args),
        Command::SimCamera(args) => cellguard::sim::camera::run_cli(&args),
        Command::Replay(args) => cellguard::recording::run_cli(&args),
        Command::CheckConfig(args) => cellguard::config::run_check_cli(&args),
        Command::Selftest(args) => cellguard::selftest::run_cli(&args),
        Command::Calibrate(args) => cellguard::calibrate::run_cli(&args),
        Command::Kin(KinCommand::Fk(args)) => cellguard::cli::kin::fk(&args),
        Command::Kin(KinCommand::Ik(args)) => cellguard::cli::kin::ik(&args),
    };
    match result {
        Ok(Outcome::Ok) => ExitCode::from(EXIT_OK),
        Ok(Outcome::Usage(message)) => {
            let _ = writeln!(std::io::stderr(), "cellguard: {message}");
            ExitCode::from(EXIT_USAGE)
        }
        Ok(Outcome::Failed(message)) => {
            let _ = writeln!(std::io::stderr(), "cellguard: {message}");
            ExitCode::from(EXIT_RUNTIME)
        }
        Err(err) => {
            let _ = writeln!(std::io::stderr(), "cellguard: {err:#}");
            ExitCode::from(EXIT_RUNTIME)
        }
    }
}
