//! Per-camera ingestion counters, shared with the daemon's metrics and status (read-only
//! snapshots), plus an optional observer hook for histogram metrics.
//!
//! Memory is bounded: one entry per configured camera plus the `unknown` bucket, whatever
//! camera ids the network sends.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crate::core::Time;
use crate::protocol::sensor::RejectReason;

use super::UNKNOWN_CAMERA;

/// A hook the daemon implements to feed Prometheus histograms and counters as events happen.
pub trait SensorObserver: Send + Sync + std::fmt::Debug {
    /// An accepted skeleton or depth frame: capture latency (when the clock is synchronised)
    /// and the number of sequence numbers skipped since the previous frame.
    fn frame_accepted(&self, camera: &str, capture_latency: Option<Duration>, seq_gap: u64);
    /// A rejected input, labelled by reason.
    fn frame_rejected(&self, camera: &str, reason: RejectReason);
    /// A synchronised camera's capture stamp minus the receipt wall time, seconds (negative by
    /// the latency when the clocks agree; positive when the camera clock is ahead).
    fn clock_offset(&self, _camera: &str, _offset_s: f64) {}
}

/// Counters of one camera (lock-free).
#[derive(Debug, Default)]
pub struct CameraCounters {
    frames_total: AtomicU64,
    depth_frames_total: AtomicU64,
    heartbeats_total: AtomicU64,
    rejected: [AtomicU64; RejectReason::ALL.len()],
    seq_gaps_total: AtomicU64,
    superseded_total: AtomicU64,
    connections: AtomicU64,
    /// Receive time of the last accepted frame + 1 (0 = never).
    last_frame_plus_one: AtomicU64,
    /// Last capture latency in ns + 1 (0 = unknown).
    last_latency_plus_one: AtomicU64,
    /// Smoothed inter-frame interval in ns (0 = unknown).
    interval_ns: AtomicU64,
}

/// A point-in-time copy of one camera's counters.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraStatsSnapshot {
    /// Camera id (or `unknown` for inputs that named no configured camera).
    pub camera: String,
    /// Accepted skeleton frames.
    pub frames_total: u64,
    /// Accepted depth frames.
    pub depth_frames_total: u64,
    /// Heartbeats received (they never renew freshness).
    pub heartbeats_total: u64,
    /// Rejects by reason label (only non-zero reasons).
    pub rejected: Vec<(&'static str, u64)>,
    /// Sum of `rejected`.
    pub rejects_total: u64,
    /// Frames skipped according to `seq`.
    pub seq_gaps_total: u64,
    /// Accepted frames replaced by a newer one before the controller took them (latest wins).
    pub superseded_total: u64,
    /// Open connections speaking for this camera.
    pub connections: u64,
    /// Receive time of the last accepted frame.
    pub last_frame: Option<Time>,
    /// `now - last_frame`.
    pub frame_age: Option<Duration>,
    /// Capture latency of the last accepted frame (synchronised clocks only).
    pub last_capture_latency: Option<Duration>,
    /// Accepted frames per second, smoothed.
    pub fps: Option<f64>,
}

/// Shared per-camera statistics.
#[derive(Debug, Default)]
pub struct SensorStats {
    cameras: Mutex<BTreeMap<String, Arc<CameraCounters>>>,
    observer: Option<Arc<dyn SensorObserver>>,
}

impl SensorStats {
    /// Stats for these camera ids (plus `unknown`), with an optional observer.
    pub fn new<'a>(
        camera_ids: impl IntoIterator<Item = &'a str>,
        observer: Option<Arc<dyn SensorObserver>>,
    ) -> Self {
        let stats = SensorStats {
            cameras: Mutex::new(BTreeMap::new()),
            observer,
        };
        stats.ensure(UNKNOWN_CAMERA);
        for id in camera_ids {
            stats.ensure(id);
        }
        stats
    }

    /// Adds a camera (after a config reload); existing counters are kept.
    pub fn ensure(&self, camera: &str) -> Arc<CameraCounters> {
        let mut map = self.cameras.lock().unwrap_or_else(|p| p.into_inner());
        map.entry(camera.to_owned()).or_default().clone()
    }

    fn get(&self, camera: &str) -> Option<Arc<CameraCounters>> {
        let map = self.cameras.lock().unwrap_or_else(|p| p.into_inner());
        map.get(camera).cloned()
    }

    fn get_or_unknown<'a>(&self, camera: &'a str) -> (Arc<CameraCounters>, &'a str) {
        match self.get(camera) {
            Some(c) => (c, camera),
            None => (self.ensure(UNKNOWN_CAMERA), UNKNOWN_CAMERA),
        }
    }

    /// The observer hook, if any.
    pub fn observer(&self) -> Option<Arc<dyn SensorObserver>> {
        self.observer.clone()
    }

    /// Counts a reject. Cameras that are not configured are counted as `unknown`.
    pub fn rejected(&self, camera: &str, reason: RejectReason) {
        let (c, label) = self.get_or_unknown(camera);
        c.rejected[reason.index()].fetch_add(1, Ordering::Relaxed);
        if let Some(o) = &self.observer {
            o.frame_rejected(label, reason);
        }
    }

    /// Counts an accepted frame received at `now`.
    pub fn accepted(
        &self,
        camera: &str,
        depth: bool,
        now: Time,
        capture_latency: Option<Duration>,
        seq_gap: u64,
    ) {
        let (c, label) = self.get_or_unknown(camera);
        if depth {
            c.depth_frames_total.fetch_add(1, Ordering::Relaxed);
        } else {
            c.frames_total.fetch_add(1, Ordering::Relaxed);
        }
        c.seq_gaps_total.fetch_add(seq_gap, Ordering::Relaxed);
        let previous = c
            .last_frame_plus_one
            .swap(now.as_nanos().saturating_add(1), Ordering::Relaxed);
        if previous != 0 {
            let dt = now.as_nanos().saturating_sub(previous - 1);
            let old = c.interval_ns.load(Ordering::Relaxed);
            // Exponential smoothing with weight 1/8: steady at 30 Hz within a second.
            let smoothed = if old == 0 { dt } else { old - old / 8 + dt / 8 };
            c.interval_ns.store(smoothed, Ordering::Relaxed);
        }
        let latency = capture_latency.map_or(0, |d| {
            u64::try_from(d.as_nanos()).unwrap_or(u64::MAX - 1) + 1
        });
        c.last_latency_plus_one.store(latency, Ordering::Relaxed);
        if let Some(o) = &self.observer {
            o.frame_accepted(label, capture_latency, seq_gap);
        }
    }

    /// Counts a heartbeat.
    pub fn heartbeat(&self, camera: &str) {
        self.get_or_unknown(camera)
            .0
            .heartbeats_total
            .fetch_add(1, Ordering::Relaxed);
    }

    /// Counts a frame replaced in the latest-wins slot before delivery.
    pub fn superseded(&self, camera: &str) {
        self.get_or_unknown(camera)
            .0
            .superseded_total
            .fetch_add(1, Ordering::Relaxed);
    }

    /// A connection started (+1) or ended (-1) speaking for a camera.
    pub fn connection(&self, camera: &str, opened: bool) {
        let c = self.get_or_unknown(camera).0;
        if opened {
            c.connections.fetch_add(1, Ordering::Relaxed);
        } else {
            // Saturating: never wraps even if a close is counted twice.
            let _ = c
                .connections
                .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |n| n.checked_sub(1));
        }
    }

    /// Snapshot of every camera, in id order, with ages relative to `now`.
    pub fn snapshot(&self, now: Time) -> Vec<CameraStatsSnapshot> {
        let map = self.cameras.lock().unwrap_or_else(|p| p.into_inner());
        map.iter()
            .map(|(id, c)| {
                let rejected: Vec<_> = RejectReason::ALL
                    .iter()
                    .zip(&c.rejected)
                    .map(|(r, n)| (r.as_str(), n.load(Ordering::Relaxed)))
                    .filter(|(_, n)| *n > 0)
                    .collect();
                let last = c.last_frame_plus_one.load(Ordering::Relaxed);
                let last_frame = (last != 0).then(|| Time::from_nanos(last - 1));
                let latency = c.last_latency_plus_one.load(Ordering::Relaxed);
                let interval = c.interval_ns.load(Ordering::Relaxed);
                CameraStatsSnapshot {
                    camera: id.clone(),
                    frames_total: c.frames_total.load(Ordering::Relaxed),
                    depth_frames_total: c.depth_frames_total.load(Ordering::Relaxed),
                    heartbeats_total: c.heartbeats_total.load(Ordering::Relaxed),
                    rejects_total: rejected.iter().map(|(_, n)| n).sum(),
                    rejected,
                    seq_gaps_total: c.seq_gaps_total.load(Ordering::Relaxed),
                    superseded_total: c.superseded_total.load(Ordering::Relaxed),
                    connections: c.connections.load(Ordering::Relaxed),
                    last_frame,
                    frame_age: last_frame.map(|t| now.saturating_duration_since(t)),
                    last_capture_latency: (latency != 0).then(|| Duration::from_nanos(latency - 1)),
                    fps: (interval != 0).then(|| 1e9 / interval as f64),
                }
            })
            .collect()
    }

    /// The snapshot of one camera.
    pub fn camera(&self, camera: &str, now: Time) -> Option<CameraStatsSnapshot> {
        self.snapshot(now).into_iter().find(|c| c.camera == camera)
    }

    /// How many times `camera` rejected for `reason` (tests and status).
    pub fn rejected_count(&self, camera: &str, reason: RejectReason) -> u64 {
        self.get(camera)
            .map_or(0, |c| c.rejected[reason.index()].load(Ordering::Relaxed))
    }
}
