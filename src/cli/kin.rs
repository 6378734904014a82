//! `cellguard kin fk` and `cellguard kin ik`: JSON output exactly as the product spec §2 prints it.
//!
//! Bad arguments (unknown model, not six finite numbers) are `Outcome::Usage`, which `main`
//! turns into exit code 64 with the message on stderr.

use std::io::Write;

use serde::Serialize;

use super::{KinFkArgs, KinIkArgs, Outcome};
use crate::kinematics::{MODEL_NAMES, RobotModel, pose_to_ur, to_row_major, ur_to_pose};

#[derive(Serialize)]
struct FkOutput<'a> {
    model: &'a str,
    tcp_pose: [f64; 6],
    frames: Vec<Vec<f64>>,
}

#[derive(Serialize)]
struct IkOutput {
    solutions: Vec<[f64; 6]>,
}

/// `cellguard kin fk --model M --q q1,..,q6`.
pub fn fk(args: &KinFkArgs) -> anyhow::Result<Outcome> {
    let model = match model(&args.model) {
        Ok(m) => m,
        Err(msg) => return Ok(Outcome::Usage(msg)),
    };
    let q = match six_numbers(&args.q, "--q") {
        Ok(q) => q,
        Err(msg) => return Ok(Outcome::Usage(msg)),
    };
    let fk = model.fk(&q);
    let out = FkOutput {
        model: model.name(),
        tcp_pose: pose_to_ur(&fk.flange),
        frames: fk.frames.iter().map(|f| to_row_major(f).to_vec()).collect(),
    };
    print_json(&out)
}

/// `cellguard kin ik --model M --pose x,y,z,rx,ry,rz`.
pub fn ik(args: &KinIkArgs) -> anyhow::Result<Outcome> {
    let model = match model(&args.model) {
        Ok(m) => m,
        Err(msg) => return Ok(Outcome::Usage(msg)),
    };
    let pose = match six_numbers(&args.pose, "--pose") {
        Ok(p) => p,
        Err(msg) => return Ok(Outcome::Usage(msg)),
    };
    let out = IkOutput {
        solutions: model.ik(&ur_to_pose(&pose)),
    };
    print_json(&out)
}

fn print_json<T: Serialize>(value: &T) -> anyhow::Result<Outcome> {
    let text = serde_json::to_string(value)?;
    writeln!(std::io::stdout().lock(), "{text}")?;
    Ok(Outcome::Ok)
}

fn model(name: &str) -> Result<RobotModel, String> {
    RobotModel::by_name(name).ok_or_else(|| {
        format!(
            "unknown robot model {name:?} (known: {})",
            MODEL_NAMES.join(", ")
        )
    })
}

fn six_numbers(text: &str, flag: &str) -> Result<[f64; 6], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != 6 {
        return Err(format!(
            "{flag} needs 6 comma-separated numbers, got {}",
            parts.len()
        ));
    }
    let mut out = [0.0; 6];
    for (i, part) in parts.iter().enumerate() {
        match part.parse::<f64>() {
            Ok(v) if v.is_finite() => out[i] = v,
            _ => return Err(format!("{flag}: {part:?} is not a finite number")),
        }
    }
    Ok(out)
}
