//! `cellguard calibrate`: a camera's `[cameras.pose]` from robot TCP positions and the
//! positions of a marker on the tool as the camera saw them (the shell around the pure
//! `perception::calibration` solver).
//!
//! Inputs, one pair per robot pose, in the same order:
//! - `--pairs FILE.csv`: `tcp_x,tcp_y,tcp_z,cam_x,cam_y,cam_z` in metres (a header line and `#`
//!   comments are skipped), or
//! - `--tcp FILE.csv` (`tcp_x,tcp_y,tcp_z`) and `--markers FILE.ndjson`: the bridge's `calib`
//!   messages (`{"type":"calib","camera_id":..,"marker":[x,y,z],"units":"m"|"mm"}`), e.g.
//!   captured with `nc -l 7702 > markers.ndjson` while the bridge reports the marker. Markers
//!   for another `--camera-id` are skipped.
//!
//! TCP positions are the controller's `actual_TCP_pose` (robot base frame, the marker at the
//! TCP); `--config` maps them into the world frame with `[geometry.robot]`'s base pose
//! (otherwise the base is the world origin, and the output says so). The solution is refused
//! (exit 64) when the RMS residual exceeds `--max-rms-mm` (default 10).

use std::io::Write;
use std::path::Path;

use anyhow::Context;
use nalgebra::Point3;

use crate::cli::{CalibrateArgs, Outcome};
use crate::perception::calibration::{PointPair, solve};

/// Reads the numbers of a CSV file: one row per non-empty, non-comment line; a first line
/// that does not parse is a header.
fn csv_rows(text: &str, want: usize, what: &str) -> anyhow::Result<Vec<Vec<f64>>> {
    let mut rows = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let values: Result<Vec<f64>, _> = line.split(',').map(|v| v.trim().parse()).collect();
        match values {
            Ok(v) if v.len() == want => rows.push(v),
            Ok(v) => anyhow::bail!("{what} line {}: {} values, expected {want}", n + 1, v.len()),
            Err(_) if rows.is_empty() && n == 0 => {} // header
            Err(e) => anyhow::bail!("{what} line {}: {e}", n + 1),
        }
    }
    Ok(rows)
}

/// Marker positions (m) from `calib` messages of one camera, in file order.
fn markers(text: &str, camera_id: Option<&str>) -> anyhow::Result<Vec<[f64; 3]>> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let msg = crate::protocol::sensor::decode_calib(line.as_bytes())
            .with_context(|| format!("markers line {}", n + 1))?;
        let Some(msg) = msg else { continue };
        if camera_id.is_some_and(|id| id != msg.camera_id) {
            continue;
        }
        out.push(msg.marker_m());
    }
    Ok(out)
}

/// A joint speed below this (rad/s) on every joint counts as "at rest".
const AT_REST_RAD_S: f64 = 0.01;
/// A new pose must be this far (m) from the last collected one.
const MIN_POSE_DISTANCE_M: f64 = 0.05;

/// Live collection: `actual_TCP_pose` over RTDE and the bridge's `calib` messages on one TCP
/// connection. A marker is paired with the robot's latest sample when the robot is at rest and
/// at least 5 cm from the previously collected pose (one pair per pose; markers while moving,
/// or again at the same pose, are skipped with a note on stderr). Run it with the daemon
/// stopped: the RTDE session claims the same inputs as the daemon's.
async fn live(args: &CalibrateArgs) -> anyhow::Result<Vec<([f64; 3], [f64; 3])>> {
    use tokio::io::AsyncBufReadExt;

    let robot = args.robot.as_deref().unwrap_or_default();
    let addr = if robot.contains(':') {
        robot.to_owned()
    } else {
        format!("{robot}:30004")
    };
    let listen = args.listen.context("--listen")?;
    let mut rtde = crate::tasks::robot::RtdeSession::connect(
        &addr,
        std::time::Duration::from_secs(2),
        Some(125.0),
        "input_int_register_24",
        // Claim no digital outputs: the tool only watches the robot.
        false,
        false,
    )
    .await
    .with_context(|| format!("RTDE at {addr}"))?;
    let listener = tokio::net::TcpListener::bind(listen).await?;
    let _ = writeln!(
        std::io::stderr(),
        "calibrate: RTDE connected to {addr}; waiting for the bridge on {listen}"
    );
    let (stream, peer) = listener.accept().await?;
    let _ = writeln!(std::io::stderr(), "calibrate: bridge connected from {peer}");
    let mut lines = tokio::io::BufReader::new(stream).lines();
    let mut latest: Option<crate::tasks::robot::Sample> = None;
    let mut pairs: Vec<([f64; 3], [f64; 3])> = Vec::new();
    while pairs.len() < args.poses {
        tokio::select! {
            sample = rtde.next_sample() => latest = Some(sample?),
            line = lines.next_line() => {
                let Some(line) = line? else {
                    anyhow::bail!("the bridge closed the connection after {} of {} poses", pairs.len(), args.poses);
                };
                let Some(calib) = crate::protocol::sensor::decode_calib(line.as_bytes())? else {
                    continue;
                };
                if args.camera_id.as_deref().is_some_and(|id| id != calib.camera_id) {
                    continue;
                }
                let Some(s) = &latest else { continue };
                if s.qd.iter().any(|v| v.abs() > AT_REST_RAD_S) {
                    let _ = writeln!(std::io::stderr(), "calibrate: robot moving, marker skipped");
                    continue;
                }
                let tcp = [s.tcp_pose[0], s.tcp_pose[1], s.tcp_pose[2]];
                let near = pairs.last().is_some_and(|(t, _)| {
                    let d = (0..3).map(|k| (t[k] - tcp[k]).powi(2)).sum::<f64>().sqrt();
                    d < MIN_POSE_DISTANCE_M
                });
                if near {
                    continue;
                }
                let marker = calib.marker_m();
                let _ = writeln!(std::io::stderr(),
                    "calibrate: pose {} tcp [{:.3}, {:.3}, {:.3}] marker [{:.3}, {:.3}, {:.3}]",
                    pairs.len() + 1, tcp[0], tcp[1], tcp[2], marker[0], marker[1], marker[2]
                );
                pairs.push((tcp, marker));
            }
        }
    }
    Ok(pairs)
}

/// `cellguard calibrate`.
pub fn run_cli(args: &CalibrateArgs) -> anyhow::Result<Outcome> {
    let read =
        |p: &Path| std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()));
    let raw_pairs: Vec<([f64; 3], [f64; 3])> = match (&args.pairs, &args.tcp, &args.markers) {
        (None, None, None) if args.robot.is_some() && args.listen.is_some() => {
            let runtime = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()?;
            runtime.block_on(live(args))?
        }
        (Some(p), None, None) => csv_rows(&read(p)?, 6, "pairs")?
            .into_iter()
            .map(|r| ([r[0], r[1], r[2]], [r[3], r[4], r[5]]))
            .collect(),
        (None, Some(t), Some(m)) => {
            let tcp = csv_rows(&read(t)?, 3, "tcp")?;
            let cam = markers(&read(m)?, args.camera_id.as_deref())?;
            if tcp.len() != cam.len() {
                return Ok(Outcome::Usage(format!(
                    "{} TCP positions but {} markers: one of each per robot pose",
                    tcp.len(),
                    cam.len()
                )));
            }
            tcp.into_iter()
                .zip(cam)
                .map(|(t, c)| ([t[0], t[1], t[2]], c))
                .collect()
        }
        _ => {
            return Ok(Outcome::Usage(
                "give --pairs FILE.csv, or --tcp FILE.csv with --markers FILE.ndjson, or --robot HOST \
                 with --listen ADDR"
                    .into(),
            ));
        }
    };
    let base = match &args.config {
        Some(path) => match crate::config::Config::load(path) {
            Ok(config) => Some(config.geometry.robot.base_pose),
            Err(e) => {
                return Ok(Outcome::Usage(format!(
                    "{}: {}",
                    path.display(),
                    e.problem_lines().join("; ")
                )));
            }
        },
        None => None,
    };
    let pairs: Vec<PointPair> = raw_pairs
        .iter()
        .map(|(tcp, cam)| {
            let w = match &base {
                Some(b) => {
                    let p = b * Point3::new(tcp[0], tcp[1], tcp[2]);
                    [p.x, p.y, p.z]
                }
                None => *tcp,
            };
            PointPair {
                world: w,
                camera: *cam,
            }
        })
        .collect();
    let cal = match solve(&pairs) {
        Ok(c) => c,
        Err(e) => return Ok(Outcome::Usage(format!("cannot calibrate: {e}"))),
    };
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "# {} point pairs; residual per pair (mm):",
        pairs.len()
    )?;
    for (i, (r, p)) in cal.residuals_m.iter().zip(&pairs).enumerate() {
        writeln!(
            out,
            "#   {i:>2}: {:7.2}   world [{:.3}, {:.3}, {:.3}]",
            r * 1000.0,
            p.world[0],
            p.world[1],
            p.world[2]
        )?;
    }
    writeln!(out, "# RMS {:.2} mm", cal.rms_m * 1000.0)?;
    if base.is_none() {
        writeln!(
            out,
            "# no --config: the robot base is taken as the world origin"
        )?;
    }
    let limit_m = args.max_rms_mm / 1000.0;
    // NaN (cannot happen for finite input) is refused too: only a measured fit passes.
    if cal.rms_m.is_nan() || cal.rms_m > limit_m {
        let worst = cal
            .residuals_m
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map_or(0, |(i, _)| i);
        return Ok(Outcome::Usage(format!(
            "RMS {:.1} mm is above the {:.1} mm limit: not a usable pose (worst pair {worst}); \
             check the correspondences, the marker at the TCP and the camera frame",
            cal.rms_m * 1000.0,
            args.max_rms_mm
        )));
    }
    write!(out, "{}", cal.pose_block())?;
    Ok(Outcome::Ok)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_rows_skip_a_header_and_comments_and_name_bad_lines() {
        let rows = csv_rows("tcp_x,tcp_y,tcp_z\n# a comment\n1,2,3\n\n4, 5, 6\n", 3, "t").unwrap();
        assert_eq!(rows, vec![vec![1.0, 2.0, 3.0], vec![4.0, 5.0, 6.0]]);
        let err = csv_rows("1,2,3\n1,2\n", 3, "t").unwrap_err().to_string();
        assert!(err.contains("line 2"), "{err}");
        let err = csv_rows("1,2,3\nx,2,3\n", 3, "t").unwrap_err().to_string();
        assert!(err.contains("line 2"), "{err}");
    }

    #[test]
    fn markers_are_read_from_calib_messages_of_one_camera_in_mm_or_m() {
        let text = concat!(
            "{\"v\":1,\"type\":\"calib\",\"camera_id\":\"cam0\",\"seq\":1,\"t_capture_ns\":5,\"units\":\"mm\",\"marker\":[100,200,3000]}\n",
            "{\"v\":1,\"type\":\"heartbeat\",\"camera_id\":\"cam0\",\"seq\":2}\n",
            "{\"v\":1,\"type\":\"calib\",\"camera_id\":\"cam1\",\"seq\":1,\"t_capture_ns\":5,\"marker\":[9,9,9]}\n",
            "{\"v\":1,\"type\":\"calib\",\"camera_id\":\"cam0\",\"seq\":3,\"t_capture_ns\":6,\"units\":\"m\",\"marker\":[0.5,0.25,2]}\n",
        );
        let m = markers(text, Some("cam0")).unwrap();
        assert_eq!(m, vec![[0.1, 0.2, 3.0], [0.5, 0.25, 2.0]]);
        assert!(markers("{\"v\":1,\"type\":\"calib\",\"camera_id\":\"c\",\"seq\":1,\"t_capture_ns\":1,\"marker\":[1,2]}", None).is_err());
    }
}
