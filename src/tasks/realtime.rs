//! Real-time options (`[realtime]`): the robot link's own OS thread, `SCHED_FIFO` for that
//! thread only, and locked memory for the process (docs/operations.md "Real-time options").
//!
//! The robot link (the RTDE I/O loop at up to 500 Hz) always runs on a thread of its own,
//! [`LinkThread`], with a current-thread tokio runtime: scheduling can then be raised for that
//! one thread without the HTTP server, the sensors or the controller competing at the same
//! priority. Both options are off by default. When one is asked for but the host does not
//! permit it (no `CAP_SYS_NICE` or `RLIMIT_RTPRIO`, a finite `RLIMIT_MEMLOCK`), the daemon
//! logs why, sets `cellguard_realtime{option}` to 0 and runs on, unless `required = true`,
//! when it refuses to start: a cell whose risk assessment counted on the option must not run
//! silently without it.
//!
//! The crate forbids `unsafe`: `thread-priority` wraps `pthread_setschedparam` and
//! `rustix` wraps `mlockall` and `getrlimit`.

use std::future::Future;
use std::pin::Pin;

use serde::Deserialize;
use tokio::sync::oneshot;
use tokio::task::JoinError;

use crate::config_problem::ConfigProblem;

/// The name of the robot link's thread (`ps -L`, `top -H`, `/proc/<pid>/task/*/comm`).
pub const LINK_THREAD_NAME: &str = "cellguard-link";

/// `[realtime]` as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeRaw {
    /// `link_fifo_priority`.
    pub link_fifo_priority: Option<i64>,
    /// `lock_memory`.
    pub lock_memory: Option<bool>,
    /// `required`.
    pub required: Option<bool>,
}

/// `[realtime]`, validated (restart-only: scheduling and locking are set up at start).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RealtimeConfig {
    /// `SCHED_FIFO` priority (1-99) of the robot link's thread; `None` keeps the normal
    /// scheduler.
    pub link_fifo_priority: Option<u8>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` at start: no page fault on the control path.
    pub lock_memory: bool,
    /// Refuse to start when an option asked for cannot be applied.
    pub required: bool,
}

/// Validates `[realtime]` at `path`.
pub fn validate(
    raw: &RealtimeRaw,
    path: &str,
    problems: &mut Vec<ConfigProblem>,
) -> Option<RealtimeConfig> {
    let before = problems.len();
    let link_fifo_priority = match raw.link_fifo_priority {
        None => None,
        Some(p) => match u8::try_from(p) {
            Ok(p) if (1..=99).contains(&p) => Some(p),
            _ => {
                problems.push(ConfigProblem::new(
                    format!("{path}.link_fifo_priority"),
                    format!(
                        "{p} is not a SCHED_FIFO priority: 1 to 99 (50 is the kernel's default for its interrupt threads; stay below them)"
                    ),
                ));
                None
            }
        },
    };
    let config = RealtimeConfig {
        link_fifo_priority,
        lock_memory: raw.lock_memory.unwrap_or(false),
        required: raw.required.unwrap_or(false),
    };
    if config.required && raw.link_fifo_priority.is_none() && !config.lock_memory {
        problems.push(ConfigProblem::new(
            format!("{path}.required"),
            "nothing to require: set link_fifo_priority or lock_memory = true",
        ));
    }
    (problems.len() == before).then_some(config)
}

/// Whether an option took.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Applied {
    /// Not asked for.
    NotRequested,
    /// Asked for and in effect (read back from the kernel).
    Applied,
    /// Asked for and refused by the host, with the reason for the log.
    Refused(String),
}

impl Applied {
    /// The `cellguard_realtime{option}` value: 1 applied, 0 refused, none when not asked for.
    pub fn gauge(&self) -> Option<i64> {
        match self {
            Applied::NotRequested => None,
            Applied::Applied => Some(1),
            Applied::Refused(_) => Some(0),
        }
    }
}

/// Locks the process's memory now and for every later mapping (`MCL_CURRENT | MCL_FUTURE`).
///
/// Refused without trying when `RLIMIT_MEMLOCK` is finite and the process lacks
/// `CAP_IPC_LOCK`: with `MCL_FUTURE` every allocation past the limit would then fail, which
/// aborts the daemon at a random moment later; better to say so at start.
pub fn lock_memory() -> Applied {
    let limit = rustix::process::getrlimit(rustix::process::Resource::Memlock).current;
    if let Some(bytes) = limit
        && !has_capability(CAP_IPC_LOCK)
    {
        return Applied::Refused(format!(
            "RLIMIT_MEMLOCK is {} KiB and the process lacks CAP_IPC_LOCK; locking every later allocation would make allocations fail past that limit (set LimitMEMLOCK=infinity in the unit)",
            bytes / 1024
        ));
    }
    use rustix::mm::MlockAllFlags;
    match rustix::mm::mlockall(MlockAllFlags::CURRENT | MlockAllFlags::FUTURE) {
        Ok(()) => Applied::Applied,
        Err(err) => Applied::Refused(format!("mlockall: {err}")),
    }
}

/// `CAP_IPC_LOCK`'s bit in the capability sets.
const CAP_IPC_LOCK: u32 = 14;

/// Whether the process's effective capability set holds `bit` (`CapEff` in
/// `/proc/self/status`; false when that cannot be read).
fn has_capability(bit: u32) -> bool {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|status| capability_mask(&status))
        .is_some_and(|mask| mask & (1u64 << bit) != 0)
}

/// The `CapEff:` mask of a `/proc/<pid>/status` text.
fn capability_mask(status: &str) -> Option<u64> {
    let line = status.lines().find(|l| l.starts_with("CapEff:"))?;
    u64::from_str_radix(line.trim_start_matches("CapEff:").trim(), 16).ok()
}

/// Moves the calling thread to `SCHED_FIFO` at `priority` and reads the policy back.
fn set_fifo(priority: u8) -> Applied {
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id, thread_schedule_policy_param,
    };
    let fifo = ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo);
    let value = match ThreadPriorityValue::try_from(priority) {
        Ok(value) => value,
        Err(err) => return Applied::Refused(err),
    };
    let id = thread_native_id();
    if let Err(err) = set_thread_priority_and_policy(id, ThreadPriority::Crossplatform(value), fifo)
    {
        let hint = match err {
            thread_priority::Error::OS(1) => {
                " (EPERM: needs CAP_SYS_NICE or RLIMIT_RTPRIO >= the priority, LimitRTPRIO= in the unit, RestrictRealtime=no and sched_setscheduler allowed by the unit's SystemCallFilter)"
            }
            _ => "",
        };
        return Applied::Refused(format!("SCHED_FIFO {priority}: {err}{hint}"));
    }
    match thread_schedule_policy_param(id) {
        Ok((policy, params)) if policy == fifo && params.sched_priority == i32::from(priority) => {
            Applied::Applied
        }
        Ok((policy, params)) => Applied::Refused(format!(
            "SCHED_FIFO {priority} was accepted but the thread reads back {policy:?} priority {}",
            params.sched_priority
        )),
        Err(err) => Applied::Refused(format!("reading the thread's policy back: {err}")),
    }
}

/// A task for the link thread.
pub type LinkJob = Pin<Box<dyn Future<Output = anyhow::Result<()>> + Send>>;

/// What the link thread waits for: its job and where to send the job's end.
type JobHandoff = (
    LinkJob,
    oneshot::Sender<Result<anyhow::Result<()>, JoinError>>,
);

/// The robot link's OS thread: a current-thread tokio runtime, started (and its scheduling set)
/// by [`LinkThread::start`], given its one task by [`LinkThread::run`].
pub struct LinkThread {
    job_tx: oneshot::Sender<JobHandoff>,
}

impl std::fmt::Debug for LinkThread {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LinkThread").finish_non_exhaustive()
    }
}

impl LinkThread {
    /// Starts the thread, builds its runtime and, with `fifo_priority`, moves it to
    /// `SCHED_FIFO`; returns once the thread knows whether that took. An error means the
    /// thread or its runtime could not be made.
    pub async fn start(fifo_priority: Option<u8>) -> anyhow::Result<(LinkThread, Applied)> {
        let (ready_tx, ready_rx) = oneshot::channel::<Result<Applied, String>>();
        let (job_tx, job_rx) = oneshot::channel::<JobHandoff>();
        std::thread::Builder::new()
            .name(LINK_THREAD_NAME.to_owned())
            .spawn(move || {
                let runtime = match tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                {
                    Ok(runtime) => runtime,
                    Err(err) => {
                        let _ = ready_tx.send(Err(format!("building its runtime: {err}")));
                        return;
                    }
                };
                let applied = fifo_priority.map_or(Applied::NotRequested, set_fifo);
                let _ = ready_tx.send(Ok(applied));
                // No job: the daemon's start failed after this thread was made.
                let Ok((job, done_tx)) = job_rx.blocking_recv() else {
                    return;
                };
                // The job runs as a task of its own, so that a panic ends in a `JoinError`
                // (in every build) exactly as for the tasks on the shared runtime.
                let task = runtime.spawn(job);
                let outcome = runtime.block_on(task);
                // Reported before the runtime winds down what the job left behind, so the
                // supervisor hears of an unexpected end at once.
                let _ = done_tx.send(outcome);
                runtime.shutdown_timeout(std::time::Duration::from_secs(1));
            })
            .map_err(|err| anyhow::anyhow!("cannot start the robot link thread: {err}"))?;
        match ready_rx.await {
            Ok(Ok(applied)) => Ok((LinkThread { job_tx }, applied)),
            Ok(Err(err)) => Err(anyhow::anyhow!("robot link thread: {err}")),
            Err(_) => Err(anyhow::anyhow!(
                "the robot link thread ended while starting"
            )),
        }
    }

    /// Runs `job` on the thread. The returned future ends with the job: its result, a
    /// `JoinError` for a panic, or an error when the thread is gone without a result.
    pub fn run(
        self,
        job: LinkJob,
    ) -> impl Future<Output = Result<anyhow::Result<()>, LinkEnd>> + Send + 'static {
        let (done_tx, done_rx) = oneshot::channel();
        let sent = self.job_tx.send((job, done_tx)).is_ok();
        async move {
            if !sent {
                return Err(LinkEnd::Gone);
            }
            match done_rx.await {
                Ok(Ok(result)) => Ok(result),
                Ok(Err(join)) => Err(LinkEnd::Join(join)),
                Err(_) => Err(LinkEnd::Gone),
            }
        }
    }
}

/// How the link thread's job ended other than by returning.
#[derive(Debug)]
pub enum LinkEnd {
    /// It panicked or was cancelled (as `tokio::spawn` reports).
    Join(JoinError),
    /// The thread ended without a result.
    Gone,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn problems(raw: RealtimeRaw) -> (Option<RealtimeConfig>, Vec<String>) {
        let mut problems = Vec::new();
        let config = validate(&raw, "realtime", &mut problems);
        (config, problems.iter().map(ToString::to_string).collect())
    }

    #[test]
    fn options_are_off_by_default_and_priorities_are_checked() {
        assert_eq!(
            problems(RealtimeRaw::default()),
            (Some(RealtimeConfig::default()), Vec::new())
        );
        for bad in [0, 100, -1, 1000] {
            let (config, problems) = problems(RealtimeRaw {
                link_fifo_priority: Some(bad),
                ..RealtimeRaw::default()
            });
            assert_eq!(config, None);
            assert!(
                problems[0].starts_with("realtime.link_fifo_priority: "),
                "{problems:?}"
            );
        }
        let (config, _) = problems(RealtimeRaw {
            link_fifo_priority: Some(50),
            lock_memory: Some(true),
            required: Some(true),
        });
        assert_eq!(
            config,
            Some(RealtimeConfig {
                link_fifo_priority: Some(50),
                lock_memory: true,
                required: true
            })
        );
        let (config, problems) = problems(RealtimeRaw {
            required: Some(true),
            ..RealtimeRaw::default()
        });
        assert_eq!(config, None);
        assert_eq!(
            problems,
            ["realtime.required: nothing to require: set link_fifo_priority or lock_memory = true"]
        );
    }

    #[test]
    fn the_effective_capability_mask_is_read_from_proc_status() {
        let status = "Name:\tcellguard\nCapPrm:\t0000000000000000\nCapEff:\t0000000000004000\n";
        assert_eq!(capability_mask(status), Some(1 << CAP_IPC_LOCK));
        assert_eq!(capability_mask("Name:\tx\n"), None);
    }

    #[tokio::test]
    async fn the_link_thread_runs_its_job_and_reports_a_panic_as_a_join_error() {
        let (thread, applied) = LinkThread::start(None).await.expect("thread");
        assert_eq!(applied, Applied::NotRequested);
        let name = thread
            .run(Box::pin(async {
                let name = std::thread::current().name().map(str::to_owned);
                anyhow::ensure!(name.as_deref() == Some(LINK_THREAD_NAME), "ran on {name:?}");
                Ok(())
            }))
            .await;
        assert!(matches!(name, Ok(Ok(()))), "{name:?}");

        let (thread, _) = LinkThread::start(None).await.expect("thread");
        let panicked = thread
            .run(Box::pin(async {
                let empty: Vec<u8> = Vec::new();
                // An index out of bounds, as a bug in the link would.
                let _ = empty[usize::from(std::hint::black_box(3u8))];
                Ok(())
            }))
            .await;
        match panicked {
            Err(LinkEnd::Join(join)) => assert!(join.is_panic()),
            other => panic!("expected a panic, got {other:?}"),
        }
    }

    #[tokio::test]
    async fn fifo_is_applied_or_refused_with_a_reason_and_never_claimed_falsely() {
        let (thread, applied) = LinkThread::start(Some(10)).await.expect("thread");
        // Whatever the host permits, the claim must match what the kernel says of the thread.
        let policy = thread
            .run(Box::pin(async {
                let stat = std::fs::read_to_string("/proc/thread-self/stat")?;
                // Fields after the `(comm)`: policy is field 41, rt_priority field 40.
                let rest = stat.rsplit_once(") ").map(|(_, r)| r).unwrap_or_default();
                let fields: Vec<&str> = rest.split_whitespace().collect();
                let rt_priority = fields.get(37).copied().unwrap_or_default();
                let policy = fields.get(38).copied().unwrap_or_default();
                anyhow::bail!("{policy}/{rt_priority}")
            }))
            .await;
        let Ok(Err(read)) = policy else {
            panic!("{policy:?}")
        };
        match applied {
            Applied::Applied => assert_eq!(read.to_string(), "1/10"),
            Applied::Refused(reason) => {
                assert_eq!(read.to_string(), "0/0");
                assert!(reason.starts_with("SCHED_FIFO 10: "), "{reason}");
            }
            Applied::NotRequested => panic!("asked for"),
        }
    }
}
