//! The I/O shell: one tokio task per concern, each a thin driver around a pure part; no policy here.
