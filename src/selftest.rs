//! `cellguard selftest`: can this host run the configured cell? For commissioning on the cell PC.
//!
//! Three measurements, printed with their p50 / p99 / max:
//! 1. scheduling latency: a cyclictest-like loop that sleeps to absolute deadlines at the RTDE
//!    period and records how late each wake-up is (what the robot task sees);
//! 2. one safety-core step (a person in the slow zone, one camera frame) on this CPU, on the
//!    configured core;
//! 3. RTDE round trips over loopback to the simulated UR controller (`GET_URCONTROL_VERSION`
//!    request to reply).
//!
//! From them it prints suggested lower bounds for `safety.robot_state_timeout_ms` and
//! `safety.iso15066.reaction_time_ms` (host part only: camera latency and the robot's own
//! stopping come on top), and exits 1 when the host cannot hold the RTDE frequency: when the
//! p99 wake-up lateness reaches one period, or more than 1 % of wake-ups miss their period.
//! Figures on a loaded host are upper bounds; run it on the idle cell PC.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use anyhow::Context;

use crate::cli::{Outcome, SelftestArgs};
use crate::config::Config;
use crate::core::{Body, CameraObservation, Controller, Input, Joint, JointSet, RobotStatus, Time};
use crate::protocol::rtde::{self, kind};
use crate::sim::robot::{SimRobot, SimRobotOptions};

/// p50 / p99 / max of a set of durations.
#[derive(Debug, Clone, Copy)]
struct Spread {
    p50: Duration,
    p99: Duration,
    max: Duration,
}

fn spread(mut samples: Vec<Duration>) -> Spread {
    samples.sort_unstable();
    let at = |q: f64| {
        samples
            .get(((samples.len().saturating_sub(1)) as f64 * q) as usize)
            .copied()
            .unwrap_or_default()
    };
    Spread {
        p50: at(0.5),
        p99: at(0.99),
        max: samples.last().copied().unwrap_or_default(),
    }
}

fn us(d: Duration) -> String {
    format!("{:.0} us", d.as_secs_f64() * 1e6)
}

/// Sleeps to absolute deadlines `period` apart for `total`; returns each wake-up's lateness.
fn scheduling_latency(period: Duration, total: Duration) -> Vec<Duration> {
    let start = Instant::now();
    let mut deadline = start + period;
    let mut late = Vec::with_capacity((total.as_secs_f64() / period.as_secs_f64()) as usize + 1);
    while deadline.duration_since(start) < total {
        if let Some(wait) = deadline.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        late.push(Instant::now().saturating_duration_since(deadline));
        deadline += period;
    }
    late
}

/// One standing person at `(x, y)` in the Kinect v2 joint set (hands down).
fn person(x: f64, y: f64) -> Body {
    let joints = (0..25)
        .map(|i| {
            let f = f64::from(i);
            Some(Joint {
                position: [x + 0.02 * (f % 5.0), y + 0.1 * (f * 0.7).sin(), 0.06 * f],
                confidence: 1.0,
            })
        })
        .collect();
    Body { id: 1, joints }
}

/// Times `steps` core steps (camera frame in, outputs drained) on `config`'s core.
fn core_steps(config: &Config, steps: u64) -> Vec<Duration> {
    let mut core = Controller::new(config.core.clone(), Time::ZERO);
    let camera = config
        .cameras
        .first()
        .map_or_else(|| "cam0".to_owned(), |c| c.id.clone());
    let body = person(1.5, 0.5);
    let mut samples = Vec::with_capacity(steps as usize);
    for seq in 1..=steps {
        let now = Time::from_millis(seq);
        // A fresh robot state before each frame, so the step runs the full law, not a
        // stale-robot fault.
        core.handle_input(
            now,
            Input::RobotStatus(RobotStatus {
                q: [0.3, -1.2, 1.1, -0.5, 0.7, 2.0],
                qd: [0.5, 0.2, -0.3, 0.1, 0.0, 0.0],
                tcp_pose: [0.0; 6],
                speed_scaling: 1.0,
                target_speed_fraction: 1.0,
                robot_mode: 7,
                safety_mode: 1,
                runtime_state: 2,
                controller_time_s: seq as f64 * 0.001,
                reset_input: None,
            }),
        );
        while core.poll_output().is_some() {}
        let frame = CameraObservation {
            camera_id: camera.clone(),
            epoch: 0,
            seq,
            t_capture: now,
            joint_set: JointSet::KinectV2_25,
            bodies: vec![body.clone()],
        };
        let t0 = Instant::now();
        core.handle_input(now, Input::Camera(frame));
        while let Some(output) = core.poll_output() {
            std::hint::black_box(output);
        }
        samples.push(t0.elapsed());
    }
    samples
}

/// Reads one RTDE frame of `want` kind from `stream`, skipping others (text messages).
fn read_frame(stream: &mut TcpStream, buf: &mut Vec<u8>, want: u8) -> anyhow::Result<()> {
    loop {
        if let Some((frame, used)) = rtde::decode_frame(buf).context("RTDE frame")? {
            let found = frame.kind == want;
            buf.drain(..used);
            if found {
                return Ok(());
            }
            continue;
        }
        let mut chunk = [0u8; 4096];
        let n = stream.read(&mut chunk).context("reading RTDE")?;
        anyhow::ensure!(n > 0, "the simulated controller closed the RTDE connection");
        buf.extend_from_slice(&chunk[..n]);
    }
}

/// `count` RTDE request → reply round trips to a simulated controller over loopback.
fn rtde_round_trips(model: &str, count: usize) -> anyhow::Result<Vec<Duration>> {
    let sim = SimRobot::start(SimRobotOptions {
        model: model.to_owned(),
        ..SimRobotOptions::default()
    })
    .context("starting the simulated UR controller")?;
    let result = (|| {
        let mut stream = TcpStream::connect(sim.ports().rtde).context("connecting to RTDE")?;
        stream.set_nodelay(true)?;
        stream.set_read_timeout(Some(Duration::from_secs(2)))?;
        let mut buf = Vec::new();
        let mut out = Vec::new();
        rtde::encode_frame(
            kind::REQUEST_PROTOCOL_VERSION,
            &2u16.to_be_bytes(),
            &mut out,
        )?;
        stream.write_all(&out)?;
        read_frame(&mut stream, &mut buf, kind::REQUEST_PROTOCOL_VERSION)?;
        let mut samples = Vec::with_capacity(count);
        for _ in 0..count {
            out.clear();
            rtde::encode_frame(kind::GET_URCONTROL_VERSION, &[], &mut out)?;
            let t0 = Instant::now();
            stream.write_all(&out)?;
            read_frame(&mut stream, &mut buf, kind::GET_URCONTROL_VERSION)?;
            samples.push(t0.elapsed());
        }
        Ok(samples)
    })();
    sim.shutdown();
    result
}

fn ceil_ms(d: Duration) -> u64 {
    (d.as_secs_f64() * 1000.0).ceil() as u64
}

/// `cellguard selftest`.
pub fn run_cli(args: &SelftestArgs) -> anyhow::Result<Outcome> {
    let config = match Config::load(&args.config) {
        Ok(config) => config,
        Err(err) => {
            return Ok(Outcome::Usage(format!(
                "{}: invalid config: {}",
                args.config.display(),
                err.problem_lines().join("; ")
            )));
        }
    };
    let duration = match args.duration {
        Some(s) if s.is_finite() && s > 0.0 && s <= 600.0 => Duration::from_secs_f64(s),
        Some(s) => {
            return Ok(Outcome::Usage(format!(
                "--duration {s}: must be in (0, 600] s"
            )));
        }
        None => Duration::from_secs(5),
    };
    // The default the robot link uses: 500 Hz for an e-Series model, 125 Hz for a CB3.
    let hz = config
        .robot
        .rtde_frequency_hz
        .unwrap_or(if config.robot_model_name.ends_with('e') {
            500.0
        } else {
            125.0
        });
    let period = Duration::from_secs_f64(1.0 / hz);
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "cellguard selftest {} on {} ({} model {}, RTDE {hz} Hz, period {})",
        crate::build_info::VERSION_LINE,
        args.config.display(),
        config.cell.id,
        config.robot_model_name,
        us(period)
    )?;

    let late = scheduling_latency(period, duration);
    let missed = late.iter().filter(|l| **l >= period).count();
    let missed_fraction = missed as f64 / late.len().max(1) as f64;
    let sched = spread(late);
    writeln!(
        out,
        "scheduling latency  {} wake-ups: p50 {}, p99 {}, max {}; {missed} missed a period ({:.2} %)",
        (duration.as_secs_f64() / period.as_secs_f64()) as u64,
        us(sched.p50),
        us(sched.p99),
        us(sched.max),
        missed_fraction * 100.0
    )?;

    let core = spread(core_steps(&config, 2000));
    writeln!(
        out,
        "core step           2000 steps: p50 {}, p99 {}, max {}",
        us(core.p50),
        us(core.p99),
        us(core.max)
    )?;

    let rtt = spread(rtde_round_trips(&config.robot_model_name, 500)?);
    writeln!(
        out,
        "RTDE round trip     500 over loopback (simulated controller): p50 {}, p99 {}, max {}",
        us(rtt.p50),
        us(rtt.p99),
        us(rtt.max)
    )?;

    // Three periods of state (the link tolerates two missing samples) plus this host's jitter
    // and round trip.
    let state_timeout = period * 3 + sched.p99 + rtt.p99;
    // The host's share of the reaction time: the decision, a wake-up of the robot task, one
    // RTDE period for the command to go out and one for the controller to act on it.
    let reaction = core.p99 + sched.p99 + period * 2 + rtt.p99;
    writeln!(
        out,
        "suggested lower bounds: robot_state_timeout_ms >= {} (configured {}), reaction_time_ms >= {} \
         for this host alone (add camera latency and the robot's stopping; configured {})",
        ceil_ms(state_timeout),
        ceil_ms(config.safety.robot_state_timeout),
        ceil_ms(reaction),
        config.safety.iso15066.as_ref().map_or_else(
            || "n/a".to_owned(),
            |i| format!("{:.0}", (i.reaction_time_s * 1000.0).ceil())
        ),
    )?;
    let holds = sched.p99 < period && missed_fraction <= 0.01;
    if holds {
        writeln!(out, "ok: this host holds {hz} Hz")?;
        Ok(Outcome::Ok)
    } else {
        writeln!(
            out,
            "FAIL: this host cannot hold {hz} Hz (p99 lateness {} against a {} period, {:.2} % missed)",
            us(sched.p99),
            us(period),
            missed_fraction * 100.0
        )?;
        Ok(Outcome::Failed(format!(
            "the host cannot hold the RTDE frequency of {hz} Hz"
        )))
    }
}
