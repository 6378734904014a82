//! Soak measurement (not a criterion bench): cellguard's robot task against an in-process
//! `sim-robot` (5.x, 500 Hz) for `CELLGUARD_SOAK_SECS` seconds (default 60), with a consumer
//! draining the inputs like the controller does. Prints packets received, packets the
//! controller timestamps say were skipped, late packets (receive gap > 2 periods = 4 ms) and
//! the largest gap. Run: `CELLGUARD_SOAK_SECS=600 cargo bench --bench robot_soak`.
//!
//! With `CELLGUARD_SOAK_PORT_BASE=N` it connects to a `cellguard sim-robot --port-base N`
//! running in its own process instead (the shape: simulator and link do not share a
//! runtime).
//!
//! The layout is the daemon's: the robot task on its own thread ([`LinkThread`], a
//! current-thread runtime), the command sender and the input consumer on a two-worker
//! multi-threaded runtime. `CELLGUARD_SOAK_FIFO=P` moves the link thread alone to
//! `SCHED_FIFO` at priority P, as `[realtime] link_fifo_priority` does; the line printed says
//! whether the host permitted it (docs/reliability.md).

use std::io::Write as _;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use cellguard::core::RobotCommand;
use cellguard::metrics::Metrics;
use cellguard::sim::robot::{SimRobot, SimRobotOptions};
use cellguard::tasks::controller::{Clock, Command};
use cellguard::tasks::realtime::{Applied, LinkThread};
use cellguard::tasks::robot::{
    ControlStyle, RobotLinkConfig, RobotLinkStats, RobotTask, TaskConfig,
};
use tokio::sync::mpsc;

fn main() -> anyhow::Result<()> {
    let secs: u64 = std::env::var("CELLGUARD_SOAK_SECS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60);
    let external: Option<u16> = std::env::var("CELLGUARD_SOAK_PORT_BASE")
        .ok()
        .and_then(|s| s.parse().ok());
    let sim = match external {
        Some(_) => None,
        None => Some(SimRobot::start(SimRobotOptions::default())?),
    };
    let waypoints = vec![
        [0.0, -1.5, 1.5, -1.5, -1.5, 0.0],
        [0.8, -1.2, 1.2, -1.5, -1.5, 0.5],
    ];
    let mut config = RobotLinkConfig::for_sim(
        "127.0.0.1",
        0,
        ControlStyle::Task(TaskConfig {
            waypoints,
            joint_speed_rad_s: 1.0,
            joint_acceleration_rad_s2: 3.0,
        }),
    );
    match (&sim, external) {
        (Some(sim), _) => {
            let p = sim.ports();
            config.rtde_port = p.rtde.port();
            config.dashboard_port = p.dashboard.port();
            config.script_port = p.secondary.port();
        }
        (None, Some(base)) => {
            // sim-robot's layout: N dashboard, N+1 primary, N+2 secondary, N+3 realtime, N+4 RTDE.
            config.rtde_port = base + 4;
            config.dashboard_port = base;
            config.script_port = base + 2;
        }
        (None, None) => anyhow::bail!("no simulator"),
    }
    let fifo: Option<u8> = std::env::var("CELLGUARD_SOAK_FIFO")
        .ok()
        .and_then(|s| s.parse().ok());
    let stats = Arc::new(RobotLinkStats::default());
    // The daemon's layout: a multi-threaded runtime for the other tasks, the link on its own
    // thread.
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let (commands_tx, commands_rx) = mpsc::channel(16);
        let (inputs_tx, mut inputs_rx) = mpsc::channel(64);
        let task = RobotTask {
            config,
            clock: Clock::start(),
            commands_rx,
            inputs_tx,
            metrics: Arc::new(Metrics::new()),
            stats: stats.clone(),
        liveness: None,
    };
        let (thread, applied) = LinkThread::start(fifo).await?;
        let scheduling = match &applied {
            Applied::NotRequested => "link thread, normal scheduler".to_owned(),
            Applied::Applied => format!("link thread SCHED_FIFO {}", fifo.unwrap_or_default()),
            Applied::Refused(reason) => format!("link thread, FIFO refused: {reason}"),
        };
        let link = thread.run(Box::pin(async move {
            task.run().await.map_err(anyhow::Error::from)
        }));
        let consumer = tokio::spawn(async move {
            let mut n = 0u64;
            while inputs_rx.recv().await.is_some() {
                n += 1;
            }
            n
        });
        commands_tx.send(Command { command: RobotCommand::Resume, decided_from: None }).await?;
        // Exercise the slider like a cell with people walking by, once a second.
        for i in 0..secs {
            tokio::time::sleep(Duration::from_secs(1)).await;
            let f = if i % 2 == 0 { 0.4 } else { 1.0 };
            commands_tx.send(Command { command: RobotCommand::SetSpeedFraction(f), decided_from: None }).await?;
        }
        drop(commands_tx);
        link.await
            .map_err(|end| anyhow::anyhow!("robot link ended abnormally: {end:?}"))??;
        let delivered = consumer.await?;
        let s = &stats;
        writeln!(
            std::io::stdout().lock(),
            "robot link soak ({scheduling}): {secs} s at {} Hz: packets {} (expected ~{}), delivered {delivered}, missed {}, late (>2 periods) {}, max gap {:.3} ms, reconnects {}",
            s.frequency_hz(),
            s.packets.load(Ordering::Relaxed),
            secs * 500,
            s.missed.load(Ordering::Relaxed),
            s.late.load(Ordering::Relaxed),
            s.max_gap_us.load(Ordering::Relaxed) as f64 / 1000.0,
            s.connects.load(Ordering::Relaxed).saturating_sub(1),
        )?;
        anyhow::Ok(())
    })?;
    drop(sim);
    Ok(())
}
