//! Controller task: owns the pure core; select on inputs, the core's timer and cancellation; publishes snapshots.
