//! HTTP task: health, readiness, status, SSE events, metrics, reset and the dashboard (product spec §5).
